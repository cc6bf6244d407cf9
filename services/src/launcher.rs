//! The launcher's side of a robot's service set: resolve the config, start the five
//! processes, wait until each one is ready, start the run, follow its episodes, and shut the
//! set down in order (motors first, then every child, then the robot's shared memory).

use std::collections::BTreeMap;
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::RobotConfig;
use phototaxis_types::ipc::{self as px_ipc, Inbox, Outbox, RobotIpc};
use phototaxis_types::payloads::{
    ControlCommand, ControlKind, EpisodeSummary, Lifecycle, LifecycleState,
};
use phototaxis_types::process::{wait_loop, LoopEnd, Next};
use phototaxis_types::{exit, names, Role};

/// The executable of each role, found beside the launcher's own.
pub fn executable_name(role: Role) -> &'static str {
    match role {
        Role::Bridge => "sim-bridge",
        Role::Sensor => "sensor-service",
        Role::Learner => "learner-service",
        Role::Actuator => "actuator-service",
        Role::Watchdog => "watchdog-service",
        Role::Launcher => "phototaxis",
    }
}

fn executable(role: Role) -> Result<PathBuf> {
    let me = std::env::current_exe().context("cannot find the launcher's own executable")?;
    let path = me.with_file_name(executable_name(role));
    if !path.exists() {
        bail!(
            "cannot find {} beside {} (build the whole workspace: cargo build --release --workspace)",
            path.display(),
            me.display()
        );
    }
    Ok(path)
}

/// One child process of the set.
#[derive(Debug)]
struct ChildProcess {
    role: Role,
    child: Child,
}

impl ChildProcess {
    fn pid(&self) -> Pid {
        Pid::from_raw(self.child.id() as i32)
    }

    /// Sends `signal`, waits up to `grace` for the exit, then kills. Returns the exit status.
    fn end(&mut self, signal: Signal, grace: Duration) -> Option<std::process::ExitStatus> {
        if let Ok(Some(status)) = self.child.try_wait() {
            return Some(status);
        }
        let _ = kill(self.pid(), signal);
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        tracing::warn!(role = %self.role, "did not end within {grace:?}: killing it");
        let _ = self.child.kill();
        self.child.wait().ok()
    }
}

/// Starts one child in its own process group (so a terminal's Ctrl-C reaches only the
/// launcher, which then stops the set in order) that dies with the launcher.
fn spawn(role: Role, config_file: &Path) -> Result<ChildProcess> {
    let exe = executable(role)?;
    let mut command = Command::new(&exe);
    command.arg("--config").arg(config_file).process_group(0);
    #[allow(unsafe_code)]
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        command.pre_exec(|| {
            nix::sys::prctl::set_pdeathsig(Signal::SIGTERM).map_err(std::io::Error::from)
        });
    }
    let child = command
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    tracing::debug!(%role, pid = child.id(), "started");
    Ok(ChildProcess { role, child })
}

