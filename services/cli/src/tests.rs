//! The command line's shape: clap's own checks, a help line for every option, and the
//! config defaults that help lines quote.

use clap::{CommandFactory, Parser, ValueEnum};
use phototaxis_types::config::RobotConfig;

use super::{Cli, Command};

#[test]
fn clap_accepts_the_command_line() {
    Cli::command().debug_assert();
}

/// Every option and argument of `command` and of its subcommands, with the verbs leading
/// to it.
fn every_argument(command: &clap::Command, path: &str, found: &mut Vec<(String, clap::Arg)>) {
    for arg in command.get_arguments() {
        found.push((path.to_string(), arg.clone()));
    }
    for sub in command.get_subcommands() {
        every_argument(sub, &format!("{path} {}", sub.get_name()), found);
    }
}

#[test]
fn every_option_has_one_help_line() {
    let mut command = Cli::command();
    command.build();
    let mut found = Vec::new();
    every_argument(&command, "phototaxis", &mut found);
    let unhelpful: Vec<String> = found
        .iter()
        .filter(|(_, arg)| {
            let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
            help.trim().is_empty() || help.contains('\n')
        })
        .map(|(path, arg)| format!("{path} {}", arg.get_id()))
        .collect();
    assert!(
        unhelpful.is_empty(),
        "no help line, or more than one: {unhelpful:?}"
    );
}

/// The help line of `--flag` of the verb `verb` (a space-separated path).
fn help_of(verb: &str, flag: &str) -> String {
    let mut command = Cli::command();
    command.build();
    let mut sub = &command;
    for name in verb.split(' ') {
        sub = sub.find_subcommand(name).expect("a verb");
    }
    let arg = sub
        .get_arguments()
        .find(|a| a.get_long() == Some(flag))
        .unwrap_or_else(|| panic!("{verb} --{flag}"));
    arg.get_help().expect("a help line").to_string()
}

#[test]
fn help_lines_quote_the_built_in_defaults() {
    let d = RobotConfig::default();
    let name = |v: &dyn Fn() -> Option<clap::builder::PossibleValue>| {
        v().expect("a value").get_name().to_string()
    };
    let cases = [
        ("run", "robot", d.robot.clone()),
        ("run", "episodes", d.run.episodes.to_string()),
        ("run", "runs", d.run.runs.to_string()),
        ("run", "in-flight", d.run.in_flight.to_string()),
        ("run", "seed", d.run.seed.to_string()),
        ("run", "clock", name(&|| d.run.clock.to_possible_value())),
        ("run", "period-ms", d.run.period_ms.to_string()),
        ("run", "wait", name(&|| d.ipc.wait.to_possible_value())),
        ("run", "wake", name(&|| d.ipc.wake.to_possible_value())),
        ("run", "bridge", name(&|| d.bridge.kind.to_possible_value())),
        ("run", "link", d.bridge.link.clone()),
        (
            "run",
            "policy",
            name(&|| d.learner.policy.to_possible_value()),
        ),
        ("run", "epsilon", d.learner.epsilon.to_string()),
        ("run", "tau", d.learner.tau.to_string()),
        ("run", "alpha", d.learner.alpha.to_string()),
        (
            "experiment paper",
            "init",
            name(&|| d.learner.init.to_possible_value()),
        ),
        (
            "experiment paper",
            "wait",
            name(&|| d.ipc.wait.to_possible_value()),
        ),
        (
            "swap-learner",
            "handover-timeout-ms",
            d.learner.handover_timeout_ms.to_string(),
        ),
    ];
    for (verb, flag, value) in cases {
        let help = help_of(verb, flag);
        assert!(
            help.contains(&format!(", {value})")),
            "{verb} --{flag} should quote the default {value}: {help:?}"
        );
    }
}

#[test]
fn run_experiment_and_swap_learner_take_the_same_learner_options() {
    let learner = [
        "--policy",
        "softmax",
        "--epsilon",
        "0.1",
        "--tau",
        "2",
        "--alpha",
        "0.3",
    ];
    for verb in [
        &["run"][..],
        &["chaos"][..],
        &["experiment", "paper"][..],
        &["experiment", "moving-lamp"][..],
        &["experiment", "delayed-reward"][..],
        &["swap-learner"][..],
    ] {
        let line = ["phototaxis"].iter().chain(verb).chain(&learner);
        let cli = Cli::try_parse_from(line).unwrap_or_else(|e| panic!("{verb:?}: {e}"));
        let options = match cli.command {
            Command::Run(args) => args.learner,
            Command::Chaos(args) => args.run.learner,
            Command::Experiment(args) => match args.which {
                super::experiment::ExperimentKind::Paper(a)
                | super::experiment::ExperimentKind::MovingLamp(a)
                | super::experiment::ExperimentKind::DelayedReward(a) => a.learner,
                other => panic!("{other:?}"),
            },
            Command::SwapLearner(args) => args.learner,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            options.to_table().to_string(),
            "alpha = 0.3\nepsilon = 0.1\npolicy = \"softmax\"\ntau = 2.0\n",
            "{verb:?}"
        );
    }
}

#[test]
fn the_bench_ring_nodes_are_not_a_verb() {
    assert!(Cli::try_parse_from(["phototaxis", "ring-node"]).is_err());
}
