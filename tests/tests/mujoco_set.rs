//! A set with `mujoco-bridge` (the robot in MuJoCo) used as the rest of the runtime uses any
//! set, real processes throughout: it learns where a learner that never updates does not;
//! `chaos` over it holds every invariant; a motor command past its deadline moves nothing
//! while a fresh one sent the same way drives; the learner is hot-swapped with no lost or
//! doubled step; and a fleet's MuJoCo robot is seen by `top`, `view` (a Foxglove client)
//! and through its Zenoh gateway. `mujoco_bridge.rs` holds the bridge's own tests.
//! Needs `python3 -m pip install mujoco==4.2.0 ./python` (the README's test command). The
//! sets take turns: one at a time on two shared cores (the learning test runs its two).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_actuator::ActionCounters;
use phototaxis_runtime::motor_log::{self, MotorEvent};
use phototaxis_system_tests::fleet::{said, FleetGuard, Tmux};
use phototaxis_system_tests::*;
use phototaxis_types::payloads::bridge_to_sensor::{FRAME_IDLE, FRAME_PLACED};
use phototaxis_types::payloads::{Handover, RawFrame, SensorSample};
use phototaxis_types::Role;

const BOUND: Duration = Duration::from_secs(60);

static TURN: Mutex<()> = Mutex::new(());

fn turn() -> MutexGuard<'static, ()> {
    TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The checkout's `mujoco-bridge` (which runs the checkout's package, not an installed one).
fn bridge_exe() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../python/bin/mujoco-bridge")
        .canonicalize()
        .expect("python/bin/mujoco-bridge")
        .display()
        .to_string()
}

/// A robot config in `dir` whose bridge is the checkout's mujoco-bridge, then `more`.
fn mujoco_config(dir: &Path, name: &str, more: &str) -> PathBuf {
    let path = dir.join(name);
    let text = format!(
        "[bridge]\nkind = \"mujoco\"\n[supervisor.executables]\nbridge = {:?}\n{more}",
        bridge_exe()
    );
    std::fs::write(&path, text).expect("write the config");
    path
}

// --- learning ----------------------------------------------------------------------------

/// Seeds of the learning test (the learning set's runs).
const SEEDS: u32 = 20;
/// The first of them run again with a learner that never updates: its episodes are alike
/// whatever the seed (most end capped), so fewer runs measure its drop as well.
const FROZEN_SEEDS: u32 = 10;
/// Both sets' episodes end as capped after this many steps: a learner that never updates
/// rarely reaches the lamp in MuJoCo (docs/bridges.md), and its episodes would otherwise
/// run to the default cap of 1000 steps each.
const CAP: u32 = 150;
/// How far the mean of episodes 6-10 must fall below episode 1's, in steps.
const MARGIN: f64 = 25.0;

/// Mean steps per episode (1..=10) over the `runs` runs of `rows`.
fn mean_steps(rows: &[EpisodeRow], runs: u32) -> Vec<f64> {
    (1..=10)
        .map(|episode| {
            let steps: Vec<f64> = rows
                .iter()
                .filter(|r| r.episode == episode)
                .map(|r| r.steps as f64)
                .collect();
            assert_eq!(steps.len(), runs as usize, "episode {episode}: {rows:?}");
            steps.iter().sum::<f64>() / steps.len() as f64
        })
        .collect()
}

fn drop_to_late(steps: &[f64]) -> f64 {
    steps[0] - steps[5..10].iter().sum::<f64>() / 5.0
}

