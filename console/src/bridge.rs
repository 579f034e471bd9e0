//! The transport side: the one thread that owns the console's proto ports. It forwards the
//! browsers' commands to the actors, repeats the watch heartbeat of every watched env, and
//! hands every frame, encoded once, to the browsers' tasks.

use std::sync::Arc;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use hippo_proto::transport::{
    PortOptions, Publisher, Subscriber, Transport, TransportError, console,
};
use hippo_proto::{Frame, HumanCommand, WatchRequest, command};

use crate::shared::{EncodedFrame, Shared};

/// A command or heartbeat waits at most this long for a subscriber (no actor running yet).
const SEND_DEADLINE: Duration = Duration::from_millis(2);
/// The longest the loop sleeps waiting for a frame before it looks at commands again.
const FRAME_WAIT: Duration = Duration::from_millis(5);

/// Runs until the stop flag is set.
pub fn run(
    transport: &Transport,
    shared: Arc<Shared>,
    commands: Receiver<HumanCommand>,
) -> Result<(), TransportError> {
    let opts = PortOptions {
        send_deadline: Some(SEND_DEADLINE),
        receive_spin: None,
    };
    let mut watch: Publisher<WatchRequest> = transport.port(&console::WATCH, &opts)?;
    let mut cmd: Publisher<HumanCommand> = transport.port(&console::COMMANDS, &opts)?;
    let mut frames: Subscriber<Frame> = transport.subscriber()?;
    let watch_every = Duration::from_secs_f64(shared.cfg.watch_interval_s);
    let mut last_watch: Option<Instant> = None;
    let mut seq = 0u64;
    while !transport.termination_requested() {
        while let Ok(c) = commands.try_recv() {
            let kind = match c.kind {
                command::HOLD => "hold",
                command::RELEASE => "release",
                _ => "abandon",
            };
            shared.metrics.commands.with_label_values(&[kind]).inc();
            if cmd.send_copy(&c).is_err() {
                shared.metrics.commands_undelivered.inc();
            }
        }
        if last_watch.is_none_or(|t| t.elapsed() >= watch_every) {
            last_watch = Some(Instant::now());
            for (actor, env) in shared.watched() {
                seq += 1;
                // No actor of that id (yet): nothing to do, the next heartbeat tries again.
                let _ = watch.send_copy(&WatchRequest::new(actor, env, seq));
            }
        }
        match frames.receive(FRAME_WAIT) {
            Ok(Some(f)) => {
                shared.metrics.frames_received.inc();
                shared.publish(EncodedFrame::of(&f));
            }
            Ok(None) => {}
            Err(TransportError::TerminationRequested) => break,
            Err(e) if !e.is_fatal() => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}
