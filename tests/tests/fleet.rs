//! Fleets on one machine: `phototaxis up` of a fleet file, `phototaxis top` on the running
//! fleet (under tmux, as over ssh), `phototaxis down`, and what a bad file or a robot that
//! cannot start does to the others.

use std::collections::BTreeSet;
use std::process::Command;
use std::time::{Duration, Instant};

use phototaxis_runtime::ipc;
use phototaxis_runtime::registry::registered_robots;
use phototaxis_system_tests::fleet::{said, FleetGuard, Tmux};
use phototaxis_system_tests::{
    assert_no_leftovers, bin, children_of, is_alive, read_episodes, wait_until, EpisodeRow,
    TiedCommand,
};
use phototaxis_types::names;

/// Launcher pids of the robots in the registry, by name.
fn launchers(robots: &[String]) -> Vec<(String, u32)> {
    let registered = registered_robots().expect("the robot registry");
    robots
        .iter()
        .filter_map(|name| {
            registered
                .iter()
                .find(|r| &r.robot == name && r.alive)
                .map(|r| (name.clone(), r.launcher_pid))
        })
        .collect()
}

/// Asserts that `text` (what `output` printed) holds `expected`.
fn assert_says(text: &str, expected: &str, output: &std::process::Output) {
    assert!(
        text.contains(expected),
        "expected {expected:?} in what it said: {}",
        said(output)
    );
}

fn steps_and_resets(rows: &[EpisodeRow]) -> Vec<(u32, u32, u32)> {
    rows.iter()
        .map(|e| (e.episode, e.steps, e.resets))
        .collect()
}

#[test]
fn four_robots_from_one_file_each_learn_as_they_do_alone() {
    let fleet = FleetGuard::new(
        "[fleet]\nout = \"runs\"\n[defaults]\nrun.episodes = 10\n",
        &[
            ("seed1", "run.seed = 1"),
            ("seed2", "run.seed = 2"),
            (
                "fault",
                "run.seed = 1\n[[robot.sensor.faults]]\nchannel = \"left\"\ngain = 0.1\nfrom_episode = 4",
            ),
            ("block", "run.seed = 2\nipc.wait = \"block\""),
        ],
    );
    let up = fleet.phototaxis("up", &[]);
    assert!(up.status.success(), "up failed: {}", said(&up));
    let stdout = String::from_utf8_lossy(&up.stdout);
    for robot in &fleet.robots {
        assert!(
            stdout.contains(&format!("robot {robot}: running"))
                || stdout.contains(&format!("robot {robot}: its run ended")),
            "up did not report {robot}: {}",
            said(&up)
        );
    }
    // Lockstep robots end their runs on their own.
    let ended = wait_until(Duration::from_secs(180), || {
        launchers(&fleet.robots).is_empty()
    });
    assert!(
        ended,
        "still running after 180 s: {:?}",
        launchers(&fleet.robots)
    );

    let mut prefixes = BTreeSet::new();
    let episodes: Vec<Vec<EpisodeRow>> = fleet
        .robots
        .iter()
        .map(|robot| {
            let dir = fleet.run_dir(robot);
            let config = phototaxis_types::config::RobotConfig::load(
                &phototaxis_launcher::config_path(&dir),
            )
            .expect("the run's resolved config");
            assert_eq!(&config.robot, robot);
            prefixes.insert(config.prefix());
            let rows = read_episodes(&phototaxis_launcher::episodes_path(&dir));
            assert_eq!(rows.len(), 10, "{robot}: {rows:?}");
            rows
        })
        .collect();
    assert_eq!(prefixes.len(), 4, "each robot its own prefix: {prefixes:?}");

    // Each robot alone, from the config `up` gave it: the same episodes, step for step.
    for (robot, in_fleet) in fleet.robots.iter().zip(&episodes) {
        let alone_dir = fleet.path().join("alone").join(robot);
        let alone_name = format!("{robot}-alone");
        let config = fleet.run_dir(robot).join(phototaxis_fleet::up::CONFIG_FILE);
        let output = Command::new(bin("phototaxis"))
            .args(["run", "--quiet", "--robot", &alone_name, "--config"])
            .arg(&config)
            .arg("--out")
            .arg(&alone_dir)
            .output_tied()
            .expect("run phototaxis");
        assert!(output.status.success(), "{robot} alone: {}", said(&output));
        let alone = read_episodes(&phototaxis_launcher::episodes_path(&alone_dir));
        assert_eq!(
            steps_and_resets(in_fleet),
            steps_and_resets(&alone),
            "{robot}: in the fleet (left) and alone (right)"
        );
        assert_no_leftovers(&alone_name);
    }
    // The fault plan is the faulty robot's alone: its twin (same seed) agrees until
    // episode 4, where the left sensor goes.
    let (twin, faulty) = (
        steps_and_resets(&episodes[0]),
        steps_and_resets(&episodes[2]),
    );
    assert_eq!(
        twin[..3],
        faulty[..3],
        "episodes 1-3 of seed 1 with and without the fault"
    );
    assert_ne!(
        twin[3..],
        faulty[3..],
        "the fault from episode 4 changed nothing"
    );

    let down = fleet.phototaxis("down", &[]);
    assert!(down.status.success(), "down failed: {}", said(&down));
    for robot in &fleet.robots {
        assert_no_leftovers(robot);
    }
}

