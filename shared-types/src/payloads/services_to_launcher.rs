//! every process → launcher: lifecycle reports.

use iceoryx2::prelude::*;

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("phototaxis::Lifecycle::v2")]
#[repr(C)]
pub struct Lifecycle {
    pub stamp_ns: u64,
    pub generation: u64,
    pub pid: u32,
    /// A [`crate::Role`] code.
    pub role: u32,
    /// A [`LifecycleState`] code.
    pub state: u32,
    /// A [`StartMode`] code: what the process started from.
    pub mode: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum StartMode {
    Fresh = 0,
    /// From the state its predecessor last published (a respawn).
    Resumed = 1,
    /// From the running learner's hand-over.
    HandedOver = 2,
    /// From the last checkpoint (no hand-over in time, or no published state).
    Checkpoint = 3,
    /// A learner proxy that lost its remote learner goes on locally, from the newest state
    /// the remote sent, as the next generation.
    Fallback = 4,
}

impl StartMode {
    pub fn from_u32(value: u32) -> Self {
        match value {
            1 => StartMode::Resumed,
            2 => StartMode::HandedOver,
            3 => StartMode::Checkpoint,
            4 => StartMode::Fallback,
            _ => StartMode::Fresh,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            StartMode::Fresh => "fresh",
            StartMode::Resumed => "resumed from its predecessor's last state",
            StartMode::HandedOver => "handed over",
            StartMode::Checkpoint => "from the last checkpoint",
            StartMode::Fallback => "local, from the remote learner's newest state",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum LifecycleState {
    /// Every port is open: the process will not miss a sample from now on.
    Ready = 1,
    /// Shutting down.
    Stopping = 2,
}
