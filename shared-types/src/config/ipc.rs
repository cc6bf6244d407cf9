//! `[ipc]`: the iceoryx2 prefix, how each process waits for its samples and what wakes
//! it, and the CPUs the set runs on.

use serde::{Deserialize, Serialize};
use std::fmt;

/// How a process of the set waits for its next sample. On two cores the way processes wait,
/// not copying, is what a step costs (see docs/performance.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum WaitMode {
    /// Block in an iceoryx2 WaitSet until notified: no CPU while idle, one kernel wake-up per
    /// sample.
    Block,
    /// Poll the inboxes, `sched_yield` between polls: the fastest hand-over, but the process
    /// keeps a core busy while it waits.
    Yield,
    /// Poll and yield for `ipc.spin_us` after the last sample, then block: fast while samples
    /// keep coming, idle when they stop.
    Adaptive,
}

impl fmt::Display for WaitMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            WaitMode::Block => "block",
            WaitMode::Yield => "yield",
            WaitMode::Adaptive => "adaptive",
        })
    }
}

/// What wakes a blocked process when a sample is sent to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Wake {
    /// iceoryx2's event services: the process sleeps in a WaitSet on its inboxes'
    /// listeners, a sender notifies (a Unix datagram to each listener that may sleep).
    Event,
    /// A futex on each stream's send count (in shared memory beside the stream): the
    /// process sleeps in one `futex_waitv` on its inboxes' counts, a sender wakes them only
    /// when a receiver sleeps on one (Linux 5.16 or later).
    Futex,
}

impl fmt::Display for Wake {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Wake::Event => "event",
            Wake::Futex => "futex",
        })
    }
}

/// How one process waits: its mode, for [`WaitMode::Adaptive`] how long it polls, and what
/// wakes it when it blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WaitSettings {
    pub mode: WaitMode,
    pub spin: std::time::Duration,
    pub wake: Wake,
}

impl WaitSettings {
    pub const BLOCK: WaitSettings = WaitSettings {
        mode: WaitMode::Block,
        spin: std::time::Duration::ZERO,
        wake: Wake::Event,
    };
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// iceoryx2 file prefix; default `px_<robot>_`.
    pub prefix: Option<String>,
    /// How the set's processes wait for samples.
    pub wait: WaitMode,
    /// Per-process wait modes, by process name (bridge, sensor, learner, actuator, watchdog).
    pub wait_overrides: std::collections::BTreeMap<String, WaitMode>,
    /// Adaptive mode: how long a process polls after its last sample before it blocks.
    pub spin_us: u64,
    /// What wakes a blocked process (block and adaptive modes).
    pub wake: Wake,
    /// The CPUs the robot's processes run on (the launcher and every process it starts);
    /// empty: any. A blocking set runs several times faster on one CPU of a VM, where
    /// waking a process on an idle virtual CPU costs more than the step itself.
    pub cpus: Vec<usize>,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            prefix: None,
            wait: WaitMode::Adaptive,
            wait_overrides: Default::default(),
            spin_us: 200,
            wake: Wake::Futex,
            cpus: Vec::new(),
        }
    }
}

impl IpcConfig {
    pub fn wait_for(&self, role: crate::Role) -> WaitSettings {
        WaitSettings {
            mode: self
                .wait_overrides
                .get(role.as_str())
                .copied()
                .unwrap_or(self.wait),
            spin: std::time::Duration::from_micros(self.spin_us),
            wake: self.wake,
        }
    }
}