/// The robot rows of a `top` screen, one line each.
fn rows_of(screen: &str, robots: &[String]) -> Vec<String> {
    robots
        .iter()
        .filter_map(|r| {
            screen
                .lines()
                .find(|l| l.starts_with(r.as_str()))
                .map(String::from)
        })
        .collect()
}

#[test]
fn top_shows_the_running_fleet_live_and_down_stops_every_process() {
    let head = "[fleet]\nout = \"runs\"\n[defaults]\nrun.clock = \"realtime\"\nrun.period_ms = 20\nrun.episodes = 100000\n";
    // Short names, so the table shows them whole; the filter shows them and no other
    // test's robots (and `top` looks at no other).
    let filter = format!("tp{}", std::process::id());
    let fleet = FleetGuard::named(
        head,
        &[
            (format!("{filter}a"), "run.seed = 1"),
            (format!("{filter}b"), "run.seed = 2"),
            (format!("{filter}c"), "run.seed = 3"),
            (format!("{filter}d"), "run.seed = 4\nipc.wait = \"block\""),
        ],
    );
    let up = fleet.phototaxis("up", &[]);
    assert!(up.status.success(), "up failed: {}", said(&up));
    let running = launchers(&fleet.robots);
    assert_eq!(running.len(), 4, "{running:?}\n{}", said(&up));

    let tmux = Tmux::with_top("px-top", &filter, 80);
    let mut first = String::new();
    let all_shown = wait_until(Duration::from_secs(20), || {
        first = tmux.screen();
        let rows = rows_of(&first, &fleet.robots);
        // Figures are on every row once a refresh has seen the robot's samples.
        rows.len() == 4 && rows.iter().all(|r| r.contains("running"))
    });
    assert!(all_shown, "top did not show the 4 running robots:\n{first}");
    assert!(first.lines().count() <= 24 && first.lines().all(|l| l.chars().count() <= 80));
    assert!(first.contains("q quit"), "no keys on the screen:\n{first}");
    let mut second = String::new();
    let changed = wait_until(Duration::from_secs(10), || {
        second = tmux.screen();
        rows_of(&second, &fleet.robots) != rows_of(&first, &fleet.robots)
    });
    assert!(changed, "no figure changed between\n{first}\nand\n{second}");
    for row in rows_of(&second, &fleet.robots) {
        let steps: f64 = row
            .split_whitespace()
            .nth(3)
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no steps/s in {row:?}"));
        assert!(steps > 10.0, "a 20 ms robot at {steps} steps/s: {row:?}");
    }
    tmux.tmux(&["send-keys", "-t", "top", "q"]);
    let mut last = String::new();
    let quit = wait_until(Duration::from_secs(10), || {
        last = tmux.screen();
        last.contains("top-exited-0")
    });
    assert!(quit, "top did not quit on q:\n{last}");

    // Each has learnt something before it is stopped.
    let episodes = |robot: &String| {
        phototaxis_launcher::read_episodes(&phototaxis_launcher::episodes_path(
            &fleet.run_dir(robot),
        ))
        .map_or(0, |rows| rows.len())
    };
    let learnt = wait_until(Duration::from_secs(60), || {
        fleet.robots.iter().all(|r| episodes(r) > 0)
    });
    let counts: Vec<usize> = fleet.robots.iter().map(episodes).collect();
    assert!(learnt, "episodes finished per robot after 60 s: {counts:?}");

    // Every process of every robot, to check that none outlives `down`.
    let pids: Vec<u32> = running
        .iter()
        .flat_map(|(_, pid)| std::iter::once(*pid).chain(children_of(*pid)))
        .collect();
    assert!(pids.len() >= 4 * 6, "launchers and their sets: {pids:?}");
    let down = fleet.phototaxis("down", &[]);
    assert!(down.status.success(), "down failed: {}", said(&down));
    let stdout = String::from_utf8_lossy(&down.stdout);
    for robot in &fleet.robots {
        assert_says(&stdout, &format!("robot {robot}: stopped"), &down);
        assert_no_leftovers(robot);
    }
    let alive: Vec<u32> = pids.into_iter().filter(|p| is_alive(*p)).collect();
    assert!(alive.is_empty(), "processes left after down: {alive:?}");
}

