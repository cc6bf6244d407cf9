//! `phototaxis top`: the live view of every robot on this machine (the view itself is
//! [`phototaxis_fleet::top`]).

use phototaxis_fleet::top::{self, TopArgs};

use crate::error::Failure;

pub fn execute(args: TopArgs) -> Result<(), Failure> {
    top::run(&args).map_err(|e| Failure::runtime(format!("top: {e:#}")))
}
