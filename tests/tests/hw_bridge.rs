//! The service set driving a robot through `hw-bridge` and a real `ev3-agent` process on a
//! fake EV3 brick (its kernel and operator in this test process): episodes with the
//! operator's placements and learning as on the simulated world, a cut link and a killed
//! agent, each leaving the motors stopped and reported, and the set going on once the link
//! is back.

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use nix::sys::signal::Signal;
use phototaxis_runtime::motor_log::{self, MotorEvent};
use phototaxis_system_tests::*;
use phototaxis_types::clock::monotonic_ns;

const BOUND: Duration = Duration::from_secs(60);

#[test]
fn the_set_learns_through_hw_bridge_over_an_authenticated_link_and_the_operator_places_the_robot() {
    let seeds = [1u64, 2, 3, 4, 5, 6];
    // Robot-paced: the robots run at once without disturbing each other's results.
    let runs: Vec<_> = seeds
        .iter()
        .map(|&seed| {
            std::thread::spawn(move || {
                // Over the authenticated link, as a brick on a network is driven.
                let robot = FakeRobot::authenticated(20);
                let name = unique_robot(&format!("hwlearn{seed}"));
                let mut args = robot.run_args();
                let seed_arg = seed.to_string();
                args.extend(["--episodes", "10", "--seed", &seed_arg].map(String::from));
                let args: Vec<&str> = args.iter().map(String::as_str).collect();
                let mut set = LauncherGuard::run(&name, &args);
                let (status, stdout, stderr) = set.wait(Duration::from_secs(240));
                assert!(status.success(), "seed {seed}: {stdout}\n{stderr}");
                assert_no_leftovers(&name);
                let episodes = read_episodes(&set.episodes_csv());
                (seed, episodes, robot.brick.placements())
            })
        })
        .collect();
    let (mut first, mut late) = (0.0, 0.0);
    for run in runs {
        let (seed, episodes, placements) = run.join().expect("a run");
        assert_eq!(episodes.len(), 10, "seed {seed}: {episodes:?}");
        // The operator placed the robot for episode 1, after every goal but the last, and
        // after every reset (a bumper against a wall or the lamp).
        let resets: u32 = episodes.iter().map(|e| e.resets).sum();
        assert_eq!(
            placements,
            10 + resets,
            "seed {seed}: {placements} placements for 10 episodes and {resets} resets"
        );
        first += episodes[0].steps as f64;
        // The median, so one episode that exploration sent astray does not decide.
        let mut last_three: Vec<u32> = episodes[7..10].iter().map(|e| e.steps).collect();
        last_three.sort_unstable();
        late += last_three[1] as f64;
        eprintln!(
            "seed {seed}: steps {:?}",
            episodes.iter().map(|e| e.steps).collect::<Vec<_>>()
        );
    }
    let n = seeds.len() as f64;
    let (first, late) = (first / n, late / n);
    eprintln!("episode 1 mean {first:.1} steps, median of episodes 8-10 mean {late:.1}");
    assert!(
        late < 0.7 * first,
        "episode 1 mean {first:.1} steps, median of episodes 8-10 mean {late:.1}"
    );
}

/// A TCP relay between the bridge and the agent that the test can cut.
struct Relay {
    address: String,
    open: Arc<Mutex<Vec<TcpStream>>>,
}

impl Relay {
    fn to(agent: &str) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind the relay");
        let address = listener.local_addr().expect("relay address").to_string();
        let open: Arc<Mutex<Vec<TcpStream>>> = Arc::default();
        let (agent, streams) = (agent.to_string(), open.clone());
        std::thread::spawn(move || {
            for bridge in listener.incoming().flatten() {
                let Ok(robot) = TcpStream::connect(&agent) else {
                    continue;
                };
                let mut kept = streams.lock().expect("relay streams");
                for (mut from, mut to) in [
                    (bridge.try_clone(), robot.try_clone()),
                    (robot.try_clone(), bridge.try_clone()),
                ]
                .into_iter()
                .filter_map(|(a, b)| Some((a.ok()?, b.ok()?)))
                {
                    std::thread::spawn(move || {
                        let mut buffer = [0u8; 4096];
                        while let Ok(n @ 1..) = from.read(&mut buffer) {
                            if to.write_all(&buffer[..n]).is_err() {
                                break;
                            }
                        }
                        let _ = to.shutdown(Shutdown::Both);
                    });
                }
                kept.extend([bridge, robot]);
            }
        });
        Self { address, open }
    }

    /// Cuts every connection through the relay, as a pulled cable or a lost Wi-Fi does.
    fn cut(&self) {
        for stream in self.open.lock().expect("relay streams").drain(..) {
            let _ = stream.shutdown(Shutdown::Both);
        }
    }
}

fn stops_after(commands: &[String], from: usize) -> usize {
    commands[from..]
        .iter()
        .filter(|c| c.ends_with(" stop"))
        .count()
}