#[test]
fn a_bad_file_starts_nothing_and_a_robot_that_cannot_start_leaves_the_others_running() {
    let head = "[fleet]\nout = \"runs\"\nstart_timeout_s = 8\n[defaults]\nrun.clock = \"realtime\"\nrun.period_ms = 50\nrun.episodes = 100000\n";
    let bad = FleetGuard::new(
        head,
        &[("bad-a", "run.seed = 1"), ("bad-b", "run.period_ms = 0.01")],
    );
    let output = bad.phototaxis("up", &[]);
    assert_eq!(output.status.code(), Some(2), "{}", said(&output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    let expected = format!(
        "fleet file {}: robot \"{}\": field `run.period_ms` = 0.01",
        bad.file.display(),
        bad.robots[1]
    );
    assert_says(&stderr, &expected, &output);
    assert!(
        launchers(&bad.robots).is_empty(),
        "a robot of a bad file started"
    );

    // The middle robot's bridge has no agent to talk to: it never runs.
    let no_agent = format!(
        "run.seed = 2\nbridge.kind = \"hw\"\nbridge.link = \"127.0.0.1:{}\"",
        phototaxis_system_tests::free_port()
    );
    let fleet = FleetGuard::new(
        head,
        &[
            ("ok-a", "run.seed = 1"),
            ("no-agent", &no_agent),
            ("ok-c", "run.seed = 3"),
        ],
    );
    let began = Instant::now();
    let up = fleet.phototaxis("up", &[]);
    let took = began.elapsed();
    assert_eq!(up.status.code(), Some(4), "{}", said(&up));
    let stdout = String::from_utf8_lossy(&up.stdout);
    let stderr = String::from_utf8_lossy(&up.stderr);
    let failed = &fleet.robots[1];
    let not_running = format!("robot {failed}: did not start: not running within 8 s");
    assert_says(&stdout, &not_running, &up);
    assert_says(&stdout, "launcher.log", &up);
    assert_says(
        &stderr,
        &format!("1 of 3 robots did not start: {failed}"),
        &up,
    );
    assert!(took < Duration::from_secs(30), "up took {took:?}");
    let running: Vec<String> = launchers(&fleet.robots)
        .into_iter()
        .map(|(r, _)| r)
        .collect();
    assert_eq!(running, [fleet.robots[0].clone(), fleet.robots[2].clone()]);
    assert_no_leftovers(failed);
    // The two that started go on learning.
    let prefix = names::default_prefix(&fleet.robots[0]);
    assert!(ipc::alive_nodes(&fleet.robots[0], &prefix).unwrap().len() >= 6);

    let down = fleet.phototaxis("down", &["--robot", &fleet.robots[2]]);
    assert!(down.status.success(), "{}", said(&down));
    let running: Vec<String> = launchers(&fleet.robots)
        .into_iter()
        .map(|(r, _)| r)
        .collect();
    assert_eq!(
        running,
        [fleet.robots[0].clone()],
        "down --robot stopped another"
    );
    let down = fleet.phototaxis("down", &[]);
    assert!(down.status.success(), "{}", said(&down));
    assert!(launchers(&fleet.robots).is_empty());
    for robot in &fleet.robots {
        assert_no_leftovers(robot);
    }
}

#[test]
fn up_in_the_foreground_stops_every_robot_on_ctrl_c() {
    let head = "[fleet]\nout = \"runs\"\n[defaults]\nrun.clock = \"realtime\"\nrun.period_ms = 50\nrun.episodes = 100000\n";
    let fleet = FleetGuard::new(head, &[("fg-a", "run.seed = 1"), ("fg-b", "run.seed = 2")]);
    let mut up = Command::new(bin("phototaxis"));
    up.arg("up")
        .arg(&fleet.file)
        .arg("--foreground")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let mut up = up.spawn_tied().expect("start phototaxis up --foreground");
    // What `up` prints, read as it comes: it says when every robot runs.
    let printed = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let reader = {
        let printed = printed.clone();
        let mut pipe = up.stdout.take().expect("stdout piped");
        std::thread::spawn(move || {
            use std::io::Read;
            let mut chunk = [0u8; 512];
            while let Ok(n @ 1..) = pipe.read(&mut chunk) {
                printed
                    .lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&chunk[..n]));
            }
        })
    };
    let all_up = wait_until(Duration::from_secs(60), || {
        printed.lock().unwrap().contains("2 of 2 robots running")
    });
    assert!(
        all_up,
        "up did not say both run: {}",
        printed.lock().unwrap()
    );
    let pids: Vec<u32> = launchers(&fleet.robots)
        .iter()
        .flat_map(|(_, pid)| std::iter::once(*pid).chain(children_of(*pid)))
        .collect();
    // It stays.
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        up.try_wait().unwrap().is_none(),
        "up --foreground did not stay"
    );
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(up.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let output = up.wait_with_output().expect("up ends");
    reader.join().expect("the reader ends with up");
    assert_eq!(output.status.code(), Some(130), "{}", said(&output));
    let stdout = printed.lock().unwrap().clone();
    for robot in &fleet.robots {
        assert_says(&stdout, &format!("robot {robot}: running"), &output);
        assert_says(&stdout, &format!("robot {robot}: stopped"), &output);
        assert_no_leftovers(robot);
    }
    assert!(launchers(&fleet.robots).is_empty());
    let alive: Vec<u32> = pids.into_iter().filter(|p| is_alive(*p)).collect();
    assert!(alive.is_empty(), "processes left: {alive:?}");
}

