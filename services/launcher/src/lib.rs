//! The launcher's side of a robot's service set: resolve the config, start the five
//! processes, wait until each one is ready, start the run, follow its episodes, supervise the
//! processes (restart policy with backoff and limits, resume state for respawns), publish the
//! set's status, and shut the set down in order (motors first, then every child, then the
//! robot's shared memory).

pub mod chaos;
pub mod recorder;

use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_runtime::ipc::{self as px_ipc, Inbox, Outbox, RobotIpc, Tap, Wakeable};
use phototaxis_runtime::process::{wait_loop, LoopEnd, Next, Ticks};
use phototaxis_runtime::resume;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{BridgeKind, RestartPolicy, RobotConfig, WaitSettings};
use phototaxis_types::payloads::tool_to_launcher::{get_str, put_str, MAX_MESSAGE};
use phototaxis_types::payloads::{
    Action, AdminKind, AdminReply, AdminRequest, ControlCommand, ControlKind, EpisodeEvent,
    EpisodeSummary, Handover, HandoverKind, LearnerState, Lifecycle, LifecycleState, MotorCommand,
    ProcessState, ProcessStatus, RawFrame, SensorSample, SetStatus, StartMode,
};
use phototaxis_types::{exit, Role};

use crate::chaos::Chaos;

/// How often the supervisor looks at its children and publishes the set's status.
const SUPERVISOR_TICK: Duration = Duration::from_millis(10);

/// The executable of each role (the bridge's from `bridge.kind`), found beside the
/// launcher's own.
pub fn executable_name(role: Role, bridge: BridgeKind) -> &'static str {
    match role {
        Role::Bridge => match bridge {
            BridgeKind::Sim | BridgeKind::Replay => "sim-bridge",
            BridgeKind::Hw => "hw-bridge",
        },
        Role::Sensor => "sensor-service",
        Role::Learner => "learner-service",
        Role::Actuator => "actuator-service",
        Role::Watchdog => "watchdog-service",
        Role::Launcher => "phototaxis",
    }
}

fn executable(role: Role, bridge: BridgeKind) -> Result<PathBuf> {
    let me = std::env::current_exe().context("cannot find the launcher's own executable")?;
    let path = me.with_file_name(executable_name(role, bridge));
    if !path.exists() {
        bail!(
            "cannot find {} beside {} (build the whole workspace: cargo build --release --workspace)",
            path.display(),
            me.display()
        );
    }
    Ok(path)
}

/// Starts one child in its own process group (so a terminal's Ctrl-C reaches only the
/// launcher, which then stops the set in order) that gets SIGTERM when the launcher dies.
fn spawn(
    role: Role,
    exe: &Path,
    config_file: &Path,
    resume_file: Option<&Path>,
    extra: &[String],
) -> Result<Child> {
    let mut command = Command::new(exe);
    command
        .arg("--config")
        .arg(config_file)
        .args(extra)
        .process_group(0);
    if let Some(file) = resume_file {
        command.arg("--resume").arg(file);
    }
    let launcher = nix::unistd::getpid();
    #[allow(unsafe_code)]
    // SAFETY: prctl and getppid are async-signal-safe and touch no memory of the parent.
    unsafe {
        command.pre_exec(move || {
            nix::sys::prctl::set_pdeathsig(Signal::SIGTERM).map_err(std::io::Error::from)?;
            // A launcher that died before the line above sends no signal: go now.
            if nix::unistd::getppid() != launcher {
                return Err(std::io::Error::other("the launcher has ended"));
            }
            Ok(())
        });
    }
    let child = command
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    tracing::debug!(%role, pid = child.id(), "started");
    Ok(child)
}

/// An exit status as a number: the code, or minus the signal that killed the process.
fn status_code(status: ExitStatus) -> i32 {
    status
        .code()
        .unwrap_or_else(|| -status.signal().unwrap_or(0))
}

pub fn describe_status(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit status {code} ({})", exit::describe(code)),
        (None, Some(signal)) => format!("killed by signal {signal}"),
        _ => status.to_string(),
    }
}

/// One supervised process of the set.
#[derive(Debug)]
pub(crate) struct Supervised {
    pub role: Role,
    child: Option<Child>,
    pub pid: u32,
    pub state: ProcessState,
    pub restarts: u32,
    restart_times: VecDeque<Instant>,
    last_exit: i32,
    ready_ns: u64,
    /// Respawned after an exit and not ready yet.
    respawned: bool,
    respawn_at: Option<Instant>,
    resume_file: Option<PathBuf>,
    /// What a (re)spawn of this role runs: its executable, config and extra arguments (the
    /// learner's generation).
    exe: PathBuf,
    config_file: PathBuf,
    extra_args: Vec<String>,
    /// Every pid this role ever had, to check none is left over.
    pub all_pids: Vec<u32>,
}

