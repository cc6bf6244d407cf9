//! `phototaxis bench`: how fast the loop is, against baselines measured in the same run.
//!
//! Baselines: a ring of four processes passing the project's frame payload over iceoryx2
//! (the same streams and wait loop the set uses, with no service logic) and over Unix
//! datagram sockets; in the polling modes also a ring of five, as many as the set's loop,
//! and the set's own shape (a ring of four with the fifth process beside it).
//! Then the service set itself in lockstep in each wait mode (every hop timed by the bridge,
//! see [`phototaxis_runtime::measure`]), one run at a time and with [`IN_FLIGHT`] runs in
//! flight (`run.in_flight`: the experiment's throughput), the library path without IPC, the
//! learner's decide + update, the real-time period at 1 ms and 10 ms, and the idle robot at
//! the paper's 450 ms period. Sets run as `phototaxis run` child processes, as a user starts
//! them; every figure is printed with the ratio it is judged by and written as CSV.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use phototaxis_runtime::ipc::{RobotIpc, Wakeable};
use phototaxis_runtime::liveness::{children_of, cpu_time_ns, exe_name};
use phototaxis_runtime::measure::{self, Distribution, LatencyRow, Usage};
use phototaxis_runtime::wait::{wait_loop, LoopEnd, Next, Ticks};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{RobotConfig, SeedStream, WaitMode, WaitSettings, Wake};
use phototaxis_types::exit;
use phototaxis_types::payloads::RawFrame;
use phototaxis_types::Role;

use phototaxis_learner::Learner;

/// How a ring passes its frame on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    Iceoryx2,
    #[value(name = "unix-datagram")]
    Unix,
}

impl Transport {
    fn as_str(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Unix => "unix-datagram",
        }
    }
}

/// One member of a benchmark ring (the hidden `phototaxis ring-node`).
#[derive(Debug, Clone, clap::Args)]
pub struct RingNode {
    #[arg(long, value_enum)]
    pub transport: Transport,
    #[arg(long, value_enum)]
    pub wait: WaitMode,
    /// This node's place in the ring; node 0 starts each loop and times it.
    #[arg(long)]
    pub index: usize,
    #[arg(long, default_value_t = 4)]
    pub nodes: usize,
    /// Timed loops (after a tenth as many warm-up loops).
    #[arg(long)]
    pub loops: u64,
    /// Names the ring's services and sockets (unique per ring).
    #[arg(long)]
    pub tag: String,
    /// Folder for the ring's results.
    #[arg(long, value_name = "DIR")]
    pub dir: PathBuf,
    #[arg(long, default_value_t = 200)]
    pub spin_us: u64,
    /// What wakes a blocked iceoryx2 node.
    #[arg(long, value_enum, default_value_t = Wake::Event)]
    pub wake: Wake,
    /// The one CPU this node runs on (default: any).
    #[arg(long)]
    pub cpu: Option<usize>,
    /// The set's shape (at least five nodes): the last of the `nodes` is a branch beside the
    /// ring, reading what node 1 sends to node 2 and answering node 0, which starts a loop only when both the
    /// ring and the branch have answered the last (as the watchdog's verdict beside the
    /// learner and the actuator).
    #[arg(long)]
    pub fork: bool,
}

/// A frame whose `seq` is `u64::MAX` tells the ring to end.
const END: u64 = u64::MAX;
/// Node 0 sends the first frame again this often until it comes round: the other nodes
/// may not have opened their ends yet.
const KICK: Duration = Duration::from_millis(20);

fn ring_frame(seq: u64) -> RawFrame {
    RawFrame {
        seq,
        stamp_ns: monotonic_ns(),
        light: [60.0; 3],
        pose: [0.0; 3],
        episode: 1,
        flags: 0,
        run: 0,
        reserved: 0,
    }
}

/// The iceoryx2 file prefix of the ring tagged `tag`.
fn ring_prefix(tag: &str) -> String {
    format!("px_{tag}_")
}

/// What every node does with a frame, whatever carries it.
struct RingLogic {
    index: usize,
    loops: u64,
    warmup: u64,
    done: u64,
    timer: Distribution,
    last_kick: Instant,
    /// Node 0 of a forked ring: a loop is done only once the branch answered it too.
    has_branch: bool,
    /// Node 0: whether the ring, and the branch, answered the current loop.
    ring_back: bool,
    branch_back: bool,
}

impl RingLogic {
    /// The frame to pass on (if any) and whether this node is finished.
    fn on_frame(&mut self, frame: &RawFrame) -> (Option<RawFrame>, bool) {
        if frame.seq == END {
            return (Some(*frame), true);
        }
        if self.index != 0 {
            return (Some(*frame), false);
        }
        if frame.seq != self.done {
            return (None, false); // a warm-up kick coming round late
        }
        self.ring_back = true;
        self.complete(frame)
    }

    /// Node 0 of a forked ring: the branch's answer.
    fn on_branch(&mut self, frame: &RawFrame) -> (Option<RawFrame>, bool) {
        if frame.seq != self.done || !self.has_branch {
            return (None, false);
        }
        self.branch_back = true;
        self.complete(frame)
    }

    /// Node 0: the loop is done once the ring (and the branch, if any) answered it.
    fn complete(&mut self, frame: &RawFrame) -> (Option<RawFrame>, bool) {
        if !(self.ring_back && (self.branch_back || !self.has_branch)) {
            return (None, false);
        }
        (self.ring_back, self.branch_back) = (false, false);
        if self.done >= self.warmup {
            self.timer
                .record_ns(monotonic_ns().saturating_sub(frame.stamp_ns));
        }
        self.done += 1;
        if self.done >= self.warmup + self.loops {
            return (Some(ring_frame(END)), true);
        }
        (Some(ring_frame(self.done)), false)
    }

