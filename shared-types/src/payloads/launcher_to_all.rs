//! launcher → every process of the set: run commands (the control plane).

use iceoryx2::prelude::*;

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("phototaxis::ControlCommand::v1")]
#[repr(C)]
pub struct ControlCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    /// Command argument (unused so far).
    pub argument: u64,
    /// A [`ControlKind`] code.
    pub kind: u32,
    pub reserved: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// Every process is ready: the bridge produces the first frame.
    Start = 1,
    /// Stop the motors and produce no more frames.
    Stop = 2,
    /// For the watchdog: the operator's stop; hold a safe stop until [`ControlKind::Release`].
    /// Every other process ignores it (it obeys the watchdog's safe stop).
    Hold = 3,
    /// For the watchdog: the operator's resume; lift the operator's hold (and nothing else).
    Release = 4,
}

impl ControlKind {
    pub fn from_u32(value: u32) -> Option<Self> {
        match value {
            1 => Some(ControlKind::Start),
            2 => Some(ControlKind::Stop),
            3 => Some(ControlKind::Hold),
            4 => Some(ControlKind::Release),
            _ => None,
        }
    }
}

/// The launcher's view of one process of the set.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("phototaxis::ProcessStatus::v2")]
#[repr(C)]
pub struct ProcessStatus {
    /// Age of the newest sample the process published; NaN when none was seen.
    pub last_sample_age_ms: f64,
    /// When the running process reported ready (monotonic ns); 0 before.
    pub ready_stamp_ns: u64,
    /// 0 while no process runs.
    pub pid: u32,
    /// A [`ProcessState`] code.
    pub state: u32,
    pub restarts: u32,
    /// Exit status of the last exit (negative: killed by that signal); 0 when none.
    pub last_exit: i32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ProcessState {
    Starting = 1,
    Running = 2,
    /// Exited; a respawn is scheduled.
    Restarting = 3,
    /// Exited and not restarted.
    Stopped = 4,
}

impl ProcessState {
    pub fn from_u32(value: u32) -> Option<Self> {
        match value {
            1 => Some(ProcessState::Starting),
            2 => Some(ProcessState::Running),
            3 => Some(ProcessState::Restarting),
            4 => Some(ProcessState::Stopped),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            ProcessState::Starting => "starting",
            ProcessState::Running => "running",
            ProcessState::Restarting => "restarting",
            ProcessState::Stopped => "stopped",
        }
    }
}

/// Longest run-folder path a [`SetStatus`] can carry.
pub const MAX_RUN_DIR: usize = 512;

/// The launcher's status of its set, published periodically (history 1) for `phototaxis
/// status`, `phototaxis kill` and `phototaxis record` (which reads the run's config from
/// the run folder).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("phototaxis::SetStatus::v4")]
#[repr(C)]
pub struct SetStatus {
    pub stamp_ns: u64,
    pub launcher_pid: u32,
    /// Episodes finished so far, of `episodes`.
    pub episodes_done: u32,
    pub episodes: u32,
    /// Bytes of `run_dir` used; 0 when its absolute path does not fit.
    pub run_dir_len: u32,
    /// 1 while an operator's stop holds the robot (`phototaxis stop` until `resume`).
    pub held: u32,
    pub reserved: u32,
    /// In the order of [`crate::Role::SERVICE_SET`].
    pub processes: [ProcessStatus; 5],
    /// The absolute path of the run folder (UTF-8), which holds the resolved `config.toml`.
    pub run_dir: [u8; MAX_RUN_DIR],
}

impl SetStatus {
    /// The run folder, when the launcher could say it.
    pub fn run_dir(&self) -> Option<std::path::PathBuf> {
        let len = (self.run_dir_len as usize).min(MAX_RUN_DIR);
        let text = std::str::from_utf8(&self.run_dir[..len]).ok()?;
        (!text.is_empty()).then(|| text.into())
    }
}
