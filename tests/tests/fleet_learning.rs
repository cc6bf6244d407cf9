//! Fleet learning (`[learner.share]`) through the process sets: a fleet of four that shares
//! its weights converges faster than four robots alone, over 30 seeds per robot; a robot
//! whose peer falls silent (its set frozen) goes on learning alone; two robots on two
//! "hosts" share through their Zenoh gateways, and learn on when one gateway is killed; a
//! robot that joins a running fleet starts from its weights; and the fleet experiment's CSV
//! is the same file for the same seed.

use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use phototaxis_runtime::ipc;
use phototaxis_system_tests::*;

const BOUND: Duration = Duration::from_secs(240);

/// Runs per robot of the convergence test (each robot's run k has its own seed).
const SEEDS: u32 = 30;
/// Sharing must take at most this fraction of the steps alone over episodes 1-5.
const FASTER: f64 = 0.9;

/// Mean steps per episode of one fleet from fleet.csv.
fn mean_steps(csv: &str, case: &str, robots: &str, sharing: &str, who: &str) -> Vec<f64> {
    csv.lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|r| r[0] == case && r[1] == robots && r[2] == sharing && r[3] == who)
        .map(|r| r[6].parse().expect("mean_steps"))
        .collect()
}

fn experiment(out: &std::path::Path, args: &[&str]) -> (String, String) {
    let dir = out.to_string_lossy().into_owned();
    let mut line = vec!["experiment", "fleet", "--out", &dir];
    line.extend(args);
    let stdout = phototaxis_ok(&line);
    let csv = std::fs::read_to_string(out.join("fleet.csv")).expect("fleet.csv");
    (stdout, csv)
}

#[test]
fn a_fleet_of_four_sharing_converges_faster_than_four_alone() {
    let out = tempfile::tempdir().unwrap();
    let seeds = SEEDS.to_string();
    let (stdout, csv) = experiment(
        out.path(),
        &[
            "--sizes",
            "4",
            "--runs",
            &seeds,
            "--seed",
            "300",
            "--healthy-only",
        ],
    );
    let alone = mean_steps(&csv, "healthy", "4", "off", "all");
    let shared = mean_steps(&csv, "healthy", "4", "on", "all");
    assert_eq!((alone.len(), shared.len()), (10, 10), "{csv}");
    let runs: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(5).unwrap())
        .collect();
    assert!(
        runs.iter().all(|r| *r == (4 * SEEDS).to_string()),
        "every episode over 4 x {SEEDS} runs: {runs:?}"
    );
    let early = |s: &[f64]| s[..5].iter().sum::<f64>();
    assert!(
        early(&shared) <= FASTER * early(&alone),
        "sharing: {:.1} steps over episodes 1-5, alone {:.1}: not at most {FASTER} x\n\
         sharing {shared:.1?}\nalone {alone:.1?}\n{stdout}",
        early(&shared),
        early(&alone)
    );
}

#[test]
fn the_fleet_experiments_csv_is_the_same_file_for_the_same_seed() {
    let args = [
        "--sizes",
        "1,2",
        "--runs",
        "3",
        "--episodes",
        "5",
        "--seed",
        "7",
    ];
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (_, first) = experiment(a.path(), &args);
    let (_, second) = experiment(b.path(), &args);
    assert!(
        first.contains("one-faulty,2,on,faulty,") && first.contains("healthy,2,on,all,"),
        "{first}"
    );
    assert_eq!(first, second, "two runs of seed 7 differ");
    for name in ["fleet-steps.png", "fleet-fault.png", "verdict.txt"] {
        assert!(a.path().join(name).is_file(), "{name} missing");
    }
}

/// A robot config of a two-robot fleet `fleet` (lockstep, one long run).
fn fleet_member(dir: &std::path::Path, fleet: &str, index: u32) -> std::path::PathBuf {
    let path = dir.join(format!("robot{index}.toml"));
    let text = format!(
        "[run]\nepisodes = 40\nseed = {}\n\
         [learner.share]\nfleet = {fleet:?}\nindex = {index}\nrobots = 2\nwait_ms = 300\n",
        10 + index
    );
    std::fs::write(&path, text).expect("write the config");
    path
}

