//! Nobody but the bridge holding the key drives the robot: an `ev3-agent` with a key (on a
//! fake brick) refuses a client without the key, one with a wrong key, and one that replays
//! what it captured of the real bridge's link, each with its `ERR` and a line in the agent's
//! log, and none of them moves a motor (the fake kernel logs every motor command). A second
//! bridge that connects while one drives is refused and the first drives on; after all of it
//! the agent serves the real bridge again.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ev3_agent::auth::{Key, Session};
use phototaxis_system_tests::*;

const BOUND: Duration = Duration::from_secs(60);

/// A TCP relay between the bridge and the agent that keeps every line the bridge sent.
struct Tap {
    address: String,
    sent: Arc<Mutex<String>>,
}

impl Tap {
    fn to(agent: &str) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind the tap");
        let address = listener.local_addr().expect("tap address").to_string();
        let sent: Arc<Mutex<String>> = Arc::default();
        let (agent, log) = (agent.to_string(), sent.clone());
        std::thread::spawn(move || {
            for bridge in listener.incoming().flatten() {
                let Ok(robot) = TcpStream::connect(&agent) else {
                    continue;
                };
                let pipes = [
                    (bridge.try_clone(), robot.try_clone(), Some(log.clone())),
                    (robot.try_clone(), bridge.try_clone(), None),
                ];
                for (from, to, log) in pipes {
                    let (Ok(mut from), Ok(mut to)) = (from, to) else {
                        continue;
                    };
                    std::thread::spawn(move || {
                        let mut buffer = [0u8; 4096];
                        while let Ok(n @ 1..) = from.read(&mut buffer) {
                            if let Some(log) = &log {
                                log.lock()
                                    .expect("tap log")
                                    .push_str(&String::from_utf8_lossy(&buffer[..n]));
                            }
                            if to.write_all(&buffer[..n]).is_err() {
                                break;
                            }
                        }
                        let _ = to.shutdown(Shutdown::Both);
                    });
                }
            }
        });
        Self { address, sent }
    }

    /// The first line the bridge sent that starts with `prefix`.
    fn line(&self, prefix: &str) -> String {
        let sent = self.sent.lock().expect("tap log");
        sent.lines()
            .find(|l| l.starts_with(prefix))
            .unwrap_or_else(|| panic!("the bridge sent no {prefix} line: {sent}"))
            .to_string()
    }
}

/// A client of the agent: the lines it read back, until the agent closed the link.
fn intrude(agent: &str, talk: impl FnOnce(&str) -> Vec<String>) -> Vec<String> {
    let stream = TcpStream::connect(agent).expect("connect to the agent");
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut reader = BufReader::new(stream.try_clone().expect("clone"));
    let mut first = String::new();
    reader.read_line(&mut first).expect("the agent greets");
    let mut writer = stream;
    for line in talk(first.trim_end()) {
        let _ = writeln!(writer, "{line}");
    }
    let mut heard = vec![first.trim_end().to_string()];
    for line in reader.lines() {
        match line {
            Ok(line) => heard.push(line),
            Err(_) => break,
        }
    }
    heard
}

fn drives(robot: &FakeRobot) -> usize {
    robot
        .brick
        .commands()
        .iter()
        .filter(|c| c.ends_with("run-timed"))
        .count()
}

