//! What the rings and the sets share: one measured configuration, how it waits, and the
//! wait for a child process that must not hang the bench.

use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use phototaxis_runtime::measure::LatencyRow;
use phototaxis_types::config::{WaitMode, Wake};
use phototaxis_types::exit;

use crate::rings::{Shape, Transport};

/// A ring or set that has not ended by then is taken for hung.
const PROCESS_TIMEOUT: Duration = Duration::from_secs(120);

/// One measured configuration: its name, its latency rows and CPU % per process.
#[derive(Debug, Clone)]
pub(crate) struct Measured {
    pub(crate) name: String,
    pub(crate) rows: Vec<LatencyRow>,
    pub(crate) cpu: Vec<(String, f64)>,
    pub(crate) rss_kib: Vec<(String, u64)>,
    /// Steps over the episodes' own time (real-time runs: the episodes that ended).
    pub(crate) steps_per_s: Option<f64>,
    /// CPU time (user + system) per step of each process, over its whole life.
    pub(crate) cpu_us_per_step: Vec<(String, f64)>,
    /// Safe stops the watchdog commanded during the episodes.
    pub(crate) safe_stops: u64,
    /// Frames of the episodes after which no action was executed.
    pub(crate) idle_frames: u64,
}

impl Measured {
    pub(crate) fn p(&self, metric: &str) -> Option<&LatencyRow> {
        self.rows.iter().find(|r| r.metric == metric)
    }
}

/// Waits for `child`; an interrupted run (exit status 130, after our SIGINT) counts as done
/// when `interrupted_ok`.
pub(crate) fn wait_child(
    child: &mut std::process::Child,
    what: &str,
    interrupted_ok: bool,
) -> Result<()> {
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

/// How a measured ring or set waits: its mode, what wakes it, and the one CPU it is kept on
/// (if any).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Waiting {
    pub(crate) wait: WaitMode,
    pub(crate) wake: Wake,
    pub(crate) cpu: Option<usize>,
}

impl Waiting {
    pub(crate) const fn new(wait: WaitMode, wake: Wake) -> Self {
        Self {
            wait,
            wake,
            cpu: None,
        }
    }

    pub(crate) fn on(self, cpu: usize) -> Self {
        Self {
            cpu: Some(cpu),
            ..self
        }
    }

    /// `block/futex`, `block/futex@cpu1`; polling never waits on a wake-up, so `yield` alone.
    pub(crate) fn label(&self) -> String {
        let label = match self.wait {
            WaitMode::Yield => self.wait.to_string(),
            _ => format!("{}/{}", self.wait, self.wake),
        };
        label + &self.cpu_suffix()
    }

    /// `iceoryx2-block` (woken by iceoryx2's events: the baseline), `iceoryx2+futex-block`,
    /// `iceoryx2+futex-block@cpu1`; a ring of other than four processes says how many
    /// (`iceoryx2-yield-5proc`), the set's shape says so (`iceoryx2-yield-fork`).
    pub(crate) fn ring_name(&self, transport: Transport, shape: Shape) -> String {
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
    pub(crate) fn run_args(&self) -> Vec<String> {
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
    pub(crate) fn file_label(&self) -> String {
        self.label().replace(['/', '@'], "-")
    }
}

/// The highest CPU this process may run on: where the bench keeps a set or ring on one CPU.
pub(crate) fn last_cpu() -> usize {
    phototaxis_runtime::process::usable_cpus()
        .ok()
        .and_then(|cpus| cpus.last().copied())
        .unwrap_or(0)
}
