//! Looking inside running robots from another process: `phototaxis list` finds every running
//! set over iceoryx2, `phototaxis echo` shows one robot's stream and never another's.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use phototaxis_system_tests::*;

const BOUND: Duration = Duration::from_secs(30);

fn list_json() -> serde_json::Value {
    let text = phototaxis_ok(&["list", "--json"]);
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

#[test]
fn list_shows_both_running_robots_and_echo_of_one_never_shows_the_others() {
    let (a, b) = (unique_robot("lista"), unique_robot("listb"));
    // A runs as fast as it can, B at 20 frames a second: different frames all the time.
    let set_a = LauncherGuard::run(&a, &["--episodes", "100000"]);
    let set_b = LauncherGuard::realtime(&b, 50);
    set_a.wait_up(BOUND);
    set_b.wait_up(BOUND);

    let both_listed = wait_until(BOUND, || {
        let doc = list_json();
        let robots = doc["robots"].as_array().cloned().unwrap_or_default();
        [&a, &b].iter().all(|name| {
            robots.iter().any(|r| {
                r["robot"] == name.as_str()
                    && r["state"] == "running"
                    && r["processes"]
                        .as_array()
                        .is_some_and(|p| p.len() == 5 && p.iter().all(|p| p["state"] == "running"))
            })
        })
    });
    assert!(
        both_listed,
        "list does not show both robots running: {}",
        list_json()
    );

    let mut obs_a = Observer::new(&a);
    let mut obs_b = Observer::new(&b);
    let echo = Command::new(bin("phototaxis"))
        .args(["echo", "--robot", &b, "frame", "--json", "--count", "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn_tied()
        .expect("start phototaxis echo");
    let pid = echo.id();
    let deadline = Instant::now() + BOUND;
    let mut echo = Some(echo);
    let output = loop {
        obs_a.poll();
        obs_b.poll();
        let done = echo
            .as_mut()
            .and_then(|c| c.try_wait().ok().flatten())
            .is_some();
        if done {
            break echo
                .take()
                .expect("echo")
                .wait_with_output()
                .expect("output");
        }
        assert!(Instant::now() < deadline, "echo (pid {pid}) did not end");
        std::thread::sleep(Duration::from_millis(2));
    };
    obs_a.poll();
    obs_b.poll();
    assert!(output.status.success(), "{output:?}");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let frames: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(frames.len(), 20, "{stdout}");
    for f in &frames {
        let key = (f["seq"].as_u64(), f["stamp_ns"].as_u64());
        let of = |obs: &Observer| {
            obs.frame_log
                .iter()
                .any(|x| (Some(x.seq), Some(x.stamp_ns)) == key)
        };
        assert!(
            of(&obs_b),
            "echoed frame {f} is not one robot {b} published"
        );
        assert!(!of(&obs_a), "echo of {b} showed a frame of {a}: {f}");
    }

    // --hz: B's rate, about 20 Hz.
    let hz = Command::new(bin("phototaxis"))
        .args(["echo", "--robot", &b, "frame", "--hz"])
        .stdout(Stdio::piped())
        .spawn_tied()
        .expect("start echo --hz");
    std::thread::sleep(Duration::from_millis(3500));
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(hz.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    );
    let output = hz.wait_with_output().expect("echo --hz output");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let rates: Vec<f64> = stdout
        .lines()
        .filter_map(|l| l.split(": ").nth(1)?.split(" Hz").next()?.parse().ok())
        .collect();
    assert!(!rates.is_empty(), "no rate printed: {stdout}");
    assert!(
        rates.iter().all(|r| (10.0..=30.0).contains(r)),
        "rates {rates:?} for a 50 ms period: {stdout}"
    );
    drop((obs_a, obs_b));
    set_a.interrupt(BOUND);
    set_b.interrupt(BOUND);
    let doc = list_json();
    let robots = doc["robots"].as_array().cloned().unwrap_or_default();
    assert!(
        robots
            .iter()
            .all(|r| r["robot"] != a.as_str() && r["robot"] != b.as_str()),
        "stopped robots still listed: {doc}"
    );
}

#[test]
fn echo_of_a_robot_that_is_not_running_says_so() {
    let robot = unique_robot("absent");
    let output = Command::new(bin("phototaxis"))
        .args(["echo", "--robot", &robot, "sample"])
        .output_tied()
        .expect("run phototaxis echo");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains(&robot) && stderr.contains("not running"),
        "{stderr}"
    );
}

/// `status` asked over and over while a set ends: whichever moment a `status` opens the
/// robot's streams (the set running, shutting down or gone), nothing of the robot stays in
/// shared memory once both have ended.
#[test]
fn status_racing_the_end_of_a_set_leaves_no_shared_memory() {
    let robot = unique_robot("race");
    let mut set = LauncherGuard::run(
        &robot,
        &["--clock", "realtime", "--period-ms", "5", "--episodes", "8"],
    );
    let deadline = Instant::now() + Duration::from_secs(120);
    let (mut asked, mut answered) = (0, 0);
    // Until the launcher has ended, then a few more that find no robot.
    let mut after_end = 0;
    while after_end < 5 {
        assert!(
            Instant::now() < deadline,
            "the set of {robot} did not end within 120 s ({asked} status calls)"
        );
        if !is_alive(set.pid()) {
            after_end += 1;
        }
        let out = Command::new(bin("phototaxis"))
            .args(["status", "--robot", &robot])
            .output_tied()
            .expect("run phototaxis status");
        asked += 1;
        answered += usize::from(out.status.success());
    }
    let (status, stdout, stderr) = set.wait(BOUND);
    assert!(status.success(), "{status}\n{stdout}\n{stderr}");
    assert!(answered > 0, "no status call of {asked} was answered");
    assert_no_leftovers(&robot);
}
