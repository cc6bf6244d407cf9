//! Generated values for the numeric options of every verb, through clap and then through
//! what the verb checks before it starts anything (the config's overrides and validation,
//! the experiment's and the swap's own checks): every command line is used or refused
//! with an error that names the option or the config field, never a panic.

use std::cell::RefCell;
use std::path::Path;

use clap::{CommandFactory, FromArgMatches};
use phototaxis_bad_input::proptest::collection::vec;
use phototaxis_bad_input::proptest::prelude::*;
use phototaxis_bad_input::{check_all, scratch_dir, CASES, EXTREME_NUMBERS};
use phototaxis_gateway::commands::SwapRequest;
use phototaxis_recording::session::{Session, Start};
use phototaxis_types::config::RobotConfig;
use phototaxis_types::payloads::{EpisodeSummary, RawFrame};

use super::command::{chaos, experiment, run};
use super::{Cli, Command};

/// Where the recording of `run --replay` goes in a command line.
const RECORDING: &str = "{recording}";

/// Options of a verb, each with the config field it sets (or its own name again).
type Options = &'static [(&'static str, &'static str)];

/// Each verb with numeric options: what its command line needs besides them, and the
/// options.
const VERBS: &[(&[&str], Options)] = &[
    (&["run"], RUN),
    (
        &["run", "--replay", RECORDING, "--clock", "realtime"],
        &[
            ("--speed", "--speed"),
            ("--period-ms", "run.period_ms"),
            ("--episodes", "run.episodes"),
        ],
    ),
    (&["chaos"], CHAOS),
    (&["experiment", "paper"], EXPERIMENT),
    (&["experiment", "moving-lamp"], EXPERIMENT),
    (
        &["swap-learner"],
        &[
            ("--epsilon", "learner.epsilon"),
            ("--tau", "learner.tau"),
            ("--alpha", "learner.alpha"),
            ("--handover-timeout-ms", "learner.handover_timeout_ms"),
            ("--repeat", "--repeat"),
        ],
    ),
    (&["echo", "frame"], &[("--count", "--count")]),
    (
        &["plot", "run.mcap"],
        &[("--run", "--run"), ("--episodes", "--episodes")],
    ),
    (&["view"], &[("--port", "--port")]),
];

const RUN: Options = &[
    ("--episodes", "run.episodes"),
    ("--runs", "run.runs"),
    ("--in-flight", "run.in_flight"),
    ("--seed", "run.seed"),
    ("--period-ms", "run.period_ms"),
    ("--clock", "--clock"),
    ("--cpus", "ipc.cpus"),
    ("--epsilon", "learner.epsilon"),
    ("--tau", "learner.tau"),
    ("--alpha", "learner.alpha"),
];

const CHAOS: Options = &[
    ("--kills", "--kills"),
    ("--max-gap-ms", "--max-gap-ms"),
    ("--episodes", "run.episodes"),
    ("--runs", "run.runs"),
    ("--period-ms", "run.period_ms"),
    ("--clock", "--clock"),
];

const EXPERIMENT: Options = &[
    ("--runs", "--runs"),
    ("--episodes", "run.episodes"),
    ("--seed", "--seed"),
    ("--jobs", "--jobs"),
    ("--in-flight", "run.in_flight"),
    ("--epsilon", "learner.epsilon"),
    ("--tau", "learner.tau"),
    ("--alpha", "learner.alpha"),
];

/// Values near the limits of the options, besides [`EXTREME_NUMBERS`].
const NEAR_LIMITS: &[&str] = &[
    "0.125", "0.05", "0.049", "450", "3600000", "3600001", "86400", "86401", "86400000",
    "86400001", "8", "9", "2", "100000", "100001", "1e-3", "0,1", "0,0", "1,", "realtime",
    "lockstep", "2.0", "1.999",
];

/// A command line drawn from `script`: a verb, one to four of its options, each with a
/// value near a limit, an extreme number, or a random integer or float.
fn command_line(script: &[u8], recording: &str) -> (Vec<String>, Vec<&'static str>) {
    let mut bytes = script.iter().copied().chain(std::iter::repeat(0));
    let mut byte = || bytes.next().unwrap_or(0);
    let (verb, options) = VERBS[usize::from(byte()) % VERBS.len()];
    let mut line: Vec<String> = std::iter::once("phototaxis")
        .chain(verb.iter().copied())
        .map(|a| a.replace(RECORDING, recording))
        .collect();
    let mut names = Vec::new();
    for _ in 0..1 + byte() % 4 {
        let (option, field) = options[usize::from(byte()) % options.len()];
        names.extend([option, field]);
        line.push(option.to_string());
        let word = |b: u8| u64::from_le_bytes(std::array::from_fn(|_| b));
        let value = match byte() % 8 {
            0..=2 => EXTREME_NUMBERS[usize::from(byte()) % EXTREME_NUMBERS.len()].to_string(),
            3..=4 => NEAR_LIMITS[usize::from(byte()) % NEAR_LIMITS.len()].to_string(),
            5 => (word(byte()) >> (byte() % 64)).to_string(),
            6 => f64::from_bits(word(byte()) ^ u64::from(byte())).to_string(),
            // No value at all: the option ends the line.
            _ => continue,
        };
        line.push(value);
    }
    (line, names)
}

