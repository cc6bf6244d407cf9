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
//! - [`exit`]: what each process's exit status means to the supervisor.
//! - [`clock`]: the monotonic clock every sample is stamped with.
//!
//! The runtime that moves these payloads (ports, wait loops, process life cycle) is the
//! `phototaxis-runtime` crate; their JSON form for files and the wire is
//! `phototaxis-recording`.

pub mod clock;
pub mod config;
pub mod exit;
pub mod names;
pub mod payloads;

pub use names::{Role, Stream};
