//! `phototaxis bench`: the loop measured against bare rings. Its options are
//! [`BenchArgs`](phototaxis_bench::BenchArgs), beside the benchmark they drive.

use phototaxis_bench::BenchArgs;

use crate::error::Failure;

pub fn execute(args: BenchArgs) -> Result<(), Failure> {
    std::env::current_exe()
        .map_err(anyhow::Error::from)
        .and_then(|me| phototaxis_bench::run(&args, &me))
        .map_err(|e| Failure::runtime(format!("bench: {e:#}")))
}