#[test]
fn only_the_bridge_holding_the_key_drives_the_robot() {
    let robot = FakeRobot::authenticated(20);
    let tap = Tap::to(&robot.address);
    let name = unique_robot("hwauth");
    let mut args = robot.run_args();
    args.extend(["--episodes", "100000", "--link", &tap.address].map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let set = LauncherGuard::run(&name, &args);
    assert!(
        wait_until(BOUND, || drives(&robot) > 20),
        "the real bridge does not drive:\n{}",
        robot.agent_output()
    );

    // A second bridge while the first drives.
    let busy = intrude(&robot.address, |_| Vec::new());
    assert!(
        busy[0].starts_with("ERR 0 busy"),
        "a second bridge was let in: {busy:?}"
    );
    let before = drives(&robot);
    assert!(
        wait_until(BOUND, || drives(&robot) > before + 10),
        "the first bridge stopped driving after the second was refused"
    );
    let (auth, drive) = (tap.line("AUTH "), tap.line("DRIVE "));
    let left = |robot: &FakeRobot| robot.agent_output().matches("left; motors stopped").count();
    let had_left = left(&robot);
    drop(set.interrupt(BOUND));
    // The agent is free once the bridge has left.
    assert!(
        wait_until(BOUND, || left(&robot) > had_left),
        "the bridge did not leave:\n{}",
        robot.agent_output()
    );

    let moved = drives(&robot);
    let stranger = intrude(&robot.address, |_| {
        vec!["DRIVE 1 30.0000 30.0000 450".into()]
    });
    let wrong = intrude(&robot.address, |hello| {
        let (_, auth) = Session::bridge(&Key::from_bytes(&[9; 32]), hello).expect("a greeting");
        vec![auth, "DRIVE 1 30.0000 30.0000 450".into()]
    });
    let replayed_auth = intrude(&robot.address, |_| vec![auth.clone(), drive.clone()]);
    let replayed_drive = intrude(&robot.address, |_| vec![drive.clone()]);
    for (who, heard, why) in [
        ("without a key", &stranger, "no AUTH line"),
        ("with a wrong key", &wrong, "wrong key"),
        ("replaying the bridge's AUTH", &replayed_auth, "wrong key"),
        ("replaying a DRIVE line", &replayed_drive, "no AUTH line"),
    ] {
        assert!(
            heard[0].starts_with("HELLO phototaxis-link/1 "),
            "{who}: {heard:?}"
        );
        assert_eq!(
            heard.len(),
            2,
            "{who}: the link was not closed at once: {heard:?}"
        );
        assert!(
            heard[1].starts_with("ERR 0 auth") && heard[1].contains(why),
            "{who}: {heard:?}"
        );
    }
    assert_eq!(drives(&robot), moved, "an intruder moved a motor");
    let log = robot.agent_output();
    assert!(
        log.matches("refused:").count() >= 5,
        "the agent did not log each refusal:\n{log}"
    );
    assert!(
        !robot.brick.any_motor_running(),
        "a motor runs after the intruders"
    );

    // The real bridge drives again.
    let name = unique_robot("hwauth2");
    let mut args = robot.run_args();
    args.extend(["--episodes", "100000"].map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let set = LauncherGuard::run(&name, &args);
    assert!(
        wait_until(BOUND, || drives(&robot) > moved + 10),
        "the agent does not serve the real bridge after the intruders:\n{}",
        robot.agent_output()
    );
    drop(set.interrupt(BOUND));

    // What the MACs cost per step (a request and its answer, each sealed and checked),
    // against the paper's 450 ms step.
    let key = Key::from_bytes(&[7; 32]);
    let (agent, hello) = Session::agent(&key).expect("a nonce");
    let (mut bridge, auth) = Session::bridge(&key, &hello).expect("a greeting");
    let _ = agent.check_auth(&auth).expect("the key's proof");
    let mut agent = agent;
    let steps = 20_000;
    let started = Instant::now();
    for seq in 0..steps {
        let line = bridge.seal(&format!("DRIVE {seq} 10.0000 10.0000 450"));
        agent.open(&line).expect("verifies");
        let reply = agent.seal(&format!("DONE {seq}"));
        bridge.open(&reply).expect("verifies");
    }
    let per_step_us = started.elapsed().as_secs_f64() * 1e6 / steps as f64;
    eprintln!(
        "authentication per step: {per_step_us:.1} us ({:.4} % of the paper's 450 ms step; \
         debug build)",
        per_step_us / 4500.0
    );
}
