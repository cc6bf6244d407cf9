//! Playing a recording into a live set (`phototaxis run --replay`): the recorded frames
//! drive the set's real services instead of a world; at the recorded config a lockstep
//! replay repeats the recorded run action for action, and a real-time replay plays the
//! frames at the requested speed.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use phototaxis_system_tests::*;
use phototaxis_types::Role;

const BOUND: Duration = Duration::from_secs(120);

/// The JSON messages of the channels whose topic ends with `suffix`, in file order.
fn messages_of(path: &Path, suffix: &str) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    mcap::MessageStream::new(&bytes)
        .expect("an MCAP file")
        .map(|message| message.expect("a message"))
        .filter(|message| message.channel.topic.ends_with(suffix))
        .map(|message| serde_json::from_slice(&message.data).expect("JSON"))
        .collect()
}

/// The first action recorded for each step of an MCAP file.
fn actions_of(path: &Path) -> BTreeMap<u64, u64> {
    let mut actions = BTreeMap::new();
    for v in messages_of(path, "/action") {
        let seq = v["seq"].as_u64().expect("seq");
        actions
            .entry(seq)
            .or_insert(v["action"].as_u64().expect("action"));
    }
    actions
}

/// Each episode's steps and resets: what the watchdog judged of the frames.
fn steps(rows: &[EpisodeRow]) -> Vec<(u32, u32, u32)> {
    rows.iter()
        .map(|r| (r.episode, r.steps, r.resets))
        .collect()
}

fn run_to_end(robot: &str, args: &[&str]) -> LauncherGuard {
    let mut set = LauncherGuard::run(robot, args);
    let (status, stdout, stderr) = set.wait(BOUND);
    assert!(status.success(), "{args:?}:\n{stdout}\n{stderr}");
    assert_no_leftovers(robot);
    set
}

#[test]
fn a_recording_played_into_a_live_set_repeats_the_run_and_keeps_the_requested_pace() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (recorded, replayed) = (dir.path().join("run.mcap"), dir.path().join("replay.mcap"));
    let (recorded_arg, replayed_arg) = (
        recorded.display().to_string(),
        replayed.display().to_string(),
    );
    let original = run_to_end(
        &unique_robot("recorded"),
        &["--episodes", "4", "--seed", "5", "--record", &recorded_arg],
    );
    let original_rows = read_episodes(&original.episodes_csv());

    // Lockstep at the recorded config: the same episodes, and the live learner answers every
    // recorded frame with the recorded action.
    let replay = run_to_end(
        &unique_robot("replay"),
        &["--replay", &recorded_arg, "--record", &replayed_arg],
    );
    let rows = read_episodes(&replay.episodes_csv());
    assert_eq!(steps(&rows), steps(&original_rows));
    let (want, got) = (actions_of(&recorded), actions_of(&replayed));
    assert!(want.len() > 100, "{} actions recorded", want.len());
    assert_eq!(got, want, "the replayed set chose other actions");

    // More episodes than the recording holds: the bridge plays it to its end, says so, and
    // the set stops at once (no restart can help), keeping the episodes it finished.
    let robot = unique_robot("overrun");
    let mut overrun = LauncherGuard::run(&robot, &["--replay", &recorded_arg, "--episodes", "6"]);
    let (status, stdout, stderr) = overrun.wait(BOUND);
    assert!(!status.success(), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("has no frame after step") && stderr.contains("not restarted"),
        "{stderr}"
    );
    assert_no_leftovers(&robot);
    let rows = read_episodes(&overrun.episodes_csv());
    assert_eq!(steps(&rows), steps(&original_rows));

    // Real time at 90 x the recorded 450 ms period: a frame every 5 ms, never faster.
    let paced = run_to_end(
        &unique_robot("paced"),
        &[
            "--replay",
            &recorded_arg,
            "--clock",
            "realtime",
            "--speed",
            "90",
        ],
    );
    let rows = read_episodes(&paced.episodes_csv());
    assert_eq!(rows.len(), original_rows.len(), "{rows:?}");
    for row in &rows {
        // An episode's duration spans its steps' periods (first to last sample).
        let floor_ms = 0.9 * 5.0 * (row.steps.saturating_sub(1)) as f64;
        assert!(
            row.duration_ms >= floor_ms,
            "episode {} took {} ms for {} steps at 5 ms each",
            row.episode,
            row.duration_ms,
            row.steps
        );
    }
}

/// The light readings of each step's frame in an MCAP file, as bits.
fn frames_of(path: &Path) -> BTreeMap<u64, [u64; 3]> {
    let mut frames = BTreeMap::new();
    for v in messages_of(path, "/frame") {
        let light: Vec<u64> = v["light"]
            .as_array()
            .expect("light")
            .iter()
            .map(|x| x.as_f64().expect("a reading").to_bits())
            .collect();
        frames
            .entry(v["seq"].as_u64().expect("seq"))
            .or_insert([light[0], light[1], light[2]]);
    }
    frames
}

