//! command-line tools ↔ launcher: administrative requests to a running set (the launcher
//! alone knows and owns the processes) and their replies.

use iceoryx2::prelude::*;

/// Longest executable path a request can carry.
pub const MAX_PATH: usize = 256;
/// Longest `[learner]` TOML a request can carry.
pub const MAX_OPTIONS: usize = 512;
/// Longest message a reply can carry.
pub const MAX_MESSAGE: usize = 256;

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("phototaxis::AdminRequest::v1")]
#[repr(C)]
pub struct AdminRequest {
    /// Chosen by the tool; the reply carries it.
    pub id: u64,
    pub stamp_ns: u64,
    /// An [`AdminKind`] code.
    pub kind: u32,
    pub exe_len: u32,
    pub options_len: u32,
    pub reserved: u32,
    /// Executable of the new learner (empty: the installed learner-service).
    pub exe: [u8; MAX_PATH],
    /// TOML of `[learner]` fields to change for the new learner.
    pub options: [u8; MAX_OPTIONS],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum AdminKind {
    SwapLearner = 1,
    /// The operator's stop: a safe stop held until [`AdminKind::Resume`].
    Stop = 2,
    /// The operator's resume: lifts the operator's stop, never another stop reason.
    Resume = 3,
}

impl AdminKind {
    pub fn from_u32(value: u32) -> Option<Self> {
        match value {
            1 => Some(AdminKind::SwapLearner),
            2 => Some(AdminKind::Stop),
            3 => Some(AdminKind::Resume),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("phototaxis::AdminReply::v2")]
#[repr(C)]
pub struct AdminReply {
    pub id: u64,
    pub stamp_ns: u64,
    /// Swap: the generation now active.
    pub generation: u64,
    /// Swap: request received → new learner active.
    pub handover_ns: u64,
    /// Stop and resume: the watchdog's safety state (its `seq` and `stamp_ns`) that carried
    /// out the request, or for one that changed nothing the state that did it before.
    pub safety_seq: u64,
    pub safety_stamp_ns: u64,
    /// 1 = done.
    pub ok: u32,
    /// Swap: a [`crate::payloads::StartMode`] code of the new learner.
    pub mode: u32,
    pub message_len: u32,
    /// Stop and resume: 1 when the request changed the operator's hold, 0 when the robot
    /// already was as asked ("already stopped", "not stopped").
    pub changed: u32,
    pub message: [u8; MAX_MESSAGE],
}

/// Copies `text` into a fixed field, cut at a character boundary; returns the length used.
pub fn put_str(field: &mut [u8], text: &str) -> u32 {
    let mut len = text.len().min(field.len());
    while !text.is_char_boundary(len) {
        len -= 1;
    }
    field[..len].copy_from_slice(&text.as_bytes()[..len]);
    len as u32
}

/// The text of a fixed field.
pub fn get_str(field: &[u8], len: u32) -> String {
    String::from_utf8_lossy(&field[..(len as usize).min(field.len())]).into_owned()
}
