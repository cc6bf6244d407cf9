//! The recording format of a robot's streams, one for files, the wire and docs: every
//! payload as JSON ([`json`]), one channel per stream declared with a JSON Schema, written to
//! an MCAP file or a live viewer ([`writer`]) and read back ([`reader`]). `record`, `view`
//! and `echo --json` write it; `replay`, `plot` and `run --replay` read it.

pub mod json;
pub mod reader;
pub mod status;
pub mod writer;
