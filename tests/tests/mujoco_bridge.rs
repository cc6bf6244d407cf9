//! `mujoco-bridge` (the robot in MuJoCo, `python/phototaxis/mujoco_bridge/`) in a set of the
//! real processes: lockstep episodes run to completion through it, its motor log shows the
//! drives and never one past its deadline, and the same seed gives the same episodes; a
//! kill -9 of it in real time stops the robot, and the respawned bridge goes on from where
//! the robot was; the operator's stop (a safe stop) zeroes the wheels at once, and the
//! simulated robot then stands still until the resume. The model's sensors read as
//! calibrated, a screen between sensor and lamp hides it (the ray cast), and the walls
//! and the lamp press the bumpers. Its config section is refused by field and value before anything starts.
//! `experiment paper --bridge mujoco` runs the paper's cases through MuJoCo sets and writes
//! what it writes for the reference world, the same CSV for the same seed however the runs
//! are split into sets.
//! Needs `python3 -m pip install mujoco==4.2.0 ./python` (the README's test command). The
//! sets take turns: one at a time on two shared cores.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use phototaxis_runtime::motor_log::{self, MotorEvent, MotorLogEntry};
use phototaxis_system_tests::kill::kill_and_recover;
use phototaxis_system_tests::*;
use phototaxis_types::Role;

const BOUND: Duration = Duration::from_secs(60);

static TURN: Mutex<()> = Mutex::new(());

fn turn() -> MutexGuard<'static, ()> {
    TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The checkout's `mujoco-bridge` (which runs the checkout's package, not an installed one).
fn bridge_exe() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../python/bin/mujoco-bridge")
        .canonicalize()
        .expect("python/bin/mujoco-bridge")
}
const EPISODES: &str = "4";

/// Every column of episodes.csv but the wall time.
type Episode = (u32, u32, u32, u32, u32, u32, u32, u64, u64);

/// Runs `EPISODES` lockstep episodes of seed `seed` through mujoco-bridge; returns them and
/// checks the motor log and that the bridge was mujoco-bridge.
fn episodes(seed: &str) -> Vec<Episode> {
    let robot = unique_robot("mujoco");
    let args = ["--bridge", "mujoco", "--episodes", EPISODES, "--seed", seed];
    let mut set = LauncherGuard::run_with_python(&robot, &args);
    let (status, stdout, stderr) = set.wait(BOUND);
    assert!(
        status.success(),
        "seed {seed}: {status}\n{stdout}\n{stderr}"
    );
    let rows: Vec<Episode> = read_episodes(&set.episodes_csv())
        .iter()
        .map(|e| {
            (
                e.run,
                e.episode,
                e.steps,
                e.resets,
                e.capped,
                e.safe_stops,
                e.idle_steps,
                e.first_seq,
                e.last_seq,
            )
        })
        .collect();
    assert_eq!(rows.len(), EPISODES.parse::<usize>().unwrap(), "{stdout}");
    let log = motor_log::read(set.out.path()).expect("the motor log");
    let drives = log.iter().filter(|e| e.event == MotorEvent::Drive).count();
    let steps: u32 = rows.iter().map(|r| r.2).sum();
    // A step is a frame that follows an executed action: with no idle frame, one drive each.
    assert_eq!(drives, steps as usize, "drives in the motor log, steps");
    assert!(
        log.iter().all(|e| !e.drove_on_expired_command()),
        "a drive past its deadline: {:?}",
        log.iter().find(|e| e.drove_on_expired_command())
    );
    assert!(
        bridge_program(set.out.path()).ends_with("mujoco-bridge"),
        "the bridge that ran: {}",
        bridge_program(set.out.path())
    );
    assert_no_leftovers(&robot);
    rows
}

/// The program the bridge's usage file names.
fn bridge_program(run: &Path) -> String {
    std::fs::read_dir(run.join("usage"))
        .expect("usage folder")
        .map(|e| e.expect("entry").path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("bridge-")
        })
        .map(|p| {
            let table: toml::Table =
                toml::from_str(&std::fs::read_to_string(&p).unwrap()).expect("usage TOML");
            table["program"].as_str().unwrap_or_default().to_owned()
        })
        .next()
        .unwrap_or_default()
}

#[test]
fn lockstep_episodes_through_mujoco_are_run_to_the_end_and_repeat_for_their_seed() {
    let _turn = turn();
    let first = episodes("5");
    let again = episodes("5");
    assert_eq!(first, again, "the same seed, other episodes");
    assert!(
        first.iter().all(|e| e.4 == 0 && e.5 == 0 && e.6 == 0),
        "no capped, disturbed or idle episode: {first:?}"
    );
}

#[test]
fn a_killed_mujoco_bridge_stops_the_robot_and_resumes_where_it_was() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("temp dir");
    let config = dir.path().join("mujoco.toml");
    let text = format!(
        "[bridge]\nkind = \"mujoco\"\n[supervisor.executables]\nbridge = {:?}\n",
        bridge_exe().display().to_string()
    );
    std::fs::write(&config, text).expect("write the config");
    kill_and_recover(
        Role::Bridge,
        Bridge::Sim,
        &["--config".into(), config.display().to_string()],
    );
}

