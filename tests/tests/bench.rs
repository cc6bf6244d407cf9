//! `phototaxis bench` end to end, small: every measurement runs and is written, consistent
//! with what was asked (the figures themselves are judged by the bench, not by tests). The
//! benches take turns: each checks that its robots' files are gone, and they share names.

use std::sync::{Mutex, MutexGuard};

use phototaxis_runtime::ipc;
use phototaxis_runtime::measure::read_latency_csv;
use phototaxis_system_tests::*;

static TURN: Mutex<()> = Mutex::new(());

fn turn() -> MutexGuard<'static, ()> {
    TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[test]
fn a_small_bench_measures_every_ring_set_and_period_and_leaves_nothing_behind() {
    let _turn = turn();
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().to_string_lossy().into_owned();
    let loops = 300;
    let stdout = phototaxis_ok(&[
        "bench",
        "--loops",
        &loops.to_string(),
        "--runs",
        "2",
        "--realtime-s",
        "1",
        "--idle-s",
        "1",
        "--out",
        &dir,
    ]);
    // The bench keeps one ring and one set on its highest CPU.
    let pinned = |dir: &str, name: &str| {
        std::fs::read_dir(out.path().join(dir))
            .unwrap()
            .flatten()
            .filter(|e| e.path().is_dir())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .find(|n| n.starts_with(name))
            .unwrap_or_else(|| panic!("no {dir}/{name}*"))
    };
    let pinned_ring = pinned("ring", "iceoryx2+futex-block@cpu");
    let rings = [
        pinned_ring.as_str(),
        "iceoryx2-block",
        "iceoryx2-yield",
        "iceoryx2-adaptive",
        "iceoryx2+futex-block",
        "iceoryx2+futex-adaptive",
        "unix-datagram-block",
        "unix-datagram-yield",
        "iceoryx2-yield-5proc",
        "iceoryx2+futex-adaptive-5proc",
        "iceoryx2-yield-fork",
        "iceoryx2+futex-adaptive-fork",
    ];
    for ring in rings {
        let rows = read_latency_csv(&out.path().join("ring").join(ring).join("latency.csv"))
            .unwrap_or_else(|e| panic!("{ring}: {e}"));
        assert_eq!(rows.len(), 1, "{ring}: {rows:?}");
        assert_eq!((rows[0].metric.as_str(), rows[0].count), ("loop", loops));
        assert!(
            rows[0].p50_us > 0.0 && rows[0].p50_us <= rows[0].max_us,
            "{rows:?}"
        );
        assert!(stdout.contains(ring), "{ring} not printed:\n{stdout}");
    }
    let pinned_set = pinned("set", "lockstep-block-futex-cpu");
    let pinned_in_flight = pinned("set", "lockstep-x8-block-futex-cpu");
    for wait in [
        "block-event",
        "block-futex",
        &pinned_set["lockstep-".len()..],
        "yield",
        "adaptive-event",
        "adaptive-futex",
        // Both runs at once.
        &pinned_in_flight["lockstep-".len()..],
        "x8-yield",
        "x8-adaptive-futex",
    ] {
        let set = out.path().join("set").join(format!("lockstep-{wait}"));
        let rows = read_latency_csv(&set.join("latency.csv")).unwrap();
        let metrics: Vec<&str> = rows.iter().map(|r| r.metric.as_str()).collect();
        assert_eq!(
            metrics,
            [
                "bridge->sensor",
                "sensor->learner",
                "learner->actuator",
                "actuator->bridge",
                "sense->act",
                "step"
            ],
            "{wait}"
        );
        let episodes = read_episodes(&set.join("episodes.csv"));
        let steps: u64 = episodes.iter().map(|e| e.steps as u64).sum();
        if wait.starts_with("x8") {
            // Run 1 went in lane 1, beside run 0: the set's second frame was its first.
            let first = episodes.iter().filter(|e| e.run == 1).map(|e| e.first_seq);
            assert_eq!(first.min(), Some(1), "{wait}: {episodes:?}");
        }
        // One sense->act loop per executed action, and the placements' frames besides.
        assert!(rows[4].count >= steps, "{wait}: {rows:?} for {steps} steps");
        let usage = phototaxis_runtime::measure::read_usage(&set);
        assert_eq!(
            usage.len(),
            5,
            "{wait}: one usage file per process: {usage:?}"
        );
        assert!(usage.iter().all(|u| u.peak_rss_kib > 0 && u.wall_s > 0.0));
    }
    let pinned_paced = pinned("set", "paced-block-futex-cpu");
    for name in [
        "realtime-1ms-adaptive",
        "realtime-1ms-yield",
        "realtime-10ms-adaptive",
        "paced-block-futex",
        &pinned_paced,
        "paced-block-event",
    ] {
        let rows = read_latency_csv(&out.path().join("set").join(name).join("latency.csv"))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let period = rows.iter().find(|r| r.metric == "period-deviation");
        assert!(period.is_some_and(|r| r.count > 0), "{name}: {rows:?}");
        assert!(rows.iter().all(|r| r.metric != "step"), "{name}: {rows:?}");
    }
    let targets = std::fs::read_to_string(out.path().join("targets.txt")).unwrap();
    assert_eq!(targets.lines().count(), 19, "{targets}");
    assert!(targets
        .lines()
        .all(|l| l.starts_with("[met] ") || l.starts_with("[missed] ")));
    // The lockstep sets' cost per step: positive and finite for every process.
    let usage = std::fs::read_to_string(out.path().join("usage.csv")).unwrap();
    let lockstep: Vec<&str> = usage
        .lines()
        .filter(|l| l.starts_with("lockstep-"))
        .collect();
    assert_eq!(lockstep.len(), 45, "{usage}");
    for line in lockstep {
        let per_step: f64 = line.rsplit(',').next().unwrap().parse().unwrap();
        assert!(per_step.is_finite() && per_step > 0.0, "{line}");
    }
    let throughput = std::fs::read_to_string(out.path().join("throughput.csv")).unwrap();
    assert_eq!(throughput.lines().count(), 14, "{throughput}");
    // One row per paced set, and one printed line with its idle frames and safe stops (the
    // rate is the bench's to judge: a debug build may end no episode within the window).
    let paced = throughput
        .lines()
        .filter(|l| l.starts_with("process-set-paced-0.125ms,block,"))
        .count();
    assert_eq!(paced, 3, "{throughput}");
    for set in ["block/futex paced", "block/futex@cpu", "block/event paced"] {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(set) && l.contains("paced "));
        assert!(
            line.is_some_and(|l| l.contains("idle frames") && l.contains("safe stops")),
            "{set}: {stdout}"
        );
    }
    // The rings' and sets' shared memory is gone (their names carry the bench's pid).
    let left: Vec<_> = ipc::leftover_files("px_bench")
        .into_iter()
        .filter(|p| p.to_string_lossy().contains("px_bench"))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn a_small_fleet_bench_writes_every_size_and_period_and_its_plot() {
    let _turn = turn();
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().to_string_lossy().into_owned();
    let stdout = phototaxis_ok(&[
        "bench",
        "--fleet",
        "--fleet-sizes",
        "1,2",
        "--fleet-s",
        "2",
        "--out",
        &dir,
    ]);
    let mut reader = csv::Reader::from_path(out.path().join("fleet.csv")).expect("fleet.csv");
    let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
    };
    let rows: Vec<csv::StringRecord> = reader.records().map(|r| r.unwrap()).collect();
    let sizes: Vec<(String, String)> = rows
        .iter()
        .map(|r| {
            (
                r[column("period_ms")].to_string(),
                r[column("robots")].to_string(),
            )
        })
        .collect();
    assert_eq!(
        sizes,
        [("20.0", "1"), ("20.0", "2"), ("450.0", "1"), ("450.0", "2")]
            .map(|(p, n)| (p.to_string(), n.to_string()))
    );
    for row in &rows {
        let number = |name: &str| -> f64 {
            row[column(name)]
                .parse()
                .unwrap_or_else(|e| panic!("{name} of {row:?}: {e}"))
        };
        assert!(number("frames") > 0.0, "no frame in the window: {row:?}");
        assert!(number("cpu_total_pct") > 0.0, "{row:?}");
        assert!(number("rss_per_robot_mib") > 1.0, "{row:?}");
        assert!(number("pss_per_robot_mib") > 0.5, "{row:?}");
        assert!(
            number("pss_per_robot_mib") <= number("rss_per_robot_mib"),
            "{row:?}"
        );
        assert!(number("loop_p50_us") > 0.0, "{row:?}");
        assert!(
            number("sense_act_p99_us") >= number("sense_act_p50_us"),
            "{row:?}"
        );
        assert!(number("startup_s") > 0.0, "{row:?}");
    }
    let png = std::fs::read(out.path().join("fleet.png")).expect("fleet.png");
    assert!(png.starts_with(b"\x89PNG"), "fleet.png is not a PNG");
    assert!(
        stdout.contains("at 450 ms every process stayed"),
        "{stdout}"
    );
    // Every robot of the bench is down, its files gone.
    let left: Vec<String> = phototaxis_runtime::registry::registered_robots()
        .unwrap()
        .into_iter()
        // The bench names its fleets' robots fb<its pid>-...
        .filter(|r| r.alive && r.robot.starts_with("fb"))
        .map(|r| r.robot)
        .collect();
    assert!(left.is_empty(), "robots left running: {left:?}");
    let leftovers = ipc::leftover_files("px_fb");
    assert!(leftovers.is_empty(), "files left: {leftovers:?}");
}

