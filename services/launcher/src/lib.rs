//! The launcher's side of a robot's service set: resolve the run folder, start the five
//! processes, wait until each one is ready, start the run, follow its episodes, supervise the
//! processes, and shut the set down in order.
//!
//! - [`spawn`]: which executable each role runs and how a child is started.
//! - [`supervision`]: the running set, its restart policy and its status.
//! - [`hang`]: telling a process that has stopped answering.
//! - `orphans`: ending the processes a crashed run left alive.
//! - [`swap`]: the learner hand-over.
//! - [`operator`]: the operator's stop and resume, held by the watchdog.
//! - [`client`]: what a tool (the `phototaxis` verbs, a gateway) calls to ask a running
//!   launcher for a stop or a resume.
//! - [`run_folder`]: what a run writes and keeps in its folder.
//! - [`ports`]: the launcher's iceoryx2 ports.
//! - [`recorder`]: the recorder process of `run --record`.
//! - [`gateway`]: the robot's `zenoh-gateway` process, when its config has `[zenoh]`.
//!
//! Something that wants to act on a running set from outside the launcher's own logic (the
//! chaos mode of `phototaxis chaos`) watches it as a [`SetObserver`], tick by tick.

pub mod client;
pub mod gateway;
pub mod hang;
pub mod operator;
mod orphans;
pub mod ports;
pub mod recorder;
pub mod run_folder;
pub mod spawn;
pub mod supervision;
pub mod swap;

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Result;
use phototaxis_runtime::ipc::{self as px_ipc, RobotIpc, Wakeable};
use phototaxis_runtime::wait::{wait_loop, LoopEnd, Next, Ticks};
use phototaxis_types::config::{RobotConfig, WaitSettings};
use phototaxis_types::payloads::EpisodeSummary;
use phototaxis_types::{exit, Role};

pub use run_folder::{config_path, episodes_path, read_episodes, EpisodeRow, EARLIER_RUNS};
pub use spawn::{describe_status, executable_name, on_path, PYTHON_LEARNER};
pub use supervision::ServiceSet;

use crate::ports::Reports;
use crate::run_folder::{EpisodeLog, RunFolder};

/// How often the supervisor looks at its children and publishes the set's status. In real
/// time, 45 ms whatever the period: a tick costs tens of microseconds, and at a tenth of a
/// 20 ms period the launcher alone woke 100 times a second, the busiest process of a robot
/// of a fleet. Nothing on the per-step path waits for a tick: the watchdog stops the robot
/// when a process dies (its own liveness checks), lifecycle reports, summaries and operator
/// requests wake the loop at once, and a tick only sets how soon a dead child's respawn
/// begins. In lockstep a dead child stalls the whole set until it is back, so the supervisor
/// looks every 10 ms there.
const SUPERVISOR_TICK_LOCKSTEP: Duration = Duration::from_millis(10);
const SUPERVISOR_TICK_REALTIME: Duration = Duration::from_millis(45);

fn supervisor_tick(config: &RobotConfig) -> Duration {
    match config.run.clock {
        phototaxis_types::config::Clock::Lockstep => SUPERVISOR_TICK_LOCKSTEP,
        phototaxis_types::config::Clock::Realtime => SUPERVISOR_TICK_REALTIME,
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

/// What the supervisor's loop saw in one tick, for a [`SetObserver`].
#[derive(Debug)]
pub struct Tick<'a> {
    /// The processes that reported ready in this tick, with the stamp of their report.
    pub ready: &'a [(Role, u64)],
    /// Episodes finished so far.
    pub episodes_done: usize,
}

/// Watches a running set from the supervisor's loop, once per tick after the reports were
/// handled and before the restart policy runs, and may act on it through the set's handles.
pub trait SetObserver {
    fn tick(&mut self, set: &mut ServiceSet, tick: &Tick) -> Result<()>;
}

/// How a run is carried out beside its config.
#[derive(Default)]
pub struct RunOptions<'a> {
    /// No line per episode on stdout.
    pub quiet: bool,
    /// Record the run to this MCAP file (`phototaxis run --record`).
    pub record: Option<&'a Path>,
    /// Watches the set tick by tick (chaos mode).
    pub observer: Option<&'a mut dyn SetObserver>,
}

impl std::fmt::Debug for RunOptions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunOptions")
            .field("quiet", &self.quiet)
            .field("record", &self.record)
            .field("observer", &self.observer.is_some())
            .finish()
    }
}

/// The episodes of a run as they come in: the CSV, the lines printed, when the run is done.
struct Progress {
    log: EpisodeLog,
    quiet: bool,
    episodes: u32,
    runs: u32,
    lanes: u32,
    /// Runs in flight (`run.in_flight`) complete in any order; a lane is done with the
    /// completion of its last run (one that a respawned watchdog judged complete before it
    /// died may come without a summary, so earlier runs are not counted).
    lane_done: Vec<bool>,
    summaries: Vec<EpisodeSummary>,
}

impl Progress {
    fn new(config: &RobotConfig, log: EpisodeLog, quiet: bool) -> Self {
        let lanes = config.run.lanes() as u32;
        Self {
            log,
            quiet,
            episodes: config.run.episodes,
            runs: config.run.runs,
            lanes,
            lane_done: vec![false; lanes as usize],
            summaries: Vec::new(),
        }
    }

