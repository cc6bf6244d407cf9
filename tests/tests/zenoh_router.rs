//! A fleet through a Zenoh router (`phototaxis fleet router` with the access-control policy
//! of `fleet init`): a robot's gateway may publish only under its own prefix, and a link
//! between a robot and the router cut for 5 s (a TCP proxy the test owns) shows the robot
//! stale, then live again, while nothing on the robot stopped.

use std::net::TcpStream;
use std::time::{Duration, Instant};

use phototaxis_runtime::motor_log::{self, MotorEvent};
use phototaxis_system_tests::*;
use phototaxis_types::payloads::actuator_to_bridge::{MOTOR_NO_ACTION, MOTOR_SAFE_STOP};

const BOUND: Duration = Duration::from_secs(30);
const CUT: Duration = Duration::from_secs(5);
/// Long enough that a loaded CI host keeps the set's own deadlines, so a stop in the motor
/// log is one the cut caused.
const PERIOD_MS: u64 = 50;

#[test]
fn through_a_router_a_robot_publishes_only_its_own_and_outlives_a_cut_link() {
    let (good, rogue) = (unique_robot("zra"), unique_robot("zrb"));
    let dir = tempfile::tempdir().expect("temp dir");
    let fleet = dir.path().join("fleet");
    let file = |name: &str| fleet.join(name).display().to_string();
    phototaxis_ok(&[
        "fleet",
        "init",
        &file(""),
        "--robot",
        &good,
        "--robot",
        &rogue,
    ]);
    let router_port = free_port();
    let router_endpoint = format!("tls/127.0.0.1:{router_port}");
    let mut router = std::process::Command::new(bin("phototaxis"))
        .args([
            "fleet",
            "router",
            "--config",
            &file("router.json5"),
            "--listen",
        ])
        .arg(&router_endpoint)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn_tied()
        .expect("start the router");
    assert!(
        wait_until(BOUND, || TcpStream::connect(("127.0.0.1", router_port))
            .is_ok()),
        "the router did not listen"
    );
    let proxy = CutProxy::to(None, ("127.0.0.1".into(), router_port));
    let through_proxy = format!("tls/127.0.0.1:{}", proxy.port);
    let start = |robot: &str, endpoint: &str, identity: &str| {
        LauncherGuard::run(
            robot,
            &[
                "--clock",
                "realtime",
                "--period-ms",
                &PERIOD_MS.to_string(),
                "--episodes",
                "1000",
                "--zenoh-connect",
                endpoint,
                "--zenoh-config",
                &file(identity),
            ],
        )
    };
    let good_set = start(&good, &through_proxy, &format!("{good}.json5"));
    // A gateway with another robot's certificate, publishing under its own robot's name.
    let rogue_set = start(&rogue, &router_endpoint, &format!("{good}.json5"));
    good_set.wait_up(BOUND);
    rogue_set.wait_up(BOUND);
    let viewer = file("viewer.json5");
    let list = || -> String {
        let output = std::process::Command::new(bin("phototaxis"))
            .args([
                "list",
                "--zenoh",
                &router_endpoint,
                "--zenoh-config",
                &viewer,
            ])
            .output_tied()
            .expect("list");
        String::from_utf8_lossy(&output.stdout).into_owned()
            + &String::from_utf8_lossy(&output.stderr)
    };
    let mut seen = String::new();
    let listed = wait_until(BOUND, || {
        seen = list();
        seen.contains(&format!("{good}: running"))
    });
    assert!(listed, "{good} never listed through the router: {seen}");
    // The rogue gateway has been up as long; what it published under its name was refused.
    let rogue_prefix = phototaxis_types::names::default_prefix(&rogue);
    assert!(
        wait_until(BOUND, || phototaxis_runtime::ipc::alive_node_names(
            &rogue_prefix
        )
        .is_ok_and(|n| n.iter().any(|n| n.contains("/gateway-")))),
        "the rogue robot's gateway did not come up"
    );
    for _ in 0..3 {
        seen = list();
        assert!(
            !seen.contains(&rogue),
            "a gateway published under another robot's prefix: {seen}"
        );
    }

    // The link cut: stale while it is, running again once it is back; the robot drove on.
    let cut_ns = monotonic_ns();
    proxy.cut();
    let cut_at = Instant::now();
    let stale = wait_until(CUT, || {
        seen = list();
        seen.contains(&format!("{good}: stale"))
    });
    assert!(stale, "{good} still looked live with its link cut: {seen}");
    eprintln!("with the link cut: {seen}");
    std::thread::sleep(CUT.saturating_sub(cut_at.elapsed()));
    proxy.restore();
    let back_at = Instant::now();
    let back = wait_until(BOUND, || {
        seen = list();
        seen.contains(&format!("{good}: running"))
    });
    assert!(
        back,
        "{good} not live again after the link came back: {seen}"
    );
    eprintln!(
        "live again {:?} after the link came back",
        back_at.elapsed()
    );
    let restored_ns = monotonic_ns();
    let out = good_set.out.path().to_path_buf();
    drop(rogue_set);
    let good_set = good_set.interrupt(BOUND);
    let log = motor_log::read(&out).expect("motor log");
    let stops: Vec<_> = log
        .iter()
        .filter(|e| e.event == MotorEvent::Stop && (cut_ns..restored_ns).contains(&e.time_ns))
        .filter(|e| e.flags & (MOTOR_SAFE_STOP | MOTOR_NO_ACTION) != 0)
        .collect();
    assert!(
        stops.is_empty(),
        "the robot stopped while its link was cut: {stops:?}"
    );
    let drives = log
        .iter()
        .filter(|e| e.event == MotorEvent::Drive && (cut_ns..restored_ns).contains(&e.time_ns))
        .count();
    let expected = (restored_ns - cut_ns) / (PERIOD_MS * 1_000_000);
    assert!(
        drives as u64 >= expected / 2,
        "{drives} drives while the link was cut, {expected} periods"
    );
    drop(good_set);
    let _ = router.kill();
    let _ = router.wait();
    assert_no_leftovers(&good);
    assert_no_leftovers(&rogue);
}