impl Supervised {
    fn start(
        role: Role,
        exe: PathBuf,
        config_file: &Path,
        extra_args: Vec<String>,
    ) -> Result<Self> {
        let child = spawn(role, &exe, config_file, None, &extra_args)?;
        let pid = child.id();
        Ok(Self {
            role,
            child: Some(child),
            pid,
            state: ProcessState::Starting,
            restarts: 0,
            restart_times: VecDeque::new(),
            last_exit: 0,
            ready_ns: 0,
            respawned: false,
            respawn_at: None,
            resume_file: None,
            exe,
            config_file: config_file.to_path_buf(),
            extra_args,
            all_pids: vec![pid],
        })
    }

    /// The executable's file name, for messages.
    fn program(&self) -> String {
        self.exe
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
    }

    /// Sends `signal`, waits up to `grace` for the exit, then kills.
    fn end(&mut self, signal: Signal, grace: Duration) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        if !matches!(child.try_wait(), Ok(Some(_))) {
            let _ = kill(Pid::from_raw(child.id() as i32), signal);
            let deadline = Instant::now() + grace;
            while Instant::now() < deadline && !matches!(child.try_wait(), Ok(Some(_))) {
                std::thread::sleep(Duration::from_millis(2));
            }
            if !matches!(child.try_wait(), Ok(Some(_))) {
                tracing::warn!(role = %self.role, "did not end within {grace:?}: killing it");
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        self.state = ProcessState::Stopped;
        self.pid = 0;
    }

    fn status(&self, last_sample_stamp_ns: Option<u64>) -> ProcessStatus {
        ProcessStatus {
            last_sample_age_ms: last_sample_stamp_ns.map_or(f64::NAN, |stamp| {
                monotonic_ns().saturating_sub(stamp) as f64 / 1e6
            }),
            ready_stamp_ns: self.ready_ns,
            pid: self.pid,
            state: self.state as u32,
            restarts: self.restarts,
            last_exit: self.last_exit,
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
        "run,episode,steps,resets,capped,safe_stops,idle_steps,duration_ms,first_seq,last_seq";

    fn create(path: &Path) -> Result<Self> {
        let mut file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        writeln!(file, "{}", Self::HEADER)?;
        Ok(Self { file })
    }

    fn append(&mut self, s: &EpisodeSummary) -> Result<()> {
        writeln!(
            self.file,
            "{},{},{},{},{},{},{},{:.3},{},{}",
            s.run,
            s.episode,
            s.steps,
            s.resets,
            s.capped,
            s.safe_stops,
            s.idle_steps,
            s.duration_ns as f64 / 1e6,
            s.first_seq,
            s.last_seq
        )?;
        self.file.flush()?;
        Ok(())
    }
}

/// One row of `episodes.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRow {
    /// The set's run (0-based; see `run.runs`).
    pub run: u32,
    pub episode: u32,
    pub steps: u32,
    pub resets: u32,
    pub capped: u32,
    pub safe_stops: u32,
    pub idle_steps: u32,
    /// Wall time from the episode's first to its last sample.
    pub duration_ms: f64,
    /// The numbers of the episode's first and last frame.
    pub first_seq: u64,
    pub last_seq: u64,
}

/// The `episodes.csv` of the run folder `dir`.
pub fn episodes_path(dir: &Path) -> PathBuf {
    dir.join("episodes.csv")
}

/// The resolved `config.toml` that every process of the run in `dir` reads.
pub fn config_path(dir: &Path) -> PathBuf {
    dir.join("config.toml")
}

/// Reads an `episodes.csv` written by [`run`]; the error names the file, line and column.
pub fn read_episodes(path: &Path) -> std::result::Result<Vec<EpisodeRow>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    match lines.next() {
        Some(header) if header == EpisodeLog::HEADER => {}
        other => {
            return Err(format!(
                "{}: header {other:?}, expected {:?}",
                path.display(),
                EpisodeLog::HEADER
            ))
        }
    }
    lines
        .enumerate()
        .map(|(n, line)| {
            let f: Vec<&str> = line.split(',').collect();
            fn column<T: std::str::FromStr>(f: &[&str], i: usize) -> Option<T> {
                f.get(i).and_then(|v| v.parse().ok())
            }
            let bad = |i: usize| {
                format!(
                    "{} line {}: bad column {i}: {line:?}",
                    path.display(),
                    n + 2
                )
            };
            let field = |i: usize| -> std::result::Result<u32, String> {
                column(&f, i).ok_or_else(|| bad(i))
            };
            Ok(EpisodeRow {
                run: field(0)?,
                episode: field(1)?,
                steps: field(2)?,
                resets: field(3)?,
                capped: field(4)?,
                safe_stops: field(5)?,
                idle_steps: field(6)?,
                duration_ms: column(&f, 7).ok_or_else(|| bad(7))?,
                first_seq: column(&f, 8).ok_or_else(|| bad(8))?,
                last_seq: column(&f, 9).ok_or_else(|| bad(9))?,
            })
        })
        .collect()
}

/// What the launcher waits on: the processes' reports and the episode summaries.
struct Reports {
    lifecycle: Inbox<Lifecycle>,
    summaries: Inbox<EpisodeSummary>,
    admin: Inbox<AdminRequest>,
}

/// The launcher's other ports: commands out and taps on every process's output.
pub(crate) struct LauncherPorts {
    control: Outbox<ControlCommand>,
    status: Outbox<SetStatus>,
    admin_reply: Outbox<AdminReply>,
    handovers: Tap<Handover>,
    pub frames: Tap<RawFrame>,
    pub samples: Tap<SensorSample>,
    actions: Tap<Action>,
    motors: Tap<MotorCommand>,
    verdicts: Tap<EpisodeEvent>,
    learner_states: Tap<LearnerState>,
    // Dropped last: the ports above belong to it.
    ipc: RobotIpc,
}

impl LauncherPorts {
    fn open(robot_ipc: RobotIpc) -> Result<Self> {
        Ok(Self {
            control: robot_ipc.outbox()?,
            status: robot_ipc.outbox()?,
            admin_reply: robot_ipc.outbox()?,
            handovers: robot_ipc.tap()?,
            frames: robot_ipc.tap()?,
            samples: robot_ipc.tap()?,
            actions: robot_ipc.tap()?,
            motors: robot_ipc.tap()?,
            verdicts: robot_ipc.tap()?,
            learner_states: robot_ipc.tap()?,
            ipc: robot_ipc,
        })
    }