    fn kick(&mut self) -> Option<RawFrame> {
        let due = self.index == 0 && self.done == 0 && self.last_kick.elapsed() >= KICK;
        due.then(|| {
            self.last_kick = Instant::now();
            ring_frame(0)
        })
    }
}

impl RingNode {
    fn prefix(&self) -> String {
        ring_prefix(&self.tag)
    }

    /// Nodes in the ring itself (a branch is beside it).
    fn ring_nodes(&self) -> usize {
        self.nodes - self.fork as usize
    }

    fn is_branch(&self) -> bool {
        self.fork && self.index == self.nodes - 1
    }

    /// Node 0 of a forked ring.
    fn waits_for_branch(&self) -> bool {
        self.fork && self.index == 0
    }

    fn hop(&self, hop: usize) -> String {
        format!("{}-h{}", self.tag, hop % self.ring_nodes())
    }

    /// The stream from the branch back to node 0.
    fn branch_hop(&self) -> String {
        format!("{}-branch", self.tag)
    }

    fn socket(&self, hop: usize) -> PathBuf {
        std::env::temp_dir().join(format!("px-{}.sock", self.hop(hop)))
    }

    /// Runs this node; node 0 writes `<dir>/latency.csv`, every node its usage file.
    pub fn run(&self) -> Result<()> {
        let started = Instant::now();
        if self.fork && (self.transport != Transport::Iceoryx2 || self.nodes < RING_NODES + 1) {
            bail!(
                "a forked ring needs iceoryx2 and at least {} nodes",
                RING_NODES + 1
            );
        }
        phototaxis_runtime::process::run_on_cpus(self.cpu.as_slice())
            .map_err(anyhow::Error::msg)?;
        let mut logic = RingLogic {
            index: self.index,
            loops: self.loops,
            warmup: (self.loops / 10).max(100),
            done: 0,
            timer: Distribution::default(),
            last_kick: Instant::now() - KICK,
            has_branch: self.waits_for_branch(),
            ring_back: false,
            branch_back: false,
        };
        match self.transport {
            Transport::Iceoryx2 => self.run_iceoryx(&mut logic)?,
            Transport::Unix => self.run_unix(&mut logic)?,
        }
        if self.index == 0 {
            let row = logic.timer.summary("loop");
            measure::write_latency_csv(&measure::latency_path(&self.dir), &[row])?;
        }
        let name = match self.is_branch() {
            true => "branch".to_string(),
            false => format!("ring{}", self.index),
        };
        Usage::of_this_process(&name, started).write(&self.dir)?;
        Ok(())
    }

    fn run_iceoryx(&self, logic: &mut RingLogic) -> Result<()> {
        let prefix = self.prefix();
        // The branch reads what node 1 sends to node 2 and answers node 0.
        let (from, to) = match self.is_branch() {
            true => (self.hop(2), self.branch_hop()),
            false => (self.hop(self.index), self.hop(self.index + 1)),
        };
        let inside = RobotIpc::open_tool(&from, &prefix, "ring")?;
        let outside = RobotIpc::open_tool(&to, &prefix, "ring")?;
        let inbox = inside.inbox::<RawFrame>()?;
        let outbox = outside.outbox::<RawFrame>()?;
        let branch_ipc = self
            .waits_for_branch()
            .then(|| RobotIpc::open_tool(&self.branch_hop(), &prefix, "ring"))
            .transpose()?;
        let branch = branch_ipc
            .as_ref()
            .map(|ipc| ipc.inbox::<RawFrame>())
            .transpose()?;
        let wait = WaitSettings {
            mode: self.wait,
            spin: Duration::from_micros(self.spin_us),
            wake: self.wake,
        };
        let mut failure = None;
        let mut inboxes: Vec<&dyn Wakeable> = vec![&inbox];
        inboxes.extend(branch.iter().map(|b| b as &dyn Wakeable));
        let end = wait_loop(&inboxes, Ticks::Every(KICK), wait, |_| {
            let mut finished = false;
            let mut to_send = logic.kick().into_iter().collect::<Vec<_>>();
            let mut drained = inbox.drain(|frame| {
                let (next, end) = logic.on_frame(frame);
                to_send.extend(next);
                finished |= end;
            });
            if let (Some(branch), Ok(_)) = (&branch, &drained) {
                drained = branch.drain(|frame| {
                    let (next, end) = logic.on_branch(frame);
                    to_send.extend(next);
                    finished |= end;
                });
            }
            for frame in to_send {
                if let Err(e) = outbox.send(frame) {
                    failure = Some(e.to_string());
                }
            }
            if let Err(e) = drained {
                failure = Some(e.to_string());
            }
            if finished || failure.is_some() {
                Next::End(LoopEnd::Finished)
            } else {
                Next::Wait
            }
        });
        if let Some(e) = failure {
            bail!("ring node {}: {e}", self.index);
        }
        if let LoopEnd::Failed(e) = end {
            bail!("ring node {}: {e}", self.index);
        }
        Ok(())
    }

