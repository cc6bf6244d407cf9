//! Generated recordings against what `plot`, `replay` and `run --replay` read from them
//! (their frames and summaries, their samples, actions and learner states, the runs and
//! episodes they finished): every file is read or refused with an error that names it.

use std::path::Path;

use phototaxis_bad_input::{bad_bytes_mixed, check_all, scratch_dir, Mix, CASES};
use phototaxis_recording::session::{Session, Start};
use phototaxis_types::payloads::{EpisodeSummary, RawFrame, SensorSample};

use crate::{plot, replay};

const WORDS: &[&str] = &[
    "\u{89}MCAP0\r\n",
    "/r1/frame",
    "/r1/summary",
    "/r1/sample",
    "json",
    "\"run\":",
    "\"episode\":",
    "\"steps\":",
    "\"pose\":",
    "null",
    "{",
    "}",
];

fn summary(episode: u32) -> EpisodeSummary {
    EpisodeSummary {
        stamp_ns: 9,
        first_seq: 1,
        last_seq: 2,
        duration_ns: 8,
        episode,
        steps: 2,
        resets: 0,
        capped: 0,
        safe_stops: 0,
        run_complete: 1,
        idle_steps: 0,
        run: 0,
    }
}

/// A recording of one short episode, as `phototaxis record` writes it.
fn valid_recording(path: &Path) -> Vec<u8> {
    let mut session =
        Session::create(path, "robot = \"r1\"\n", Some(Start::RunStart)).expect("a session");
    for seq in 1..=2 {
        let frame = RawFrame {
            seq,
            stamp_ns: seq,
            light: [60.0, 61.5, 59.0],
            pose: [seq as f64, f64::NAN, 30.0],
            episode: 1,
            flags: 0,
            run: 0,
            reserved: 0,
        };
        session.write(seq, &frame).expect("a frame");
        let sample = SensorSample::healthy(seq, [60.0, 61.5, 59.0]);
        session.write(seq, &sample).expect("a sample");
    }
    session.write(3, &summary(1)).expect("a summary");
    session.finish().expect("finish");
    std::fs::read(path).expect("read it back")
}

#[test]
fn every_generated_recording_is_plotted_replayed_or_refused_by_file_name() {
    let dir = scratch_dir().expect("a temp dir");
    let valid = vec![valid_recording(&dir.path().join("valid.mcap"))];
    let path = dir.path().join("generated.mcap");
    // A whole recording costs a third of a millisecond to read in a debug build, and each
    // input is read two or three times: half are the cheap kinds.
    let mix = Mix {
        random_percent: 25,
        truncated_percent: 35,
        max_random: 96,
    };
    let named = |what: &str, outcome: anyhow::Result<()>| match outcome {
        Err(e) if !format!("{e:#}").contains("generated.mcap") => {
            Err(format!("{what}: {e:#} does not name the file"))
        }
        _ => Ok(()),
    };
    let n = check_all(
        "plotted recordings",
        61,
        CASES,
        bad_bytes_mixed(valid, WORDS, mix),
        |bytes| {
            std::fs::write(&path, &bytes[..]).map_err(|e| e.to_string())?;
            named("plot", plot::read(&path).map(|_| ()))?;
            named("run --replay", replay::replay_set(&path, None).map(|_| ()))?;
            // Replaying runs a learner over the file's samples: one in four.
            if bytes.len() % 4 == 0 {
                named("replay", replay::replay(&path, None).map(|_| ()))?;
            }
            Ok(())
        },
    );
    assert!(n >= u64::from(CASES));
}
