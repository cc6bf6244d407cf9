//! launcher → every process of the set: run commands (the control plane).

use iceoryx2::prelude::*;

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("phototaxis::ControlCommand::v1")]
#[repr(C)]
pub struct ControlCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    /// Command argument (unused by `Start`/`Stop`).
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
}

impl ControlKind {
    pub fn from_u32(value: u32) -> Option<Self> {
        match value {
            1 => Some(ControlKind::Start),
            2 => Some(ControlKind::Stop),
            _ => None,
        }
    }
}
