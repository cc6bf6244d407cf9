//! Many robots on one machine: the fleet file that names them ([`file`]), `phototaxis up`
//! that starts each as its own service set ([`up`]), `phototaxis down` that stops them
//! ([`down`]), and `phototaxis top`, the live view of every robot running here ([`top`]).
//! Each robot stays the set `phototaxis run` starts by hand: its own name, iceoryx2 prefix,
//! run folder and supervision; the fleet adds no process of its own.

pub mod down;
pub mod file;
#[cfg(test)]
mod file_bad_input;
pub mod top;
pub mod up;
pub mod watch;

pub use file::{Fleet, FleetError, FleetRobot, FLEET_WAIT};
