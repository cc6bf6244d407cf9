//! Generated recordings against the one reader of `replay`, `plot` and `run --replay`:
//! small MCAP files written through a [`Session`], their bytes flipped, cut short and
//! spliced, and random bytes. Every file is read (its config, its start, each message as
//! the payload its stream holds) or refused with an error that names the file.

use std::path::Path;

use phototaxis_bad_input::{bad_bytes_mixed, check_all, scratch_dir, Mix, CASES};
use phototaxis_types::payloads::{LearnerState, RawFrame, SensorSample};

use crate::json::{frame_of, sample_of, state_of};
use crate::reader::Recording;
use crate::session::{Session, Start};
use crate::writer::{
    Sink, CONFIG_KEY, CONFIG_METADATA, START_FROM_KEY, START_FROM_STATE, START_METADATA,
    START_STATE_KEY,
};

/// Words of MCAP files and of the recording format, for the splices.
const WORDS: &[&str] = &[
    "\u{89}MCAP0\r\n",
    "/r1/frame",
    "/r1/sample",
    "/r1/learner-state",
    "json",
    "jsonschema",
    "phototaxis-start",
    "learner-state",
    "run-start",
    "{",
    "}",
    "null",
    "\"seq\":",
];

fn state(seq: u64) -> LearnerState {
    LearnerState {
        generation: 1,
        stamp_ns: seq,
        last_answered_seq: seq,
        updates: seq,
        decisions: seq,
        explorations: 0,
        pending_action: 1,
        ..LearnerState::mid_run()
    }
}

fn frame(seq: u64) -> RawFrame {
    RawFrame {
        seq,
        stamp_ns: seq,
        light: [60.0, 61.5, 59.0],
        pose: [1.5, f64::NAN, 30.0],
        episode: 1,
        flags: 0,
        run: 0,
        reserved: 0,
    }
}

/// A recording as small as one gets: metadata and a frame, no chunks, no summary (a
/// whole recording takes 300 us to read in a debug build, this one a tenth).
fn minimal_recording(path: &Path) -> Vec<u8> {
    let file = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    let options = mcap::WriteOptions::new()
        .use_chunks(false)
        .emit_summary_records(false)
        .emit_summary_offsets(false);
    let mut writer = mcap::Writer::with_options(file, options).expect("a writer");
    let config = [(CONFIG_KEY.to_string(), "robot = \"r1\"\n".to_string())];
    let state_json = serde_json::to_string(&state(1)).expect("JSON");
    let start = [
        (START_FROM_KEY.to_string(), START_FROM_STATE.to_string()),
        (START_STATE_KEY.to_string(), state_json),
    ];
    let sink: &mut dyn Sink = &mut writer;
    sink.metadata(CONFIG_METADATA, config.into_iter().collect())
        .expect("config");
    sink.metadata(START_METADATA, start.into_iter().collect())
        .expect("start");
    let json = serde_json::to_vec(&frame(2)).expect("JSON");
    let channel = sink
        .declare("/r1/frame", "RawFrame", b"{}")
        .expect("a channel");
    sink.write(channel, 1, 2, 2, &json).expect("a frame");
    writer.finish().expect("finish");
    std::fs::read(path).expect("read it back")
}

/// Small recordings: one that starts at its run's start, one at a learner's state, both
/// as `phototaxis record` writes them, and a minimal one (twice: it is the cheap one).
fn valid_recordings(dir: &Path) -> Vec<Vec<u8>> {
    let path = dir.join("valid.mcap");
    let minimal = minimal_recording(&path);
    let mut files: Vec<Vec<u8>> = [Some(Start::RunStart), None]
        .into_iter()
        .map(|start| {
            let mut session = Session::create(&path, "robot = \"r1\"\n", start).expect("a session");
            if start.is_none() {
                session.write(1, &state(1)).expect("a state");
            }
            session.write(2, &frame(2)).expect("a frame");
            let sample = SensorSample::healthy(2, [60.0, 61.5, 59.0]);
            session.write(3, &sample).expect("a sample");
            session.finish().expect("finish");
            std::fs::read(&path).expect("read it back")
        })
        .collect();
    files.extend([minimal.clone(), minimal]);
    files
}

/// What reading `recording` finds wrong; errors must name the file.
fn read_all(recording: &Recording, file: &str) -> Result<(), String> {
    let named = |e: String| {
        if e.contains(file) {
            Ok(())
        } else {
            Err(format!("{e:?} does not name the file"))
        }
    };
    if let Err(e) = recording.config() {
        named(e.to_string())?;
    }
    match recording.start() {
        Ok(Some(Start::Learner(state))) => {
            if let Some(problem) = state.unusable() {
                return Err(format!("a start a learner cannot continue from: {problem}"));
            }
        }
        Ok(_) => {}
        Err(e) => named(e.to_string())?,
    }
    let messages = match recording.messages() {
        Ok(messages) => messages,
        Err(e) => return named(e.to_string()),
    };
    for message in messages {
        let message = match message {
            Ok(m) => m,
            Err(e) => return named(e.to_string()),
        };
        let json = match message.json() {
            Ok(json) => json,
            Err(e) => {
                named(e.to_string())?;
                continue;
            }
        };
        // The payload's fields: a refusal names the field (the reader's callers add the
        // file and the topic).
        let field = match () {
            _ if message.is("frame") => frame_of(&json).err(),
            _ if message.is("sample") => sample_of(&json).err(),
            _ if message.is("learner-state") => state_of(&json).err(),
            _ => None,
        };
        if let Some(e) = field {
            if e.field.is_empty() || !e.to_string().contains(&e.field) {
                return Err(format!("{e} names no field"));
            }
        }
    }
    Ok(())
}

#[test]
fn every_generated_recording_is_read_or_refused_by_file_name() {
    let dir = scratch_dir().expect("a temp dir");
    let valid = valid_recordings(dir.path());
    let path = dir.path().join("generated.mcap");
    let mix = Mix {
        random_percent: 20,
        truncated_percent: 30,
        max_random: 96,
    };
    let n = check_all(
        "recordings",
        51,
        CASES,
        bad_bytes_mixed(valid, WORDS, mix),
        |bytes| {
            std::fs::write(&path, &bytes[..]).map_err(|e| e.to_string())?;
            match Recording::read(&path) {
                Ok(recording) => read_all(&recording, "generated.mcap"),
                Err(e) if e.to_string().contains("generated.mcap") => Ok(()),
                Err(e) => Err(format!("{e} does not name the file")),
            }
        },
    );
    assert!(n >= u64::from(CASES));
}