    fn poll_taps(&mut self) {
        self.frames.poll();
        self.samples.poll();
        self.actions.poll();
        self.motors.poll();
        self.verdicts.poll();
        self.learner_states.poll();
    }

    /// Stamp of the newest sample `role` published.
    fn last_output_ns(&self, role: Role) -> Option<u64> {
        match role {
            Role::Bridge => self.frames.latest().map(|s| s.stamp_ns),
            Role::Sensor => self.samples.latest().map(|s| s.stamp_ns),
            Role::Learner => self.actions.latest().map(|s| s.stamp_ns),
            Role::Actuator => self.motors.latest().map(|s| s.stamp_ns),
            Role::Watchdog => self.verdicts.latest().map(|s| s.stamp_ns),
            Role::Launcher => None,
        }
    }

    fn send_control(&self, kind: ControlKind) {
        let command = ControlCommand {
            seq: kind as u64,
            stamp_ns: monotonic_ns(),
            argument: 0,
            kind: kind as u32,
            reserved: 0,
        };
        if let Err(e) = self.control.send(command) {
            tracing::warn!("cannot send {kind:?}: {e}");
        }
    }

    /// Writes the state a respawned `role` continues from; `None` when there is none.
    fn write_resume(&self, run_dir: &Path, role: Role) -> Option<PathBuf> {
        let path = resume::path(run_dir, role);
        let written = match role {
            Role::Bridge => self.frames.latest().map(|s| resume::write(&path, s)),
            Role::Learner => self
                .learner_states
                .latest()
                .map(|s| resume::write(&path, s)),
            Role::Watchdog => self.verdicts.latest().map(|s| resume::write(&path, s)),
            _ => None,
        };
        match written {
            Some(Ok(())) => Some(path),
            Some(Err(e)) => {
                tracing::warn!(%role, "cannot write {}: {e}; it starts fresh", path.display());
                None
            }
            None => None,
        }
    }
}

/// What a finished run reports.
#[derive(Debug)]
pub struct RunReport {
    pub summaries: Vec<EpisodeSummary>,
    /// What the recorder reported (`phototaxis run --record`).
    pub recording: Option<String>,
    pub interrupted: bool,
    pub elapsed: Duration,
    pub episodes_csv: PathBuf,
    pub run_dir: PathBuf,
    /// Restarts per process.
    pub restarts: BTreeMap<Role, u32>,
    /// Every pid the set's processes ever had.
    pub pids: Vec<u32>,
    /// The chaos mode's record, when it ran.
    pub chaos: Option<Chaos>,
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

/// The running set of one robot; dropping it shuts the set down.
pub(crate) struct ServiceSet {
    config: RobotConfig,
    run_dir: PathBuf,
    pub processes: Vec<Supervised>,
    pub ports: Option<LauncherPorts>,
    started: bool,
    swap: Option<PendingSwap>,
    /// Learners that handed over (or were replaced) and must end by the deadline.
    retiring: Vec<(Child, Instant)>,
    learner_generation: u64,
}

/// A learner hand-over in progress.
struct PendingSwap {
    request: AdminRequest,
    received_ns: u64,
    new_pid: u32,
    generation: u64,
    /// What the new learner started from, from its ready report.
    mode: StartMode,
}

impl ServiceSet {
    pub fn ports(&mut self) -> &mut LauncherPorts {
        self.ports.as_mut().expect("ports live until shutdown")
    }

