//! `phototaxis record`: every data stream of a running robot into an MCAP file. Its options
//! are [`RecordArgs`](phototaxis_tools::record::RecordArgs), beside the tool they drive.

use phototaxis_tools::record::{self, RecordArgs};

use crate::error::Failure;

pub fn execute(args: RecordArgs) -> Result<(), Failure> {
    let recorded = record::record(&args).map_err(|e| Failure::runtime(format!("record: {e:#}")))?;
    println!("{}", record::describe(&recorded, &args.out));
    Ok(())
}
