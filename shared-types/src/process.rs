//! What every process of the set does the same way: its command line, logging, loading the
//! resolved config, reporting readiness to the launcher, and exiting with a meaningful status.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::prelude::{ipc, CallbackProgression, WaitSetBuilder};

use crate::clock::monotonic_ns;
use crate::config::{RobotConfig, WaitMode, WaitSettings};
use crate::exit;
use crate::ipc::{IpcError, Outbox, RobotIpc, Wakeable};
use crate::names::Role;
use crate::payloads::{Lifecycle, LifecycleState, StartMode};

/// The command line every service process takes.
#[derive(Debug, Clone, clap::Args)]
pub struct ServiceArgs {
    /// The robot's resolved config file (the launcher writes it to the run folder).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// State to continue from after a respawn (written by the launcher).
    #[arg(long, value_name = "FILE")]
    pub resume: Option<PathBuf>,
}

impl ServiceArgs {
    /// The run folder: where the resolved config lives, and the motor log and resume files.
    pub fn run_dir(&self) -> PathBuf {
        self.config
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."))
    }
}

/// Logs go to stderr through tracing (iceoryx2's own logs included); `PHOTOTAXIS_LOG` takes
/// an env-filter (e.g. `debug`, `phototaxis=debug,iceoryx2=warn`).
pub fn init_logging(default_filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("PHOTOTAXIS_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// Prints `message` and exits with `code` (see [`crate::exit`]).
pub fn fail(role: Role, code: i32, message: impl std::fmt::Display) -> ! {
    eprintln!("{role}: error: {message}");
    std::process::exit(code)
}

/// Loads the resolved config, or exits with [`exit::BAD_CONFIG`].
pub fn load_config(role: Role, path: &Path) -> RobotConfig {
    RobotConfig::load(path).unwrap_or_else(|e| fail(role, exit::BAD_CONFIG, e))
}

/// Unwraps an iceoryx2 result, or exits with [`exit::IPC_FAILURE`].
pub fn ipc_or_exit<T>(role: Role, result: Result<T, IpcError>) -> T {
    result.unwrap_or_else(|e| fail(role, exit::IPC_FAILURE, e))
}

/// A started service process: its config, its node and its lifecycle reports.
#[derive(Debug)]
pub struct ServiceProcess {
    pub role: Role,
    pub config: RobotConfig,
    pub ipc: RobotIpc,
    lifecycle: Outbox<Lifecycle>,
    generation: u64,
    mode: StartMode,
    run_dir: PathBuf,
    started: Instant,
}

impl ServiceProcess {
    /// Logging, config and node; exits with the matching status when one of them fails.
    pub fn start(role: Role, args: &ServiceArgs) -> Self {
        let started = Instant::now();
        init_logging("warn");
        let config = load_config(role, &args.config);
        let ipc = ipc_or_exit(role, RobotIpc::open(&config.robot, &config.prefix(), role));
        let lifecycle = ipc_or_exit(role, ipc.outbox::<Lifecycle>());
        Self {
            role,
            config,
            ipc,
            lifecycle,
            generation: 0,
            mode: StartMode::Fresh,
            run_dir: args.run_dir(),
            started,
        }
    }

    /// The state to resume from, if the launcher passed one; exits with
    /// [`exit::BAD_CONFIG`] when the file is unreadable.
    pub fn resume_state<T: serde::de::DeserializeOwned>(&self, args: &ServiceArgs) -> Option<T> {
        let path = args.resume.as_ref()?;
        match crate::resume::read(path) {
            Ok(state) => {
                tracing::info!(role = %self.role, path = %path.display(), "resuming");
                Some(state)
            }
            Err(e) => fail(self.role, exit::BAD_CONFIG, e),
        }
    }

    /// What the process started from, for its ready report.
    pub fn set_start_mode(&mut self, mode: StartMode) {
        self.mode = mode;
    }

    pub fn set_generation(&mut self, generation: u64) {
        self.generation = generation;
    }

    /// Tells the launcher this process's ports are open (call after creating them all).
    pub fn report_ready(&self) {
        self.report(LifecycleState::Ready);
        tracing::info!(role = %self.role, robot = %self.config.robot, "ready");
    }

    /// Tells the launcher this process is ending, and leaves what it used in the run folder
    /// (see [`crate::measure::Usage`]).
    pub fn report_stopping(&self) {
        self.report(LifecycleState::Stopping);
        let usage = crate::measure::Usage::of_this_process(self.role.as_str(), self.started);
        if let Err(e) = usage.write(&self.run_dir) {
            tracing::warn!("cannot write the usage file: {e}");
        }
    }

    fn report(&self, state: LifecycleState) {
        let report = Lifecycle {
            stamp_ns: monotonic_ns(),
            generation: self.generation,
            pid: std::process::id(),
            role: self.role as u32,
            state: state as u32,
            mode: self.mode as u32,
        };
        if let Err(e) = self.lifecycle.send(report) {
            tracing::warn!("cannot report {state:?}: {e}");
        }
    }

    /// How this process waits, from `ipc.wait` and its override.
    pub fn wait_settings(&self) -> WaitSettings {
        self.config.ipc.wait_for(self.role)
    }

    /// Unwraps an iceoryx2 result, or exits with [`exit::IPC_FAILURE`].
    pub fn ipc<T>(&self, result: Result<T, IpcError>) -> T {
        ipc_or_exit(self.role, result)
    }
}

/// Why a process's wait loop ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LoopEnd {
    /// SIGTERM.
    Terminated,
    /// SIGINT.
    Interrupted,
    /// The process decided to end (e.g. the launcher's stop).
    Finished,
    /// A fatal error.
    Failed(String),
}

/// What the body of a wait loop wants next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Next {
    Wait,
    End(LoopEnd),
}

