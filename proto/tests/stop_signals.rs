//! The transport's stop flag against signal sequences, in one process (the flag is
//! process-wide, so this file holds one test). `raise` runs each handler synchronously in
//! this thread, in order: exactly the sequences that lost a stop under iceoryx2's own
//! handling, which kept only the last signal of any kind.

use hippo_proto::Chunk;
use hippo_proto::config::RunConfig;
use hippo_proto::transport::{Transport, TransportMetrics, TransportOptions, leftovers};

fn disposition(sig: i32) -> libc::sighandler_t {
    hippo_proto::stop::handler_of(sig).unwrap()
}

#[test]
fn sigterm_then_sigcont_is_still_a_stop_and_sigtstp_keeps_its_default() {
    let run_id = format!("ut-stop-{}", std::process::id());
    {
        let t = Transport::new(
            &RunConfig::for_run(&run_id),
            "stop",
            TransportOptions::default(),
            TransportMetrics::unregistered().unwrap(),
        )
        .unwrap();
        // Ports zero shared memory, which is where iceoryx2 registers its handlers.
        let _publ = t.publisher::<Chunk>().unwrap();
        let _sub = t.subscriber::<Chunk>().unwrap();
        assert!(!t.termination_requested());
        assert_eq!(
            disposition(libc::SIGTSTP),
            libc::SIG_DFL,
            "SIGTSTP is caught"
        );
        assert_eq!(
            disposition(libc::SIGCONT),
            libc::SIG_DFL,
            "SIGCONT is caught"
        );
        // SAFETY: raise only sends a signal to this thread; both have handlers (or, for
        // SIGCONT, a default action that does nothing to a running process).
        unsafe {
            assert_eq!(libc::raise(libc::SIGTERM), 0);
            assert_eq!(libc::raise(libc::SIGCONT), 0);
        }
        assert!(
            t.termination_requested(),
            "a SIGCONT after the SIGTERM undid the stop"
        );
        assert!(t.termination_requested(), "reading the flag cleared it");
    }
    assert!(leftovers(&run_id).is_empty());
}
