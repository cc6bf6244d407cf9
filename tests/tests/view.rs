//! `phototaxis view` seen by a real Foxglove WebSocket client: the `@foxglove/ws-protocol`
//! package (what the Foxglove app speaks) under Node, in `tests/foxglove-client`.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use phototaxis_system_tests::*;
use phototaxis_types::payloads::{LearnerState, SensorSample};

const BOUND: Duration = Duration::from_secs(60);

/// Lines of a child's stdout, read in a thread.
fn lines_of(child: &mut Child) -> mpsc::Receiver<String> {
    let stdout = child.stdout.take().expect("piped stdout");
    let (send, lines) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if send.send(line).is_err() {
                break;
            }
        }
    });
    lines
}

/// A child process that a failing test does not leave running.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_exit(child: &mut Child, what: &str) -> std::process::ExitStatus {
    let mut status = None;
    let ended = wait_until(BOUND, || {
        status = child.try_wait().ok().flatten();
        status.is_some()
    });
    if !ended {
        let _ = child.kill();
        panic!("{what} (pid {}) did not end within {BOUND:?}", child.id());
    }
    status.expect("exit status")
}

fn floats(value: &serde_json::Value) -> Vec<u64> {
    value
        .as_array()
        .unwrap_or_else(|| panic!("not an array: {value}"))
        .iter()
        .map(|x| x.as_f64().expect("a number").to_bits())
        .collect()
}

#[test]
fn a_foxglove_client_receives_the_samples_the_set_published() {
    foxglove::client_dir();
    let robot = unique_robot("view");
    let set = LauncherGuard::realtime(&robot, 20);
    set.wait_up(BOUND);
    let published_samples = StreamRecorder::<SensorSample>::start(&robot);
    let published_states = StreamRecorder::<LearnerState>::start(&robot);

    let mut view = Reaped(
        Command::new(bin("phototaxis"))
            .args(["view", "--robot", &robot, "--port", "0", "--insecure"])
            .stdout(Stdio::piped())
            .spawn_tied()
            .expect("start phototaxis view"),
    );
    let view_lines = lines_of(&mut view.0);
    let serving = view_lines
        .recv_timeout(BOUND)
        .expect("phototaxis view printed nothing");
    let url = serving
        .split_whitespace()
        .find(|w| w.starts_with("ws://"))
        .unwrap_or_else(|| panic!("no ws:// address in {serving:?}"))
        .to_string();

    let (sample, scene, state) = (
        format!("/{robot}/sample"),
        format!("/{robot}/scene"),
        format!("/{robot}/learner-state"),
    );
    let events = foxglove::view_events(&url, 30, &[&sample, &scene, &state]);

    let advertised: Vec<&serde_json::Value> = events
        .iter()
        .filter(|e| e["event"] == "advertise")
        .flat_map(|e| e["channels"].as_array().expect("channels"))
        .collect();
    let channel = |topic: &str| {
        advertised
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic} not advertised: {advertised:?}"))
    };
    let sample_channel = channel(&sample);
    assert_eq!(
        (
            &sample_channel["encoding"],
            &sample_channel["schemaName"],
            &sample_channel["schemaEncoding"]
        ),
        (&"json".into(), &"SensorSample".into(), &"jsonschema".into()),
        "{sample_channel}"
    );
    assert_eq!(channel(&scene)["schemaName"], "foxglove.SceneUpdate");

    let messages = |topic: &str| -> Vec<serde_json::Value> {
        events
            .iter()
            .filter(|e| e["event"] == "message" && e["topic"] == topic)
            .map(|e| {
                let text = e["text"].as_str();
                text.map_or(e.clone(), |t| {
                    serde_json::from_str(t).unwrap_or_else(|err| panic!("{err}: {t}"))
                })
            })
            .collect()
    };
    let received = messages(&sample);
    assert!(
        received.len() >= 30,
        "{} samples of {} events",
        received.len(),
        events.len()
    );
    let scenes = messages(&scene);
    assert!(
        scenes.iter().all(|s| s["bytes"].as_u64() > Some(0)) && !scenes.is_empty(),
        "{scenes:?}"
    );
    let states = messages(&state);

    let published = published_samples.finish();
    let published_states = published_states.finish();
    // The view ends by itself with the robot's set, and leaves nothing of the robot behind.
    let mut set = set;
    set.signal(nix::sys::signal::Signal::SIGINT);
    let status = wait_exit(&mut view.0, "phototaxis view");
    assert!(status.success(), "phototaxis view: {status}");
    // Until the view's output ends (it has exited).
    let last_words: Vec<String> = view_lines.iter().collect();
    assert!(
        last_words.iter().any(|l| l.contains("ended")),
        "{last_words:?}"
    );
    let (status, _, stderr) = set.wait(BOUND);
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert_no_leftovers(&robot);

    for r in &received {
        let seq = r["seq"].as_u64().expect("seq");
        let matching = published.iter().find(|p| p.seq == seq && p.run == 0);
        let p = matching.unwrap_or_else(|| panic!("sample {r} was never published"));
        assert_eq!(r["stamp_ns"].as_u64(), Some(p.stamp_ns), "{r} vs {p:?}");
        assert_eq!(
            floats(&r["readings"]),
            p.readings.map(f64::to_bits),
            "{r} vs {p:?}"
        );
        assert_eq!(
            floats(&r["inputs"]),
            p.inputs.map(f64::to_bits),
            "{r} vs {p:?}"
        );
        assert_eq!(r["flags"].as_u64(), Some(p.flags as u64), "{r} vs {p:?}");
    }
    let published = published_states;
    assert!(
        !states.is_empty(),
        "no learner state in {} events",
        events.len()
    );
    for s in &states {
        let stamp = s["stamp_ns"].as_u64();
        let p = published
            .iter()
            .find(|p| Some(p.stamp_ns) == stamp)
            .unwrap_or_else(|| panic!("learner state {s} was never published"));
        assert_eq!(floats(&s["weights"]), p.weights.map(f64::to_bits), "{s}");
    }
}

#[test]
fn view_of_a_robot_that_is_not_running_says_so() {
    let robot = unique_robot("noview");
    let output = Command::new(bin("phototaxis"))
        .args(["view", "--robot", &robot, "--port", "0", "--insecure"])
        .output_tied()
        .expect("run phototaxis view");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains(&robot) && stderr.contains("not running"),
        "{stderr}"
    );
}

/// The Foxglove protocol has no authentication, and every user of the host reaches
/// loopback: the view serves only when its user says so.
#[test]
fn view_without_insecure_is_refused_before_it_serves() {
    let robot = unique_robot("viewdoor");
    let stderr = phototaxis_refused(&["view", "--robot", &robot, "--port", "0"]);
    assert!(
        stderr.contains("has no authentication: every user of this host could read")
            && stderr.contains("--insecure"),
        "{stderr}"
    );
}
