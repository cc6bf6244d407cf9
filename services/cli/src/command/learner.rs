//! `phototaxis learner serve`: the learner of one or more robots on this host, reached by
//! their learner proxies over Zenoh (see [`phototaxis_remote_learner::serve`]).

use clap::{Args, Subcommand};
use phototaxis_remote_learner::serve::{self, ServeArgs};

use crate::error::Failure;

#[derive(Debug, Args)]
pub struct LearnerArgs {
    #[command(subcommand)]
    pub command: LearnerCommand,
}

#[derive(Debug, Subcommand)]
pub enum LearnerCommand {
    /// Serve the learner of robots on other hosts until Ctrl-C: a robot whose config says
    /// `learner.placement = "remote"` (or that is told `swap-learner --to remote`) hands its
    /// learner over to this process, and gets it back with its state.
    Serve(ServeArgs),
}

pub fn execute(args: LearnerArgs) -> Result<(), Failure> {
    match args.command {
        LearnerCommand::Serve(serve_args) => {
            if serve_args.zenoh.endpoints.is_empty() {
                return Err(Failure::bad_input(
                    "learner serve: --zenoh ENDPOINT is needed (the robot's gateway, or the fleet's router)",
                ));
            }
            serve::serve(&serve_args).map_err(|e| Failure::runtime(format!("{e:#}")))
        }
    }
}