    fn record(&mut self, config: &RobotConfig, s: &EpisodeSummary) -> Result<()> {
        if !self.quiet {
            let capped = if s.capped != 0 { ", capped" } else { "" };
            let disturbed = if s.safe_stops + s.idle_steps > 0 {
                format!(", {} safe stops, {} idle steps", s.safe_stops, s.idle_steps)
            } else {
                String::new()
            };
            let run = if self.runs > 1 {
                format!("run {:>3}/{} ", s.run + 1, self.runs)
            } else {
                String::new()
            };
            // Not `println!`, which panics when stdout's reader has gone (a closed pipe): a
            // lost line must not bring the set down, nor leave the robot's files behind.
            let _ = writeln!(
                std::io::stdout(),
                "{run}episode {:>3}/{}: {:>4} steps, {:>2} resets{capped}{disturbed}",
                s.episode,
                self.episodes,
                s.steps,
                s.resets,
            );
        }
        let written = self.log.append(s);
        if s.run_complete != 0 && s.run + self.lanes >= self.runs {
            self.lane_done[config.run.lane_of(s.run)] = true;
        }
        self.summaries.push(*s);
        written
    }

    fn complete(&self) -> bool {
        self.lane_done.iter().all(|done| *done)
    }
}

/// Runs one robot's set until its episodes are done or it is interrupted.
pub fn run(config: RobotConfig, out_dir: &Path, options: RunOptions) -> Result<RunReport> {
    let started = Instant::now();
    let RunOptions {
        quiet,
        record,
        mut observer,
    } = options;
    let prefix = config.prefix();
    // Before anything is ended, removed or written: root may do all three to another
    // user's processes and files, and must not on that user's say.
    px_ipc::check_owners(&config.robot, &prefix)?;
    phototaxis_runtime::owner::check_own_folder("run folder", out_dir)?;
    orphans::end_orphans(&config.robot, &prefix)?;
    let folder = RunFolder::prepare(&config, out_dir, quiet)?;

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
    let _registration = phototaxis_runtime::registry::register_robot(&config.robot, &prefix)?;
    let recorder = record
        .map(|file| recorder::RecorderProcess::start(&config.robot, file, &folder.config_file))
        .transpose()?;
    let reports = Reports::open(&robot_ipc)?;
    let mut set = ServiceSet::start(&config, out_dir, &folder.config_file, robot_ipc)?;
    let mut gateway = gateway::GatewayProcess::start(&config, &folder.config_file)?;
    let mut progress = Progress::new(&config, folder.episodes, quiet);

    let mut failure: Option<anyhow::Error> = None;
    // The launcher is off the per-step path: it blocks, whatever the services do.
    let inboxes: [&dyn Wakeable; 3] = [&reports.lifecycle, &reports.summaries, &reports.admin];
    let end = wait_loop(
        &inboxes,
        Ticks::Every(supervisor_tick(&config)),
        WaitSettings::BLOCK,
        |_| {
            let mut tick = || -> Result<bool> {
                let ready = set.handle_lifecycle(&reports.lifecycle)?;
                if !set.started {
                    set.start_when_ready()?;
                    return Ok(false);
                }
                let mut written = Ok(());
                reports.summaries.drain(|s| {
                    let result = progress.record(&config, s);
                    if written.is_ok() {
                        written = result;
                    }
                })?;
                if let Err(e) = written {
                    let csv = episodes_path(out_dir);
                    return Err(e.context(format!("cannot write {}", csv.display())));
                }
                let mut requests = Vec::new();
                reports.admin.drain(|r| requests.push(*r))?;
                for request in requests {
                    set.handle_admin(&request);
                }
                set.finish_swap(&ready);
                set.reap_retiring();
                set.ports().poll_taps();
                set.learn_hold();
                if let Some(observer) = observer.as_mut() {
                    let tick = Tick {
                        ready: &ready,
                        episodes_done: progress.summaries.len(),
                    };
                    observer.tick(&mut set, &tick)?;
                }
                set.supervise()?;
                if let Some(gateway) = gateway.as_mut() {
                    gateway.supervise();
                }
                set.publish_status(progress.summaries.len() as u32);
                Ok(progress.complete())
            };
            match tick() {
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
    let mut pids: Vec<u32> = set
        .processes
        .iter()
        .flat_map(|p| p.all_pids.iter().copied())
        .collect();
    if let Some(gateway) = gateway {
        pids.extend(&gateway.all_pids);
        gateway.shutdown();
    }
    set.shutdown();
    let recording = recorder.map(recorder::RecorderProcess::finish).transpose();
    if let Some(e) = failure {
        return Err(e);
    }
    let recording = recording?;
    let interrupted = matches!(end, LoopEnd::Interrupted | LoopEnd::Terminated);
    Ok(RunReport {
        recording,
        summaries: progress.summaries,
        interrupted,
        elapsed: started.elapsed(),
        episodes_csv: episodes_path(out_dir),
        run_dir: out_dir.to_path_buf(),
        restarts,
        pids,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use phototaxis_types::config::Clock;

    #[test]
    fn the_supervisor_ticks_by_the_clock_not_the_period() {
        let tick = |clock, period_ms| {
            let mut config = RobotConfig::default();
            config.run.clock = clock;
            config.run.period_ms = period_ms;
            supervisor_tick(&config).as_millis()
        };
        assert_eq!(tick(Clock::Lockstep, 450.0), 10);
        assert_eq!(tick(Clock::Realtime, 2.0), 45);
        assert_eq!(tick(Clock::Realtime, 20.0), 45);
        assert_eq!(tick(Clock::Realtime, 450.0), 45);
        assert_eq!(tick(Clock::Realtime, 5000.0), 45);
    }
}