    pub fn process(&self, role: Role) -> &Supervised {
        self.processes
            .iter()
            .find(|p| p.role == role)
            .expect("every role is supervised")
    }

    /// Every process is running and has reported ready.
    pub fn all_running(&self) -> bool {
        self.processes
            .iter()
            .all(|p| p.state == ProcessState::Running)
    }

    /// Marks processes that reported ready; returns them with the time of their report.
    fn handle_lifecycle(&mut self, lifecycle: &Inbox<Lifecycle>) -> Result<Vec<(Role, u64)>> {
        let mut ready = Vec::new();
        lifecycle.drain(|report| {
            if report.state == LifecycleState::Ready as u32 {
                if let Some(role) = Role::from_u32(report.role) {
                    ready.push((role, report.pid, report.stamp_ns));
                    if let Some(swap) = self.swap.as_mut().filter(|s| s.new_pid == report.pid) {
                        swap.mode = StartMode::from_u32(report.mode);
                    }
                }
            }
        })?;
        let mut became_ready = Vec::new();
        let mut respawned = false;
        for (role, pid, stamp) in ready {
            let found = self
                .processes
                .iter_mut()
                .find(|p| p.role == role && p.pid == pid);
            if let Some(p) = found {
                p.state = ProcessState::Running;
                p.ready_ns = stamp;
                respawned |= std::mem::take(&mut p.respawned);
                became_ready.push((role, stamp));
            }
        }
        // After a respawn the sample in flight may be lost: the start command makes a waiting
        // bridge start and a running one publish its frame again. (A hand-over loses nothing
        // and needs no repeat.)
        if self.started && respawned {
            self.ports().send_control(ControlKind::Start);
        }
        Ok(became_ready)
    }

    /// Looks for exited children and applies the restart policy. An error means the set must
    /// be stopped.
    fn supervise(&mut self) -> Result<()> {
        let now = Instant::now();
        let supervisor = self.config.supervisor.clone();
        let window = Duration::from_secs(supervisor.window_s);
        for i in 0..self.processes.len() {
            let exited = {
                let p = &mut self.processes[i];
                match p.child.as_mut().map(|c| c.try_wait()) {
                    Some(Ok(Some(status))) => Some(status),
                    _ => None,
                }
            };
            if let Some(status) = exited {
                let role = self.processes[i].role;
                // The newest outputs of the dead process must be read before its resources
                // are cleaned up.
                self.ports().poll_taps();
                let policy = supervisor.policy_for(role);
                // The exit contract: a bad config stays bad however often it is retried.
                let hopeless = status.code() == Some(exit::BAD_CONFIG);
                // A lane's state is not in one resume sample: with several runs in flight,
                // only the processes that keep none come back.
                let resumable =
                    self.config.run.lanes() == 1 || matches!(role, Role::Sensor | Role::Actuator);
                let restart = !hopeless
                    && resumable
                    && match policy {
                        RestartPolicy::Never => false,
                        RestartPolicy::OnFailure => !status.success(),
                        RestartPolicy::Always => true,
                    };
                let resume_file = if restart {
                    let run_dir = self.run_dir.clone();
                    self.ports().write_resume(&run_dir, role)
                } else {
                    None
                };
                let p = &mut self.processes[i];
                p.child = None;
                p.pid = 0;
                p.ready_ns = 0;
                p.last_exit = status_code(status);
                if hopeless {
                    p.state = ProcessState::Stopped;
                    bail!(
                        "{role} ({}) {}: not restarted; the set was stopped",
                        p.program(),
                        describe_status(status)
                    );
                }
                if !resumable {
                    p.state = ProcessState::Stopped;
                    bail!(
                        "{role} ({}) {}: not restarted, as its state for the {} runs in flight (run.in_flight) cannot be resumed; the set was stopped",
                        p.program(),
                        describe_status(status),
                        self.config.run.lanes()
                    );
                }
                if !restart {
                    p.state = ProcessState::Stopped;
                    bail!(
                        "{role} ({}) {}; restart policy {policy:?}: the set was stopped",
                        p.program(),
                        describe_status(status)
                    );
                }
                while p
                    .restart_times
                    .front()
                    .is_some_and(|t| now.duration_since(*t) > window)
                {
                    p.restart_times.pop_front();
                }
                if p.restart_times.len() as u32 >= supervisor.max_restarts {
                    p.state = ProcessState::Stopped;
                    bail!(
                        "{role} ({}) {}: more than {} restarts within {} s; the set was stopped",
                        p.program(),
                        describe_status(status),
                        supervisor.max_restarts,
                        supervisor.window_s
                    );
                }
                p.restart_times.push_back(now);
                let backoff = supervisor.backoff_ms(p.restart_times.len() as u32);
                tracing::warn!(%role, "{}: restarting in {backoff} ms", describe_status(status));
                p.state = ProcessState::Restarting;
                p.respawn_at = Some(now + Duration::from_millis(backoff));
                p.resume_file = resume_file;
            }
        }
        for i in 0..self.processes.len() {
            if self.processes[i].respawn_at.is_some_and(|t| t <= now) {
                // Resources of the dead process go before its successor opens its ports.
                self.ports().ipc.node().try_cleanup_dead_nodes();
                let p = &mut self.processes[i];
                let child = spawn(
                    p.role,
                    &p.exe,
                    &p.config_file,
                    p.resume_file.as_deref(),
                    &p.extra_args,
                )?;
                p.pid = child.id();
                p.all_pids.push(p.pid);
                p.child = Some(child);
                p.restarts += 1;
                p.respawned = true;
                p.respawn_at = None;
                p.state = ProcessState::Starting;
            }
        }
        Ok(())
    }

