//! `phototaxis list`: every robot's set running on this machine.

use clap::Args;
use phototaxis_tools::inspect;

use crate::error::Failure;

#[derive(Debug, Args)]
pub struct ListArgs {
    /// One JSON document instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn execute(args: ListArgs) -> Result<(), Failure> {
    let text = inspect::list(args.json).map_err(|e| Failure::runtime(format!("list: {e:#}")))?;
    println!("{text}");
    Ok(())
}