/// Every process of a set: its launcher and the launcher's children.
fn set_processes(set: &LauncherGuard) -> Vec<u32> {
    let mut pids = vec![set.pid()];
    pids.extend(children_of(set.pid()));
    pids
}

fn signal_all(pids: &[u32], signal: Signal) {
    for pid in pids {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(*pid as i32), signal);
    }
}

#[test]
fn a_robot_whose_peer_vanishes_learns_on_alone() {
    let configs = tempfile::tempdir().unwrap();
    let fleet = unique_robot("fleet");
    let (a_name, b_name) = (unique_robot("fla"), unique_robot("flb"));
    let (a_config, b_config) = (
        fleet_member(configs.path(), &fleet, 0),
        fleet_member(configs.path(), &fleet, 1),
    );
    let mut a = LauncherGuard::run(&a_name, &["--config", a_config.to_str().unwrap()]);
    let b = LauncherGuard::run(&b_name, &["--config", b_config.to_str().unwrap()]);
    // Both learn together for a few episodes; then robot 1's set stops dead (SIGSTOP: no
    // farewell, no crash anyone could report): it is silent, as behind a cut link.
    let together = wait_until(BOUND, || {
        std::fs::read_to_string(a.episodes_csv()).is_ok_and(|t| t.lines().count() > 4)
    });
    assert!(
        together,
        "robot 0 did not finish 4 episodes within {BOUND:?}"
    );
    let b_episodes = std::fs::read_to_string(b.episodes_csv()).unwrap_or_default();
    assert!(
        b_episodes.lines().count() > 2,
        "robot 1 did not learn beside robot 0: {b_episodes}"
    );
    let frozen = set_processes(&b);
    signal_all(&frozen, Signal::SIGSTOP);
    let since = Instant::now();
    let (status, stdout, stderr) = a.wait(BOUND);
    let alone_for = since.elapsed();
    signal_all(&frozen, Signal::SIGKILL);
    drop(b);
    assert!(status.success(), "robot 0: {status}\n{stdout}\n{stderr}");
    let rows = read_episodes(&a.episodes_csv());
    assert_eq!(
        rows.len(),
        40,
        "robot 0 finished {} of 40 episodes",
        rows.len()
    );
    let silent = stderr.matches("fleet peer silent").count();
    assert_eq!(
        silent, 1,
        "robot 0 should have waited for its silent peer once, then gone on alone:\n{stderr}"
    );
    // It went on learning: its last ten episodes are shorter than its first three.
    let mean = |rows: &[EpisodeRow]| {
        rows.iter().map(|r| f64::from(r.steps)).sum::<f64>() / rows.len() as f64
    };
    let (first, last) = (mean(&rows[..3]), mean(&rows[30..]));
    assert!(
        last < first,
        "robot 0 did not go on learning: episodes 1-3 {first:.1} steps, 31-40 {last:.1}"
    );
    assert!(
        alone_for < BOUND / 2,
        "robot 0 took {alone_for:?} alone: it kept waiting for its peer"
    );
    // The dead peer's node is cleaned up by whoever comes next; then nothing is left.
    let fleet_prefix = format!("pxf_{fleet}_");
    ipc::clean_up_after_dead(&fleet_prefix);
    let left = ipc::leftover_files(&fleet_prefix);
    ipc::remove_leftover_files(&fleet_prefix);
    assert!(left.is_empty(), "the fleet's files were left: {left:?}");
    assert_no_leftovers(&a_name);
}

/// The rounds of robot `index` that reached the fleet stream of prefix `prefix` from
/// another host (relayed by a gateway), counted until `until` holds or `bound` passes.
fn count_relayed(
    fleet: &str,
    prefix: &str,
    index: u32,
    bound: Duration,
    mut until: impl FnMut(u64) -> bool,
) -> u64 {
    use phototaxis_types::payloads::learner_to_fleet::FLEET_RELAYED;
    use phototaxis_types::payloads::FleetWeights;
    let tool = ipc::RobotIpc::open_tool(fleet, prefix, "fleet-test").expect("a tool node");
    let inbox = tool.inbox::<FleetWeights>().expect("the fleet's stream");
    let mut seen = 0;
    wait_until(bound, || {
        let _ = inbox.drain(|m| {
            seen += u64::from(m.index == index && m.flags & FLEET_RELAYED != 0);
        });
        until(seen)
    });
    seen
}

