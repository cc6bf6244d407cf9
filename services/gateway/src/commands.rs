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

use phototaxis_launcher::client::{self, OperatorOutcome, SwapOutcome};

use crate::gateway::host_name;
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
                let payload = query.payload().map(|p| p.to_bytes().into_owned());
                let body = command_body(payload.as_deref());
                tracing::info!(robot, verb, "remote command");
                let outcome = execute(&robot, &prefix, &verb, body);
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

/// A command's body as JSON: none (or an empty one) is `null`; bytes that are not JSON are
/// refused, never taken for an empty request.
pub(crate) fn command_body(payload: Option<&[u8]>) -> Result<Value, String> {
    match payload {
        None | Some([]) => Ok(Value::Null),
        Some(bytes) => serde_json::from_slice(bytes).map_err(|e| {
            format!(
                "the body ({} bytes) is not JSON: {e}; the commands take a JSON object",
                bytes.len()
            )
        }),
    }
}

/// Carries out one remote command; `Err` is the message the caller sees. A stop or a resume
/// takes no body (a stop is never refused for one); a swap's body says what to swap in.
pub(crate) fn execute(
    robot: &str,
    prefix: &str,
    verb: &str,
    body: Result<Value, String>,
) -> Result<Value, String> {
    let outcome = match verb {
        "stop" => client::stop(robot, prefix, client::REPLY_WITHIN),
        "resume" => client::resume(robot, prefix, client::REPLY_WITHIN),
        "swap-learner" => {
            let body = body.map_err(|e| format!("swap-learner: {e}"))?;
            return swap_learner(robot, prefix, &body);
        }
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

/// `cmd/swap-learner` with `{ "exe": PATH, "learner": TOML, "handover_timeout_ms": MS }`
/// (each optional): the swap `phototaxis swap-learner` asks for on the robot's host, with an
/// executable of that host.
fn swap_learner(robot: &str, prefix: &str, body: &Value) -> Result<Value, String> {
    let request = SwapRequest::from_json(body)?;
    let exe = match request.exe.as_deref() {
        None | Some("") => String::new(),
        Some(path) => std::fs::canonicalize(path)
            .map_err(|e| {
                format!(
                    "learner executable {path:?} is not on the robot's host ({}): {e}",
                    host_name()
                )
            })?
            .to_string_lossy()
            .into_owned(),
    };
    let outcome = client::swap_learner(
        robot,
        prefix,
        &exe,
        &request.learner_toml(),
        client::SWAP_REPLY_WITHIN,
    )
    .map_err(|e| e.to_string())?;
    if !outcome.ok {
        return Err(format!("swap refused: {}", outcome.message));
    }
    Ok(swap_json(robot, &outcome))
}

/// The body of a remote `swap-learner`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SwapRequest {
    /// The new learner's executable on the robot's host (None: the installed one).
    pub exe: Option<String>,
    /// The `[learner]` fields to change.
    pub learner: toml::Table,
    pub handover_timeout_ms: Option<u64>,
}

impl SwapRequest {
    pub fn to_json(&self) -> Value {
        json!({
            "exe": self.exe,
            "learner": self.learner.to_string(),
            "handover_timeout_ms": self.handover_timeout_ms,
        })
    }

    pub fn from_json(body: &Value) -> Result<Self, String> {
        if !(body.is_object() || body.is_null()) {
            return Err(format!(
                "swap-learner: the body is not a JSON object: {body}"
            ));
        }
        let field = |name: &str| body.get(name).filter(|v| !v.is_null());
        let exe = match field("exe") {
            None => None,
            Some(v) => Some(
                v.as_str()
                    .ok_or_else(|| format!("swap-learner: \"exe\" is not a path: {v}"))?
                    .to_string(),
            ),
        };
        let learner = match field("learner") {
            None => toml::Table::new(),
            Some(v) => {
                let text = v
                    .as_str()
                    .ok_or_else(|| format!("swap-learner: \"learner\" is not TOML text: {v}"))?;
                text.parse::<toml::Table>().map_err(|e| {
                    format!(
                        "swap-learner: \"learner\" is not a TOML table of [learner] fields: {e}"
                    )
                })?
            }
        };
        let handover_timeout_ms = match field("handover_timeout_ms") {
            None => None,
            Some(v) => Some(v.as_u64().ok_or_else(|| {
                format!("swap-learner: \"handover_timeout_ms\" is not a number of ms: {v}")
            })?),
        };
        Ok(Self {
            exe,
            learner,
            handover_timeout_ms,
        })
    }

    /// The `[learner]` changes as the launcher takes them, the hand-over timeout among them.
    pub fn learner_toml(&self) -> String {
        let mut changes = self.learner.clone();
        if let Some(ms) = self.handover_timeout_ms {
            // TOML's integers end at i64::MAX; a larger timeout is refused by the config's
            // own limit, so it goes as that rather than wrapping to a negative one.
            let ms = i64::try_from(ms).unwrap_or(i64::MAX);
            changes.insert("handover_timeout_ms".into(), ms.into());
        }
        changes.to_string()
    }
}

/// A swap's outcome, local or remote, as the verb prints it.
pub fn swap_json(robot: &str, outcome: &SwapOutcome) -> Value {
    json!({
        "robot": robot,
        "ok": outcome.ok,
        "generation": outcome.generation,
        "mode": outcome.mode.as_str(),
        "handover_ns": outcome.handover_ns,
        "message": outcome.message,
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_swap_request_goes_over_as_json_and_back() {
        let mut learner = toml::Table::new();
        learner.insert("alpha".into(), 0.25.into());
        let request = SwapRequest {
            exe: Some("/opt/learner".into()),
            learner,
            handover_timeout_ms: Some(500),
        };
        let back = SwapRequest::from_json(&request.to_json()).unwrap();
        assert_eq!(back, request);
        let changes: toml::Table = back.learner_toml().parse().unwrap();
        assert_eq!(changes["alpha"].as_float(), Some(0.25));
        assert_eq!(changes["handover_timeout_ms"].as_integer(), Some(500));
        assert_eq!(
            SwapRequest::from_json(&json!({})).unwrap(),
            SwapRequest::default()
        );
    }

    #[test]
    fn a_bad_swap_body_is_named() {
        let bad = SwapRequest::from_json(&json!({ "learner": "alpha = " })).unwrap_err();
        assert!(bad.contains("\"learner\""), "{bad}");
        let bad = SwapRequest::from_json(&json!({ "handover_timeout_ms": "soon" })).unwrap_err();
        assert!(bad.contains("handover_timeout_ms"), "{bad}");
    }

    #[test]
    fn an_executable_missing_on_the_robots_host_is_refused_before_the_launcher() {
        let body = json!({ "exe": "/nonexistent/learner-service" });
        let refused = swap_learner("no-such-robot", "px_none_", &body).unwrap_err();
        assert!(
            refused.contains("\"/nonexistent/learner-service\" is not on the robot's host"),
            "{refused}"
        );
    }
}
