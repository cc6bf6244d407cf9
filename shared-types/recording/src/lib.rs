//! The one JSON form of every payload, for files, the wire and docs: MCAP recordings (one
//! channel per stream, JSON messages with a JSON Schema), the Foxglove view and `echo
//! --json` all write it, and `replay`, `plot` and `run --replay` read it back.

pub mod json;