/// Alive nodes of `robot` under `prefix` (another launcher's set), as (node name, pid).
pub fn alive_nodes(robot: &str, prefix: &str) -> Result<Vec<(String, u32)>> {
    let config = px_ipc::iceoryx_config(prefix)?;
    let mut alive = Vec::new();
    let wanted = format!("phototaxis/{robot}/");
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(view) = state {
            if let Some(details) = view.details() {
                let name = details.name().as_str().to_string();
                if name.starts_with(&wanted) {
                    alive.push((name, details.process_id().value() as u32));
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("cannot list iceoryx2 nodes: {e:?}"))?;
    Ok(alive)
}

/// What a finished `run` reports.
#[derive(Debug)]
pub struct RunReport {
    pub summaries: Vec<EpisodeSummary>,
    pub interrupted: bool,
    pub elapsed: Duration,
    pub episodes_csv: PathBuf,
}

impl RunReport {
    pub fn exit_code(&self) -> i32 {
        if self.interrupted {
            exit::INTERRUPTED
        } else {
            exit::OK
        }
    }
}

/// Episode rows written as they arrive, flushed each time, so an interrupted run keeps every
/// finished episode.
struct EpisodeLog {
    file: std::fs::File,
}

impl EpisodeLog {
    const HEADER: &'static str =
        "episode,steps,resets,capped,safe_stops,duration_ms,first_seq,last_seq";

    fn create(path: &Path) -> Result<Self> {
        let mut file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        writeln!(file, "{}", Self::HEADER)?;
        Ok(Self { file })
    }

    fn append(&mut self, s: &EpisodeSummary) -> Result<()> {
        writeln!(
            self.file,
            "{},{},{},{},{},{:.3},{},{}",
            s.episode,
            s.steps,
            s.resets,
            s.capped,
            s.safe_stops,
            s.duration_ns as f64 / 1e6,
            s.first_seq,
            s.last_seq
        )?;
        self.file.flush()?;
        Ok(())
    }
}

/// The running set of one robot.
struct ServiceSet {
    config: RobotConfig,
    children: Vec<ChildProcess>,
    ipc: Option<LauncherPorts>,
}

struct LauncherPorts {
    lifecycle: Inbox<Lifecycle>,
    summaries: Inbox<EpisodeSummary>,
    control: Outbox<ControlCommand>,
    // Dropped last: the ports above belong to it.
    _ipc: RobotIpc,
}

impl ServiceSet {
    fn ports(&self) -> &LauncherPorts {
        self.ipc.as_ref().expect("ports live until shutdown")
    }

    fn send_control(&self, kind: ControlKind) {
        let command = ControlCommand {
            seq: kind as u64,
            stamp_ns: monotonic_ns(),
            argument: 0,
            kind: kind as u32,
            reserved: 0,
        };
        if let Err(e) = self.ports().control.send(command) {
            tracing::warn!("cannot send {kind:?}: {e}");
        }
    }

    /// Stop the motors first (bridge), then every other child, then remove the robot's files.
    fn shutdown(&mut self) {
        if self.ipc.is_some() {
            self.send_control(ControlKind::Stop);
        }
        let grace = Duration::from_secs(5);
        if let Some(bridge) = self.children.iter_mut().find(|c| c.role == Role::Bridge) {
            bridge.end(Signal::SIGTERM, grace);
        }
        for child in &mut self.children {
            if let Some(status) = child.end(Signal::SIGTERM, grace) {
                if !status.success() {
                    tracing::debug!(role = %child.role, %status, "ended");
                }
            }
        }
        self.children.clear();
        self.ipc = None;
        let prefix = self.config.prefix();
        if let Ok(node) = RobotIpc::open(&self.config.robot, &prefix, Role::Launcher) {
            node.node().try_cleanup_dead_nodes();
        }
        let removed = px_ipc::remove_leftover_files(&prefix);
        if !removed.is_empty() {
            tracing::debug!(count = removed.len(), "removed leftover iceoryx2 files");
        }
    }
}

impl Drop for ServiceSet {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// A child that has exited, with its status.
fn exited_child(children: &mut [ChildProcess]) -> Option<(Role, std::process::ExitStatus)> {
    children.iter_mut().find_map(|c| {
        c.child
            .try_wait()
            .ok()
            .flatten()
            .map(|status| (c.role, status))
    })
}

fn describe_status(status: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit status {code} ({})", exit::describe(code)),
        (None, Some(signal)) => format!("killed by signal {signal}"),
        _ => status.to_string(),
    }
}

/// Runs one robot's set until its episodes are done or it is interrupted.
pub fn run(config: RobotConfig, out_dir: &Path, quiet: bool) -> Result<RunReport> {
    let started = Instant::now();
    let prefix = config.prefix();
    let alive = alive_nodes(&config.robot, &prefix)?;
    if !alive.is_empty() {
        let list: Vec<String> = alive
            .iter()
            .map(|(n, pid)| format!("{n} (pid {pid})"))
            .collect();
        bail!(
            "robot {:?} is already running: {}",
            config.robot,
            list.join(", ")
        );
    }
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let config_file = out_dir.join("config.toml");
    std::fs::write(&config_file, config.to_toml())
        .with_context(|| format!("cannot write {}", config_file.display()))?;
    let episodes_csv = out_dir.join("episodes.csv");
    let mut log = EpisodeLog::create(&episodes_csv)?;

    // Nothing alive uses the prefix: whatever a crashed run left is garbage.
    let leftovers = px_ipc::remove_leftover_files(&prefix);
    if !leftovers.is_empty() {
        tracing::info!(
            count = leftovers.len(),
            "removed files a crashed run of {:?} left",
            config.robot
        );
    }
    let robot_ipc = RobotIpc::open(&config.robot, &prefix, Role::Launcher)?;
    let ports = LauncherPorts {
        lifecycle: robot_ipc.inbox::<Lifecycle>()?,
        summaries: robot_ipc.inbox::<EpisodeSummary>()?,
        control: robot_ipc.outbox::<ControlCommand>()?,
        _ipc: robot_ipc,
    };
    let mut set = ServiceSet {
        config: config.clone(),
        children: Vec::new(),
        ipc: Some(ports),
    };
    for role in Role::SERVICE_SET {
        set.children.push(spawn(role, &config_file)?);
    }

    // Every process reports ready once its ports are open; only then can the first frame
    // reach everyone.
    let mut ready: BTreeMap<Role, u32> = BTreeMap::new();
    let ready_deadline = Instant::now() + Duration::from_secs(30);
    let mut failure: Option<anyhow::Error> = None;
    let ports = set.ipc.as_ref().expect("ports live until shutdown");
    let end = wait_loop(
        &[ports.lifecycle.listener()],
        Some(Duration::from_millis(50)),
        |_| {
            let drained = ports.lifecycle.drain(|report| {
                if report.state == LifecycleState::Ready as u32 {
                    if let Some(role) = Role::from_u32(report.role) {
                        ready.insert(role, report.pid);
                    }
                }
            });
            if let Err(e) = drained {
                failure = Some(e.into());
                return Next::End(LoopEnd::Failed(String::new()));
            }
            if ready.len() == Role::SERVICE_SET.len() {
                return Next::End(LoopEnd::Finished);
            }
            if let Some((role, status)) = exited_child(&mut set.children) {
                failure = Some(anyhow!(
                    "{role} ({}) {} before it was ready",
                    executable_name(role),
                    describe_status(status)
                ));
                return Next::End(LoopEnd::Failed(String::new()));
            }
            if Instant::now() > ready_deadline {
                let missing: Vec<&str> = Role::SERVICE_SET
                    .iter()
                    .filter(|r| !ready.contains_key(r))
                    .map(|r| r.as_str())
                    .collect();
                failure = Some(anyhow!("not ready after 30 s: {}", missing.join(", ")));
                return Next::End(LoopEnd::Failed(String::new()));
            }
            Next::Wait
        },
    );
    if let Some(e) = failure {
        return Err(e);
    }
    if matches!(end, LoopEnd::Interrupted | LoopEnd::Terminated) {
        return Ok(RunReport {
            summaries: Vec::new(),
            interrupted: true,
            elapsed: started.elapsed(),
            episodes_csv,
        });
    }
    tracing::info!(robot = %config.robot, pids = ?ready, "service set ready");
    set.send_control(ControlKind::Start);

    let mut summaries: Vec<EpisodeSummary> = Vec::new();
    let episodes = config.run.episodes;
    let ports = set.ipc.as_ref().expect("ports live until shutdown");
    let end = wait_loop(
        &[ports.summaries.listener()],
        Some(Duration::from_millis(100)),
        |_| {
            let mut complete = false;
            let mut write_error = None;
            let drained = ports.summaries.drain(|s| {
                if !quiet {
                    println!(
                        "episode {:>3}/{episodes}: {:>4} steps, {:>2} resets{}{}",
                        s.episode,
                        s.steps,
                        s.resets,
                        if s.capped != 0 { ", capped" } else { "" },
                        if s.safe_stops != 0 {
                            format!(", {} safe stops", s.safe_stops)
                        } else {
                            String::new()
                        },
                    );
                }
                if let Err(e) = log.append(s) {
                    write_error = Some(e);
                }
                complete |= s.run_complete != 0;
                summaries.push(*s);
            });
            if let Some(e) = write_error {
                failure = Some(e.context(format!("cannot write {}", episodes_csv.display())));
                return Next::End(LoopEnd::Failed(String::new()));
            }
            if let Err(e) = drained {
                failure = Some(e.into());
                return Next::End(LoopEnd::Failed(String::new()));
            }
            if complete {
                return Next::End(LoopEnd::Finished);
            }
            if let Some((role, status)) = exited_child(&mut set.children) {
                failure = Some(anyhow!(
                    "{role} ({}) {}; the set was stopped",
                    executable_name(role),
                    describe_status(status)
                ));
                return Next::End(LoopEnd::Failed(String::new()));
            }
            Next::Wait
        },
    );
    set.shutdown();
    if let Some(e) = failure {
        return Err(e);
    }
    let interrupted = matches!(end, LoopEnd::Interrupted | LoopEnd::Terminated);
    Ok(RunReport {
        summaries,
        interrupted,
        elapsed: started.elapsed(),
        episodes_csv,
    })
}

/// Checks that `name` can be used as a robot name (for the command line).
pub fn check_robot_name(name: &str) -> Result<()> {
    names::validate_robot_name(name).map_err(|e| anyhow!(e))
}