#[test]
fn robots_on_two_hosts_share_through_their_gateways_and_learn_on_when_one_is_cut() {
    let configs = tempfile::tempdir().unwrap();
    let fleet = unique_robot("zfl");
    let port = free_port();
    let (a_name, b_name) = (unique_robot("zfa"), unique_robot("zfb"));
    // Two "hosts": each robot has its own fleet stream (its own prefix); only the gateways,
    // on loopback Zenoh, join them.
    let member = |index: u32, zenoh: String| {
        let path = configs.path().join(format!("robot{index}.toml"));
        let text = format!(
            "[run]\nepisodes = 40\nseed = {}\n\
             [learner.share]\nfleet = {fleet:?}\nindex = {index}\nrobots = 2\nwait_ms = 2000\n\
             prefix = \"pxf_{fleet}_h{index}_\"\nmembers = [{a_name:?}, {b_name:?}]\n\
             [zenoh]\ninsecure = true\n{zenoh}\n",
            20 + index
        );
        std::fs::write(&path, text).expect("write the config");
        path
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let a_config = member(0, format!("listen = [{endpoint:?}]"));
    let b_config = member(1, format!("connect = [{endpoint:?}]"));
    let mut a = LauncherGuard::run(&a_name, &["--config", a_config.to_str().unwrap()]);
    let mut b = LauncherGuard::run(&b_name, &["--config", b_config.to_str().unwrap()]);
    let prefix_a = format!("pxf_{fleet}_h0_");
    let before = count_relayed(&fleet, &prefix_a, 1, BOUND, |n| n >= 5);
    assert!(
        before >= 5,
        "robot 1's rounds did not reach robot 0's host through the gateways: {before} seen"
    );
    // Cut the link: robot 1's gateway dies (its launcher may start another).
    let gateway = children_of(b.pid())
        .into_iter()
        .find(|pid| exe_name(*pid).is_some_and(|n| n == "zenoh-gateway"))
        .expect("robot 1's zenoh-gateway");
    let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(gateway as i32), Signal::SIGKILL);
    let (status, stdout, stderr) = a.wait(BOUND);
    assert!(status.success(), "robot 0: {status}\n{stdout}\n{stderr}");
    let rows = read_episodes(&a.episodes_csv());
    assert_eq!(
        rows.len(),
        40,
        "robot 0 finished {} of 40 episodes",
        rows.len()
    );
    let (b_status, b_stdout, b_stderr) = b.wait(BOUND);
    assert!(
        b_status.success(),
        "robot 1: {b_status}\n{b_stdout}\n{b_stderr}"
    );
    assert_eq!(
        read_episodes(&b.episodes_csv()).len(),
        40,
        "robot 1's episodes"
    );
    // A round sent while the gateway was down is lost: whoever waited for it went on
    // without it, after a wait (silent) or at the peer's next round (out of step); which
    // of the two depends on when the launcher's new gateway came up.
    let noticed =
        |log: &str| log.contains("fleet peer silent") || log.contains("fleet peer out of step");
    assert!(
        noticed(&stderr) || noticed(&b_stderr),
        "neither robot went on without its peer's lost round:\n{stderr}\n{b_stderr}"
    );
    for prefix in [prefix_a, format!("pxf_{fleet}_h1_")] {
        let left = ipc::leftover_files(&prefix);
        ipc::remove_leftover_files(&prefix);
        assert!(left.is_empty(), "the fleet's files were left: {left:?}");
    }
}

/// Every weight of the attacker's rounds (`fleet_rounds.py`): finite and within any bound a
/// learner puts on a round's weights, so only the binding to its key can refuse it.
const FORGED_WEIGHT: f64 = 500.0;

