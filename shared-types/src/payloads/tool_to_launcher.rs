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
}

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("phototaxis::AdminReply::v1")]
#[repr(C)]
pub struct AdminReply {
    pub id: u64,
    pub stamp_ns: u64,
    /// The generation now active.
    pub generation: u64,
    /// Request received → new learner active.
    pub handover_ns: u64,
    /// 1 = done.
    pub ok: u32,
    /// A [`crate::payloads::StartMode`] code of the new learner.
    pub mode: u32,
    pub message_len: u32,
    pub reserved: u32,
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
