//! `phototaxis learner serve`: the learner of one or more robots on this host, reached by
//! their learner proxies over Zenoh (see [`phototaxis_remote_learner::serve`]).
//! `phototaxis learner fresh`: the state each run of a set starts its learner from, for a
//! learner written in another language (the Python learner asks for it at its start).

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
    /// Print, as TOML (`[[state]]`, one per run of `run.runs`), the state the learner of
    /// GENERATION starts each run from: its initial weights and exploration seed.
    Fresh(FreshArgs),
}

#[derive(Debug, Args)]
pub struct FreshArgs {
    /// The robot's config (a set's resolved config, or any robot config).
    #[arg(long, value_name = "FILE")]
    pub config: std::path::PathBuf,
    /// The learner's generation (default: the config's `learner.generation`).
    #[arg(long)]
    pub generation: Option<u64>,
}

/// The fresh states of every run, as [`fresh_states`] prints them.
#[derive(Debug, serde::Serialize)]
struct FreshStates {
    state: Vec<phototaxis_types::payloads::LearnerState>,
}

fn fresh_states(args: &FreshArgs) -> Result<String, Failure> {
    let config = phototaxis_types::config::RobotConfig::load(&args.config)
        .map_err(|e| Failure::bad_input(e.to_string()))?;
    let generation = args.generation.unwrap_or(config.learner.generation);
    if generation == 0 {
        return Err(Failure::bad_input(
            "learner fresh: --generation 0: generations start at 1",
        ));
    }
    let state = (0..config.run.runs.max(1))
        .map(|run| {
            phototaxis_learner::service::fresh_learner(&config, generation, run)
                .state(generation, 0)
        })
        .collect();
    toml::to_string(&FreshStates { state })
        .map_err(|e| Failure::runtime(format!("learner fresh: {e}")))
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
        LearnerCommand::Fresh(fresh_args) => {
            print!("{}", fresh_states(&fresh_args)?);
            Ok(())
        }
    }
}
