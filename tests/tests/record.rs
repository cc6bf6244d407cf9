//! Recording a run to MCAP: complete from its first frame, readable by a reader this project
//! did not write (the Python `mcap` package, installed by `.ci/run`), and drawn as the
//! robot's paths and learning curve; a recorder attached to a running set writes a file
//! that replays from where it starts.

use std::process::Command;
use std::time::Duration;

use phototaxis_recording::json::sample_of;
use phototaxis_recording::reader::Recording;
use phototaxis_recording::session::Start;
use phototaxis_system_tests::*;

const BOUND: Duration = Duration::from_secs(120);

#[test]
fn a_recorded_run_is_complete_readable_by_python_mcap_and_drawn() {
    let robot = unique_robot("record");
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("run.mcap");
    let file_arg = file.display().to_string();
    let mut set = LauncherGuard::run(
        &robot,
        // Lockstep is deterministic: with seed 4 the first episode takes 216 steps, the
        // late ones 88 to 114 (`phototaxis run --episodes 10 --seed 4`).
        &["--episodes", "10", "--seed", "4", "--record", &file_arg],
    );
    let (status, stdout, stderr) = set.wait(Duration::from_secs(120));
    assert!(status.success(), "{stdout}\n{stderr}");
    assert_no_leftovers(&robot);

    // The recorder's own report: every stream, nothing unwritten, no step unseen.
    for l in stdout
        .lines()
        .filter(|l| l.trim_start().starts_with(&format!("/{robot}/")))
    {
        assert!(l.contains(" 0 not written"), "{l}");
        assert!(
            !l.contains("not seen: ") || l.ends_with("not seen: 0") || l.ends_with("not checked"),
            "{l}"
        );
    }
    let reported = reported_counts(&stdout, &robot);
    assert_eq!(reported.len(), 8, "{stdout}");

    let counted = mcap_counts_by_python(&file);
    assert_eq!(
        counted, reported,
        "the Python reader and the recorder disagree"
    );
    // episodes.csv's last column is the episode's last frame.
    let csv = std::fs::read_to_string(set.episodes_csv()).expect("episodes.csv");
    let last_seq: u64 = csv
        .lines()
        .last()
        .and_then(|l| l.rsplit(',').next())
        .and_then(|n| n.parse().ok())
        .expect("last_seq of the last episode");
    assert_eq!(
        counted[&format!("/{robot}/frame")],
        last_seq + 1,
        "frames 0..={last_seq} were published"
    );
    assert_eq!(counted[&format!("/{robot}/summary")], 10);

    // A fresh learner fed the recorded samples reproduces every action and state.
    let replayed = phototaxis_ok(&["replay", &file_arg]);
    let steps = counted[&format!("/{robot}/sample")];
    assert!(
        replayed.contains(&format!(
            "{steps} actions and {steps} learner states reproduced bit for bit"
        )),
        "{replayed}"
    );
    // ...and a learner with another step size does not: the check can fail.
    let other = dir.path().join("other.toml");
    let config_text = std::fs::read_to_string(set.out.path().join("config.toml")).expect("config");
    std::fs::write(&other, config_text.replace("alpha = 0.5", "alpha = 0.25")).expect("write");
    assert!(config_text.contains("alpha = 0.5"), "{config_text}");
    let differs = Command::new(bin("phototaxis"))
        .args(["replay", &file_arg, "--config"])
        .arg(&other)
        .output_tied()
        .expect("run phototaxis replay");
    let stderr = String::from_utf8_lossy(&differs.stderr);
    assert!(
        !differs.status.success() && stderr.contains("differs"),
        "{stderr}"
    );

    // Drawn: the paths of the first and late episodes, and the learning curve.
    let config = set.out.path().join("config.toml").display().to_string();
    let out = dir.path().join("plots").display().to_string();
    let text = phototaxis_ok(&["plot", &file_arg, "--config", &config, "--out", &out]);
    for png in ["trajectory.png", "learning.png"] {
        let path = dir.path().join("plots").join(png);
        let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        assert!(size > 10_000, "{} is {size} bytes: {text}", path.display());
    }
    // The late episodes head for the lamp: each path ends near it, in fewer steps than the
    // first episode took.
    let recorded = phototaxis_tools::plot::read(&file).expect("read the recording");
    let lamp = (121.0, 0.0);
    let first = recorded.paths[&(0, 1)].len();
    for episode in 8..=10 {
        let path = &recorded.paths[&(0, episode)];
        let (x, y) = *path.last().expect("a path");
        let distance = ((x - lamp.0).powi(2) + (y - lamp.1).powi(2)).sqrt();
        assert!(
            distance < 30.0,
            "episode {episode} ends {distance:.0} cm from the lamp"
        );
        assert!(
            path.len() < first,
            "episode {episode}: {} frames, episode 1: {first}",
            path.len()
        );
    }
}