    fn run_unix(&self, logic: &mut RingLogic) -> Result<()> {
        const SIZE: usize = std::mem::size_of::<RawFrame>();
        let own = self.socket(self.index);
        let _ = std::fs::remove_file(&own);
        let socket = UnixDatagram::bind(&own).with_context(|| format!("bind {}", own.display()))?;
        let next = self.socket(self.index + 1);
        match self.wait {
            WaitMode::Yield => socket.set_nonblocking(true)?,
            _ => socket.set_read_timeout(Some(KICK))?,
        }
        // The frame's payload size on the wire: seq and stamp, the rest as padding.
        let send = |frame: &RawFrame| {
            let mut bytes = [0u8; SIZE];
            bytes[..8].copy_from_slice(&frame.seq.to_le_bytes());
            bytes[8..16].copy_from_slice(&frame.stamp_ns.to_le_bytes());
            // The next node may not be bound yet (node 0 kicks again) or gone at the end.
            let _ = socket.send_to(&bytes, &next);
        };
        let mut buffer = [0u8; SIZE];
        let result = loop {
            if let Some(frame) = logic.kick() {
                send(&frame);
            }
            match socket.recv(&mut buffer) {
                Ok(n) if n >= 16 => {
                    let word = |at: usize| {
                        u64::from_le_bytes(buffer[at..at + 8].try_into().expect("8 bytes"))
                    };
                    let frame = RawFrame {
                        stamp_ns: word(8),
                        ..ring_frame(word(0))
                    };
                    let (next_frame, end) = logic.on_frame(&frame);
                    if let Some(f) = next_frame {
                        send(&f);
                    }
                    if end {
                        break Ok(());
                    }
                }
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    if self.wait == WaitMode::Yield {
                        std::thread::yield_now();
                    }
                }
                Err(e) => break Err(anyhow::Error::from(e).context("recv")),
            }
        };
        let _ = std::fs::remove_file(&own);
        result
    }
}

/// `phototaxis bench`'s options.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Folder for the CSV files, targets.txt and the runs (default: phototaxis-runs/bench).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Timed loops of each ring.
    #[arg(long, default_value_t = 20_000)]
    pub loops: u64,
    /// Lockstep runs (of 10 episodes, about 700 steps each) per wait mode.
    #[arg(long, default_value_t = 40)]
    pub runs: u32,
    /// Seconds each real-time run is measured.
    #[arg(long, default_value_t = 3.0)]
    pub realtime_s: f64,
    /// Seconds the idle robot (450 ms period) runs; its CPU is measured over the second half.
    #[arg(long, default_value_t = 8.0)]
    pub idle_s: f64,
}

const RING_NODES: usize = 4;
/// Runs in flight in the throughput sets: as many as the streams hold.
const IN_FLIGHT: u32 = phototaxis_types::config::MAX_IN_FLIGHT;
/// The set's loop has five processes (the bridge and four services): rings of five show
/// what the fifth costs on its own.
const SET_PROCESSES: usize = 5;
// The set's shape is a ring of four with the fifth beside it.
const _: () = assert!(SET_PROCESSES == RING_NODES + 1);
const PROCESS_TIMEOUT: Duration = Duration::from_secs(120);
/// The real-time period of the paced blocking sets: 8,000 frames/s. A step is a frame that
/// follows an action; each episode also has its placement frame (one in about 40), and a
/// frame whose answer came after the next period is idle, so a set that keeps pace delivers
/// the blocking target's 7,000 steps/s and more (7,143 frames/s would give at most 6,970). A set at full speed keeps every vCPU busy, so its
/// wake-ups are cheap; paced, the processes sleep between steps and every hop is a wake-up.
const PACED_PERIOD_MS: f64 = 0.125;
/// The paced sets' deadlines, in the wall time they have at a 1 ms period: samples stale
/// after three periods, motors stopped after two without an action. Three periods of
/// 0.125 ms (rounded up to 1 ms) would turn every millisecond's hiccup of this shared host
/// into a safe stop.
const PACED_STALE_MS: u32 = 3;
const PACED_ACTION_TIMEOUT_MS: u32 = 2;

/// One measured configuration: its name, its latency rows and CPU % per process.
#[derive(Debug, Clone)]
struct Measured {
    name: String,
    rows: Vec<LatencyRow>,
    cpu: Vec<(String, f64)>,
    rss_kib: Vec<(String, u64)>,
    /// Steps over the episodes' own time (real-time runs: the episodes that ended).
    steps_per_s: Option<f64>,
    /// CPU time (user + system) per step of each process, over its whole life.
    cpu_us_per_step: Vec<(String, f64)>,
    /// Safe stops the watchdog commanded during the episodes.
    safe_stops: u64,
    /// Frames of the episodes after which no action was executed.
    idle_frames: u64,
}

impl Measured {
    fn p(&self, metric: &str) -> Option<&LatencyRow> {
        self.rows.iter().find(|r| r.metric == metric)
    }
}

