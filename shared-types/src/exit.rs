//! Exit statuses of every phototaxis process: the crash contract the launcher acts on.
//!
//! A status outside this list (or death by a signal) is a crash.

/// Ended on request (SIGTERM/SIGINT or the launcher's stop) after stopping what it drives.
pub const OK: i32 = 0;
/// The run ended and at least one check or invariant failed.
pub const CHECK_FAILED: i32 = 1;
/// The config file or a command-line value is invalid; retrying will not help.
pub const BAD_CONFIG: i32 = 2;
/// iceoryx2 could not create or open a node, service or port.
pub const IPC_FAILURE: i32 = 3;
/// A learner proxy found no remote learner serving its robot (`phototaxis learner serve`).
pub const NO_REMOTE: i32 = 5;
/// Ended by SIGINT (Ctrl-C) after a clean shutdown.
pub const INTERRUPTED: i32 = 130;
/// Any other runtime error.
pub const RUNTIME_FAILURE: i32 = 4;

/// Human-readable meaning of an exit status, for the launcher's messages.
pub fn describe(code: i32) -> &'static str {
    match code {
        OK => "ended cleanly",
        CHECK_FAILED => "a check failed",
        BAD_CONFIG => "invalid configuration",
        IPC_FAILURE => "iceoryx2 failure",
        RUNTIME_FAILURE => "runtime error",
        NO_REMOTE => "no remote learner answered",
        INTERRUPTED => "interrupted",
        _ => "unknown status",
    }
}
