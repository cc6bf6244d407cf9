//! `phototaxis kill`: SIGKILL one process of a running set, to watch the launcher bring it
//! back.

use clap::Args;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_runtime::ipc::robot_nodes;
use phototaxis_tools::inspect::state_name;
use phototaxis_types::Role;

use crate::args::RobotArgs;
use crate::error::Failure;

#[derive(Debug, Args)]
pub struct KillArgs {
    #[command(flatten)]
    pub robot: RobotArgs,
    /// bridge, sensor, learner, actuator or watchdog.
    pub service: Role,
}

pub fn execute(args: KillArgs) -> Result<(), Failure> {
    let KillArgs {
        robot: args,
        service: role,
    } = args;
    if role == Role::Launcher {
        return Err(Failure::runtime(
            "the launcher is not a process of the set; kill it by its pid",
        ));
    }
    let status = args.status().map_err(Failure::runtime)?;
    let index = Role::SERVICE_SET
        .iter()
        .position(|r| *r == role)
        .expect("a role of the set");
    let process = status.processes[index];
    if process.pid == 0 {
        return Err(Failure::runtime(format!(
            "{role} of {:?} is not running ({})",
            args.robot,
            state_name(process.state)
        )));
    }
    // The status may be a few ms old: only kill the pid iceoryx2 shows as that role's node.
    let prefix = args.prefix().unwrap_or_default();
    let confirmed = robot_nodes(&args.robot, &prefix)
        .map(|nodes| {
            nodes
                .iter()
                .any(|n| n.alive && n.role == Some(role) && n.pid == process.pid)
        })
        .unwrap_or(false);
    if !confirmed {
        return Err(Failure::runtime(format!(
            "{role} of {:?} is changing (pid {} is not its node); try again",
            args.robot, process.pid
        )));
    }
    kill(Pid::from_raw(process.pid as i32), Signal::SIGKILL)
        .map_err(|e| Failure::runtime(format!("cannot kill {role} (pid {}): {e}", process.pid)))?;
    println!(
        "killed {role} (pid {}) of robot {}",
        process.pid, args.robot
    );
    Ok(())
}