#[test]
fn a_mujoco_set_learns_where_a_learner_that_never_updates_does_not() {
    let _turn = turn();
    let started = Instant::now();
    let dir = tempfile::tempdir().expect("temp dir");
    let cap = format!("[run]\nmax_steps_per_episode = {CAP}\n");
    let learning = mujoco_config(dir.path(), "learning.toml", &cap);
    // A step size of 1e-9: the weights stay where they started.
    let frozen = mujoco_config(
        dir.path(),
        "frozen.toml",
        &format!("{cap}[learner]\nalpha = 1e-9\n"),
    );
    let start = |tag: &str, config: &Path, runs: u32| {
        let config = config.display().to_string();
        let runs = runs.to_string();
        let args = [
            "--config",
            &config,
            "--runs",
            &runs,
            "--episodes",
            "10",
            "--seed",
            "1",
        ];
        LauncherGuard::run(&unique_robot(tag), &args)
    };
    // Side by side: each set's bridge is busy with physics while the other's waits.
    let mut sets = [
        (start("mjlearn", &learning, SEEDS), SEEDS),
        (start("mjfrozen", &frozen, FROZEN_SEEDS), FROZEN_SEEDS),
    ];
    let means: Vec<Vec<f64>> = sets
        .iter_mut()
        .map(|(set, runs)| {
            let (status, stdout, stderr) = set.wait(Duration::from_secs(600));
            assert!(
                status.success(),
                "{}: {status}\n{stdout}\n{stderr}",
                set.robot
            );
            assert_no_leftovers(&set.robot);
            mean_steps(&read_episodes(&set.episodes_csv()), *runs)
        })
        .collect();
    let (learned, frozen) = (drop_to_late(&means[0]), drop_to_late(&means[1]));
    eprintln!(
        "in {:.0?}: learning {:.1?}, a drop of {learned:.1}; never updating {:.1?}, a drop of {frozen:.1}",
        started.elapsed(),
        means[0],
        means[1]
    );
    assert!(
        learned >= MARGIN,
        "episode 1 {:.1} steps, episodes 6-10 {:.1}: a drop of {learned:.1} < {MARGIN}",
        means[0][0],
        means[0][0] - learned
    );
    assert!(
        frozen < MARGIN,
        "a learner that never updates dropped {frozen:.1} steps: the margin proves nothing"
    );
}

// --- chaos -------------------------------------------------------------------------------

#[test]
fn chaos_over_a_mujoco_set_holds_every_invariant() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("temp dir");
    let config = mujoco_config(dir.path(), "mujoco.toml", "");
    let robot = unique_robot("mjchaos");
    let started = Instant::now();
    let output = Command::new(bin("phototaxis"))
        .args(["chaos", "--robot", &robot, "--quiet", "--out"])
        .arg(dir.path().join("run"))
        .arg("--config")
        .arg(&config)
        .args(["--kills", "4", "--freezes", "2", "--launcher-freezes", "1"])
        .args(["--seed", "9"])
        .output_tied()
        .expect("run phototaxis chaos");
    let stdout = String::from_utf8_lossy(&output.stdout);
    eprintln!("{robot}: chaos took {:.1?}\n{stdout}", started.elapsed());
    assert!(
        output.status.success(),
        "chaos failed: {}\n{stdout}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        stdout.contains("[ok] every planned kill happened: 4 of 4 kills"),
        "{stdout}"
    );
    let bridge_kills = stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("kill bridge"))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.trim_end_matches(':').parse::<u32>().ok());
    assert!(
        bridge_kills.is_some_and(|n| n >= 1),
        "the plan of seed 9 kills the bridge: {stdout}"
    );
    assert_chaos_held(
        &stdout,
        &[
            "no motor interval ran on a command past its deadline",
            "no motor interval ran while a stop was held",
            "no process is left over",
        ],
    );
    assert_no_leftovers(&robot);
}

// --- a command past its deadline ---------------------------------------------------------

/// Waits for the frame the bridge sends again and again while its command is missing (the
/// actuator is frozen), then publishes a motor command for it with a stock iceoryx2
/// publisher, as the actuator would: valid until `now + argv[2]` ms (negative: already
/// past). Prints the frame's seq and the command's deadline.
const COMMAND: &str = r#"
import sys, time
import iceoryx2 as iox2
from phototaxis import payloads as p, streams
robot, valid_ms = sys.argv[1], float(sys.argv[2])
node = streams.open_node(streams.default_prefix(robot))
frames = streams.Stream(node, robot, "frame").inbox()
motors = streams.Stream(node, robot, "motor").outbox()
seen, until = [], time.monotonic() + 10
while time.monotonic() < until:
    seen += [f.seq for f in frames.drain()]
    if len(seen) >= 3 and len(set(seen[-3:])) == 1:
        break  # sent again: nothing answers it
    time.sleep(0.005)