#[test]
fn a_killed_replay_bridge_goes_on_where_it_was() {
    let dir = tempfile::tempdir().expect("temp dir");
    let recorded = dir.path().join("run.mcap");
    let recorded_arg = recorded.display().to_string();
    let original = run_to_end(
        &unique_robot("killrec"),
        &["--episodes", "4", "--seed", "6", "--record", &recorded_arg],
    );
    let original_rows = read_episodes(&original.episodes_csv());
    let recorded_frames = frames_of(&recorded);
    let last_seq = *recorded_frames.keys().last().expect("frames");

    // Real time, a frame every 10 ms; the bridge is killed once 50 frames are out.
    let robot = unique_robot("killrep");
    let mut set = LauncherGuard::run(
        &robot,
        &[
            "--replay",
            &recorded_arg,
            "--clock",
            "realtime",
            "--speed",
            "45",
        ],
    );
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    assert!(
        obs.wait_for(BOUND, |o| o.frame_log.len() >= 50),
        "{robot}: {} frames before the kill",
        obs.frame_log.len()
    );
    let pid = kill_via_cli(&robot, Role::Bridge);
    let played = obs.wait_for(BOUND, |o| {
        o.frame_log.last().is_some_and(|f| f.seq == last_seq)
    });
    let frames = std::mem::take(&mut obs.frame_log);
    drop(obs);
    let seen: Vec<u64> = frames.iter().map(|f| f.seq).collect();
    assert!(
        played,
        "the replay did not reach step {last_seq} after the bridge (pid {pid}) was killed: {seen:?}"
    );
    let (status, stdout, stderr) = set.wait(BOUND);
    assert!(status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("1 restarts"), "{stdout}");
    assert_no_leftovers(&robot);

    // Every recorded frame from there on went out, in order, as recorded (a respawned bridge publishes its
    // predecessor's last frame again), and the watchdog judged the same episodes.
    // (The observer joined after the set was up: it may have missed the first frames.)
    let mut published = seen.clone();
    published.dedup();
    let first = published[0];
    assert_eq!(
        published,
        (first..=last_seq).collect::<Vec<_>>(),
        "{seen:?}"
    );
    for frame in &frames {
        assert_eq!(
            frame.light.map(f64::to_bits),
            recorded_frames[&frame.seq],
            "step {}",
            frame.seq
        );
    }
    // The same episodes, ended by the same recorded frames. In real time a frame still in
    // the sensor's inbox when its bridge is killed goes with the dead publisher (and one the
    // sensor was too late for is replaced by the next), so an episode may count a few
    // steps fewer than the recording, never more.
    let rows = read_episodes(&set.episodes_csv());
    let resets = |rows: &[EpisodeRow]| {
        rows.iter()
            .map(|r| (r.episode, r.resets))
            .collect::<Vec<_>>()
    };
    assert_eq!(resets(&rows), resets(&original_rows), "{rows:?}");
    let lost: u32 = rows
        .iter()
        .zip(&original_rows)
        .map(|(replayed, recorded)| {
            assert!(
                replayed.steps <= recorded.steps,
                "more steps than recorded: {:?} vs {:?}",
                steps(&rows),
                steps(&original_rows)
            );
            recorded.steps - replayed.steps
        })
        .sum();
    assert!(
        lost <= 8,
        "{lost} recorded steps not judged: {:?} vs {:?}",
        steps(&rows),
        steps(&original_rows)
    );
    assert!(
        rows.iter().map(|r| r.safe_stops).sum::<u32>() >= 1,
        "the kill made no safe stop: {rows:?}"
    );
}

#[test]
fn a_bad_replay_says_what_is_wrong() {
    let dir = tempfile::tempdir().expect("temp dir");
    let missing = dir.path().join("missing.mcap");
    let output = std::process::Command::new(bin("phototaxis"))
        .args(["run", "--replay"])
        .arg(&missing)
        .output_tied()
        .expect("run phototaxis");
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains(&missing.display().to_string()) && stderr.contains("No such file"),
        "{stderr}"
    );

    let not_mcap = dir.path().join("notes.mcap");
    std::fs::write(&not_mcap, "not a recording").expect("write");
    let output = std::process::Command::new(bin("phototaxis"))
        .args(["run", "--replay"])
        .arg(&not_mcap)
        .output_tied()
        .expect("run phototaxis");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && stderr.contains("not an MCAP file"),
        "{stderr}"
    );
}
