//! Everything the phototaxis processes must agree on, in one crate.
//!
//! - [`payloads`]: every sample that crosses a process boundary, one module per direction
//!   (`bridge_to_sensor`, `sensor_to_services`, ...). Each is `#[repr(C)]`, `Copy` and
//!   `ZeroCopySend`, with a versioned iceoryx2 type name (`phototaxis::Name::vN`): a process
//!   built against another version of a payload fails to open the service instead of
//!   misreading its bytes.
//! - [`names`]: the one function that builds every service and node name from the robot name.
//! - [`config`]: the one config schema (TOML), its defaults (the paper's reference world) and
//!   its validation.
//! - [`ipc`]: the one place that builds the iceoryx2 config (prefix per robot) and opens the
//!   streams with their sizes.
//! - [`exit`]: what each process's exit status means to the supervisor.
//! - [`measure`]: what a run measures about itself (hop latencies, CPU, peak memory).

pub mod bridge;
pub mod clock;
pub mod config;
pub mod exit;
pub mod ipc;
pub mod measure;
pub mod motor_log;
pub mod names;
pub mod payloads;
pub mod process;
pub mod resume;
pub mod send_count;

pub use names::{Role, Stream};