else:
    sys.exit(f"no frame sent again: {seen}")
now = time.monotonic_ns()
deadline = now + int(valid_ms * 1e6)
command = p.MotorCommand(seq=seen[-1], stamp_ns=now, deadline_ns=deadline, generation=1,
                         sample_stamp_ns=0, action_stamp_ns=0, duration_ms=450, flags=0)
command.wheel_speed[:] = [11.1, 11.1]
motors.send(command)
time.sleep(0.3)  # the port stays until the bridge has taken the sample
print(seen[-1], deadline)
"#;

/// The last frame `seq` seen (a frame sent again is the same frame, newly stamped).
fn frame(frames: &[RawFrame], seq: u64) -> RawFrame {
    *frames
        .iter()
        .rev()
        .find(|f| f.seq == seq)
        .unwrap_or_else(|| panic!("no frame {seq}"))
}

/// With the actuator frozen, sends a command valid for `valid_ms` (negative: expired) for
/// the frame the bridge waits on, then lets the actuator run again. Returns that frame, the
/// next one and the command's deadline; tries again while the frame's verdict ends an
/// episode (the bridge then places the robot and drives nothing anyway).
fn send_while_frozen(
    robot: &str,
    obs: &mut Observer,
    actuator: u32,
    valid_ms: &str,
) -> (RawFrame, RawFrame, u64) {
    for _ in 0..5 {
        kill(Pid::from_raw(actuator as i32), Signal::SIGSTOP).expect("SIGSTOP the actuator");
        let output = python3()
            .args(["-c", COMMAND, robot, valid_ms])
            .output_tied()
            .expect("run python3");
        kill(Pid::from_raw(actuator as i32), Signal::SIGCONT).expect("SIGCONT the actuator");
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert!(
            output.status.success(),
            "the command's sender failed: {}\n{stdout}{}",
            output.status,
            String::from_utf8_lossy(&output.stderr)
        );
        let mut words = stdout.split_whitespace().map(|w| w.parse::<u64>().unwrap());
        let (seq, deadline) = (words.next().expect("seq"), words.next().expect("deadline"));
        let next = obs.wait_for(BOUND, |o| o.frame_log.iter().any(|f| f.seq > seq + 2));
        assert!(next, "{robot}: no steps after frame {seq}");
        let (this, after) = (frame(&obs.frame_log, seq), frame(&obs.frame_log, seq + 1));
        if after.flags & FRAME_PLACED == 0 {
            return (this, after, deadline);
        }
    }
    panic!("{robot}: five episodes ended at the frame the command was sent for");
}

#[test]
fn a_command_past_its_deadline_never_moves_the_mujoco_wheels_and_a_fresh_one_does() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("temp dir");
    let config = mujoco_config(dir.path(), "mujoco.toml", "")
        .display()
        .to_string();
    let robot = unique_robot("mjdeadline");
    let args = ["--config", &config, "--episodes", "100000", "--seed", "6"];
    let set = LauncherGuard::run(&robot, &args);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    assert!(
        obs.wait_for(BOUND, |o| o.samples.latest().is_some_and(|s| s.seq >= 20)),
        "{robot}: no steps"
    );
    let actuator = obs.process(Role::Actuator).expect("the actuator").pid;
    // The expired command first, then a fresh one on the same path.
    let (expired, after_expired, expired_deadline) =
        send_while_frozen(&robot, &mut obs, actuator, "-1");
    let (fresh, after_fresh, fresh_deadline) =
        send_while_frozen(&robot, &mut obs, actuator, "5000");
    drop(obs);
    let set = set.interrupt(BOUND);

    let log = motor_log::read(set.out.path()).expect("motor log");
    assert!(
        log.iter().all(|e| !e.drove_on_expired_command()),
        "a drive past its deadline: {:?}",
        log.iter().find(|e| e.drove_on_expired_command())
    );
    let drives_of = |seq: u64| {
        log.iter()
            .filter(|e| e.event == MotorEvent::Drive && e.seq == seq)
            .collect::<Vec<_>>()
    };
    assert!(
        drives_of(expired.seq).is_empty(),
        "frame {}'s expired command (deadline {expired_deadline}) was driven: {:?}",
        expired.seq,
        drives_of(expired.seq)
    );
    let driven = drives_of(fresh.seq);
    assert!(
        driven.len() == 1 && driven[0].deadline_ns == fresh_deadline,
        "frame {}'s fresh command was not the one driven: {driven:?}",
        fresh.seq
    );
    // Not driven: the next frame is idle and the robot exactly where it was (lockstep steps
    // no physics for it); driven: the robot moved.
    assert_ne!(after_expired.flags & FRAME_IDLE, 0, "{after_expired:?}");
    assert_eq!(
        expired.pose, after_expired.pose,
        "the robot moved on an expired command"
    );
    let moved = ((after_fresh.pose[0] - fresh.pose[0]).powi(2)
        + (after_fresh.pose[1] - fresh.pose[1]).powi(2))
    .sqrt();
    assert!(
        moved > 3.0,
        "the fresh command moved the robot {moved:.2} cm"
    );
    drop(set);
    assert_no_leftovers(&robot);
}

