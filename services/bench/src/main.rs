//! `phototaxis-bench`: the benchmark of the robot's loop (the same as `phototaxis bench`),
//! and the hidden `ring-node` verb its baseline rings are made of.

use clap::{Parser, Subcommand};
use phototaxis_bench::{BenchArgs, RingNode, PHOTOTAXIS_EXE};
use phototaxis_runtime::process::init_logging;
use phototaxis_types::exit;

/// Measure the loop against raw iceoryx2 and Unix-socket rings, in every wait mode, and
/// check the performance targets (prints median/p99/p99.9/max, writes CSV).
#[derive(Debug, Parser)]
#[command(
    name = "phototaxis-bench",
    version,
    args_conflicts_with_subcommands = true,
    disable_help_subcommand = true
)]
struct Cli {
    #[command(subcommand)]
    internal: Option<Internal>,
    #[command(flatten)]
    bench: BenchArgs,
}

/// Verbs the bench starts itself with; not for users.
#[derive(Debug, Subcommand)]
enum Internal {
    /// One process of a bench ring.
    #[command(hide = true)]
    RingNode(RingNode),
}

fn main() {
    let cli = Cli::parse();
    init_logging(match cli.internal {
        // Eight ring nodes start at once; iceoryx2 then warns that a node still being created
        // looked dead to another's cleanup, which is harmless there.
        Some(Internal::RingNode(_)) => "warn,iceoryx2_bb_loggers=error",
        None => "warn",
    });
    let code = match cli.internal {
        Some(Internal::RingNode(node)) => match node.run() {
            Ok(()) => exit::OK,
            Err(e) => error(format!("{e:#}")),
        },
        None => match phototaxis_bench::beside_this_executable(PHOTOTAXIS_EXE, "run")
            .and_then(|phototaxis| phototaxis_bench::run(&cli.bench, &phototaxis))
        {
            Ok(()) => exit::OK,
            Err(e) => error(format!("bench: {e:#}")),
        },
    };
    std::process::exit(code);
}

fn error(message: impl std::fmt::Display) -> i32 {
    eprintln!("phototaxis-bench: error: {message}");
    exit::RUNTIME_FAILURE
}
