//! `[watchdog]` and `[supervisor]`: what stops the robot safely (the goal, stale
//! streams, dead processes), when the launcher restarts a process that exited or hung, and
//! which executable each process runs.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogConfig {
    /// The episode's goal: forward reading after an action at least this.
    pub goal_reading: f64,
    /// Lockstep: a sample stream silent this long (wall time) is stale. Generous, so a slow
    /// shared machine does not cause false safe stops.
    pub lockstep_stale_ms: u64,
    /// Real-time: a sample stream silent for this many periods (rounded up to whole ms) is
    /// stale. Below a millisecond per period, three periods are shorter than a shared
    /// host's hiccups: raise it.
    pub realtime_stale_periods: u32,
    /// How often the watchdog checks that every process of the set is alive.
    pub liveness_check_ms: u64,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            goal_reading: 80.0,
            lockstep_stale_ms: 5000,
            realtime_stale_periods: 3,
            liveness_check_ms: 20,
        }
    }
}

/// When the launcher restarts a process of the set that exited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    Never,
    /// After a crash: killed by a signal or a non-zero exit status.
    OnFailure,
    /// After any exit while the run goes on.
    Always,
}

/// The restart policy of the set, in one place. A process is restarted after
/// `backoff_initial_ms`, doubling with each restart inside `window_s` up to
/// `backoff_max_ms`; more than `max_restarts` restarts of one process inside `window_s`
/// stop the whole set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    pub policy: RestartPolicy,
    /// Per-process policies, by process name (bridge, sensor, learner, actuator, watchdog).
    pub overrides: BTreeMap<String, RestartPolicy>,
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
    pub max_restarts: u32,
    pub window_s: u64,
    /// How long a process may leave what it was sent unanswered before the launcher takes
    /// it for hung, kills it and lets the restart policy bring it back; 0 derives it from
    /// the clock ([`crate::config::RobotConfig::hang_timeout_ms`]).
    pub hang_timeout_ms: u64,
    /// The executable a process runs instead of its own beside the launcher, by process
    /// name (e.g. a test's misbehaving fixture, or a build of one's own).
    pub executables: BTreeMap<String, PathBuf>,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            policy: RestartPolicy::OnFailure,
            overrides: Default::default(),
            backoff_initial_ms: 20,
            backoff_max_ms: 2000,
            max_restarts: 10,
            window_s: 60,
            hang_timeout_ms: 0,
            executables: BTreeMap::new(),
        }
    }
}

impl SupervisorConfig {
    pub fn policy_for(&self, role: crate::Role) -> RestartPolicy {
        self.overrides
            .get(role.as_str())
            .copied()
            .unwrap_or(self.policy)
    }

    /// Delay before restart number `restarts_in_window` (1-based) of a process.
    pub fn backoff_ms(&self, restarts_in_window: u32) -> u64 {
        let doublings = restarts_in_window.saturating_sub(1).min(20);
        (self.backoff_initial_ms << doublings).min(self.backoff_max_ms)
    }
}