// --- hot swap ----------------------------------------------------------------------------

#[test]
fn hot_swaps_of_the_learner_in_a_mujoco_set_lose_no_step() {
    let _turn = turn();
    const SWAPS: u64 = 10;
    let dir = tempfile::tempdir().expect("temp dir");
    let config = mujoco_config(dir.path(), "mujoco.toml", "")
        .display()
        .to_string();
    let robot = unique_robot("mjswap");
    let args = ["--config", &config, "--episodes", "100000", "--seed", "5"];
    let set = LauncherGuard::run(&robot, &args);
    set.wait_up(BOUND);
    let recorder = StreamRecorder::<Handover>::start(&robot);
    let mut obs = Observer::new(&robot);
    for i in 0..SWAPS {
        let out = phototaxis_ok(&["swap-learner", "--robot", &robot]);
        assert!(
            out.contains(&format!("generation {} active (handed over)", i + 2)),
            "swap {i}: {out}"
        );
        obs.poll();
    }
    let last = SWAPS + 1;
    assert!(obs.wait_for(BOUND, |o| o
        .state_log
        .last()
        .is_some_and(|s| s.generation == last && s.decisions > 0)));
    let handovers = recorder.finish();
    drop(obs);
    let set = set.interrupt(BOUND);
    let c: ActionCounters =
        phototaxis_runtime::resume::read(&set.out.path().join("actuator-counters.toml"))
            .expect("actuator counters");
    assert_eq!(
        (c.duplicates, c.gaps, c.fenced, c.highest_generation),
        (0, 0, 0, last),
        "every sample answered by exactly one learner: {c:?}"
    );
    for generation in 2..=last {
        handed_over(&handovers, generation);
    }
    let log = motor_log::read(set.out.path()).expect("motor log");
    assert!(log.iter().all(|e| !e.drove_on_expired_command()));
}

// --- top, view and the gateway -----------------------------------------------------------

/// `phototaxis top` on the robot: its row says running, at about 50 steps/s.
fn top_shows(robot: &str) {
    let tmux = Tmux::with_top("px-mjtop", robot, 100);
    let mut screen = String::new();
    let shown = wait_until(Duration::from_secs(20), || {
        screen = tmux.screen();
        screen.lines().any(|l| {
            l.starts_with(robot)
                && l.contains("running")
                && l.split_whitespace()
                    .nth(3)
                    .and_then(|s| s.parse::<f64>().ok())
                    .is_some_and(|steps| steps > 10.0)
        })
    });
    assert!(shown, "top did not show {robot} running:\n{screen}");
    tmux.tmux(&["send-keys", "-t", "top", "q"]);
    assert!(
        wait_until(Duration::from_secs(10), || tmux
            .screen()
            .contains("top-exited-0")),
        "top did not quit on q"
    );
}

