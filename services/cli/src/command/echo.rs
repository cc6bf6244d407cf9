//! `phototaxis echo`: one stream of a running robot, live. Its options are
//! [`EchoArgs`](phototaxis_tools::inspect::EchoArgs), beside the tool they drive.

use phototaxis_tools::inspect::{self, EchoArgs};

use crate::error::Failure;

pub fn execute(args: EchoArgs) -> Result<(), Failure> {
    inspect::echo(&args).map_err(|e| Failure::runtime(format!("{e:#}")))
}
