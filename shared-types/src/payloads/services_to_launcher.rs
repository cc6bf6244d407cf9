//! every process → launcher: lifecycle reports.

use iceoryx2::prelude::*;

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("phototaxis::Lifecycle::v1")]
#[repr(C)]
pub struct Lifecycle {
    pub stamp_ns: u64,
    pub generation: u64,
    pub pid: u32,
    /// A [`crate::Role`] code.
    pub role: u32,
    /// A [`LifecycleState`] code.
    pub state: u32,
    pub reserved: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum LifecycleState {
    /// Every port is open: the process will not miss a sample from now on.
    Ready = 1,
    /// Shutting down.
    Stopping = 2,
}
