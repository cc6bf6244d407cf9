//! `phototaxis status`: the processes of a running set, as its launcher last published them.

use phototaxis_tools::inspect::{self, state_name};
use phototaxis_types::Role;

use crate::args::RobotArgs;
use crate::error::Failure;

pub fn execute(args: RobotArgs) -> Result<(), Failure> {
    let status = args.status().map_err(Failure::runtime)?;
    let rows = Role::SERVICE_SET.iter().zip(status.processes.iter());
    if args.json {
        let processes: Vec<serde_json::Value> = rows
            .map(|(role, p)| inspect::process_json(*role, p))
            .collect();
        let doc = serde_json::json!({
            "robot": args.robot,
            "launcher_pid": status.launcher_pid,
            "episodes_done": status.episodes_done,
            "episodes": status.episodes,
            "held": status.held != 0,
            "processes": processes,
        });
        println!("{doc}");
        return Ok(());
    }
    let held = if status.held != 0 {
        ", held by the operator's stop (phototaxis resume lifts it)"
    } else {
        ""
    };
    println!(
        "robot {}: launcher pid {}, {}/{} episodes{held}",
        args.robot, status.launcher_pid, status.episodes_done, status.episodes
    );
    println!(
        "{:<10}{:>8}  {:<11}{:>9}  {:>10}  {:>12}",
        "process", "pid", "state", "restarts", "last exit", "last sample"
    );
    for (role, p) in rows {
        let pid = if p.pid == 0 {
            "-".to_string()
        } else {
            p.pid.to_string()
        };
        let last_exit = match p.last_exit {
            0 => "-".to_string(),
            code if code < 0 => format!("signal {}", -code),
            code => format!("status {code}"),
        };
        let age = if p.last_sample_age_ms.is_finite() {
            format!("{:.1} ms ago", p.last_sample_age_ms)
        } else {
            "none".to_string()
        };
        println!(
            "{:<10}{pid:>8}  {:<11}{:>9}  {last_exit:>10}  {age:>12}",
            role.as_str(),
            state_name(p.state),
            p.restarts
        );
    }
    Ok(())
}
