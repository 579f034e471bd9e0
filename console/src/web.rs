//! The browser side: one page, one WebSocket per browser.
//!
//! A browser watches one (actor, env) at a time and may control it: its first arrow key takes
//! the env if no other browser holds it (else refused and counted), every key up releases it
//! (the actor then waits its grace period before the policy is back), and a browser that goes
//! away while it controls hands the env back at once (`ABANDON`).

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Router;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use hippo_proto::command;
use tokio::sync::broadcast::error::RecvError;

use crate::input::{Input, Refusal, parse};
use crate::keys::{Keys, Ramp};
use crate::shared::{EnvKey, Shared};

const PAGE: &str = include_str!("page.html");

pub fn router(shared: Arc<Shared>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/ws", get(socket))
        .with_state(shared)
}

/// The token check: none configured, or the query's `token` equals it (compared in full,
/// whatever the first difference, so timing tells nothing of it).
fn authorized(shared: &Shared, q: &HashMap<String, String>) -> bool {
    let Some(want) = shared.cfg.access_token.as_deref() else {
        return true;
    };
    let got = q.get("token").map(String::as_str).unwrap_or("");
    let (a, b) = (want.as_bytes(), got.as_bytes());
    let mut diff = a.len() ^ b.len();
    for (i, x) in a.iter().enumerate() {
        diff |= usize::from(x ^ b.get(i).copied().unwrap_or(0));
    }
    diff == 0
}

async fn page(
    State(shared): State<Arc<Shared>>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    if !authorized(&shared, &q) {
        shared.metrics.refuse("unauthorized");
        return (StatusCode::FORBIDDEN, "token required").into_response();
    }
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], PAGE).into_response()
}

async fn socket(
    State(shared): State<Arc<Shared>>,
    Query(q): Query<HashMap<String, String>>,
    ws: WebSocketUpgrade,
) -> Response {
    if !authorized(&shared, &q) {
        shared.metrics.refuse("unauthorized");
        return (StatusCode::FORBIDDEN, "token required").into_response();
    }
    if shared.metrics.clients.get() >= i64::from(shared.cfg.max_clients) {
        shared.metrics.refuse("too_many_clients");
        return (StatusCode::SERVICE_UNAVAILABLE, "too many browsers").into_response();
    }
    let max = shared.cfg.max_message_bytes as usize;
    // Larger than the counted limit, so a message just over it is refused and counted while
    // the socket stays open; far larger ones end the socket (counted too).
    ws.max_message_size(max.saturating_mul(4))
        .on_upgrade(move |s| async move { Client::new(shared).run(s).await })
}

/// One browser's connection.
struct Client {
    shared: Arc<Shared>,
    id: u64,
    watching: Option<EnvKey>,
    keys: Keys,
    /// This browser controls `watching` now.
    controls: bool,
    ramp: Ramp,
}

impl Client {
    fn new(shared: Arc<Shared>) -> Client {
        let ramp = Ramp {
            min_command: shared.cfg.min_command as f32,
            full_after: Duration::from_secs_f64(shared.cfg.full_command_after_s),
        };
        Client {
            id: shared.client_id(),
            shared,
            watching: None,
            keys: Keys::default(),
            controls: false,
            ramp,
        }
    }