/// Waits for `child`; an interrupted run (exit status 130, after our SIGINT) counts as done
/// when `interrupted_ok`.
fn wait_child(child: &mut std::process::Child, what: &str, interrupted_ok: bool) -> Result<()> {
    let deadline = Instant::now() + PROCESS_TIMEOUT;
    loop {
        if let Some(status) = child.try_wait()? {
            let interrupted = interrupted_ok && status.code() == Some(exit::INTERRUPTED);
            if !status.success() && !interrupted {
                bail!("{what} failed: {status}");
            }
            return Ok(());
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            bail!(
                "{what} did not finish within {} s",
                PROCESS_TIMEOUT.as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// How a baseline's processes are connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Shape {
    /// A ring of this many processes.
    Ring(usize),
    /// The set's shape: a ring of four with a fifth process beside it that reads what the
    /// second sends the third and answers the first, which waits for both (the watchdog's
    /// verdict beside the learner and the actuator).
    Fork,
}

impl Shape {
    fn processes(self) -> usize {
        match self {
            Shape::Ring(n) => n,
            Shape::Fork => SET_PROCESSES,
        }
    }

    /// Nothing for the ring of four, `-5proc` for other rings, `-fork`.
    fn suffix(self) -> String {
        match self {
            Shape::Ring(RING_NODES) => String::new(),
            Shape::Ring(n) => format!("-{n}proc"),
            Shape::Fork => "-fork".to_string(),
        }
    }
}

fn ring(
    me: &Path,
    out: &Path,
    transport: Transport,
    waiting: Waiting,
    shape: Shape,
    loops: u64,
) -> Result<Measured> {
    let name = waiting.ring_name(transport, shape);
    let nodes = shape.processes();
    let dir = out.join("ring").join(&name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let tag = format!("bench{}-{name}", std::process::id());
    // Node 0 last: it starts the loops once the others are up.
    let mut children = Vec::new();
    for index in (0..nodes).rev() {
        let child = Command::new(me)
            .arg("ring-node")
            .args([
                "--transport",
                transport.as_str(),
                "--wait",
                &waiting.wait.to_string(),
            ])
            .args(["--index", &index.to_string(), "--nodes", &nodes.to_string()])
            .args(["--loops", &loops.to_string(), "--tag", &tag])
            .args(["--wake", &waiting.wake.to_string()])
            .args(waiting.cpu.map(|cpu| format!("--cpu={cpu}")))
            .args((shape == Shape::Fork).then_some("--fork"))
            .arg("--dir")
            .arg(&dir)
            .stdout(Stdio::null())
            .spawn()
            .context("cannot start a ring node")?;
        children.push(child);
    }
    let mut result = Ok(());
    for child in &mut children {
        if let Err(e) = wait_child(child, &format!("ring {name}"), false) {
            result = Err(e);
        }
    }
    phototaxis_runtime::ipc::remove_leftover_files(&ring_prefix(&tag));
    result?;
    let rows =
        measure::read_latency_csv(&measure::latency_path(&dir)).map_err(anyhow::Error::msg)?;
    let usage = measure::read_usage(&dir);
    Ok(Measured {
        name,
        rows,
        cpu: usage
            .iter()
            .map(|u| (u.role.clone(), u.cpu_percent()))
            .collect(),
        rss_kib: Vec::new(),
        steps_per_s: None,
        cpu_us_per_step: Vec::new(),
        safe_stops: 0,
        idle_frames: 0,
    })
}

/// How a measured ring or set waits: its mode, what wakes it, and the one CPU it is kept on
/// (if any).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Waiting {
    wait: WaitMode,
    wake: Wake,
    cpu: Option<usize>,
}

impl Waiting {
    const fn new(wait: WaitMode, wake: Wake) -> Self {
        Self {
            wait,
            wake,
            cpu: None,
        }
    }

    fn on(self, cpu: usize) -> Self {
        Self {
            cpu: Some(cpu),
            ..self
        }
    }

    /// `block/futex`, `block/futex@cpu1`; polling never waits on a wake-up, so `yield` alone.
    fn label(&self) -> String {
        let label = match self.wait {
            WaitMode::Yield => self.wait.to_string(),
            _ => format!("{}/{}", self.wait, self.wake),
        };
        label + &self.cpu_suffix()
    }

    /// `iceoryx2-block` (woken by iceoryx2's events: the baseline), `iceoryx2+futex-block`,
    /// `iceoryx2+futex-block@cpu1`; a ring of other than four processes says how many
    /// (`iceoryx2-yield-5proc`), the set's shape says so (`iceoryx2-yield-fork`).
    fn ring_name(&self, transport: Transport, shape: Shape) -> String {
        let name = match (transport, self.wake) {
            (Transport::Iceoryx2, Wake::Futex) => format!("iceoryx2+futex-{}", self.wait),
            _ => format!("{}-{}", transport.as_str(), self.wait),
        };
        name + &shape.suffix() + &self.cpu_suffix()
    }

    /// `@cpu<N>` when kept on one CPU, else nothing.
    fn cpu_suffix(&self) -> String {
        self.cpu.map_or(String::new(), |cpu| format!("@cpu{cpu}"))
    }

    /// The `phototaxis run` options.
    fn run_args(&self) -> Vec<String> {
        let mut args = vec![
            "--wait".to_string(),
            self.wait.to_string(),
            "--wake".to_string(),
            self.wake.to_string(),
        ];
        args.extend(self.cpu.map(|cpu| format!("--cpus={cpu}")));
        args
    }

    /// The label as part of a file name: `block-futex-cpu1`.
    fn file_label(&self) -> String {
        self.label().replace(['/', '@'], "-")
    }
}

/// The highest CPU this process may run on: where the bench keeps a set or ring on one CPU.
fn last_cpu() -> usize {
    phototaxis_runtime::process::usable_cpus()
        .ok()
        .and_then(|cpus| cpus.last().copied())
        .unwrap_or(0)
}

/// `phototaxis run` options for a real-time set at `period_ms` that runs until the bench
/// interrupts it.
fn realtime_args(period_ms: f64) -> Vec<String> {
    ["--clock", "realtime", "--period-ms"]
        .map(String::from)
        .into_iter()
        .chain([period_ms.to_string(), "--episodes".into(), "100000".into()])
        .collect()
}

/// A set run by `phototaxis run` with `args`; real-time runs are measured for `window` (CPU
/// from each process's CPU-time clock over the window's second half) and then interrupted.
fn set_run(
    me: &Path,
    out: &Path,
    name: &str,
    args: &[String],
    window: Option<Duration>,
) -> Result<Measured> {
    let dir = out.join("set").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    let robot = format!("bench{}-{name}", std::process::id());
    let log_path = out.join("set").join(format!("{name}.log"));
    std::fs::create_dir_all(out.join("set"))?;
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("cannot create {}", log_path.display()))?;
    let mut child = Command::new(me)
        .args(["run", "--robot", &robot, "--quiet", "--out"])
        .arg(&dir)
        .args(args)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("cannot start phototaxis run")?;
    let mut cpu = Vec::new();
    if let Some(window) = window {
        std::thread::sleep(window / 2);
        let pids = children_of(child.id());
        let before: Vec<Option<u64>> = pids.iter().map(|p| cpu_time_ns(*p)).collect();
        let from = Instant::now();
        std::thread::sleep(window / 2);
        let seconds = from.elapsed().as_secs_f64();
        for (pid, before) in pids.iter().zip(before) {
            if let (Some(a), Some(b)) = (before, cpu_time_ns(*pid)) {
                cpu.push((
                    exe_name(*pid).unwrap_or_default(),
                    100.0 * b.saturating_sub(a) as f64 / 1e9 / seconds,
                ));
            }
        }
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(child.id() as i32),
            nix::sys::signal::Signal::SIGINT,
        )?;
    }
    wait_child(
        &mut child,
        &format!("set {name} (log: {})", log_path.display()),
        window.is_some(),
    )?;
    let rows =
        measure::read_latency_csv(&measure::latency_path(&dir)).map_err(anyhow::Error::msg)?;
    let usage = measure::read_usage(&dir);
    if window.is_none() {
        cpu = usage
            .iter()
            .map(|u| (u.role.clone(), u.cpu_percent()))
            .collect();
    }
    let episodes = phototaxis_launcher::read_episodes(&phototaxis_launcher::episodes_path(&dir))
        .map_err(anyhow::Error::msg)?;
    // Steady-state throughput: steps over the episodes' own wall time (start and stop of
    // the set excluded), every slow step included — not the inverse of the median step.
    // The lanes of runs in flight go at once, each through its runs one after the other:
    // the time is the busiest lane's.
    let config = RobotConfig::load(&phototaxis_launcher::config_path(&dir))?;
    let mut lane_ms = vec![0.0; config.run.lanes()];
    for e in &episodes {
        lane_ms[config.run.lane_of(e.run)] += e.duration_ms;
    }
    let steps: u64 = episodes.iter().map(|e| e.steps as u64).sum();
    let seconds: f64 = lane_ms.iter().copied().fold(0.0, f64::max) / 1000.0;
    Ok(Measured {
        name: name.to_string(),
        rss_kib: usage
            .iter()
            .map(|u| (u.role.clone(), u.peak_rss_kib))
            .collect(),
        rows,
        cpu,
        steps_per_s: (seconds > 0.0).then(|| steps as f64 / seconds),
        safe_stops: episodes.iter().map(|e| e.safe_stops as u64).sum(),
        idle_frames: episodes.iter().map(|e| e.idle_steps as u64).sum(),
        cpu_us_per_step: usage
            .iter()
            .filter(|_| steps > 0)
            .map(|u| (u.role.clone(), 1e6 * (u.user_s + u.system_s) / steps as f64))
            .collect(),
    })
}

/// Steps per second of the library path (one process, no IPC) over `runs` runs.
fn library_steps_per_s(runs: u32) -> (u64, f64) {
    let started = Instant::now();
    let mut steps = 0u64;
    for run in 0..runs {
        let mut config = RobotConfig::default();
        config.run.seed = 1 + run as u64;
        let (summaries, _) = phototaxis_experiment::inprocess::run(&config);
        steps += summaries.iter().map(|s| s.steps as u64).sum::<u64>();
    }
    (steps, steps as f64 / started.elapsed().as_secs_f64())
}

/// Nanoseconds per learner step (NLMS update + decision), median and p99 over batches.
fn learner_ns() -> (f64, f64) {
    use phototaxis_types::payloads::SensorSample;
    use rand::{Rng, SeedableRng};
    let config = RobotConfig::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let samples: Vec<SensorSample> = (0..1024u64)
        .map(|seq| {
            SensorSample::healthy(seq, std::array::from_fn(|_| rng.random_range(50.0..70.0)))
        })
        .collect();
    let mut learner = Learner::new(&config.learner, config.run.seed_for(SeedStream::Learner));
    let mut per_step = Distribution::default();
    let mut seq = 0u64;
    const BATCH: u64 = 1000;
    for _ in 0..2000 {
        let started = Instant::now();
        for _ in 0..BATCH {
            let sample = SensorSample {
                seq,
                ..samples[(seq % 1024) as usize]
            };
            std::hint::black_box(learner.on_sample(std::hint::black_box(&sample)));
            seq += 1;
        }
        per_step.record_ns(started.elapsed().as_nanos() as u64 / BATCH);
    }
    let row = per_step.summary("learner");
    (row.p50_us * 1000.0, row.p99_us * 1000.0)
}

fn fmt_row(name: &str, r: &LatencyRow) -> String {
    format!(
        "{name:<34} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9}",
        r.p50_us, r.p99_us, r.p999_us, r.max_us, r.count
    )
}

/// The process with the largest figure in a per-process list (`("", zero)` when empty).
fn largest<'a, V: PartialOrd + Copy + 'a>(
    list: impl IntoIterator<Item = &'a (String, V)>,
    zero: V,
) -> (&'a str, V) {
    list.into_iter().fold(
        ("", zero),
        |a, (name, v)| if *v > a.1 { (name, *v) } else { a },
    )
}

/// The figure of `role` in a per-process list.
fn of_role<V: Copy>(list: &[(String, V)], role: &str) -> Option<V> {
    list.iter().find(|(r, _)| r == role).map(|(_, v)| *v)
}

fn fmt_cpu(cpu: &[(String, f64)]) -> String {
    // Whole percents, but an idle process's fraction of one shows.
    cpu.iter()
        .map(|(n, c)| {
            if *c < 1.0 {
                format!("{n} {c:.2}%")
            } else {
                format!("{n} {c:.0}%")
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Runs every measurement, prints the tables and targets, writes the CSV files.
pub fn run(args: &BenchArgs, me: &Path) -> Result<()> {
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("phototaxis-runs/bench"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let header = format!(
        "{:<34} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "us", "p50", "p99", "p99.9", "max", "count"
    );
    let mut csv = String::from("section,name,metric,count,p50_us,p99_us,p999_us,max_us\n");
    let mut push_csv = |section: &str, m: &Measured| {
        for r in &m.rows {
            csv += &format!(
                "{section},{},{},{},{:.2},{:.2},{:.2},{:.2}\n",
                m.name, r.metric, r.count, r.p50_us, r.p99_us, r.p999_us, r.max_us
            );
        }
    };

    println!(
        "ring of {RING_NODES} processes ({SET_PROCESSES}, as in the set's loop, where named -{SET_PROCESSES}proc; -fork: the set's shape, four in the ring, the fifth beside it), {}-byte frame, {} loops",
        std::mem::size_of::<RawFrame>(),
        args.loops
    );
    println!("{header}");
    let mut rings = Vec::new();
    let one_cpu = last_cpu();
    let block = |wake| Waiting::new(WaitMode::Block, wake);
    let adaptive = |wake| Waiting::new(WaitMode::Adaptive, wake);
    let polling = Waiting::new(WaitMode::Yield, Wake::Event);
    // Polling never waits on a wake-up: the yield rings need no futex twin.
    for (transport, waiting, shape) in [
        (Transport::Iceoryx2, block(Wake::Event)),
        (Transport::Iceoryx2, polling),
        (Transport::Iceoryx2, adaptive(Wake::Event)),
        (Transport::Iceoryx2, block(Wake::Futex)),
        (Transport::Iceoryx2, block(Wake::Futex).on(one_cpu)),
        (Transport::Iceoryx2, adaptive(Wake::Futex)),
        (Transport::Unix, block(Wake::Event)),
        (Transport::Unix, polling),
    ]
    .map(|(transport, waiting)| (transport, waiting, Shape::Ring(RING_NODES)))
    .into_iter()
    // The polling rings again with as many processes as the set's loop, in a ring and in
    // the set's shape.
    .chain(
        [polling, adaptive(Wake::Futex)]
            .into_iter()
            .flat_map(|waiting| {
                [Shape::Ring(SET_PROCESSES), Shape::Fork]
                    .map(|shape| (Transport::Iceoryx2, waiting, shape))
            }),
    ) {
        let m = ring(me, &out, transport, waiting, shape, args.loops)?;
        if let Some(r) = m.p("loop") {
            println!("{}   cpu: {}", fmt_row(&m.name, r), fmt_cpu(&m.cpu));
        }
        push_csv("ring", &m);
        rings.push((transport, waiting, shape, m));
    }

    println!(
        "\nservice set, lockstep, {} runs x 10 episodes, per wait mode",
        args.runs
    );
    println!("{header}");
    let mut sets = Vec::new();
    let one_at_a_time = [
        block(Wake::Event),
        block(Wake::Futex),
        block(Wake::Futex).on(one_cpu),
        Waiting::new(WaitMode::Yield, Wake::Futex),
        adaptive(Wake::Event),
        adaptive(Wake::Futex),
    ]
    .map(|waiting| (waiting, 1));
    let in_flight = [
        block(Wake::Futex).on(one_cpu),
        Waiting::new(WaitMode::Yield, Wake::Futex),
        adaptive(Wake::Futex),
    ]
    .map(|waiting| (waiting, IN_FLIGHT));
    for (waiting, in_flight) in one_at_a_time.into_iter().chain(in_flight) {
        let (label, prefix) = match in_flight {
            1 => (waiting.label(), String::new()),
            n => (format!("{} x{n}", waiting.label()), format!("x{n}-")),
        };
        let name = format!("lockstep-{prefix}{}", waiting.file_label());
        let mut run_args = vec!["--runs".to_string(), args.runs.to_string()];
        run_args.extend(["--in-flight".to_string(), in_flight.to_string()]);
        run_args.extend(waiting.run_args());
        let m = set_run(me, &out, &name, &run_args, None)?;
        for r in &m.rows {
            println!("{}", fmt_row(&format!("{label} {}", r.metric), r));
        }
        println!(
            "{:<34} {:.0} steps/s; cpu: {}",
            format!("{label} throughput"),
            m.steps_per_s.unwrap_or(0.0),
            fmt_cpu(&m.cpu)
        );
        let per_step: Vec<String> = m
            .cpu_us_per_step
            .iter()
            .map(|(n, us)| format!("{n} {us:.1}"))
            .collect();
        println!(
            "{:<34} us of CPU per step: {}",
            format!("{label} cost"),
            per_step.join(", ")
        );
        push_csv("lockstep", &m);
        sets.push((waiting, in_flight, m));
    }
    let (library_steps, library_rate) = library_steps_per_s(args.runs.max(50));
    println!(
        "library path (one process, no IPC): {library_steps} steps, {library_rate:.0} steps/s"
    );
    let (learner_p50, learner_p99) = learner_ns();
    println!("learner decide + update: median {learner_p50:.0} ns, p99 {learner_p99:.0} ns");

    println!("\nreal time: deviation of the control period from its target");
    println!("{header}");
    let window = Duration::from_secs_f64(args.realtime_s);
    let mut realtime = Vec::new();
    for (period, wait) in [
        (1u64, WaitMode::Adaptive),
        (1, WaitMode::Yield),
        (10, WaitMode::Adaptive),
    ] {
        let name = format!("realtime-{period}ms-{wait}");
        let mut run_args = realtime_args(period as f64);
        run_args.extend(["--wait".to_string(), wait.to_string()]);
        let m = set_run(me, &out, &name, &run_args, Some(window))?;
        if let Some(r) = m.p("period-deviation") {
            println!("{}   cpu: {}", fmt_row(&name, r), fmt_cpu(&m.cpu));
        }
        push_csv("realtime", &m);
        realtime.push((period, wait, m));
    }
    println!(
        "\nblocking sets paced at {:.0} frames/s (real time, {PACED_PERIOD_MS} ms period; samples stale after {PACED_STALE_MS} ms, no action for {PACED_ACTION_TIMEOUT_MS} ms stops the motors)",
        1e3 / PACED_PERIOD_MS
    );
    let paced_config = out.join("set").join("paced.toml");
    let stale_periods = (PACED_STALE_MS as f64 / PACED_PERIOD_MS).ceil() as u32;
    std::fs::create_dir_all(out.join("set"))?;
    std::fs::write(
        &paced_config,
        format!(
            "[watchdog]\nrealtime_stale_periods = {stale_periods}\n\
             [actuator]\naction_timeout_ms = {PACED_ACTION_TIMEOUT_MS}\n"
        ),
    )
    .with_context(|| format!("cannot write {}", paced_config.display()))?;
    let mut paced = Vec::new();
    for waiting in [
        block(Wake::Futex),
        block(Wake::Futex).on(one_cpu),
        block(Wake::Event),
    ] {
        let label = format!("{} paced", waiting.label());
        let name = format!("paced-{}", waiting.file_label());
        let mut run_args = realtime_args(PACED_PERIOD_MS);
        run_args.extend(["--config".to_string(), paced_config.display().to_string()]);
        run_args.extend(waiting.run_args());
        let m = set_run(me, &out, &name, &run_args, Some(window))?;
        println!(
            "{:<34} {:.0} steps/s, {} idle frames, {} safe stops; cpu: {}",
            label,
            m.steps_per_s.unwrap_or(0.0),
            m.idle_frames,
            m.safe_stops,
            fmt_cpu(&m.cpu)
        );
        push_csv("paced", &m);
        paced.push((waiting, m));
    }
    let idle = set_run(
        me,
        &out,
        "idle-450ms",
        &realtime_args(450.0),
        Some(Duration::from_secs_f64(args.idle_s)),
    )?;
    println!(
        "idle robot, 450 ms period, default wait: cpu: {}",
        fmt_cpu(&idle.cpu)
    );
    push_csv("idle", &idle);

    // Judged by ratios and limits from this run only.
    let ring_p50 = |waiting: Waiting, shape: Shape| {
        rings
            .iter()
            .find(|(t, w, s, _)| *t == Transport::Iceoryx2 && *w == waiting && *s == shape)
            .and_then(|(_, _, _, m)| m.p("loop"))
            .map(|r| r.p50_us)
    };
    let mut targets = Vec::new();
    let mut target = |met: bool, text: String| {
        targets.push(format!("[{}] {text}", if met { "met" } else { "missed" }));
    };
    // The baseline is the ring of four woken by iceoryx2's own events on any CPU. Beside it:
    // the ring that waits the same way (futex-woken or pinned), the one of as many
    // processes as the set's loop, and the bare set's shape.
    // With runs in flight a step waits for the others' hops: only the sets of one run at a
    // time are compared with the rings.
    for (waiting, _, m) in sets.iter().filter(|(_, n, _)| *n == 1) {
        let loop_p50 = m.p("sense->act").map_or(f64::NAN, |r| r.p50_us);
        let baseline_way = Waiting::new(waiting.wait, Wake::Event);
        let baseline = ring_p50(baseline_way, Shape::Ring(RING_NODES)).unwrap_or(f64::NAN);
        let ratio = loop_p50 / baseline;
        // Polling never waits on a wake-up: one yield ring stands for both.
        let same_way = match waiting.wait {
            WaitMode::Yield => baseline_way,
            _ => *waiting,
        };
        let beside: String = [
            Shape::Ring(RING_NODES),
            Shape::Ring(SET_PROCESSES),
            Shape::Fork,
        ]
        .into_iter()
        .filter(|&shape| shape != Shape::Ring(RING_NODES) || same_way != baseline_way)
        .filter_map(|shape| {
            ring_p50(same_way, shape).map(|p50| {
                format!(
                    "; {:.2} x the {} ring",
                    loop_p50 / p50,
                    same_way.ring_name(Transport::Iceoryx2, shape)
                )
            })
        })
        .collect();
        target(
            ratio <= 1.3,
            format!(
                "{}: set loop p50 {loop_p50:.1} us = {ratio:.2} x the iceoryx2 ring's {baseline:.1} us (target <= 1.3 x){beside}",
                waiting.label()
            ),
        );
    }
    let best = |in_flight: u32| {
        sets.iter()
            .filter(|(_, n, _)| *n == in_flight)
            .filter_map(|(w, _, m)| m.steps_per_s.map(|s| (w.label(), s)))
            .fold((String::new(), 0.0), |a, b| if b.1 > a.1 { b } else { a })
    };
    let (alone, flight) = (best(1), best(IN_FLIGHT));
    target(
        flight.1 >= 100_000.0,
        format!(
            "lockstep through the set, {IN_FLIGHT} runs in flight: {:.0} steps/s ({}) = {:.2} x one run at a time, {:.0} steps/s ({}) (target >= 100000)",
            flight.1,
            flight.0,
            flight.1 / alone.1,
            alone.1,
            alone.0
        ),
    );
    target(
        library_rate >= 1_000_000.0,
        format!("library path: {library_rate:.0} steps/s (target >= 1000000)"),
    );
    // The busiest process, and whether all five were measured: a process left out must not
    // pass for an idle one.
    let busiest = |m: &Measured| {
        let (name, cpu) = largest(&m.cpu, 0.0);
        (
            name.to_string(),
            cpu,
            m.cpu.len() == Role::SERVICE_SET.len(),
        )
    };
    for (waiting, _, m) in sets
        .iter()
        .filter(|(w, n, _)| w.wait == WaitMode::Block && *n == 1)
    {
        let rate = m.steps_per_s.unwrap_or(0.0);
        let (_, worst, all) = busiest(m);
        let (costliest, us) = largest(&m.cpu_us_per_step, 0.0);
        target(
            all && rate >= 7000.0 && worst < 25.0,
            format!(
                "{} at full speed: {rate:.0} steps/s, busiest service {worst:.0}% of a core (target >= 7000 and < 25%); \
                 its CPU per step: {us:.1} us ({costliest})",
                waiting.label(),
            ),
        );
    }
    for (waiting, m) in &paced {
        let rate = m.steps_per_s.unwrap_or(0.0);
        let (name, worst, all) = busiest(m);
        target(
            all && rate >= 7000.0 && worst < 25.0,
            format!(
                "{} paced at {PACED_PERIOD_MS} ms: {rate:.0} steps/s, busiest service {worst:.0}% of a core ({name}) (target >= 7000 and < 25%)",
                waiting.label(),
            ),
        );
    }
    let (_, idle_worst, all) = busiest(&idle);
    target(
        all && idle_worst < 1.0,
        format!("idle robot at 450 ms: busiest process {idle_worst:.2}% of a core (target < 1%)"),
    );
    for (period, wait, m) in &realtime {
        if *period == 1 {
            let p99 = m.p("period-deviation").map_or(f64::NAN, |r| r.p99_us);
            target(
                p99 <= 100.0,
                format!(
                    "real time 1 ms ({wait}): period deviation p99 {p99:.1} us (target <= 100 us)"
                ),
            );
        }
    }
    target(
        learner_p50 <= 200.0,
        format!("learner decide + update: median {learner_p50:.0} ns (target <= 200 ns)"),
    );
    let peak = largest(sets.iter().flat_map(|(_, _, m)| m.rss_kib.iter()), 0);
    target(
        peak.1 <= 16 * 1024,
        format!(
            "peak RSS of a service: {:.1} MiB ({}) (target <= 16 MiB)",
            peak.1 as f64 / 1024.0,
            peak.0
        ),
    );

    let mut usage_csv = String::from("run,process,cpu_percent,peak_rss_kib,cpu_us_per_step\n");
    for (_, _, m) in &sets {
        for (role, cpu) in &m.cpu {
            let rss = of_role(&m.rss_kib, role).unwrap_or(0);
            let per_step = of_role(&m.cpu_us_per_step, role).unwrap_or(f64::NAN);
            usage_csv += &format!("{},{role},{cpu:.2},{rss},{per_step:.2}\n", m.name);
        }
    }
    for m in paced.iter().map(|(_, m)| m).chain([&idle]) {
        for (role, cpu) in &m.cpu {
            usage_csv += &format!("{},{role},{cpu:.2},0,\n", m.name);
        }
    }
    let mut throughput_csv = String::from("path,wait,wake,cpu,in_flight,steps_per_s\n");
    let paced_path = format!("process-set-paced-{PACED_PERIOD_MS}ms");
    let set_rows = sets.iter().map(|(w, n, m)| ("process-set", w, *n, m));
    for (path, waiting, in_flight, m) in
        set_rows.chain(paced.iter().map(|(w, m)| (paced_path.as_str(), w, 1, m)))
    {
        throughput_csv += &format!(
            "{path},{},{},{},{in_flight},{:.0}\n",
            waiting.wait,
            waiting.wake,
            waiting.cpu.map_or("any".to_string(), |c| c.to_string()),
            m.steps_per_s.unwrap_or(0.0)
        );
    }
    throughput_csv += &format!("library,none,none,none,1,{library_rate:.0}\n");
    let learner_csv = format!(
        "metric,median_ns,p99_ns\nlearner_decide_update,{learner_p50:.1},{learner_p99:.1}\n"
    );
    let text = targets.join("\n") + "\n";
    println!("\n{text}");
    for (file, contents) in [
        ("latency.csv", &csv),
        ("usage.csv", &usage_csv),
        ("throughput.csv", &throughput_csv),
        ("learner.csv", &learner_csv),
        ("targets.txt", &text),
    ] {
        let path = out.join(file);
        std::fs::write(&path, contents)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    println!(
        "wrote {}: latency.csv, usage.csv, throughput.csv, learner.csv, targets.txt",
        out.display()
    );
    Ok(())
}