/// When a wait loop wakes without a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ticks {
    Never,
    /// Housekeeping (checks, timeouts): a tick may come a little late.
    Every(Duration),
    /// A control period: in the polling modes the loop polls up to each tick instead of
    /// sleeping through it, so ticks come on time (the OS timer alone is off by up to a
    /// millisecond).
    OnTime(Duration),
}

impl Ticks {
    fn interval(self) -> Option<Duration> {
        match self {
            Ticks::Never => None,
            Ticks::Every(d) | Ticks::OnTime(d) => Some(d),
        }
    }
}

/// How far early a sleep may end, at worst.
const TIMER_SLACK: Duration = Duration::from_millis(1);

/// Waits on `inboxes` the way `wait` says until a sample arrives or a tick is due, then
/// calls `on_wake(ticked)`. The body drains its inboxes itself; the loop consumes their
/// wake-ups. Ends on SIGTERM, SIGINT or when the body says so.
pub fn wait_loop(
    inboxes: &[&dyn Wakeable],
    ticks: Ticks,
    wait: WaitSettings,
    mut on_wake: impl FnMut(bool) -> Next,
) -> LoopEnd {
    let interval = ticks.interval();
    let waitset = match WaitSetBuilder::new().create::<ipc::Service>() {
        Ok(w) => w,
        Err(e) => return LoopEnd::Failed(format!("cannot create WaitSet: {e:?}")),
    };
    let mut guards = Vec::with_capacity(inboxes.len());
    for inbox in inboxes {
        match waitset.attach_notification(inbox.listener()) {
            Ok(g) => guards.push(g),
            Err(e) => return LoopEnd::Failed(format!("cannot attach listener: {e:?}")),
        }
    }
    if wait.mode == WaitMode::Block {
        let tick = match interval.map(|d| waitset.attach_interval(d)).transpose() {
            Ok(t) => t,
            Err(e) => return LoopEnd::Failed(format!("cannot attach interval: {e:?}")),
        };
        loop {
            let mut ticked = false;
            let mut consumed = Ok(());
            let result = waitset.wait_and_process_once(|id| {
                ticked |= tick.as_ref().is_some_and(|t| id.has_event_from(t));
                for (inbox, guard) in inboxes.iter().zip(&guards) {
                    if id.has_event_from(guard) && consumed.is_ok() {
                        consumed = inbox.consume_wakeups();
                    }
                }
                CallbackProgression::Continue
            });
            if let Some(end) = end_of(result) {
                return end;
            }
            if let Err(e) = consumed {
                return LoopEnd::Failed(e.to_string());
            }
            if let Next::End(end) = on_wake(ticked) {
                return end;
            }
        }
    }
    // Polling: ticks are kept here, on the monotonic clock.
    let on_time = matches!(ticks, Ticks::OnTime(_));
    let mut next_tick = interval.map(|d| Instant::now() + d);
    let mut last_sample = Instant::now();
    loop {
        let now = Instant::now();
        let ticked = next_tick.is_some_and(|t| now >= t);
        let pending = inboxes.iter().any(|inbox| inbox.has_pending());
        if ticked || pending {
            if let (true, Some(d), Some(t)) = (ticked, interval, next_tick.as_mut()) {
                // A late tick is not made up for with a burst.
                *t = (*t + d).max(now);
            }
            // Only samples make the next one likely soon; a tick does not.
            if pending {
                last_sample = now;
            }
            if let Next::End(end) = on_wake(ticked) {
                return end;
            }
            continue;
        }
        if let Some(end) = requested_end() {
            return end;
        }
        let until_tick = next_tick.map(|t| t.saturating_duration_since(now));
        let tick_near = on_time && until_tick.is_some_and(|d| d <= wait.spin + TIMER_SLACK);
        if wait.mode == WaitMode::Adaptive && now - last_sample >= wait.spin && !tick_near {
            // Wake-ups are consumed before the last look, so a sample sent after that look
            // finds the listener idle and notifies it.
            if let Err(e) = inboxes.iter().try_for_each(|inbox| inbox.consume_wakeups()) {
                return LoopEnd::Failed(e.to_string());
            }
            if inboxes.iter().any(|inbox| inbox.has_pending()) {
                continue;
            }
            let timeout = match until_tick {
                None => Duration::MAX,
                // Wake early enough to poll up to the tick.
                Some(d) if on_time => d.saturating_sub(wait.spin + TIMER_SLACK),
                Some(d) => d,
            };
            let result = waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout);
            if let Some(end) = end_of(result) {
                return end;
            }
        } else {
            std::thread::yield_now();
        }
    }
}