/// What reached one host's fleet stream from other hosts while it was watched.
#[derive(Debug, Default)]
struct Relayed {
    /// Rounds brought by a gateway, per robot index.
    by_index: [u64; 2],
    /// Rounds carrying the forged weight (500) in any field: none may get in.
    forged: u64,
}

/// Watches the fleet stream of prefix `prefix` in a thread until `stop` is set.
fn watch_fleet(
    fleet: &str,
    prefix: &str,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<Relayed> {
    use phototaxis_types::payloads::learner_to_fleet::FLEET_RELAYED;
    use phototaxis_types::payloads::FleetWeights;
    let (fleet, prefix) = (fleet.to_owned(), prefix.to_owned());
    std::thread::spawn(move || {
        let tool = ipc::RobotIpc::open_tool(&fleet, &prefix, "fleet-test").expect("a tool node");
        let inbox = tool.inbox::<FleetWeights>().expect("the fleet's stream");
        let mut seen = Relayed::default();
        loop {
            let done = stop.load(std::sync::atomic::Ordering::Relaxed);
            let _ = inbox.drain(|m| {
                if m.flags & FLEET_RELAYED != 0 {
                    if let Some(n) = seen.by_index.get_mut(m.index as usize) {
                        *n += 1;
                    }
                }
                seen.forged += u64::from(m.weights.contains(&FORGED_WEIGHT));
            });
            if done {
                return seen;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    })
}

/// The number after `key=` on the log line that says `what`.
fn logged(log: &str, what: &str, key: &str) -> u64 {
    log.lines()
        .filter(|l| l.contains(what))
        .find_map(|l| {
            let at = l.find(&format!("{key}="))? + key.len() + 1;
            l[at..]
                .split(|c: char| !c.is_ascii_digit())
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no {what:?} line with {key}= in:\n{log}"))
}

#[test]
fn through_the_router_robots_learn_together_and_none_speaks_for_another() {
    use phototaxis_types::payloads::LearnerState;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let names = [
        unique_robot("rfa"),
        unique_robot("rfb"),
        unique_robot("rfc"),
    ];
    let [a_name, b_name, rogue] = &names;
    let dir = tempfile::tempdir().unwrap();
    let fleet_dir = dir.path().join("keys");
    let file = |name: &str| fleet_dir.join(name).display().to_string();
    let mut init = vec!["fleet", "init"];
    let root = file("");
    init.push(&root);
    for name in &names {
        init.extend(["--robot", name]);
    }
    phototaxis_ok(&init);
    let router_port = free_port();
    let endpoint = format!("tls/127.0.0.1:{router_port}");
    let _router = std::process::Command::new(bin("phototaxis"))
        .args([
            "fleet",
            "router",
            "--config",
            &file("router.json5"),
            "--listen",
        ])
        .arg(&endpoint)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn_tied()
        .map(ChildGuard)
        .expect("start the router");
    assert!(
        wait_until(Duration::from_secs(30), || std::net::TcpStream::connect((
            "127.0.0.1",
            router_port
        ))
        .is_ok()),
        "the router did not listen"
    );
    // Two "hosts": each robot its own fleet stream, its gateway connected only to the
    // router, with its own certificate and the policy `fleet init` wrote.
    let fleet = unique_robot("rfl");
    let member = |index: usize| {
        let path = dir.path().join(format!("robot{index}.toml"));
        let text = format!(
            "[run]\nepisodes = 25\nseed = {}\n\
             [learner.share]\nfleet = {fleet:?}\nindex = {index}\nrobots = 2\nwait_ms = 2000\n\
             prefix = \"pxf_{fleet}_h{index}_\"\nmembers = [{a_name:?}, {b_name:?}]\n\
             [zenoh]\nconnect = [{endpoint:?}]\nconfig_file = {:?}\n",
            40 + index,
            file(&format!("{}.json5", names[index]))
        );
        std::fs::write(&path, text).expect("write the config");
        path
    };
    let prefixes = [0, 1].map(|i| format!("pxf_{fleet}_h{i}_"));
    // The counts the learner and the gateway log at info when they end.
    let log = [(
        "PHOTOTAXIS_LOG",
        "warn,phototaxis_learner=info,phototaxis_gateway=info".into(),
    )];
    let mut sets = [0, 1].map(|i| {
        LauncherGuard::run_with_env(&names[i], &["--config", member(i).to_str().unwrap()], &log)
    });
    for set in &sets {
        set.wait_up(Duration::from_secs(30));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let watches = prefixes
        .clone()
        .map(|prefix| watch_fleet(&fleet, &prefix, stop.clone()));
    let states = [0, 1].map(|i| StreamRecorder::<LearnerState>::start(&names[i]));
    // The third robot's certificate: forged rounds (every weight 500) claiming each
    // victim's index, under the victim's key and under its own.
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fleet_rounds.py");
    let victims = format!("{a_name}:0,{b_name}:1");
    let mut attacker = std::process::Command::new("python3")
        .arg(&script)
        .args(["forge", &endpoint, &file(&format!("{rogue}.json5")), &fleet])
        .args([rogue.as_str(), &victims])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::inherit())
        .spawn_tied()
        .expect("start python3");
    let attack = gather_lines(attacker.stdout.take().expect("stdout"));
    let outputs = sets.each_mut().map(|set| set.wait(BOUND));
    let _ = attacker.kill();
    let _ = attacker.wait();
    stop.store(true, Ordering::Relaxed);
    let [at_a, at_b] = watches.map(|w| w.join().expect("watch"));
    let states = states.map(|s| s.finish());
    let attack = attack.lock().expect("lines").clone();

    for (i, (status, stdout, stderr)) in outputs.iter().enumerate() {
        assert!(status.success(), "robot {i}: {status}\n{stdout}\n{stderr}");
        let rows = read_episodes(&sets[i].episodes_csv());
        assert_eq!(rows.len(), 25, "robot {i} finished {} of 25", rows.len());
    }
    let (log_a, log_b) = (&outputs[0].2, &outputs[1].2);
    // The attack ran against both while they learned, and its path through the router
    // works: it got the robots' real rounds.
    let last = attack
        .iter()
        .rev()
        .find_map(|l| {
            let mut w = l.split(' ');
            match (w.next(), w.next(), w.next(), w.next()) {
                (Some("sent"), Some(s), Some("seen"), Some(n)) => {
                    Some((s.parse::<u64>().ok()?, n.parse::<u64>().ok()?))
                }
                _ => None,
            }
        })
        .unwrap_or_else(|| panic!("the attacker said nothing: {attack:?}"));
    assert!(last.0 >= 40 && last.1 >= 5, "attacker: {attack:?}");
    // Both shared: each host got the other's rounds through the router and merged them.
    assert!(
        at_a.by_index[1] >= 5 && at_b.by_index[0] >= 5,
        "rounds relayed to robot 0's host {at_a:?}, to robot 1's {at_b:?}\n{log_a}\n{log_b}"
    );
    eprintln!(
        "relayed: {} rounds of robot 1 to robot 0's host, {} of robot 0 to robot 1's; \
         attacker: {} forged rounds sent, {} real ones heard",
        at_a.by_index[1], at_b.by_index[0], last.0, last.1
    );
    for (i, log) in [log_a, log_b].into_iter().enumerate() {
        let merged = logged(log, "left the fleet", "merged");
        let refused = logged(log, "fleet relay ends", "refused");
        eprintln!("robot {i}: {merged} rounds merged, {refused} forged rounds refused");
        assert!(merged >= 5, "robot {i} merged {merged} rounds:\n{log}");
        // The forgeries under the rogue's own key reached each gateway (the router lets a
        // robot publish its rounds), which refused them, naming the forger.
        assert!(refused > 0, "robot {i}'s gateway refused nothing:\n{log}");
        assert!(
            log.contains("fleet round refused")
                && log.contains(&format!("robot {rogue:?} sent a round of index")),
            "robot {i}'s gateway did not name the forger:\n{log}"
        );
    }
    // Those under a victim's key never got through the router: a gateway would have taken
    // them as the victim's own, and they would be in its host's stream.
    assert_eq!(
        (at_a.forged, at_b.forged),
        (0, 0),
        "a forged round reached a host's fleet stream"
    );
    // The victims' weights were never moved by the forgeries (a single one merged would
    // put them near 250; a learner's stay within a few units).
    for (i, states) in states.iter().enumerate() {
        assert!(
            states.len() >= 5,
            "robot {i}: {} learner states",
            states.len()
        );
        let most = states
            .iter()
            .flat_map(|s| s.weights)
            .fold(0.0f64, |m, w| m.max(w.abs()));
        assert!(most < 100.0, "robot {i}'s weights reached {most}");
    }
    for prefix in prefixes {
        let left = ipc::leftover_files(&prefix);
        ipc::remove_leftover_files(&prefix);
        assert!(left.is_empty(), "the fleet's files were left: {left:?}");
    }
    for name in &names[..2] {
        assert_no_leftovers(name);
    }
}

/// A child killed when the test ends, however it ends.
struct ChildGuard(std::process::Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_robot_that_joins_a_running_fleet_starts_from_its_weights() {
    use phototaxis_experiment::inprocess;
    use phototaxis_types::config::RobotConfig;
    // Robot 1's seed: one whose first episode alone is long, so that starting from the
    // fleet's learned weights shows (the library path gives the same episodes as a set).
    let alone_first = |seed: u64| {
        let mut config = RobotConfig::default();
        config.run.seed = seed;
        config.run.episodes = 1;
        inprocess::run(&config).0[0].steps
    };
    let seed = (100..200)
        .find(|s| alone_first(*s) >= 150)
        .expect("a seed whose first episode takes 150 steps or more");
    let alone = alone_first(seed);
    let configs = tempfile::tempdir().unwrap();
    let fleet = unique_robot("jfl");
    // Robot 1 holds no round within its episode: what it knows at once is what it joined with.
    let member = |index: u32, seed: u64, episodes: u32, join: bool, every: u32| {
        let path = configs.path().join(format!("robot{index}.toml"));
        let text = format!(
            "[run]\nepisodes = {episodes}\nseed = {seed}\n\
             [learner.share]\nfleet = {fleet:?}\nindex = {index}\nrobots = 2\njoin = {join}\n\
             every_steps = {every}\n"
        );
        std::fs::write(&path, text).expect("write the config");
        path
    };
    let (a_name, b_name) = (unique_robot("jfa"), unique_robot("jfb"));
    let a_config = member(0, 1, 100_000, false, 10);
    let b_config = member(1, seed, 1, true, 100_000);
    let a = LauncherGuard::run(&a_name, &["--config", a_config.to_str().unwrap()]);
    let learned = wait_until(BOUND, || {
        std::fs::read_to_string(a.episodes_csv()).is_ok_and(|t| t.lines().count() > 10)
    });
    assert!(
        learned,
        "robot 0 did not finish 10 episodes within {BOUND:?}"
    );
    let mut b = LauncherGuard::run(&b_name, &["--config", b_config.to_str().unwrap()]);
    let (status, stdout, stderr) = b.wait(BOUND);
    assert!(status.success(), "robot 1: {status}\n{stdout}\n{stderr}");
    let joined = read_episodes(&b.episodes_csv())[0].steps;
    eprintln!("robot 1 (seed {seed}): first episode {joined} steps joined, {alone} alone");
    assert!(
        f64::from(joined) <= 0.6 * f64::from(alone),
        "robot 1 (seed {seed}) took {joined} steps in its first episode from the fleet's \
         weights, {alone} alone: not at most 0.6 x\n{stderr}"
    );
    drop(a);
    let fleet_prefix = format!("pxf_{fleet}_");
    ipc::clean_up_after_dead(&fleet_prefix);
    let left = ipc::leftover_files(&fleet_prefix);
    ipc::remove_leftover_files(&fleet_prefix);
    assert!(left.is_empty(), "the fleet's files were left: {left:?}");
}
