//! The operator's tools that look at a running robot or at what it left: `list`, `status`
//! and `echo` ([`inspect`]), `record` ([`record`]), `replay` ([`replay`]), `view`
//! (the Foxglove WebSocket server, [`view`]) and `plot` of a recording ([`plot`]).
//! None of them is on a robot's loop: each joins the set as a tool node that only reads.

pub mod inspect;
pub mod plot;
pub mod record;
pub mod replay;
pub mod view;