    fn reply(
        &self,
        request: &AdminRequest,
        ok: bool,
        generation: u64,
        handover_ns: u64,
        mode: u32,
        message: &str,
    ) {
        let mut reply = AdminReply {
            id: request.id,
            stamp_ns: monotonic_ns(),
            generation,
            handover_ns,
            ok: ok as u32,
            mode,
            message_len: 0,
            reserved: 0,
            message: [0; MAX_MESSAGE],
        };
        reply.message_len = put_str(&mut reply.message, message);
        if let Some(ports) = &self.ports {
            if let Err(e) = ports.admin_reply.send(reply) {
                tracing::warn!("cannot reply to request {}: {e}", request.id);
            }
        }
    }

    /// Starts a learner hand-over: the successor (next generation, possibly another
    /// executable or other learner options) takes over from the running learner.
    fn handle_admin(&mut self, request: &AdminRequest) {
        if request.kind != AdminKind::SwapLearner as u32 {
            return self.reply(
                request,
                false,
                0,
                0,
                0,
                &format!("unknown request kind {}", request.kind),
            );
        }
        match self.start_swap(request) {
            Ok(()) => {}
            Err(e) => self.reply(
                request,
                false,
                self.learner_generation,
                0,
                0,
                &format!("{e:#}"),
            ),
        }
    }

    fn start_swap(&mut self, request: &AdminRequest) -> Result<()> {
        if self.config.run.lanes() > 1 {
            bail!(
                "the learner holds {} runs in flight (run.in_flight); a hand-over carries one",
                self.config.run.lanes()
            );
        }
        if !self.started {
            bail!("the run has not started yet");
        }
        if self.swap.is_some() {
            bail!("a learner hand-over is already in progress");
        }
        if self.process(Role::Learner).state != ProcessState::Running {
            bail!(
                "the learner is not running ({})",
                self.process(Role::Learner).state.as_str()
            );
        }
        let options = get_str(&request.options, request.options_len);
        let exe = get_str(&request.exe, request.exe_len);
        let exe = (!exe.is_empty()).then(|| PathBuf::from(exe));
        if let Some(path) = &exe {
            if !path.is_file() {
                bail!("learner executable {} does not exist", path.display());
            }
        }
        let generation = self.learner_generation + 1;
        let mut config = self.config.clone();
        let mut learner = toml::Value::try_from(&config.learner).context("learner config")?;
        let changes: toml::Table =
            toml::from_str(&options).map_err(|e| anyhow!("learner options {options:?}: {e}"))?;
        if let Some(table) = learner.as_table_mut() {
            table.extend(changes);
        }
        config.learner = learner.try_into().map_err(|e: toml::de::Error| {
            anyhow!("learner options {options:?}: {}", e.to_string().trim())
        })?;
        config.learner.generation = generation;
        config
            .validate()
            .map_err(|e| anyhow!("learner options: {e}"))?;
        let config_file = self
            .run_dir
            .join(format!("config.learner-{generation}.toml"));
        std::fs::write(&config_file, config.to_toml())
            .with_context(|| format!("cannot write {}", config_file.display()))?;
        let extra = vec![
            "--generation".to_string(),
            generation.to_string(),
            "--takeover".to_string(),
        ];
        let exe = match exe {
            Some(path) => path,
            None => executable(Role::Learner, config.bridge.kind)?,
        };
        let child = spawn(Role::Learner, &exe, &config_file, None, &extra)?;
        let new_pid = child.id();
        let timeout =
            Duration::from_millis(config.learner.handover_timeout_ms) + Duration::from_secs(5);
        let learner = self
            .processes
            .iter_mut()
            .find(|p| p.role == Role::Learner)
            .expect("learner");
        if let Some(old) = learner.child.replace(child) {
            self.retiring.push((old, Instant::now() + timeout));
        }
        learner.pid = new_pid;
        learner.all_pids.push(new_pid);
        learner.state = ProcessState::Starting;
        learner.exe = exe;
        learner.config_file = config_file;
        learner.extra_args = vec!["--generation".to_string(), generation.to_string()];
        self.learner_generation = generation;
        self.swap = Some(PendingSwap {
            request: *request,
            received_ns: monotonic_ns(),
            new_pid,
            generation,
            mode: StartMode::Fresh,
        });
        tracing::info!(generation, pid = new_pid, "learner hand-over started");
        Ok(())
    }

