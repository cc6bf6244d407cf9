//! The baselines: bare rings of processes that pass the project's frame payload round and
//! round with no service logic, over iceoryx2 (the same streams and wait loop the set uses)
//! or Unix datagram sockets, in a ring of four, of five (as many as the set's loop) or in
//! the set's own shape (a ring of four with the fifth process beside it).
//!
//! Every node is a process of its own, `phototaxis-bench ring-node` ([`RingNode`]), so a
//! ring pays for the same context switches and wake-ups as the set.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use phototaxis_runtime::ipc::{RobotIpc, Wakeable};
use phototaxis_runtime::measure::{self, Distribution, Usage};
use phototaxis_runtime::wait::{wait_loop, LoopEnd, Next, Ticks};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{WaitMode, WaitSettings, Wake};
use phototaxis_types::payloads::RawFrame;

use crate::measured::{wait_child, Measured, Waiting};
use crate::report::{fmt_cpu, fmt_row, header, LatencyCsv};
use crate::{RING_NODES, SET_PROCESSES};

/// How a ring passes its frame on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    Iceoryx2,
    #[value(name = "unix-datagram")]
    Unix,
}

impl Transport {
    pub(crate) fn as_str(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Unix => "unix-datagram",
        }
    }
}

/// One member of a benchmark ring (the hidden `phototaxis-bench ring-node`).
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

/// How a baseline's processes are connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Shape {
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
    pub(crate) fn suffix(self) -> String {
        match self {
            Shape::Ring(RING_NODES) => String::new(),
            Shape::Ring(n) => format!("-{n}proc"),
            Shape::Fork => "-fork".to_string(),
        }
    }
}

/// Measures every ring, printing each one's loop and CPU as it ends.
pub(crate) fn measure_all(
    ring_node: &Path,
    out: &Path,
    loops: u64,
    one_cpu: usize,
    csv: &mut LatencyCsv,
) -> Result<Vec<(Transport, Waiting, Shape, Measured)>> {
    println!(
        "ring of {RING_NODES} processes ({SET_PROCESSES}, as in the set's loop, where named -{SET_PROCESSES}proc; -fork: the set's shape, four in the ring, the fifth beside it), {}-byte frame, {} loops",
        std::mem::size_of::<RawFrame>(),
        loops
    );
    println!("{}", header());
    let mut rings = Vec::new();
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
        let m = ring(ring_node, out, transport, waiting, shape, loops)?;
        if let Some(r) = m.p("loop") {
            println!("{}   cpu: {}", fmt_row(&m.name, r), fmt_cpu(&m.cpu));
        }
        csv.push("ring", &m);
        rings.push((transport, waiting, shape, m));
    }
    Ok(rings)
}

/// One ring of `ring_node ring-node` processes, to its end.
fn ring(
    ring_node: &Path,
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
        let child = Command::new(ring_node)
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