/// How a WaitSet wait ends the loop, if it does.
fn end_of(
    result: Result<iceoryx2::waitset::WaitSetRunResult, iceoryx2::waitset::WaitSetRunError>,
) -> Option<LoopEnd> {
    use iceoryx2::waitset::WaitSetRunResult;
    match result {
        Ok(WaitSetRunResult::TerminationRequest) => Some(LoopEnd::Terminated),
        // Any signal interrupts the wait, also the SIGCONT that resumes a stopped process
        // (Ctrl-Z and `fg`, a debugger): only SIGINT and SIGTERM end the loop.
        Ok(WaitSetRunResult::Interrupt) => requested_end(),
        Ok(_) => None,
        Err(e) => Some(LoopEnd::Failed(format!("WaitSet failed: {e:?}"))),
    }
}

/// SIGTERM or SIGINT, as iceoryx2's own waits see them (for a process busy outside its
/// wait loop, e.g. waiting on a device).
pub fn requested_end() -> Option<LoopEnd> {
    use iceoryx2_bb_posix::signal::{NonFatalFetchableSignal, SignalHandler};
    match SignalHandler::last_signal() {
        Some(NonFatalFetchableSignal::Terminate) => Some(LoopEnd::Terminated),
        Some(NonFatalFetchableSignal::Interrupt) => Some(LoopEnd::Interrupted),
        _ => None,
    }
}

/// Exits the process according to how its loop ended.
pub fn exit_after(role: Role, end: LoopEnd) -> ! {
    match end {
        LoopEnd::Terminated | LoopEnd::Interrupted | LoopEnd::Finished => {
            tracing::info!(%role, ?end, "stopped");
            std::process::exit(exit::OK)
        }
        LoopEnd::Failed(message) => fail(role, exit::RUNTIME_FAILURE, message),
    }
}

/// The fields of `/proc/<pid>/stat` after the command, the state (field 3 in proc(5)) first.
fn stat_fields(pid: u32) -> Option<Vec<String>> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    Some(
        stat.rsplit(')')
            .next()?
            .split_whitespace()
            .map(String::from)
            .collect(),
    )
}

/// True while process `pid` exists and is not a zombie (it has not ended).
pub fn is_alive(pid: u32) -> bool {
    let fields = stat_fields(pid).unwrap_or_default();
    !matches!(
        fields.first().map(String::as_str),
        None | Some("Z") | Some("X")
    )
}

/// CPU time (user + system) process `pid` used so far, in clock ticks.
pub fn cpu_ticks(pid: u32) -> Option<u64> {
    let fields = stat_fields(pid)?;
    // utime and stime are fields 14 and 15 in proc(5).
    Some(fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?)
}

/// Pids of the direct children of `pid`.
pub fn children_of(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// File name of the executable process `pid` runs.
pub fn exe_name(pid: u32) -> Option<String> {
    std::fs::read_link(format!("/proc/{pid}/exe"))
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
}
