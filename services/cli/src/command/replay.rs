//! `phototaxis replay`: check that a recording's learner is reproduced bit for bit by one
//! fed the recorded samples: fresh from the config, or from the learner state a recording
//! that joined a running set starts at.

use std::path::PathBuf;

use clap::Args;

use crate::error::Failure;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// An MCAP file from `phototaxis record` or `phototaxis run --record`.
    pub recording: PathBuf,
    /// The run's config, if the recording holds none.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

pub fn execute(args: ReplayArgs) -> Result<(), Failure> {
    let r = phototaxis_tools::replay::replay(&args.recording, args.config.as_deref())
        .map_err(|e| Failure::runtime(format!("replay: {e:#}")))?;
    let from = match r.start {
        None => String::new(),
        Some((run, step)) => format!(
            " (from the recorded learner state of run {run} step {step}; {} samples up to it not checked)",
            r.before_start
        ),
    };
    println!(
        "{}: replayed {} samples: {} actions and {} learner states reproduced bit for bit{from}",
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
