//! `[zenoh]`: the robot on the network. When the section is there, the launcher starts and
//! supervises a `zenoh-gateway` process that publishes the robot's streams, answers status
//! and config queries and takes remote commands (docs/fleet.md).

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    /// Zenoh endpoints to connect to, e.g. `tls/10.0.0.1:7447` (a router or another peer).
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on, e.g. `tls/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// A Zenoh config file (JSON5) the gateway starts from: TLS certificates, user and
    /// password, access control. `connect` and `listen` are added to what it sets.
    pub config_file: Option<PathBuf>,
    /// Allow endpoints off loopback without TLS or user/password authentication.
    pub insecure: bool,
    pub rates: ZenohRates,
}

/// How often each stream is published at most, in Hz (0: every sample). The newest sample
/// is the one sent; episode ends, summaries and safety changes are always sent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohRates {
    pub frame: f64,
    pub sample: f64,
    pub action: f64,
    pub motor: f64,
    pub episode: f64,
    pub safety: f64,
    #[serde(rename = "learner-state")]
    pub learner_state: f64,
}

impl Default for ZenohRates {
    fn default() -> Self {
        Self {
            frame: 10.0,
            sample: 10.0,
            action: 10.0,
            motor: 10.0,
            episode: 10.0,
            safety: 2.0,
            learner_state: 2.0,
        }
    }
}

impl ZenohRates {
    /// Every rate with its field name, for checks and messages.
    pub fn named(&self) -> [(&'static str, f64); 7] {
        [
            ("frame", self.frame),
            ("sample", self.sample),
            ("action", self.action),
            ("motor", self.motor),
            ("episode", self.episode),
            ("safety", self.safety),
            ("learner-state", self.learner_state),
        ]
    }
}