    /// Replies to the swap once its new learner reported ready.
    fn finish_swap(&mut self, ready: &[(Role, u64)]) {
        let Some(swap) = &self.swap else { return };
        let learner = self.process(Role::Learner);
        if learner.pid != swap.new_pid {
            // The successor died before it was ready; its respawn carries on the generation.
            if learner.state == ProcessState::Running {
                let (request, generation) = (swap.request, swap.generation);
                self.swap = None;
                self.reply(
                    &request,
                    false,
                    generation,
                    0,
                    0,
                    "the new learner died during the hand-over",
                );
            }
            return;
        }
        let Some((_, ready_ns)) = ready.iter().find(|(r, _)| *r == Role::Learner) else {
            return;
        };
        let mut handover_ns = 0;
        if let Some(ports) = self.ports.as_mut() {
            let mut request_ns = None;
            let mut final_ns = None;
            ports.handovers.poll_each(|h| {
                if h.to_generation == swap.generation {
                    match HandoverKind::from_u32(h.kind) {
                        Some(HandoverKind::Request) => request_ns = Some(h.stamp_ns),
                        Some(HandoverKind::Final) => final_ns = Some(h.stamp_ns),
                        _ => {}
                    }
                }
            });
            if let (Some(a), Some(b)) = (request_ns, final_ns) {
                handover_ns = b.saturating_sub(a);
            }
        }
        let mode = swap.mode;
        let total_ms = ready_ns.saturating_sub(swap.received_ns) as f64 / 1e6;
        let message = format!(
            "{}; active {total_ms:.1} ms after the request",
            mode.as_str()
        );
        let (request, generation) = (swap.request, swap.generation);
        self.swap = None;
        self.reply(
            &request,
            true,
            generation,
            handover_ns,
            mode as u32,
            &message,
        );
        tracing::info!(
            generation,
            ?mode,
            handover_us = handover_ns / 1000,
            "learner hand-over done"
        );
    }

    /// Ends learners that were replaced: they end by themselves after handing over; one that
    /// does not (it hangs) is killed at its deadline.
    fn reap_retiring(&mut self) {
        let now = Instant::now();
        self.retiring.retain_mut(|(child, deadline)| {
            if matches!(child.try_wait(), Ok(Some(_))) {
                return false;
            }
            if now > *deadline {
                tracing::warn!(pid = child.id(), "replaced learner did not end: killing it");
                let _ = child.kill();
                let _ = child.wait();
                return false;
            }
            true
        });
    }

    fn publish_status(&mut self, episodes_done: u32) {
        let ports = self.ports.as_ref().expect("ports live until shutdown");
        let mut processes = [ProcessStatus {
            last_sample_age_ms: f64::NAN,
            ready_stamp_ns: 0,
            pid: 0,
            state: 0,
            restarts: 0,
            last_exit: 0,
        }; 5];
        for (slot, role) in processes.iter_mut().zip(Role::SERVICE_SET) {
            let p = self
                .processes
                .iter()
                .find(|p| p.role == role)
                .expect("every role");
            *slot = p.status(ports.last_output_ns(role));
        }
        let status = SetStatus {
            stamp_ns: monotonic_ns(),
            launcher_pid: std::process::id(),
            episodes_done,
            episodes: self.config.run.episodes,
            reserved: 0,
            processes,
        };
        if let Err(e) = ports.status.send(status) {
            tracing::warn!("cannot publish the set's status: {e}");
        }
    }

