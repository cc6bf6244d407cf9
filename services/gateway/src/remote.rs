//! The verbs of `phototaxis ... --zenoh ENDPOINT`: a robot on another host, reached through
//! its gateway, looks as a robot on this machine does to the local verbs.

use std::collections::BTreeSet;
use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use phototaxis_runtime::wait::requested_end;
use serde_json::{json, Value};
use zenoh::config::WhatAmI;
use zenoh::Wait;

use crate::keys;
use crate::session::{self, Endpoints};

/// How long a query waits for its answers.
pub const QUERY_TIMEOUT: Duration = Duration::from_secs(3);
/// How long a command waits for its outcome (a swap hands the learner over first).
pub const COMMAND_TIMEOUT: Duration = Duration::from_secs(35);

/// A client session on the fleet.
#[derive(Debug)]
pub struct Remote {
    session: zenoh::Session,
    endpoints: Endpoints,
}

impl Remote {
    pub fn open(endpoints: &Endpoints) -> Result<Self> {
        Ok(Self {
            session: session::open(endpoints, WhatAmI::Client)?,
            endpoints: endpoints.clone(),
        })
    }

    fn z(&self) -> impl Fn(zenoh::Error) -> anyhow::Error + '_ {
        move |e| anyhow!("zenoh at {:?}: {e}", self.endpoints.connect)
    }

    /// The robots whose gateways hold a liveliness token.
    pub fn robots(&self) -> Result<BTreeSet<String>> {
        let replies = self
            .session
            .liveliness()
            .get(keys::ALL_ALIVE)
            .timeout(QUERY_TIMEOUT)
            .wait()
            .map_err(self.z())?;
        let mut robots = BTreeSet::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                if let Some(robot) = keys::robot_of(sample.key_expr().as_str()) {
                    robots.insert(robot.to_string());
                }
            }
        }
        Ok(robots)
    }

    /// One JSON answer to a query on `key` (with `body`, if any), within `timeout`.
    fn ask(&self, key: &str, body: Option<&Value>, timeout: Duration) -> Result<Value> {
        let mut get = self.session.get(key).timeout(timeout);
        if let Some(body) = body {
            get = get.payload(body.to_string());
        }
        let replies = get.wait().map_err(self.z())?;
        match replies.recv() {
            Ok(reply) => match reply.result() {
                Ok(sample) => {
                    let bytes = sample.payload().to_bytes();
                    serde_json::from_slice(&bytes)
                        .or_else(|_| Ok(Value::String(String::from_utf8_lossy(&bytes).into())))
                }
                Err(e) => {
                    let bytes = e.payload().to_bytes();
                    let v: Value = serde_json::from_slice(&bytes).unwrap_or_default();
                    let message = v["error"].as_str().map_or_else(
                        || String::from_utf8_lossy(&bytes).into_owned(),
                        String::from,
                    );
                    bail!("{key}: {message}")
                }
            },
            Err(_) => bail!("no answer on {key} within {:.0} s", timeout.as_secs_f64()),
        }
    }

    /// The status document of `robot` (what `status --json` prints on its host, with its
    /// host name, episode and the age of its last sample).
    pub fn status(&self, robot: &str) -> Result<Value> {
        self.ask(&keys::status(robot), None, QUERY_TIMEOUT)
            .with_context(|| format!("robot {robot:?} did not answer over zenoh"))
    }

    /// The resolved config `robot` runs with (TOML).
    pub fn config(&self, robot: &str) -> Result<String> {
        let v = self.ask(&keys::config(robot), None, QUERY_TIMEOUT)?;
        v.as_str()
            .map(String::from)
            .with_context(|| format!("robot {robot:?} answered its config query with {v}"))
    }

    /// Sends `verb` to `robot` and returns its outcome. A robot that answers its status but
    /// not the command has not let this identity command it.
    pub fn command(&self, robot: &str, verb: &str, body: &Value) -> Result<Value> {
        let key = keys::command(robot, verb);
        match self.ask(&key, Some(body), COMMAND_TIMEOUT) {
            Ok(v) => Ok(v),
            Err(e) if e.to_string().starts_with("no answer") => {
                if self.status(robot).is_ok() {
                    bail!(
                        "robot {robot:?} answers its status but not {key}: this identity is not \
                         allowed to command it (access control; only an operator may query \
                         cmd/**)"
                    )
                }
                bail!("robot {robot:?} is not reachable over zenoh: {e}")
            }
            Err(e) => Err(e),
        }
    }

    /// Every robot on the fleet with its host, state, episode and last sample age.
    pub fn list(&self, json_out: bool) -> Result<String> {
        let mut rows = Vec::new();
        for robot in self.robots()? {
            let row = match self.status(&robot) {
                Ok(doc) => doc,
                Err(e) => json!({ "robot": robot, "state": "stale", "error": format!("{e:#}") }),
            };
            rows.push(row);
        }
        if json_out {
            return Ok(json!({ "robots": rows }).to_string());
        }
        if rows.is_empty() {
            return Ok(format!(
                "no robot is on zenoh at {}",
                self.endpoints.connect.join(", ")
            ));
        }
        let mut text = String::new();
        for r in &rows {
            if r["state"] == "stale" {
                text += &format!(
                    "{}: stale (its liveliness token is there, its status query went unanswered)\n",
                    r["robot"].as_str().unwrap_or_default()
                );
                continue;
            }
            text += &format!(
                "{}: {} on {}, episode {} ({}/{} done), last sample {}\n",
                r["robot"].as_str().unwrap_or_default(),
                r["state"].as_str().unwrap_or_default(),
                r["host"].as_str().unwrap_or("?"),
                r["episode"],
                r["episodes_done"],
                r["episodes"],
                r["last_sample_age_ms"]
                    .as_f64()
                    .map_or("none".into(), |ms| format!("{ms:.0} ms ago")),
            );
        }
        Ok(text.trim_end().to_string())
    }

    /// Prints `stream` of `robot` as JSON lines (the payload as the gateway sent it) until
    /// Ctrl-C, `count` samples, or the robot's gateway going away.
    pub fn echo(&self, robot: &str, stream: &str, count: Option<u64>) -> Result<()> {
        let key = format!("phototaxis/{robot}/{stream}");
        let subscriber = self
            .session
            .declare_subscriber(&key)
            .wait()
            .map_err(self.z())?;
        let mut out = std::io::stdout().lock();
        let mut seen = 0u64;
        let mut checked = Instant::now();
        while requested_end().is_none() && count.is_none_or(|n| seen < n) {
            if let Ok(Some(sample)) = subscriber.recv_timeout(Duration::from_millis(200)) {
                seen += 1;
                let bytes = sample.payload().to_bytes();
                out.write_all(&bytes)
                    .and_then(|_| out.write_all(b"\n"))
                    .context("stdout closed")?;
            }
            if checked.elapsed() > Duration::from_secs(2) {
                checked = Instant::now();
                if !self.robots()?.contains(robot) {
                    bail!("robot {robot:?} is no longer on zenoh (its gateway went away)");
                }
            }
        }
        Ok(())
    }
}
