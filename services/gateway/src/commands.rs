//! The remote commands of a gateway: queries on `phototaxis/<robot>/cmd/<verb>`, each
//! answered with its outcome as JSON. They take the path the local verbs take (an admin
//! request to the launcher, which alone owns the processes): nothing remote drives a motor,
//! and a stop can only make the robot safer. Who may send them is the access-control
//! policy's business (docs/fleet.md): a viewer's query never reaches this queryable.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{anyhow, Result};
use serde_json::{json, Value};
use zenoh::bytes::Encoding;
use zenoh::Wait;

use phototaxis_launcher::client::{self, OperatorOutcome};

use crate::keys;

/// The thread that answers the command queries, one at a time (a swap takes a while; the
/// telemetry loop goes on meanwhile).
#[derive(Debug)]
pub struct CommandHandler {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl CommandHandler {
    /// Declares `phototaxis/<robot>/cmd/**`.
    pub fn start(session: &zenoh::Session, robot: &str, prefix: &str) -> Result<Self> {
        let queries = session
            .declare_queryable(keys::command(robot, "**"))
            .wait()
            .map_err(|e| anyhow!("zenoh queryable for commands: {e}"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let (robot, prefix, ended) = (robot.to_string(), prefix.to_string(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !ended.load(Ordering::Relaxed) {
                let query = match queries.recv_timeout(Duration::from_millis(200)) {
                    Ok(Some(query)) => query,
                    Ok(None) => continue,
                    Err(_) => break,
                };
                let key = query.key_expr().as_str().to_string();
                let verb = key.rsplit('/').next().unwrap_or_default().to_string();
                let body: Value = query
                    .payload()
                    .and_then(|p| serde_json::from_slice(&p.to_bytes()).ok())
                    .unwrap_or(Value::Null);
                tracing::info!(robot, verb, "remote command");
                let outcome = execute(&robot, &prefix, &verb, &body);
                let sent = match outcome {
                    Ok(reply) => query
                        .reply(query.key_expr().clone(), reply.to_string())
                        .encoding(Encoding::APPLICATION_JSON)
                        .wait(),
                    Err(message) => query
                        .reply_err(json!({ "error": message }).to_string())
                        .encoding(Encoding::APPLICATION_JSON)
                        .wait(),
                };
                if let Err(e) = sent {
                    tracing::warn!(verb, "cannot answer a command: {e}");
                }
            }
        });
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    pub fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Carries out one remote command; `Err` is the message the caller sees.
fn execute(robot: &str, prefix: &str, verb: &str, body: &Value) -> Result<Value, String> {
    let _ = body;
    let outcome = match verb {
        "stop" => client::stop(robot, prefix, client::REPLY_WITHIN),
        "resume" => client::resume(robot, prefix, client::REPLY_WITHIN),
        _ => {
            return Err(format!(
                "unknown command {verb:?}; the commands are {}",
                keys::VERBS.join(", ")
            ))
        }
    };
    let outcome = outcome.map_err(|e| e.to_string())?;
    if !outcome.ok {
        return Err(format!("{verb} refused: {}", outcome.message));
    }
    Ok(outcome_json(robot, &outcome))
}

/// A stop's or resume's outcome as the verbs print it with `--json`, local or remote.
pub fn outcome_json(robot: &str, outcome: &OperatorOutcome) -> Value {
    json!({
        "robot": robot,
        "ok": outcome.ok,
        "changed": outcome.changed,
        "message": outcome.message,
        "safety_seq": outcome.safety_seq,
        "safety_stamp_ns": outcome.safety_stamp_ns,
    })
}
