//! Generated checkpoint files against [`checkpoint::load`] and the learner's start from
//! its checkpoint: every file is a state a learner continues from (and answers samples
//! with), or is refused with an error that names the file, and a refused file is moved
//! aside intact, never overwritten.

use std::cell::RefCell;
use std::path::Path;

use phototaxis_bad_input::{bad_bytes_mixed, check_all, scratch_dir, Mix, CASES};
use phototaxis_types::config::{LearnerConfig, RobotConfig};
use phototaxis_types::payloads::{LearnerState, SensorSample};

use crate::checkpoint;
use crate::service::LearnerService;
use crate::Learner;

const WORDS: &[&str] = &[
    "format",
    "robot",
    "[state]",
    "weights",
    "pending_action",
    "pending_inputs",
    "rng_seed",
    "rng_word_pos",
    "\"robot1\"",
    "\"phototaxis-learner-checkpoint/1\"",
    "nan",
    "=",
    "[",
    "]",
    ",",
    "\"",
    "\n",
];

/// Checkpoints as the learner writes them: fresh, in the middle of a run with an action
/// pending, and two with short numbers (a small file is quick to parse: a checkpoint
/// written by a learner takes a quarter of a millisecond in a debug build).
fn valid_checkpoints(dir: &Path) -> Vec<Vec<u8>> {
    let config = LearnerConfig::default();
    let fresh = Learner::new(&config, 3).state(1, 0);
    let mut learner = Learner::new(&config, 4);
    for seq in 1..=5 {
        learner.on_sample(&SensorSample::healthy(seq, [50.0, 60.0 + seq as f64, 40.0]));
    }
    let running = learner.state(2, 1_000_000);
    let short = LearnerState {
        generation: 1,
        stamp_ns: 0,
        ..LearnerState::mid_run()
    };
    let idle = LearnerState {
        pending_inputs: [f64::NAN; 3],
        pending_action: u32::MAX,
        decisions: 0,
        ..short
    };
    let file = dir.join("valid.toml");
    [fresh, running, short, idle]
        .iter()
        .map(|state| {
            checkpoint::save(&file, "robot1", state).expect("save a checkpoint");
            std::fs::read(&file).expect("read it back")
        })
        .collect()
}

/// The file that the learner set aside in `dir`, removed once read.
fn take_set_aside(dir: &Path) -> Result<Vec<u8>, String> {
    let aside: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| e.to_string())?
        .filter_map(Result::ok)
        .map(|entry| entry.path())
        .filter(|p| {
            p.file_name().is_some_and(|n| {
                n.to_string_lossy()
                    .starts_with("learner.checkpoint.unreadable-")
            })
        })
        .collect();
    let [path] = aside.as_slice() else {
        return Err(format!("{} files set aside: {aside:?}", aside.len()));
    };
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    std::fs::remove_file(path).map_err(|e| e.to_string())?;
    Ok(bytes)
}

#[test]
fn every_generated_checkpoint_is_resumed_or_refused_by_name_and_kept_aside() {
    let dir = scratch_dir().expect("a temp dir");
    let valid = valid_checkpoints(dir.path());
    let run_dir = dir.path().join("run");
    let path = checkpoint::path(&run_dir);
    let state_dir = path.parent().expect("a folder").to_path_buf();
    std::fs::create_dir_all(&state_dir).expect("the state folder");
    let service = RefCell::new(
        LearnerService::from_config(&RobotConfig::default(), 1).with_checkpoints_in(&run_dir),
    );
    let config = LearnerConfig::default();
    // A checkpoint takes a quarter of a millisecond to parse in a debug build: half the
    // inputs are the cheap kinds, random bytes and torn files (a checkpoint cut short).
    let mix = Mix {
        random_percent: 30,
        truncated_percent: 30,
        max_random: 96,
    };
    let inputs = bad_bytes_mixed(valid, WORDS, mix);
    let n = check_all("checkpoints", 31, CASES, inputs, |bytes| {
        std::fs::write(&path, &bytes[..]).map_err(|e| e.to_string())?;
        match checkpoint::load(&path, "robot1") {
            Ok(None) => Err("a file that is there was read as no checkpoint".into()),
            Ok(Some(state)) => {
                // A learner continues from it and answers what comes next.
                let mut learner = Learner::new(&config, 1);
                learner.restore(&state);
                for k in 0..3 {
                    let seq = state.last_answered_seq.wrapping_add(k);
                    learner.on_sample(&SensorSample::healthy(seq, [50.0, 61.0, 40.0]));
                }
                Ok(())
            }
            Err(e) => {
                if !e.contains("learner.checkpoint.toml") {
                    return Err(format!("{e:?} does not name the file"));
                }
                // One in four is also started from (which moves it aside): the set-aside
                // file is what was written, byte for byte.
                if bytes.len() % 4 != 0 {
                    return Ok(());
                }
                if service.borrow_mut().from_checkpoint() {
                    return Err(format!("{e:?}, yet the learner started from it"));
                }
                if path.exists() {
                    return Err("the unreadable checkpoint was not moved aside".into());
                }
                match take_set_aside(&state_dir)? {
                    kept if kept == *bytes => Ok(()),
                    _ => Err("the file set aside is not the one that was refused".into()),
                }
            }
        }
    });
    assert!(n >= u64::from(CASES));
}