/// The motor log so far (empty until the bridge has created it).
fn motor_log_of(set: &LauncherGuard) -> Vec<MotorLogEntry> {
    if !motor_log::path(set.out.path()).exists() {
        return Vec::new();
    }
    motor_log::read(set.out.path()).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn a_safe_stop_zeroes_the_wheels_at_once_and_the_robot_stands_until_the_resume() {
    let _turn = turn();
    const PERIOD_NS: u64 = 20_000_000;
    let robot = unique_robot("mjstop");
    let args = [
        "--bridge",
        "mujoco",
        "--clock",
        "realtime",
        "--period-ms",
        "20",
        "--episodes",
        "1000",
        "--seed",
        "3",
    ];
    let set = LauncherGuard::run_with_python(&robot, &args);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    let drives = |log: &[MotorLogEntry], after: u64| {
        log.iter()
            .filter(|e| e.event == MotorEvent::Drive && e.time_ns > after)
            .count()
    };
    assert!(
        wait_until(BOUND, || drives(&motor_log_of(&set), 0) >= 20),
        "{robot}: the robot did not drive"
    );
    let asked_ns = monotonic_ns();
    phototaxis_ok(&["stop", "--robot", &robot]);
    let replied_ns = monotonic_ns();
    let mut stop = None;
    let logged = wait_until(BOUND, || {
        stop = motor_log_of(&set)
            .into_iter()
            .find(|e| e.event == MotorEvent::Stop && e.time_ns >= asked_ns);
        stop.is_some()
    });
    assert!(logged, "{robot}: no stop in the motor log");
    let stop = stop.expect("found");
    assert!(
        stop.time_ns <= replied_ns + 2 * PERIOD_NS,
        "wheels stopped {:.1} ms after the answer",
        (stop.time_ns.saturating_sub(replied_ns)) as f64 / 1e6
    );
    // Held for a second: no drive (but one begun within a period of the stop on an answer
    // taken before it), and once the robot has come to rest its pose no longer changes.
    let until = Instant::now() + Duration::from_secs(1);
    while Instant::now() < until {
        obs.poll();
        std::thread::sleep(Duration::from_millis(20));
    }
    obs.poll();
    let late = drives(&motor_log_of(&set), stop.time_ns + PERIOD_NS);
    assert_eq!(late, 0, "driven while held");
    let rest_from = stop.time_ns + 25 * PERIOD_NS;
    let resting: Vec<_> = obs
        .frame_log
        .iter()
        .filter(|f| f.stamp_ns > rest_from)
        .collect();
    assert!(resting.len() >= 10, "frames while held: {}", resting.len());
    let (first, last) = (resting[0], resting[resting.len() - 1]);
    let moved =
        ((last.pose[0] - first.pose[0]).powi(2) + (last.pose[1] - first.pose[1]).powi(2)).sqrt();
    assert!(
        moved < 0.05,
        "the stopped robot moved {moved:.3} cm over {} frames",
        resting.len()
    );
    eprintln!(
        "safe stop: wheels stopped {:.1} ms after the request (answered after {:.1} ms); moved {moved:.4} cm over {} frames while held",
        (stop.time_ns - asked_ns) as f64 / 1e6,
        (replied_ns - asked_ns) as f64 / 1e6,
        resting.len()
    );
    let resumed_ns = monotonic_ns();
    phototaxis_ok(&["resume", "--robot", &robot]);
    assert!(
        wait_until(BOUND, || drives(&motor_log_of(&set), resumed_ns) >= 5),
        "{robot}: no drive after the resume"
    );
    drop(obs);
    drop(set);
    assert_no_leftovers(&robot);
}

/// Readings and flags of the shipped model (and of it with a screen between the start and
/// the lamp) at poses, noise off, as JSON from the bridge's own `World`.
const PROBE: &str = r#"
import json, sys
from phototaxis.mujoco_bridge import SHIPPED_MODEL
from phototaxis.mujoco_bridge.world import World
light = dict(ambient=25.0, gain=4.5, power=5370.0**2, softening_cm=2.0, directivity=8.0,
             noise_sd=0.0, max_reading=100.0)
settings = dict(physics_step_ms=2.0, settle_ms=100, light=light)
world = dict(start_pose=[0, 0, 0], start_noise_xy_cm=0, start_noise_heading_deg=0,
             lamp_position=[121.0, 0.0], behind_lamp_x=121.0, motion=dict(wheel_noise=0.0))
screened = sys.argv[1]
text = open(SHIPPED_MODEL).read().replace(
    '<body name="lamp"',
    '<geom name="screen" type="box" size="0.01 0.1 0.1" pos="0.6 0 0.1"/><body name="lamp"')
open(screened, "w").write(text)
out = {}
for name, model in (("open", SHIPPED_MODEL), ("screened", screened)):
    w = World(model, settings, world, 1)
    for pose in ((0, 0, 0), (0, 0, 180), (103, 0, 0), (0, 72, 90), (0, 72, -90), (125, 30, 0)):
        w.set_pose(*pose)
        w.forward()
        out[f"{name} {pose}"] = [w.readings(), w.contact_flags()]
print(json.dumps(out))
"#;

#[test]
fn the_sensors_read_as_calibrated_a_screen_hides_the_lamp_and_walls_press_the_bumpers() {
    let dir = tempfile::tempdir().expect("temp dir");
    let screened = dir.path().join("screened.xml");
    let output = python3()
        .args(["-c", PROBE, &screened.display().to_string()])
        .output_tied()
        .expect("run python3");
    assert!(
        output.status.success(),
        "python3 failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let seen: serde_json::Value = serde_json::from_slice(&output.stdout).expect("JSON");
    let at = |key: &str| -> (Vec<f64>, u64) {
        let v = &seen[key];
        let light = v[0].as_array().expect("readings").iter();
        (
            light.map(|r| r.as_f64().unwrap()).collect(),
            v[1].as_u64().unwrap(),
        )
    };
    let (start, flags) = at("open (0, 0, 0)");
    assert!(
        (58.0..=62.0).contains(&start[1]),
        "forward at the start: {start:?}"
    );
    assert!(
        start[0] < start[1] && start[2] < start[1],
        "the sides read less: {start:?}"
    );
    assert_eq!(flags, 0);
    let (away, _) = at("open (0, 0, 180)");
    assert_eq!(away, vec![25.0; 3], "facing away: ambient");
    let (near, _) = at("open (103, 0, 0)");
    assert!(
        near[1] >= 80.0,
        "the goal reading with the axle 18 cm from the lamp: {near:?}"
    );
    let (hidden, _) = at("screened (0, 0, 0)");
    assert_eq!(hidden, vec![25.0; 3], "behind the screen: ambient");
    let (_, wall_ahead) = at("open (0, 72, 90)");
    assert_eq!(wall_ahead, 4, "left wall ahead: FRAME_TOUCH_FRONT");
    let (_, wall_behind) = at("open (0, 72, -90)");
    assert_eq!(wall_behind, 8, "left wall behind: FRAME_TOUCH_REAR");
    let (_, behind_lamp) = at("open (125, 30, 0)");
    assert_eq!(behind_lamp, 16, "behind the lamp: FRAME_OUT_OF_BOUNDS");
}

#[test]
fn a_bad_mujoco_section_is_refused_by_field_and_value_before_anything_starts() {
    let dir = tempfile::tempdir().expect("temp dir");
    let config = dir.path().join("robot.toml");
    std::fs::write(
        &config,
        "[bridge]\nkind = \"mujoco\"\n[bridge.mujoco]\nphysics_step_ms = 50.0\n",
    )
    .expect("write the config");
    let out = dir.path().join("out");
    let stderr = phototaxis_refused(&[
        "run",
        "--robot",
        &unique_robot("mjbad"),
        "--config",
        &config.display().to_string(),
        "--out",
        &out.display().to_string(),
    ]);
    assert!(
        stderr.contains("field `bridge.mujoco.physics_step_ms` = 50: must be 0.1 to 10 ms"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing is written for a refused config");
}

#[test]
fn the_papers_cases_run_through_mujoco_sets_and_give_the_same_csv_however_split() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("temp dir");
    let config = dir.path().join("mujoco.toml");
    std::fs::write(
        &config,
        format!(
            "[supervisor.executables]\nbridge = {:?}\n",
            bridge_exe().display().to_string()
        ),
    )
    .expect("write the config");
    let experiment = |jobs: &str| {
        let out = dir.path().join(format!("jobs-{jobs}"));
        let (config, out_arg) = (config.display().to_string(), out.display().to_string());
        phototaxis_ok(&[
            "experiment",
            "paper",
            "--bridge",
            "mujoco",
            "--config",
            &config,
            "--runs",
            "2",
            "--episodes",
            "2",
            "--seed",
            "4",
            "--jobs",
            jobs,
            "--out",
            &out_arg,
        ]);
        out
    };
    let (one, two) = (experiment("1"), experiment("2"));
    let csv = std::fs::read_to_string(one.join("paper.csv")).expect("paper.csv");
    assert_eq!(
        csv.lines().count(),
        1 + 3 * 2,
        "3 cases x 2 episodes: {csv}"
    );
    assert_eq!(
        csv,
        std::fs::read_to_string(two.join("paper.csv")).expect("paper.csv"),
        "the same seed split into two sets"
    );
    for png in ["fig3.png", "fig4.png"] {
        let bytes = std::fs::read(one.join(png)).expect("a figure");
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{png}");
    }
    assert!(one.join("criteria.txt").exists());
    for case in ["no-fault", "fault-from-start", "fault-from-episode-4"] {
        let config = std::fs::read_to_string(one.join(format!("{case}.toml"))).expect("case");
        assert!(config.contains("kind = \"mujoco\""), "{case}: {config}");
        let run = one.join("runs").join(format!("{case}-0"));
        assert!(
            bridge_program(&run).ends_with("mujoco-bridge"),
            "{case}: the bridge that ran: {}",
            bridge_program(&run)
        );
    }
}