/// A recording `run --replay` can play (one finished episode, in real time).
fn recording(path: &Path) {
    let config = "robot = \"r1\"\n[run]\nclock = \"realtime\"\nperiod_ms = 20\n";
    let mut session = Session::create(path, config, Some(Start::RunStart)).expect("a session");
    let frame = RawFrame {
        seq: 1,
        stamp_ns: 1,
        light: [60.0; 3],
        pose: [0.0; 3],
        episode: 1,
        flags: 0,
        run: 0,
        reserved: 0,
    };
    session.write(1, &frame).expect("a frame");
    let summary = EpisodeSummary {
        stamp_ns: 2,
        first_seq: 1,
        last_seq: 1,
        duration_ns: 1,
        episode: 1,
        steps: 1,
        resets: 0,
        capped: 0,
        safe_stops: 0,
        run_complete: 1,
        idle_steps: 0,
        run: 0,
    };
    session.write(2, &summary).expect("a summary");
    session.finish().expect("finish");
}

/// What the verb does with its options before it starts anything: `Err` is its refusal.
fn checked(command: Command) -> Result<(), String> {
    match command {
        Command::Run(args) => run::resolve(&args)
            .map(|_| ())
            .map_err(|e| format!("{e:#}")),
        Command::Chaos(args) => {
            let mut config = run::resolve(&args.run).map_err(|e| format!("{e:#}"))?;
            chaos::fit_to_kills(&mut config, args.kills, args.run.episodes.is_some());
            Ok(())
        }
        Command::Experiment(args) => match args.which {
            experiment::ExperimentKind::Paper(args)
            | experiment::ExperimentKind::MovingLamp(args)
            | experiment::ExperimentKind::DelayedReward(args) => experiment::base_config(&args)
                .map(|_| ())
                .map_err(|e| format!("{e:?}")),
            experiment::ExperimentKind::Fleet(args) => experiment::fleet::base_config(&args)
                .map(|_| ())
                .map_err(|e| format!("{e:?}")),
        },
        Command::SwapLearner(args) => {
            let request = SwapRequest {
                name: None,
                exe: None,
                learner: args.learner.to_table(),
                handover_timeout_ms: args.handover_timeout_ms,
            };
            let config = RobotConfig::default();
            phototaxis_launcher::swap::with_learner_options(&config, &request.learner_toml(), 2)
                .map(|_| ())
                .map_err(|e| format!("{e:#}"))
        }
        _ => Ok(()),
    }
}

#[test]
fn every_generated_numeric_option_is_used_or_refused_by_name() {
    let dir = scratch_dir().expect("a temp dir");
    let file = dir.path().join("replay.mcap");
    recording(&file);
    let file = file.display().to_string();
    let cli = RefCell::new(Cli::command());
    let inputs = vec(any::<u8>(), 4..24);
    let n = check_all("command lines", 71, CASES, inputs, |script| {
        let (line, names) = command_line(&script, &file);
        let matches = cli.borrow_mut().try_get_matches_from_mut(&line);
        let refused = match matches {
            Ok(matches) => {
                let cli = Cli::from_arg_matches(&matches).map_err(|e| e.to_string())?;
                match checked(cli.command) {
                    Ok(()) => return Ok(()),
                    Err(e) => e,
                }
            }
            Err(e) => {
                let e = e.to_string();
                // clap takes a negative value ("-1", "-inf") for a flag and refuses it as
                // that, quoting it (or its first characters: "-0" of "-0.5").
                let quoted = e
                    .split_once("unexpected argument '")
                    .and_then(|(_, rest)| rest.split_once('\''))
                    .map(|(flag, _)| flag);
                if quoted
                    .is_some_and(|q| line.iter().any(|v| v.starts_with('-') && v.starts_with(q)))
                {
                    return Ok(());
                }
                e
            }
        };
        if names.iter().any(|name| refused.contains(name)) {
            Ok(())
        } else {
            Err(format!("{line:?}: {refused:?} names none of {names:?}"))
        }
    });
    assert!(n >= u64::from(CASES));
}