#[test]
fn a_small_python_bench_writes_both_learners_and_both_publishers_in_every_wait_mode() {
    let _turn = turn();
    let out = tempfile::tempdir().unwrap();
    // The repository's Python learner first on the PATH, as `pip install ./python` puts it.
    let python_bin = python_learner_exe().parent().unwrap().to_path_buf();
    let path = std::env::join_paths(
        std::iter::once(python_bin)
            .chain(std::env::split_paths(&std::env::var_os("PATH").unwrap())),
    )
    .unwrap();
    let run = std::process::Command::new(bin("phototaxis"))
        .args(["bench", "--python", "--runs", "1", "--out"])
        .arg(out.path())
        .env("PATH", path)
        .env(
            "PYTHONPATH",
            python_learner_exe().parent().unwrap().join(".."),
        )
        .output()
        .expect("run phototaxis bench");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let mut reader = csv::Reader::from_path(out.path().join("python.csv")).expect("python.csv");
    let rows: Vec<(String, String, f64)> = reader
        .records()
        .map(|r| {
            let r = r.unwrap();
            (r[0].to_string(), r[1].to_string(), r[2].parse().unwrap())
        })
        .collect();
    let kinds = |what: &str| -> Vec<String> {
        rows.iter()
            .filter(|r| r.0.starts_with(what))
            .map(|r| format!("{} {}", r.0, r.1))
            .collect()
    };
    assert_eq!(
        kinds("decide+update"),
        ["decide+update rust", "decide+update python"]
    );
    assert_eq!(kinds("lockstep").len(), 6, "{rows:?}");
    let trips = kinds("round trip");
    assert_eq!(trips.len(), 10, "{rows:?}");
    for mode in [
        "block/event",
        "block/futex",
        "adaptive/event",
        "adaptive/futex",
        "yield/futex",
    ] {
        for client in ["counted", "stock"] {
            assert!(
                trips.contains(&format!("round trip {mode} {client}")),
                "{mode} {client}: {trips:?}"
            );
        }
    }
    assert!(rows.iter().all(|r| r.2 > 0.0), "{rows:?}");
    assert!(stdout.contains("median steps/s: rust"), "{stdout}");
    // Its sets' and its learner-services' files are gone (their names carry the bench's pid).
    let left = ipc::leftover_files("px_bench");
    assert!(left.is_empty(), "left behind: {left:?}");
}