#[test]
fn ctrl_c_while_up_starts_the_fleet_stops_the_robots_already_started() {
    let head = "[fleet]\nout = \"runs\"\nstart_timeout_s = 120\n[defaults]\nrun.clock = \"realtime\"\nrun.period_ms = 50\nrun.episodes = 100000\n";
    // The second robot's bridge has no agent: the start waits for it until Ctrl-C.
    let no_agent = format!(
        "bridge.kind = \"hw\"\nbridge.link = \"127.0.0.1:{}\"",
        phototaxis_system_tests::free_port()
    );
    let fleet = FleetGuard::new(head, &[("cc-a", "run.seed = 1"), ("cc-b", &no_agent)]);
    let mut up = Command::new(bin("phototaxis"));
    up.arg("up")
        .arg(&fleet.file)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let up = up.spawn_tied().expect("start phototaxis up");
    let started = wait_until(Duration::from_secs(60), || {
        launchers(&fleet.robots).len() == 2
            && fleet
                .run_dir(&fleet.robots[0])
                .join("episodes.csv")
                .exists()
    });
    assert!(started, "not both launched: {:?}", launchers(&fleet.robots));
    let pids: Vec<u32> = launchers(&fleet.robots)
        .iter()
        .flat_map(|(_, pid)| std::iter::once(*pid).chain(children_of(*pid)))
        .collect();
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(up.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let output = up.wait_with_output().expect("up ends");
    assert_eq!(output.status.code(), Some(130), "{}", said(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert_says(
        &stdout,
        &format!(
            "robot {}: did not start: its start was called off",
            fleet.robots[1]
        ),
        &output,
    );
    assert!(launchers(&fleet.robots).is_empty(), "{}", said(&output));
    for robot in &fleet.robots {
        assert_no_leftovers(robot);
    }
    let alive: Vec<u32> = pids.into_iter().filter(|p| is_alive(*p)).collect();
    assert!(alive.is_empty(), "processes left: {alive:?}");
}
