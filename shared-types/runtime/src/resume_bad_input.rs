//! Generated resume files against [`resume::read`], for each payload a process resumes
//! from (the bridge's frame, the learner's state, the watchdog's verdict): every file is
//! read as that payload, or refused with an error that names the file.

use std::path::Path;

use phototaxis_bad_input::{bad_bytes, check_all, scratch_dir, CASES};
use phototaxis_types::payloads::{EpisodeEvent, LearnerState, RawFrame};
use serde::de::DeserializeOwned;

use crate::resume;

const WORDS: &[&str] = &[
    "seq", "stamp_ns", "light", "pose", "episode", "weights", "verdict", "nan", "=", "[", "]", ",",
    "\"", "\n",
];

fn frame() -> RawFrame {
    RawFrame {
        seq: 42,
        stamp_ns: 7,
        light: [60.0, 61.5, f64::NAN],
        pose: [1.5, -2.0, 30.0],
        episode: 3,
        flags: 1,
        run: 2,
        reserved: 0,
    }
}

fn state() -> LearnerState {
    LearnerState::mid_run()
}

fn event() -> EpisodeEvent {
    EpisodeEvent {
        seq: 40,
        stamp_ns: 2,
        episode: 1,
        next_episode: 2,
        verdict: 1,
        steps: 39,
        resets: 1,
        flags: 0,
        idle_steps: 0,
        safe_stops: 0,
        run: 0,
        reserved: 0,
    }
}

/// Reads `path` as a `T`; a refusal must name the file.
fn read_as<T: DeserializeOwned>(path: &Path) -> Result<(), String> {
    match resume::read::<T>(path) {
        Ok(_) => Ok(()),
        Err(e) if e.contains("resume/learner.toml") => Ok(()),
        Err(e) => Err(format!("{e:?} does not name the file")),
    }
}

#[test]
fn every_generated_resume_file_is_read_or_refused_by_name() {
    let dir = scratch_dir().expect("a temp dir");
    let path = dir.path().join("resume").join("learner.toml");
    let mut valid = Vec::new();
    resume::write(&path, &frame()).expect("write a frame");
    valid.push(std::fs::read(&path).expect("read it"));
    resume::write(&path, &state()).expect("write a state");
    valid.push(std::fs::read(&path).expect("read it"));
    resume::write(&path, &event()).expect("write an event");
    valid.push(std::fs::read(&path).expect("read it"));
    let n = check_all(
        "resume files",
        41,
        CASES,
        bad_bytes(valid, WORDS, 96),
        |bytes| {
            std::fs::write(&path, &bytes[..]).map_err(|e| e.to_string())?;
            // Each file is read as one of the three, whichever it was made from.
            match bytes.len() % 3 {
                0 => read_as::<RawFrame>(&path),
                1 => read_as::<LearnerState>(&path),
                _ => read_as::<EpisodeEvent>(&path),
            }
        },
    );
    assert!(n >= u64::from(CASES));
}
