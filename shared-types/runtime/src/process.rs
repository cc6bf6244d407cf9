//! What every process of the set does the same way: its command line, logging, loading the
//! resolved config, reporting readiness to the launcher, and exiting with a meaningful status.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::prelude::{ipc, CallbackProgression, WaitSetBuilder};

use crate::ipc::{IpcError, Outbox, RobotIpc, Wakeable};
use crate::send_count::Woken;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{RobotConfig, WaitMode, WaitSettings, Wake};
use phototaxis_types::exit;
use phototaxis_types::names::Role;
use phototaxis_types::payloads::{Lifecycle, LifecycleState, StartMode};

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
/// an env-filter (e.g. `debug`, `phototaxis=debug,iceoryx2=warn`). Colours only on a
/// terminal: a log written to a file or a pipe carries no escape sequences.
pub fn init_logging(default_filter: &str) {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_env("PHOTOTAXIS_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        // A stderr whose reader has gone (a closed pipe) loses the line; the default would
        // report that on stderr with `eprintln!`, which panics there.
        .log_internal_errors(false)
        .with_writer(std::io::stderr)
        .try_init();
}

/// Prints `message` and exits with `code` (see [`phototaxis_types::exit`]).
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
    /// [`exit::BAD_CONFIG`] when the file is unreadable, or when the set has several runs in
    /// flight (`run.in_flight`): one resume sample holds one lane's state, not all of them.
    pub fn resume_state<T: serde::de::DeserializeOwned>(&self, args: &ServiceArgs) -> Option<T> {
        let path = args.resume.as_ref()?;
        if self.config.run.lanes() > 1 {
            fail(
                self.role,
                exit::BAD_CONFIG,
                format!(
                    "{} cannot resume with several runs in flight (run.in_flight)",
                    self.role
                ),
            );
        }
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
/// wake-ups. An inbox that is not [`Wakeable::wanted`] does not wake the loop (the body
/// still drains it whenever it runs). Ends on SIGTERM, SIGINT or when the body says so.
pub fn wait_loop(
    inboxes: &[&dyn Wakeable],
    ticks: Ticks,
    wait: WaitSettings,
    mut on_wake: impl FnMut(bool) -> Next,
) -> LoopEnd {
    let futex = wait.wake == Wake::Futex;
    let create = || {
        WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| LoopEnd::Failed(format!("cannot create WaitSet: {e:?}")))
    };
    // Woken by events: a WaitSet, and a second one when an inbox is lazy, without the lazy
    // ones (a listener left notified would end every wait at once).
    let any_lazy = inboxes.iter().any(|inbox| inbox.is_lazy());
    let (every, eager) = match (
        (!futex).then(create).transpose(),
        (!futex && any_lazy).then(create).transpose(),
    ) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(e), _) | (_, Err(e)) => return e,
    };
    let attach = |waitset, lazy_too: bool| {
        let mut guards = Vec::with_capacity(inboxes.len());
        for (index, inbox) in inboxes.iter().enumerate() {
            if lazy_too || !inbox.is_lazy() {
                match iceoryx2::waitset::WaitSet::attach_notification(waitset, inbox.listener()) {
                    Ok(g) => guards.push((index, g)),
                    Err(e) => {
                        return Err(LoopEnd::Failed(format!("cannot attach listener: {e:?}")))
                    }
                }
            }
        }
        Ok(guards)
    };
    let every_guards = match every.as_ref().map(|w| attach(w, true)).transpose() {
        Ok(g) => g.unwrap_or_default(),
        Err(e) => return e,
    };
    let eager_guards = match eager.as_ref().map(|w| attach(w, false)).transpose() {
        Ok(g) => g.unwrap_or_default(),
        Err(e) => return e,
    };
    // Woken by futexes: the counts of the wanted inboxes, gathered anew before each sleep.
    let mut watched = Vec::with_capacity(inboxes.len());
    // Ticks are kept here, on the monotonic clock, in every mode.
    let interval = ticks.interval();
    let on_time = matches!(ticks, Ticks::OnTime(_));
    let mut next_tick = interval.map(|d| Instant::now() + d);
    // True when a tick is due at `now`, and then the next one is set.
    let take_tick = |next_tick: &mut Option<Instant>, now: Instant| {
        let ticked = next_tick.is_some_and(|t| now >= t);
        if let (true, Some(d), Some(t)) = (ticked, interval, next_tick.as_mut()) {
            // A late tick is not made up for with a burst.
            *t = (*t + d).max(now);
        }
        ticked
    };
    let mut last_sample = Instant::now();
    loop {
        let now = Instant::now();
        // Blocking on events: the listeners say when a sample came. Otherwise the send counts
        // are looked at, and a listener stays notified, so senders skip the notifier's
        // system call.
        let pending = (wait.mode != WaitMode::Block || futex)
            && inboxes
                .iter()
                .any(|inbox| inbox.wanted() && inbox.has_pending());
        let until_tick = next_tick.map(|t| t.saturating_duration_since(now));
        if pending || until_tick == Some(Duration::ZERO) {
            let ticked = take_tick(&mut next_tick, now);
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
        let tick_near = on_time && until_tick.is_some_and(|d| d <= wait.spin + TIMER_SLACK);
        let block = match wait.mode {
            WaitMode::Block => true,
            WaitMode::Adaptive => now - last_sample >= wait.spin && !tick_near,
            WaitMode::Yield => false,
        };
        if !block {
            std::thread::yield_now();
            continue;
        }
        let timeout = match until_tick {
            None => None,
            // Polling, wake early enough to poll up to the tick.
            Some(d) if on_time && wait.mode != WaitMode::Block => {
                Some(d.saturating_sub(wait.spin + TIMER_SLACK))
            }
            Some(d) => Some(d),
        };
        if futex {
            watched.clear();
            watched.extend(
                inboxes
                    .iter()
                    .filter(|inbox| inbox.wanted())
                    .map(|inbox| inbox.send_count()),
            );
            if let (true, Some(timeout)) = (watched.is_empty(), timeout) {
                // Nothing to wait on but the clock (a loop of ticks only).
                std::thread::sleep(timeout);
                continue;
            }
            // What changed (or the tick) is taken at the top of the loop.
            match crate::send_count::wait_for_change(&watched, timeout) {
                Ok(Woken::Interrupted) => {
                    if let Some(end) = requested_end() {
                        return end;
                    }
                }
                Ok(_) => {}
                Err(e) => return LoopEnd::Failed(e.to_string()),
            }
            continue;
        }
        let every = every.as_ref().expect("a WaitSet when woken by events");
        let everything = inboxes.iter().all(|inbox| inbox.wanted());
        // Only a lazy inbox can be unwanted, so then there is the eager WaitSet.
        let (waitset, guards) = match (everything, &eager) {
            (false, Some(eager)) => (eager, &eager_guards),
            _ => (every, &every_guards),
        };
        // Wake-ups are consumed before the last look, so a sample sent after that look finds
        // the listener idle and notifies it. Blocking, only those that may be left over: the
        // lazy ones (every wait consumes what woke it).
        let stale = |inbox: &&&dyn Wakeable| match wait.mode {
            WaitMode::Block => inbox.is_lazy() && everything,
            _ => inbox.wanted(),
        };
        let mut looked = inboxes.iter().filter(stale).peekable();
        if looked.peek().is_some() {
            if let Err(e) = inboxes
                .iter()
                .filter(stale)
                .try_for_each(|inbox| inbox.consume_wakeups())
            {
                return LoopEnd::Failed(e.to_string());
            }
            if looked.any(|inbox| inbox.has_pending()) {
                // Polling, the next look takes it.
                if wait.mode == WaitMode::Block {
                    let ticked = take_tick(&mut next_tick, Instant::now());
                    if let Next::End(end) = on_wake(ticked) {
                        return end;
                    }
                }
                continue;
            }
        }
        let timeout = timeout.unwrap_or(Duration::MAX);
        let mut consumed = Ok(());
        if guards.is_empty() && timeout != Duration::MAX {
            // Nothing to wait on but the clock (a loop of ticks only).
            std::thread::sleep(timeout);
        } else {
            let result = waitset.wait_and_process_once_with_timeout(
                |id| {
                    // Blocking, what woke the loop is consumed now; polling, before it blocks.
                    if wait.mode == WaitMode::Block {
                        for (index, guard) in guards {
                            if id.has_event_from(guard) && consumed.is_ok() {
                                consumed = inboxes[*index].consume_wakeups();
                            }
                        }
                    }
                    CallbackProgression::Continue
                },
                timeout,
            );
            if let Some(end) = end_of(result) {
                return end;
            }
        }
        if let Err(e) = consumed {
            return LoopEnd::Failed(e.to_string());
        }
        if wait.mode == WaitMode::Block {
            let ticked = take_tick(&mut next_tick, Instant::now());
            if let Next::End(end) = on_wake(ticked) {
                return end;
            }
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

/// The CPUs this process may run on, lowest first.
pub fn usable_cpus() -> Result<Vec<usize>, String> {
    use nix::sched::{sched_getaffinity, CpuSet};
    let allowed = sched_getaffinity(nix::unistd::Pid::from_raw(0))
        .map_err(|e| format!("cannot read this process's CPUs: {e}"))?;
    Ok((0..CpuSet::count())
        .filter(|&cpu| allowed.is_set(cpu).unwrap_or(false))
        .collect())
}

/// Keeps this thread, and every process it starts from now on, on `cpus` (`ipc.cpus`;
/// empty: no change). The error names a CPU this process may not use.
pub fn run_on_cpus(cpus: &[usize]) -> Result<(), String> {
    use nix::sched::{sched_setaffinity, CpuSet};
    use nix::unistd::Pid;
    if cpus.is_empty() {
        return Ok(());
    }
    let usable = usable_cpus()?;
    let mut set = CpuSet::new();
    for &cpu in cpus {
        if !usable.contains(&cpu) {
            return Err(format!(
                "ipc.cpus: CPU {cpu} is not one this process may run on (those are {usable:?})"
            ));
        }
        set.set(cpu)
            .map_err(|e| format!("ipc.cpus: CPU {cpu}: {e}"))?;
    }
    sched_setaffinity(Pid::from_raw(0), &set)
        .map_err(|e| format!("ipc.cpus: cannot run on CPUs {cpus:?}: {e}"))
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

/// A process watched through a pidfd: the descriptor turns readable when the process ends
/// (a zombie included), so a look is one `poll` instead of a /proc read, and once it is open
/// a new process that got the same pid is not taken for the one that ended. Where pidfds
/// are not to be had (Linux before 5.3, a seccomp filter, no descriptors left) the process
/// is looked at through /proc instead.
#[derive(Debug)]
pub struct Watched {
    pid: u32,
    fd: Option<std::os::fd::OwnedFd>,
}

impl Watched {
    /// Watches process `pid`; `None` when there is no such process.
    pub fn open(pid: u32) -> Option<Self> {
        let id = rustix::process::Pid::from_raw(i32::try_from(pid).ok()?)?;
        match rustix::process::pidfd_open(id, rustix::process::PidfdFlags::empty()) {
            Ok(fd) => Some(Self { pid, fd: Some(fd) }),
            Err(rustix::io::Errno::SRCH) => None,
            Err(e) => {
                static WARNED: std::sync::Once = std::sync::Once::new();
                WARNED.call_once(|| {
                    tracing::warn!("cannot open a pidfd ({e}): processes are watched through /proc")
                });
                is_alive(pid).then_some(Self { pid, fd: None })
            }
        }
    }

    /// True once the process has ended. A look that fails asks /proc.
    pub fn has_ended(&self) -> bool {
        use rustix::event::{poll, PollFd, PollFlags, Timespec};
        let Some(fd) = &self.fd else {
            return !is_alive(self.pid);
        };
        let mut fds = [PollFd::new(fd, PollFlags::IN)];
        let now = Timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        match poll(&mut fds, Some(&now)) {
            Ok(_) => !fds[0].revents().is_empty(),
            Err(_) => !is_alive(self.pid),
        }
    }
}

/// CPU time process `pid` has used so far (every thread's, those that ended included), in
/// nanoseconds: its CPU-time clock, not the 10 ms ticks of `/proc/<pid>/stat`, which are too
/// coarse for an idle process over a few seconds.
pub fn cpu_time_ns(pid: u32) -> Option<u64> {
    let pid = nix::unistd::Pid::from_raw(i32::try_from(pid).ok()?);
    read_ns(nix::time::clock_getcpuclockid(pid).ok()?)
}

/// Nanoseconds on `clock` (a process's or thread's CPU-time clock).
pub fn read_ns(clock: nix::time::ClockId) -> Option<u64> {
    let now = nix::time::clock_gettime(clock).ok()?;
    Some(now.tv_sec() as u64 * 1_000_000_000 + now.tv_nsec() as u64)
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

#[cfg(test)]
mod tests {
    use super::*;
    use phototaxis_types::payloads::{ControlCommand, SensorSample};
    use std::sync::mpsc;

    fn command(seq: u64) -> ControlCommand {
        ControlCommand {
            seq,
            stamp_ns: 0,
            argument: 0,
            kind: 0,
            reserved: 0,
        }
    }

    /// A blocking loop over an eager inbox (control) and a lazy one (samples): what the
    /// loop's body saw at each wake, while another thread sends as `plan` says.
    fn wakes_for(
        prefix: &str,
        wake: Wake,
        lazy_wanted: bool,
        plan: &[&str],
    ) -> Vec<(usize, usize)> {
        let robot = "lazytest";
        let ipc = RobotIpc::open(robot, prefix, Role::Bridge).expect("node");
        let control = ipc.inbox::<ControlCommand>().expect("control inbox");
        let samples = crate::ipc::Lazy::new(ipc.inbox::<SensorSample>().expect("sample inbox"));
        samples.set_wanted(lazy_wanted);
        let (ready_tx, ready_rx) = mpsc::channel();
        let (go_tx, go_rx) = mpsc::channel::<()>();
        let (done_tx, done_rx) = mpsc::channel::<()>();
        let (prefix_owned, plan): (String, Vec<String>) =
            (prefix.into(), plan.iter().map(|s| s.to_string()).collect());
        let sender = std::thread::spawn(move || {
            let ipc = RobotIpc::open(robot, &prefix_owned, Role::Launcher).expect("node");
            let commands = ipc.outbox::<ControlCommand>().expect("control outbox");
            let sample_out = ipc.outbox::<SensorSample>().expect("sample outbox");
            ready_tx.send(()).unwrap();
            for (seq, what) in plan.iter().enumerate() {
                // The loop's body answers each wake; the plan goes on once it has.
                let _ = go_rx.recv_timeout(Duration::from_millis(200));
                match what.as_str() {
                    "sample" => sample_out.send(SensorSample::healthy(seq as u64, [60.0; 3])),
                    _ => commands.send(command(seq as u64)),
                }
                .expect("send");
            }
            // A publisher's samples go with it: it stays until they were taken.
            let _ = done_rx.recv_timeout(Duration::from_secs(30));
        });
        ready_rx.recv().unwrap();
        let _ = go_tx.send(());
        let (mut seen, mut wakes) = ((0, 0), Vec::new());
        let end = wait_loop(
            &[&control, &samples],
            Ticks::Every(Duration::from_secs(10)),
            WaitSettings {
                wake,
                ..WaitSettings::BLOCK
            },
            |_| {
                seen.0 += control.drain(|_| {}).unwrap();
                seen.1 += samples.drain(|_| {}).unwrap();
                wakes.push(seen);
                let _ = go_tx.send(());
                if seen.0 + seen.1 == 3 {
                    Next::End(LoopEnd::Finished)
                } else {
                    Next::Wait
                }
            },
        );
        let _ = done_tx.send(());
        sender.join().unwrap();
        assert_eq!(end, LoopEnd::Finished);
        drop((control, samples, ipc));
        crate::ipc::remove_leftover_files(prefix);
        wakes
    }

    #[test]
    fn cpu_time_grows_by_the_time_spent_computing() {
        let me = std::process::id();
        let before = cpu_time_ns(me).expect("this process's CPU clock");
        // Until this thread has had 20 ms of CPU, however busy the machine is.
        let thread_ns =
            || read_ns(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID).expect("thread clock");
        let (start, deadline) = (thread_ns(), Instant::now() + Duration::from_secs(60));
        let mut x = 0u64;
        while thread_ns() - start < 20_000_000 && Instant::now() < deadline {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        let spent = cpu_time_ns(me).unwrap().checked_sub(before);
        assert!(
            spent.is_some_and(|ns| ns >= 20_000_000),
            "the process's CPU clock went from {before} by {spent:?} ns"
        );
        assert!(cpu_time_ns(u32::MAX).is_none());
    }

    #[test]
    fn a_watched_process_is_seen_to_end_and_a_missing_one_cannot_be_watched() {
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .expect("sleep");
        let watched = Watched::open(child.id()).expect("a running child");
        assert!(!watched.has_ended());
        child.kill().unwrap();
        // Not reaped yet: a zombie has ended too.
        let deadline = Instant::now() + Duration::from_secs(30);
        while !watched.has_ended() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(watched.has_ended(), "the killed child, not reaped yet");
        child.wait().unwrap();
        assert!(Watched::open(child.id()).is_none(), "a reaped pid");
    }

    #[test]
    fn a_lazy_inbox_wakes_the_loop_only_while_it_is_wanted() {
        for wake in [Wake::Event, Wake::Futex] {
            let prefix = format!("px_test_lazy_{}_{wake}", std::process::id());
            // Unwanted: the samples wait for the control command that wakes the loop.
            let wakes = wakes_for(
                &format!("{prefix}a"),
                wake,
                false,
                &["sample", "sample", "control"],
            );
            assert_eq!(wakes.last(), Some(&(1, 2)), "{wake}: {wakes:?}");
            assert!(
                wakes.iter().all(|w| w.0 == 1),
                "{wake}: woken by a sample: {wakes:?}"
            );
            // Wanted: each sample wakes it.
            let wakes = wakes_for(
                &format!("{prefix}b"),
                wake,
                true,
                &["sample", "control", "sample"],
            );
            assert_eq!(wakes.last(), Some(&(1, 2)), "{wake}: {wakes:?}");
            assert!(
                wakes.contains(&(0, 1)),
                "{wake}: not woken by the first sample: {wakes:?}"
            );
        }
    }
}