    async fn run(mut self, mut socket: WebSocket) {
        self.shared.metrics.clients.inc();
        let mut frames = self.shared.subscribe();
        let mut tick =
            tokio::time::interval(Duration::from_secs_f64(self.shared.cfg.command_interval_s));
        loop {
            tokio::select! {
                msg = socket.recv() => {
                    let text = match msg {
                        Some(Ok(Message::Text(t))) => t,
                        Some(Ok(Message::Binary(_))) => {
                            self.refuse(&mut socket, Refusal::Binary).await;
                            continue;
                        }
                        Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
                        // Closed, or an error (a message over the size limit ends the socket).
                        Some(Err(_)) => {
                            self.shared.metrics.refuse(Refusal::TooLarge.cause());
                            break;
                        }
                        Some(Ok(Message::Close(_))) | None => break,
                    };
                    match parse(text.as_str(), self.shared.cfg.max_message_bytes as usize) {
                        Ok(input) => {
                            if let Err(r) = self.handle(input) {
                                self.refuse(&mut socket, r).await;
                            }
                        }
                        Err(r) => self.refuse(&mut socket, r).await,
                    }
                    if self.status(&mut socket).await.is_err() {
                        break;
                    }
                }
                f = frames.recv() => {
                    match f {
                        Ok(f) if Some(f.key) == self.watching => {
                            if socket.send(Message::Binary(f.bytes)).await.is_err() {
                                break;
                            }
                            self.shared.metrics.frames_to_browsers.inc();
                        }
                        Ok(_) | Err(RecvError::Lagged(_)) => {}
                        Err(RecvError::Closed) => break,
                    }
                }
                _ = tick.tick() => self.repeat(),
            }
        }
        self.leave();
        self.shared.metrics.clients.dec();
    }

    fn handle(&mut self, input: Input) -> Result<(), Refusal> {
        match input {
            Input::Watch { actor, env } => {
                let key = (actor, env);
                if self.watching != Some(key) {
                    self.hand_back(command::ABANDON);
                    self.keys.clear();
                    if let Some(old) = self.watching.take() {
                        self.shared.unwatch(old);
                    }
                    self.shared.watch(key);
                    self.watching = Some(key);
                }
                Ok(())
            }
            Input::Key { key, down } => {
                let env = self.watching.ok_or(Refusal::NotWatching)?;
                self.keys.set(&key, down, Instant::now());
                if !self.keys.active() {
                    self.hand_back(command::RELEASE);
                    return Ok(());
                }
                if !self.controls {
                    if !self.shared.take_control(env, self.id) {
                        self.keys.clear();
                        return Err(Refusal::SecondController);
                    }
                    self.controls = true;
                    self.shared.metrics.takeovers.inc();
                }
                self.repeat();
                Ok(())
            }
            Input::ReleaseAll => {
                self.keys.clear();
                self.hand_back(command::RELEASE);
                Ok(())
            }
        }
    }

    /// Sends the held key's command now (also on every tick, so the actor's lapse never fires
    /// while a key is held and the command grows with the hold).
    fn repeat(&mut self) {
        let (Some(env), true) = (self.watching, self.controls) else {
            return;
        };
        if let Some((translation, bend)) = self.keys.command(&self.ramp, Instant::now()) {
            self.shared.command(env, command::HOLD, translation, bend);
        }
    }

    /// Gives up control of the watched env with `kind` (release or abandon), if held.
    fn hand_back(&mut self, kind: u8) {
        if let (Some(env), true) = (self.watching, self.controls) {
            self.shared
                .command(env, kind, [0.0; 3], hippo_proto::BEND_NONE);
            self.shared.drop_control(env, self.id);
            self.controls = false;
        }
    }

    /// The browser is gone: control back to the policy at once, and no more watching.
    fn leave(&mut self) {
        self.hand_back(command::ABANDON);
        if let Some(old) = self.watching.take() {
            self.shared.unwatch(old);
        }
    }

    async fn refuse(&mut self, socket: &mut WebSocket, r: Refusal) {
        self.shared.metrics.refuse(r.cause());
        let msg = serde_json::json!({"t": "refused", "cause": r.cause()}).to_string();
        // A browser that cannot hear it leaves at the next receive.
        let _ = socket.send(Message::Text(msg.into())).await;
    }

    async fn status(&mut self, socket: &mut WebSocket) -> Result<(), axum::Error> {
        let msg = serde_json::json!({"t": "status", "controls": self.controls}).to_string();
        socket.send(Message::Text(msg.into())).await
    }
}
