//! `phototaxis chaos`: a run whose processes are killed at random times, judged by the
//! invariants a set must keep through any number of crashes.

use clap::Args;
use phototaxis_tools::chaos::{self, Chaos};
use phototaxis_types::config::{RobotConfig, MAX_WAIT_S};

use crate::command::run::{self, RunArgs};
use crate::error::Failure;

/// Chaos mode caps the restart backoff at this, so kills follow each other quickly.
const CHAOS_BACKOFF_MAX_MS: u64 = 50;

#[derive(Debug, Args)]
pub struct ChaosArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Number of processes to kill.
    #[arg(long, default_value_t = 10)]
    pub kills: u32,
    /// Longest pause after a recovery before the next kill.
    #[arg(long, value_name = "MS", default_value_t = 20,
          value_parser = clap::value_parser!(u64).range(..=MAX_WAIT_S * 1000))]
    pub max_gap_ms: u64,
}

pub fn execute(args: ChaosArgs) -> Result<(), Failure> {
    let ChaosArgs {
        run: args,
        kills,
        max_gap_ms,
    } = args;
    let mut config = run::prepare(&args, true)?;
    fit_to_kills(&mut config, kills, args.episodes.is_some());
    let mut chaos = Chaos::new(kills, config.run.seed ^ 0xC4A0_5EED, (0, max_gap_ms));
    let (episodes, prefix) = (config.run.episodes, config.prefix());
    let report = run::launch(&args, config, Some(&mut chaos))?;
    let (lines, invariants) = chaos::evaluate(&chaos, &report, episodes, &prefix);
    println!("chaos: {} kills", chaos.kills.len());
    for line in lines {
        println!("  {line}");
    }
    let mut broken = 0;
    for inv in &invariants {
        println!(
            "  [{}] {}: {}",
            if inv.held { "ok" } else { "BROKEN" },
            inv.name,
            inv.figures
        );
        broken += (!inv.held) as i32;
    }
    if broken > 0 {
        println!("chaos: {broken} invariants broken");
        Err(Failure::ChecksFailed)
    } else {
        println!("chaos: every invariant held");
        Ok(())
    }
}

/// Every kill is a restart: the limits must let the planned kills through, and the backoff
/// meant for crash loops would only stretch the run. Without `--episodes` the run is long
/// enough for the kills. (Saturating: `--kills` may be any number.)
pub(crate) fn fit_to_kills(config: &mut RobotConfig, kills: u32, episodes_given: bool) {
    let supervisor = &mut config.supervisor;
    supervisor.max_restarts = supervisor.max_restarts.max(kills.saturating_add(1));
    supervisor.backoff_max_ms = supervisor.backoff_max_ms.min(CHAOS_BACKOFF_MAX_MS);
    supervisor.backoff_initial_ms = supervisor.backoff_initial_ms.min(CHAOS_BACKOFF_MAX_MS);
    if !episodes_given {
        let episodes = chaos::EPISODES_PER_KILL.saturating_mul(kills);
        config.run.episodes = config.run.episodes.max(episodes);
    }
}
