//! `phototaxis replay`: check that a recording's learner is reproduced bit for bit by a
//! fresh one fed the recorded samples.

use std::path::PathBuf;

use clap::Args;

use crate::error::Failure;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// An MCAP file from `phototaxis run --record`.
    pub recording: PathBuf,
    /// The run's config, if the recording holds none.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

pub fn execute(args: ReplayArgs) -> Result<(), Failure> {
    let r = phototaxis_tools::replay::replay(&args.recording, args.config.as_deref())
        .map_err(|e| Failure::runtime(format!("replay: {e:#}")))?;
    println!(
        "{}: replayed {} samples: {} actions and {} learner states reproduced bit for bit",
        args.recording.display(),
        r.samples,
        r.actions_equal,
        r.states_equal
    );
    match r.mismatch {
        None => Ok(()),
        Some(m) => Err(Failure::runtime(format!(
            "replay differs from the recording: {m}"
        ))),
    }
}
