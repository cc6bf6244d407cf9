//! hw-bridge: the real-robot bridge (the bridge process is not built yet; its robot side,
//! `ev3-agent` in `hw-bridge/agent`, is — see `hw-bridge/README.md`).
//!
//! It will be a drop-in for `sim-bridge`: the same service names and payloads
//! (`phototaxis_types::payloads::RawFrame` out, `MotorCommand` in), so the same service set
//! drives a LEGO robot through the robot link (`ev3_agent::protocol`) instead of the
//! simulated world.