/// `phototaxis view` and a Foxglove client: samples the set published, and the scene.
fn view_shows(robot: &str, published: StreamRecorder<SensorSample>) {
    foxglove::client_dir();
    let mut view = Command::new(bin("phototaxis"))
        .args(["view", "--robot", robot, "--port", "0", "--insecure"])
        .stdout(Stdio::piped())
        .spawn_tied()
        .expect("start phototaxis view");
    let lines = gather_lines(view.stdout.take().expect("stdout"));
    let mut url = None;
    wait_until(BOUND, || {
        url = lines.lock().expect("lines").iter().find_map(|l| {
            l.split_whitespace()
                .find(|w| w.starts_with("ws://"))
                .map(String::from)
        });
        url.is_some()
    });
    let url = url.expect("phototaxis view printed no ws:// address");
    let (sample, scene) = (format!("/{robot}/sample"), format!("/{robot}/scene"));
    let events = foxglove::view_events(&url, 20, &[&sample, &scene]);
    let _ = view.kill();
    let _ = view.wait();
    let on = |topic: &str| {
        events
            .iter()
            .filter(|e| e["event"] == "message" && e["topic"] == topic)
            .collect::<Vec<_>>()
    };
    let samples: Vec<serde_json::Value> = on(&sample)
        .iter()
        .map(|e| serde_json::from_str(e["text"].as_str().expect("text")).expect("JSON"))
        .collect();
    assert!(
        samples.len() >= 20,
        "{} samples of {} events",
        samples.len(),
        events.len()
    );
    assert!(
        !on(&scene).is_empty(),
        "no scene in {} events",
        events.len()
    );
    let published = published.finish();
    for s in &samples {
        let seq = s["seq"].as_u64().expect("seq");
        let p = published
            .iter()
            .find(|p| p.seq == seq)
            .unwrap_or_else(|| panic!("sample {s} was never published"));
        assert_eq!(s["stamp_ns"].as_u64(), Some(p.stamp_ns), "{s} vs {p:?}");
    }
}

/// The robot's gateway (`zenoh.listen = ["local"]`): listed running, its samples echoed.
fn gateway_shows(robot: &str) {
    let mut listed = String::new();
    let running = wait_until(BOUND, || {
        let output = Command::new(bin("phototaxis"))
            .args(["list", "--zenoh", "local"])
            .output_tied()
            .expect("run phototaxis list");
        listed = String::from_utf8_lossy(&output.stdout).into_owned();
        listed.contains(&format!("{robot}: running"))
    });
    assert!(
        running,
        "the gateway does not list {robot} running: {listed}"
    );
    let out = phototaxis_ok(&[
        "echo", "sample", "--robot", robot, "--json", "--count", "3", "--zenoh", "local",
    ]);
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), 3, "{out}");
    for l in &lines {
        let readings = l["readings"].as_array().expect("readings");
        assert_eq!(readings.len(), 3, "{l}");
    }
}

#[test]
fn a_fleets_mujoco_robot_is_seen_by_top_view_and_its_zenoh_gateway() {
    let _turn = turn();
    // A short name, so top's table shows it whole.
    let robot = format!("tmj{}", std::process::id());
    let head = "[fleet]\nout = \"runs\"\n[defaults]\nrun.clock = \"realtime\"\nrun.period_ms = 20\nrun.episodes = 100000\n";
    let own = format!(
        "run.seed = 2\nbridge.kind = \"mujoco\"\nsupervisor.executables.bridge = {:?}\nzenoh.listen = [\"local\"]",
        bridge_exe()
    );
    let fleet = FleetGuard::named(head, &[(robot.clone(), own.as_str())]);
    let up = fleet.phototaxis("up", &[]);
    assert!(up.status.success(), "up failed: {}", said(&up));
    let published = StreamRecorder::<SensorSample>::start(&robot);
    top_shows(&robot);
    view_shows(&robot, published);
    gateway_shows(&robot);
    let down = fleet.phototaxis("down", &[]);
    assert!(down.status.success(), "down failed: {}", said(&down));
    assert!(
        String::from_utf8_lossy(&down.stdout).contains(&format!("robot {robot}: stopped")),
        "{}",
        said(&down)
    );
    let log = motor_log::read(&fleet.run_dir(&robot)).expect("motor log");
    assert!(log.iter().any(|e| e.event == MotorEvent::Drive), "no drive");
    assert!(log.iter().all(|e| !e.drove_on_expired_command()));
    drop(fleet);
    assert_no_leftovers(&robot);
}
