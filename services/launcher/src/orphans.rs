//! Processes of a robot's set that outlived their launcher. A dying launcher's children get
//! SIGTERM (`PR_SET_PDEATHSIG`); one that ignores it lives on, holding the robot's name, and
//! would make every later run of the robot refuse to start. The next launcher ends it.

use std::time::Duration;

use anyhow::{bail, Result};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_runtime::ipc::{self as px_ipc, RobotNode};
use phototaxis_runtime::liveness::is_alive;
use phototaxis_types::Role;

/// How long an orphan has to end on SIGTERM before it is killed.
const GRACE: Duration = Duration::from_secs(2);

/// Refuses a robot that is running (its launcher is alive); ends the processes a crashed
/// run of it left alive, naming each.
pub(crate) fn end_orphans(robot: &str, prefix: &str) -> Result<()> {
    let alive: Vec<RobotNode> = px_ipc::robot_nodes(robot, prefix)?
        .into_iter()
        .filter(|n| n.alive)
        .collect();
    let orphan = |n: &RobotNode| n.role.is_some_and(|r| r != Role::Launcher);
    if alive.is_empty() {
        return Ok(());
    }
    if !alive.iter().all(orphan) {
        let list: Vec<String> = alive
            .iter()
            .map(|n| format!("{} (pid {})", n.name, n.pid))
            .collect();
        bail!("robot {robot:?} is already running: {}", list.join(", "));
    }
    let ended = |pid: u32| !is_alive(pid);
    for n in &alive {
        let role = n.role.map_or("process", Role::as_str);
        tracing::warn!(
            "{role} (pid {}) outlived the launcher of a run of {robot:?}: ending it",
            n.pid
        );
        let _ = kill(Pid::from_raw(n.pid as i32), Signal::SIGTERM);
    }
    if !wait_for(GRACE, || alive.iter().all(|n| ended(n.pid))) {
        for n in alive.iter().filter(|n| !ended(n.pid)) {
            let role = n.role.map_or("process", Role::as_str);
            tracing::warn!("{role} (pid {}) ignored SIGTERM: killing it", n.pid);
            let _ = kill(Pid::from_raw(n.pid as i32), Signal::SIGKILL);
        }
    }
    if !wait_for(GRACE, || alive.iter().all(|n| ended(n.pid))) {
        let left: Vec<String> = alive
            .iter()
            .filter(|n| !ended(n.pid))
            .map(|n| format!("{} (pid {})", n.name, n.pid))
            .collect();
        bail!(
            "robot {robot:?}: cannot end what a crashed run left: {}",
            left.join(", ")
        );
    }
    Ok(())
}

fn wait_for(bound: Duration, mut done: impl FnMut() -> bool) -> bool {
    let deadline = std::time::Instant::now() + bound;
    while !done() {
        if std::time::Instant::now() > deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    true
}
