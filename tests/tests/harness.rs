//! The harness itself: whatever a test starts dies with the test process, however that ends
//! (a panic on a thread that never unwinds, an abort), as the set's processes die with their
//! launcher.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use phototaxis_system_tests::*;

const BOUND: Duration = Duration::from_secs(30);
/// Set in the copy of this test binary that starts children and then aborts.
const DYING_TEST: &str = "PHOTOTAXIS_HARNESS_DYING_TEST";
const TEST_NAME: &str = "children_started_through_the_harness_die_with_the_test_process";
/// Starts the lines the dying copy prints, `<CHILD_LINE><what> <pid>` (anywhere in a line:
/// the test runner's own output shares it).
const CHILD_LINE: &str = "harness-child: ";

#[test]
fn children_started_through_the_harness_die_with_the_test_process() {
    if let Some(robot) = std::env::var_os(DYING_TEST) {
        be_a_test_that_dies(&robot.to_string_lossy());
    }
    let robot = unique_robot("orphans");
    let mut dying = Command::new(std::env::current_exe().expect("this test binary"))
        .args(["--exact", TEST_NAME, "--nocapture", "--test-threads", "1"])
        .env(DYING_TEST, &robot)
        .stdout(Stdio::piped())
        .spawn_tied()
        .expect("start the dying test");
    let stdout = dying.stdout.take().expect("piped stdout");
    let children: Vec<(String, u32)> = BufReader::new(stdout)
        .lines()
        .map_while(Result::ok)
        .filter_map(|line| {
            let (_, report) = line.split_once(CHILD_LINE)?;
            let (what, pid) = report.rsplit_once(' ')?;
            Some((what.to_owned(), pid.parse().ok()?))
        })
        .collect();
    let status = dying.wait().expect("wait for the dying test");
    let survivors: Vec<&(String, u32)> = children
        .iter()
        .filter(|(_, pid)| !wait_until(BOUND, || !is_alive(*pid)))
        .collect();
    // What outlived it is ended before anything is asserted, so this test leaves nothing.
    for (_, pid) in &survivors {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(*pid as i32),
            nix::sys::signal::Signal::SIGKILL,
        );
    }
    let left =
        phototaxis_runtime::ipc::leftover_files(&phototaxis_types::names::default_prefix(&robot));
    phototaxis_runtime::ipc::remove_leftover_files(&phototaxis_types::names::default_prefix(
        &robot,
    ));
    assert!(
        status.code().is_none(),
        "the dying test was to abort, it ended with {status}"
    );
    let names: Vec<&str> = children.iter().map(|(what, _)| what.as_str()).collect();
    assert!(
        names.contains(&"ev3-agent") && names.contains(&"launcher") && names.len() == 7,
        "the dying test did not report its agent, launcher and the set's five: {children:?}"
    );
    assert!(
        survivors.is_empty(),
        "children outlived the test process that started them by {BOUND:?} (killed now): \
         {survivors:?}"
    );
    assert!(
        left.is_empty(),
        "the set's files were left behind: {left:?}"
    );
}

/// Starts a fake robot's agent and a set from a thread that ends at once, checks they
/// outlive that thread, reports their pids and aborts: no destructor runs.
fn be_a_test_that_dies(robot: &str) -> ! {
    let owned = robot.to_owned();
    let (fake, set) = std::thread::spawn(move || {
        let fake = FakeRobot::start();
        let set = LauncherGuard::realtime_with(&owned, 20, &fake.run_args());
        set.wait_up(BOUND);
        (fake, set)
    })
    .join()
    .expect("start the children");
    let mut children = vec![
        (
            "ev3-agent".to_owned(),
            fake.agent_pid().expect("the agent runs"),
        ),
        ("launcher".to_owned(), set.pid()),
    ];
    children.extend(
        children_of(set.pid())
            .into_iter()
            .map(|pid| (exe_name(pid).unwrap_or_default(), pid)),
    );
    // Not killed with the thread that started them: they serve the test until it ends.
    std::thread::sleep(Duration::from_millis(300));
    for (what, pid) in &children {
        assert!(is_alive(*pid), "{what} (pid {pid}) ended with its thread");
    }
    for (what, pid) in &children {
        println!("\n{CHILD_LINE}{what} {pid}");
    }
    std::process::abort()
}
