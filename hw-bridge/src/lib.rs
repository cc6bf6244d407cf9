//! hw-bridge: the real-robot bridge (not built yet).
//!
//! It will be a drop-in for `sim-bridge`: the same service names and payloads
//! (`phototaxis_types::payloads::RawFrame` out, `MotorCommand` in), so the same service set
//! drives a LEGO robot through a robot link instead of the simulated world. Until then this
//! crate holds no code: the workspace keeps its place in the layout.