#[test]
fn a_recording_attached_to_a_running_set_replays_from_where_it_starts() {
    let robot = unique_robot("midrec");
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("attached.mcap");
    let file_arg = file.display().to_string();
    // Lockstep and seeded, with far more episodes than the test waits for: the set still
    // runs when the recorder joins and when it leaves.
    let set = LauncherGuard::run(&robot, &["--episodes", "100000", "--seed", "8", "--quiet"]);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    let done = |o: &Observer| o.status.latest().map_or(0, |s| s.episodes_done);
    assert!(
        obs.wait_for(BOUND, |o| done(o) >= 2),
        "{robot}: {} episodes before the recorder joined",
        done(&obs)
    );
    let (recorder, stdout) = Recorder::start(&robot, &file, &[]);
    // Subscribed now: from the newest frame seen, 300 more steps and two more episodes.
    obs.poll();
    let (joined, from) = (done(&obs), obs.frame_log.last().map_or(0, |f| f.seq));
    let last = |o: &Observer| o.frame_log.last().map_or(0, |f| f.seq);
    assert!(
        obs.wait_for(BOUND, |o| done(o) >= joined + 2 && last(o) >= from + 300),
        "{robot}: {} episodes and {} steps while recording",
        done(&obs) - joined,
        last(&obs) - from
    );
    let report = recorder.stop(stdout);
    drop(obs);
    let set = set.interrupt(BOUND);

    // The file holds the run folder's config and the state of the step before its first
    // sample, well into the run.
    let recording = Recording::read(&file).expect("read the recording");
    let config = std::fs::read_to_string(set.out.path().join("config.toml")).expect("config");
    assert_eq!(
        recording.config().expect("its config"),
        Some(config.clone())
    );
    let Some(Start::Learner(start)) = recording.start().expect("its start") else {
        panic!("no learner state to start from: {report}");
    };
    assert!(start.last_answered_seq > 50, "{start:?}");
    let mut samples = Vec::new();
    for message in recording.messages().expect("messages") {
        let message = message.expect("a message");
        if message.is("sample") {
            samples.push(sample_of(&message.json().expect("JSON")).expect("a sample"));
        }
    }
    let after = samples
        .iter()
        .filter(|s| s.seq > start.last_answered_seq)
        .count() as u64;
    assert!(
        after > 100,
        "{after} samples recorded after the start: {report}"
    );

    // Replayed from that state, every step after it is checked, and reproduced.
    let replayed = phototaxis_ok(&["replay", &file_arg]);
    assert_eq!(count_before(&replayed, "samples:"), after, "{replayed}");
    assert_eq!(
        count_before(&replayed, "samples up to it not checked"),
        samples.len() as u64 - after,
        "{replayed}"
    );
    assert!(
        count_before(&replayed, "learner states reproduced") + 3 >= after,
        "{replayed}"
    );
    assert!(
        replayed.contains(&format!("run 0 step {}", start.last_answered_seq)),
        "{replayed}"
    );
    // ...and a learner with another step size does not: the check can fail.
    let other = dir.path().join("other.toml");
    std::fs::write(&other, config.replace("alpha = 0.5", "alpha = 0.25")).expect("write");
    let differs = Command::new(bin("phototaxis"))
        .args(["replay", &file_arg, "--config"])
        .arg(&other)
        .output_tied()
        .expect("run phototaxis replay");
    let stderr = String::from_utf8_lossy(&differs.stderr);
    assert!(
        !differs.status.success() && stderr.contains("differs"),
        "{stderr}"
    );
}