#[test]
fn a_cut_link_and_a_killed_agent_stop_the_motors_are_reported_and_the_set_goes_on() {
    // Long drives (400 ms), so a link can be lost while the motors run.
    let mut robot = FakeRobot::with_action_ms(400);
    let relay = Relay::to(&robot.address);
    let name = unique_robot("hwlink");
    let mut args = robot.run_args();
    args.extend(["--link", &relay.address, "--episodes", "1000"].map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut set = LauncherGuard::run(&name, &args);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&name);
    let frames_after = |obs: &mut Observer, t: u64, n: usize| {
        obs.wait_for(BOUND, |o| {
            let mut seqs: Vec<u64> = o
                .frame_log
                .iter()
                .filter(|f| f.stamp_ns > t)
                .map(|f| f.seq)
                .collect();
            seqs.dedup();
            seqs.len() >= n
        })
    };
    assert!(frames_after(&mut obs, 0, 5), "no frames through the relay");

    // The link is cut mid-drive: the agent sees it end and stops the motors itself.
    assert!(
        wait_until(BOUND, || robot.brick.any_motor_running()),
        "the robot never drove"
    );
    let before = robot.brick.commands().len();
    let cut_ns = monotonic_ns();
    relay.cut();
    assert!(
        wait_until(BOUND, || stops_after(&robot.brick.commands(), before) >= 2),
        "the agent did not stop the motors when the link was cut: {:?}",
        &robot.brick.commands()[before..]
    );
    assert!(!robot.brick.any_motor_running());
    assert!(
        frames_after(&mut obs, cut_ns, 5),
        "the bridge did not reconnect: no new frames after the cut"
    );

    // The agent is killed mid-drive: nothing stops the motors but the kernel's run-timed.
    assert!(
        wait_until(BOUND, || robot.brick.any_motor_running()),
        "the robot did not drive again"
    );
    let before = robot.brick.commands().len();
    let kill_ns = monotonic_ns();
    robot.kill_agent();
    assert!(
        wait_until(Duration::from_secs(5), || !robot.brick.any_motor_running()),
        "the motors still run after the agent died"
    );
    assert_eq!(
        stops_after(&robot.brick.commands(), before),
        0,
        "a dead agent stopped nothing: run-timed did"
    );
    let during_outage = obs.frame_log.last().map(|f| f.seq);
    std::thread::sleep(Duration::from_millis(500));
    obs.poll();
    let new_seqs = obs
        .frame_log
        .iter()
        .filter(|f| f.stamp_ns > kill_ns + 100_000_000 && Some(f.seq) > during_outage)
        .count();
    assert_eq!(new_seqs, 0, "frames were made up while the robot was gone");
    let restart_ns = monotonic_ns();
    robot.start_agent();
    assert!(
        frames_after(&mut obs, restart_ns, 5),
        "the bridge did not reconnect to the restarted agent"
    );
    drop(obs);

    set.signal(Signal::SIGINT);
    let (status, stdout, stderr) = set.wait(BOUND);
    assert_eq!(status.code(), Some(130), "{stdout}\n{stderr}");
    assert_no_leftovers(&name);
    assert!(
        stderr.contains(&format!("robot link to {} lost", relay.address)),
        "the bridge did not report the lost link:\n{stderr}"
    );
    // The bridge recorded each outage as a stop, and drove nothing while the link was down.
    let log = motor_log::read(set.out.path()).expect("motor log");
    for (what, t) in [("cut", cut_ns), ("kill", kill_ns)] {
        assert!(
            log.iter()
                .any(|e| e.event == MotorEvent::Stop && e.time_ns > t),
            "no stop in the motor log after the {what}"
        );
    }
    assert!(
        log.iter().all(|e| !e.drove_on_expired_command()),
        "a command was driven past its deadline"
    );
}

#[test]
fn one_light_sensor_scans_by_the_papers_manoeuvre_through_the_set() {
    let robot = FakeRobot::with(20, false);
    let name = unique_robot("hwscan");
    let mut args = robot.run_args();
    args.extend(["--episodes", "2"].map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut set = LauncherGuard::run(&name, &args);
    let (status, stdout, stderr) = set.wait(Duration::from_secs(240));
    assert!(status.success(), "{stdout}\n{stderr}");
    let episodes = read_episodes(&set.episodes_csv());
    assert_eq!(episodes.len(), 2, "{episodes:?}");
    let steps: u32 = episodes.iter().map(|e| e.steps).sum();
    // Every frame came from a scan: three turns on each motor, besides the drives.
    let commands = robot.brick.commands();
    let timed = commands.iter().filter(|c| c.ends_with("run-timed")).count();
    assert!(
        timed >= 2 * 3 * steps as usize,
        "{timed} timed runs for {steps} steps: {:?}",
        &commands[..commands.len().min(20)]
    );
}

#[test]
fn an_unplugged_sensor_is_reported_by_the_bridge_and_the_set_goes_on_when_it_is_back() {
    let robot = FakeRobot::start();
    let name = unique_robot("hwunplug");
    let mut args = robot.run_args();
    args.extend(["--episodes", "1000"].map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut set = LauncherGuard::run(&name, &args);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&name);
    assert!(obs.wait_for(BOUND, |o| o.frame_log.len() >= 5), "no frames");
    robot.brick.unplug("in2");
    let unplugged_ns = monotonic_ns();
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        !robot.brick.any_motor_running(),
        "motors run without a sensor"
    );
    obs.poll();
    let last_seq = obs.frame_log.last().map(|f| f.seq);
    std::thread::sleep(Duration::from_millis(500));
    obs.poll();
    assert_eq!(
        obs.frame_log.last().map(|f| f.seq),
        last_seq,
        "frames went on without the forward light sensor"
    );
    robot.brick.replug("in2");
    let replugged_ns = monotonic_ns();
    assert!(
        obs.wait_for(BOUND, |o| o
            .frame_log
            .iter()
            .filter(|f| f.stamp_ns > replugged_ns)
            .count()
            >= 5),
        "no frames after the sensor was replugged"
    );
    drop(obs);
    set.signal(Signal::SIGINT);
    let (status, stdout, stderr) = set.wait(BOUND);
    assert_eq!(status.code(), Some(130), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("reports unplugged") && stderr.contains("in2"),
        "the bridge did not report the unplugged sensor:\n{stderr}"
    );
    let log = motor_log::read(set.out.path()).expect("motor log");
    assert!(
        log.iter()
            .any(|e| e.event == MotorEvent::Stop && e.time_ns > unplugged_ns),
        "no stop in the motor log after the unplug"
    );
}