    /// Stop the motors first (bridge), then every other child, then remove the robot's files.
    fn shutdown(&mut self) {
        if let Some(ports) = &self.ports {
            ports.send_control(ControlKind::Stop);
        }
        let grace = Duration::from_secs(5);
        for p in &mut self.processes {
            p.respawn_at = None;
        }
        if let Some(bridge) = self.processes.iter_mut().find(|p| p.role == Role::Bridge) {
            bridge.end(Signal::SIGTERM, grace);
        }
        for (mut child, _) in self.retiring.drain(..) {
            let _ = child.kill();
            let _ = child.wait();
        }
        for p in &mut self.processes {
            p.end(Signal::SIGTERM, grace);
        }
        self.ports = None;
        let removed = px_ipc::clean_up_after_dead(&self.config.prefix());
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

/// The folder, inside a run folder, where the results of earlier runs in it are kept.
pub const EARLIER_RUNS: &str = "earlier-runs";

/// Moves what an earlier run wrote to `out_dir` (its config, episodes, motor log, latencies
/// and usage) to `out_dir/earlier-runs/<ms since 1970>/`, so a new run into the same folder
/// loses nothing; returns that folder, or `None` when there was nothing to keep.
fn keep_earlier_run(out_dir: &Path) -> Result<Option<PathBuf>> {
    let results = [
        config_path(out_dir),
        episodes_path(out_dir),
        phototaxis_runtime::motor_log::path(out_dir),
        phototaxis_runtime::measure::latency_path(out_dir),
        phototaxis_runtime::measure::usage_dir(out_dir),
    ];
    let present: Vec<&PathBuf> = results.iter().filter(|p| p.exists()).collect();
    if present.is_empty() {
        return Ok(None);
    }
    let kept = out_dir
        .join(EARLIER_RUNS)
        .join(phototaxis_learner::checkpoint::unix_ms().to_string());
    std::fs::create_dir_all(&kept).with_context(|| format!("cannot create {}", kept.display()))?;
    for path in present {
        let name = path.file_name().expect("a file name");
        std::fs::rename(path, kept.join(name))
            .with_context(|| format!("cannot move {} to {}", path.display(), kept.display()))?;
    }
    Ok(Some(kept))
}

/// Runs one robot's set until its episodes are done or it is interrupted; with `chaos`,
/// kills processes on the way (see [`crate::chaos`]).
pub fn run(
    config: RobotConfig,
    out_dir: &Path,
    quiet: bool,
    mut chaos: Option<Chaos>,
    record: Option<&Path>,
) -> Result<RunReport> {
    let started = Instant::now();
    let prefix = config.prefix();
    let alive = px_ipc::alive_nodes(&config.robot, &prefix)?;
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
    if let Some(kept) = keep_earlier_run(out_dir)? {
        tracing::info!("kept the earlier run's results in {}", kept.display());
        if !quiet {
            println!("kept the earlier run's results in {}", kept.display());
        }
    }
    let config_file = config_path(out_dir);
    std::fs::write(&config_file, config.to_toml())
        .with_context(|| format!("cannot write {}", config_file.display()))?;
    let episodes_csv = episodes_path(out_dir);
    let mut log = EpisodeLog::create(&episodes_csv)?;
    let _ = std::fs::remove_dir_all(out_dir.join("resume"));
    // A checkpoint of an earlier run in this folder is kept, under another name.
    let checkpoint = phototaxis_learner::checkpoint::path(out_dir);
    if checkpoint.exists() {
        let aside = phototaxis_learner::checkpoint::set_aside(&checkpoint, "previous-run")
            .with_context(|| format!("cannot move {} aside", checkpoint.display()))?;
        tracing::info!("kept the earlier run's checkpoint as {}", aside.display());
    }

    // No process of the set is alive: whatever a crashed run left is garbage.
    let leftovers = px_ipc::clean_up_after_dead(&prefix);
    if !leftovers.is_empty() {
        tracing::info!(
            count = leftovers.len(),
            "removed files a crashed run of {:?} left",
            config.robot
        );
    }
    let robot_ipc = RobotIpc::open(&config.robot, &prefix, Role::Launcher)?;
    // Listed by `phototaxis list` while the set runs.
    let _registration = px_ipc::register_robot(&config.robot, &prefix)?;
    let recorder = match record {
        Some(file) => {
            let me =
                std::env::current_exe().context("cannot find the launcher's own executable")?;
            Some(crate::recorder::RecorderProcess::start(
                &me,
                &config.robot,
                file,
                &config_file,
            )?)
        }
        None => None,
    };
    let reports = Reports {
        lifecycle: robot_ipc.inbox()?,
        summaries: robot_ipc.inbox()?,
        admin: robot_ipc.inbox()?,
    };
    let mut set = ServiceSet {
        config: config.clone(),
        run_dir: out_dir.to_path_buf(),
        processes: Vec::new(),
        ports: Some(LauncherPorts::open(robot_ipc)?),
        started: false,
        swap: None,
        retiring: Vec::new(),
        learner_generation: config.learner.generation,
    };
    for role in Role::SERVICE_SET {
        let extra = match role {
            Role::Learner => vec![
                "--generation".to_string(),
                config.learner.generation.to_string(),
            ],
            _ => Vec::new(),
        };
        set.processes.push(Supervised::start(
            role,
            executable(role, config.bridge.kind)?,
            &config_file,
            extra,
        )?);
    }

    let ready_deadline = Instant::now() + Duration::from_secs(30);
    let mut summaries: Vec<EpisodeSummary> = Vec::new();
    let (episodes, runs) = (config.run.episodes, config.run.runs);
    // Runs in flight (`run.in_flight`) complete in any order; a lane is done with the
    // completion of its last run (one that a respawned watchdog judged complete before it
    // died may come without a summary, so earlier runs are not counted).
    let lanes = config.run.lanes() as u32;
    let mut lane_done = vec![false; lanes as usize];
    let mut failure: Option<anyhow::Error> = None;
    // The launcher is off the per-step path: it blocks, whatever the services do.
    let inboxes: [&dyn Wakeable; 3] = [&reports.lifecycle, &reports.summaries, &reports.admin];
    let end = wait_loop(
        &inboxes,
        Ticks::Every(SUPERVISOR_TICK),
        WaitSettings::BLOCK,
        |_| {
            let mut step = || -> Result<bool> {
                let ready = set.handle_lifecycle(&reports.lifecycle)?;
                if !set.started {
                    if set.all_running() {
                        set.started = true;
                        set.ports().send_control(ControlKind::Start);
                        let pids: Vec<(Role, u32)> =
                            set.processes.iter().map(|p| (p.role, p.pid)).collect();
                        tracing::info!(robot = %set.config.robot, ?pids, "service set ready");
                    } else if let Some((role, program, status)) =
                        set.processes.iter_mut().find_map(|p| {
                            let status = p.child.as_mut().and_then(|c| c.try_wait().ok().flatten());
                            status.map(|s| (p.role, p.program(), s))
                        })
                    {
                        bail!(
                            "{role} ({program}) {} before it was ready",
                            describe_status(status)
                        );
                    } else if Instant::now() > ready_deadline {
                        let missing: Vec<&str> = set
                            .processes
                            .iter()
                            .filter(|p| p.state != ProcessState::Running)
                            .map(|p| p.role.as_str())
                            .collect();
                        bail!("not ready after 30 s: {}", missing.join(", "));
                    }
                    return Ok(false);
                }
                let mut complete = false;
                let mut write_error = None;
                reports.summaries.drain(|s| {
                if !quiet {
                    let capped = if s.capped != 0 { ", capped" } else { "" };
                    let disturbed = if s.safe_stops + s.idle_steps > 0 {
                        format!(", {} safe stops, {} idle steps", s.safe_stops, s.idle_steps)
                    } else {
                        String::new()
                    };
                    let run = if runs > 1 {
                        format!("run {:>3}/{runs} ", s.run + 1)
                    } else {
                        String::new()
                    };
                    println!(
                        "{run}episode {:>3}/{episodes}: {:>4} steps, {:>2} resets{capped}{disturbed}",
                        s.episode, s.steps, s.resets,
                    );
                }
                if let Err(e) = log.append(s) {
                    write_error = Some(e);
                }
                if s.run_complete != 0 && s.run + lanes >= runs {
                    lane_done[config.run.lane_of(s.run)] = true;
                }
                complete |= lane_done.iter().all(|done| *done);
                summaries.push(*s);
            })?;
                if let Some(e) = write_error {
                    return Err(e.context(format!("cannot write {}", episodes_csv.display())));
                }
                let mut requests = Vec::new();
                reports.admin.drain(|r| requests.push(*r))?;
                for request in requests {
                    set.handle_admin(&request);
                }
                set.finish_swap(&ready);
                set.reap_retiring();
                set.ports().poll_taps();
                if let Some(chaos) = chaos.as_mut() {
                    chaos.step(&mut set, &ready)?;
                }
                set.supervise()?;
                set.publish_status(summaries.len() as u32);
                Ok(complete)
            };
            match step() {
                Ok(true) => Next::End(LoopEnd::Finished),
                Ok(false) => Next::Wait,
                Err(e) => {
                    failure = Some(e);
                    Next::End(LoopEnd::Failed(String::new()))
                }
            }
        },
    );
    drop(reports);
    let restarts = set.processes.iter().map(|p| (p.role, p.restarts)).collect();
    let pids = set
        .processes
        .iter()
        .flat_map(|p| p.all_pids.iter().copied())
        .collect();
    set.shutdown();
    let recording = recorder
        .map(crate::recorder::RecorderProcess::finish)
        .transpose();
    if let Some(e) = failure {
        return Err(e);
    }
    let recording = recording?;
    let interrupted = matches!(end, LoopEnd::Interrupted | LoopEnd::Terminated);
    Ok(RunReport {
        recording,
        summaries,
        interrupted,
        elapsed: started.elapsed(),
        episodes_csv,
        run_dir: out_dir.to_path_buf(),
        restarts,
        pids,
        chaos,
    })
}
