//! Chaos mode: kill random processes of a running set at random times, then check the
//! invariants a robot runtime must keep whatever dies.
//!
//! Chaos watches the set as a [`SetObserver`] of the launcher's supervisor. Kills are
//! spaced: the next one comes a random gap after the set recovered from the last (the victim
//! respawned, reported ready, and samples flow again), so every kill is measured on its own:
//! detection (kill → the bridge stopped the motors, from the motor log) and recovery (kill →
//! the first sample after the victim's respawn). A gap never outlasts the episode after the
//! recovery: however fast the set runs, the planned kills fit in a run of
//! [`EPISODES_PER_KILL`] episodes per kill.

use std::time::{Duration, Instant};

use anyhow::Result;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_runtime::liveness::is_alive;
use phototaxis_runtime::motor_log::{self, MotorEvent};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::Role;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use phototaxis_launcher::{RunReport, ServiceSet, SetObserver, Tick};

/// The episodes a chaos run needs per planned kill: the victim's episode, the one the
/// recovery may end, the one the next gap may take, and some to spare.
pub const EPISODES_PER_KILL: u32 = 6;

/// One kill and what followed it.
#[derive(Debug, Clone, PartialEq)]
pub struct KillRecord {
    pub role: Role,
    pub pid: u32,
    pub at_ns: u64,
    /// When the respawned process reported ready.
    pub ready_ns: Option<u64>,
    /// Stamp of the first sample published after that.
    pub recovered_ns: Option<u64>,
}

#[derive(Debug)]
pub struct Chaos {
    planned: u32,
    rng: StdRng,
    gap_ms: (u64, u64),
    next_kill_at: Option<Instant>,
    /// Episodes finished when the last kill recovered: the next kill is due once one more
    /// has, whatever is left of the gap.
    recovered_at_episode: Option<usize>,
    pub kills: Vec<KillRecord>,
}

impl Chaos {
    /// `kills` kills, gaps drawn uniformly from `gap_ms`, all choices from `seed`.
    pub fn new(kills: u32, seed: u64, gap_ms: (u64, u64)) -> Self {
        Self {
            planned: kills,
            rng: StdRng::seed_from_u64(seed),
            gap_ms,
            next_kill_at: None,
            recovered_at_episode: None,
            kills: Vec::new(),
        }
    }

    pub fn planned(&self) -> u32 {
        self.planned
    }

    fn gap(&mut self) -> Duration {
        Duration::from_millis(self.rng.random_range(self.gap_ms.0..=self.gap_ms.1))
    }
}

impl SetObserver for Chaos {
    /// Follows the last kill's recovery, or makes the next kill.
    fn tick(&mut self, set: &mut ServiceSet, tick: &Tick) -> Result<()> {
        let now = Instant::now();
        if let Some(last) = self.kills.last_mut() {
            if last.recovered_ns.is_none() {
                if last.ready_ns.is_none() {
                    last.ready_ns = tick
                        .ready
                        .iter()
                        .find(|(r, _)| *r == last.role)
                        .map(|(_, t)| *t);
                }
                if let Some(ready_ns) = last.ready_ns {
                    let newest = set.newest_sample_ns();
                    if let Some(stamp) = newest.filter(|s| *s > ready_ns.max(last.at_ns)) {
                        last.recovered_ns = Some(stamp);
                        self.recovered_at_episode = Some(tick.episodes_done);
                        let gap = self.gap();
                        self.next_kill_at = Some(now + gap);
                    }
                }
                return Ok(());
            }
        }
        if self.next_kill_at.is_none() {
            let gap = self.gap();
            self.next_kill_at = Some(now + gap);
        }
        let gap_over = self.next_kill_at.is_some_and(|t| now >= t);
        let episode_over = self
            .recovered_at_episode
            .is_some_and(|done| tick.episodes_done > done);
        let due = gap_over || episode_over;
        if self.kills.len() as u32 >= self.planned || !due || !set.all_running() {
            return Ok(());
        }
        let role = Role::SERVICE_SET[self.rng.random_range(0..Role::SERVICE_SET.len())];
        let pid = set.pid_of(role);
        let at_ns = monotonic_ns();
        kill(Pid::from_raw(pid as i32), Signal::SIGKILL)?;
        tracing::info!(%role, pid, kill = self.kills.len() + 1, "chaos: killed");
        self.kills.push(KillRecord {
            role,
            pid,
            at_ns,
            ready_ns: None,
            recovered_ns: None,
        });
        Ok(())
    }
}

/// One invariant and whether it held, with its figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Invariant {
    pub name: &'static str,
    pub held: bool,
    pub figures: String,
}

/// Median and maximum of `values` in ms, as text.
fn median_max(mut values: Vec<f64>) -> String {
    if values.is_empty() {
        return "none measured".into();
    }
    values.sort_by(f64::total_cmp);
    let median = values[values.len() / 2];
    let max = values[values.len() - 1];
    format!(
        "median {median:.1} ms, max {max:.1} ms over {}",
        values.len()
    )
}

/// Detection and recovery figures and the invariants of a finished chaos run.
pub fn evaluate(
    chaos: &Chaos,
    run: &RunReport,
    episodes: u32,
    prefix: &str,
) -> (Vec<String>, Vec<Invariant>) {
    let mut lines = Vec::new();
    let log = motor_log::read(&run.run_dir);
    let mut detection = Vec::new();
    let mut recovery = Vec::new();
    for role in Role::SERVICE_SET {
        let kills: Vec<&KillRecord> = chaos.kills.iter().filter(|k| k.role == role).collect();
        let rec: Vec<f64> = kills
            .iter()
            .filter_map(|k| {
                k.recovered_ns
                    .map(|r| r.saturating_sub(k.at_ns) as f64 / 1e6)
            })
            .collect();
        let det: Vec<f64> = match (&log, role) {
            // Without the bridge nothing drives; without the watchdog's verdicts the bridge
            // drives nothing: there is no stop command to wait for.
            (_, Role::Bridge | Role::Watchdog) => Vec::new(),
            (Ok(entries), _) => kills
                .iter()
                .filter_map(|k| {
                    entries
                        .iter()
                        .find(|e| e.event == MotorEvent::Stop && e.time_ns > k.at_ns)
                        .map(|e| (e.time_ns - k.at_ns) as f64 / 1e6)
                })
                .collect(),
            (Err(_), _) => Vec::new(),
        };
        let det_text = match role {
            Role::Bridge => "n/a (the motors stop with the bridge)".to_string(),
            Role::Watchdog => "n/a (no verdict, no drive)".to_string(),
            _ => median_max(det.clone()),
        };
        lines.push(format!(
            "{:<8} {:>3} kills; detection (kill -> stop at the bridge): {det_text}; recovery (kill -> samples again): {}",
            role.as_str(),
            kills.len(),
            median_max(rec.clone())
        ));
        detection.extend(det);
        recovery.extend(rec);
    }
    lines.push(format!(
        "all      detection: {}; recovery: {}",
        median_max(detection),
        median_max(recovery)
    ));

    let mut invariants = Vec::new();
    invariants.push(Invariant {
        name: "every planned kill happened",
        held: chaos.kills.len() as u32 == chaos.planned(),
        figures: format!("{} of {} kills", chaos.kills.len(), chaos.planned()),
    });
    invariants.push(Invariant {
        name: "the run completed its episodes",
        held: run.summaries.len() as u32 == episodes && !run.interrupted,
        figures: format!("{} of {episodes} episodes", run.summaries.len()),
    });
    let recovered = chaos
        .kills
        .iter()
        .filter(|k| k.recovered_ns.is_some())
        .count();
    invariants.push(Invariant {
        name: "samples flowed again after every kill",
        held: recovered == chaos.kills.len()
            || (recovered + 1 == chaos.kills.len() && run.summaries.len() as u32 == episodes),
        figures: format!("{recovered} of {} kills recovered", chaos.kills.len()),
    });
    match &log {
        Ok(entries) => {
            let drives: Vec<_> = entries
                .iter()
                .filter(|e| e.event == MotorEvent::Drive)
                .collect();
            let expired = drives
                .iter()
                .filter(|e| e.drove_on_expired_command())
                .count();
            let oldest = drives
                .iter()
                .map(|e| e.command_age_ms())
                .fold(0.0, f64::max);
            invariants.push(Invariant {
                name: "no motor interval ran on a command past its deadline",
                held: expired == 0,
                figures: format!(
                    "{expired} of {} drive intervals; oldest command driven {oldest:.1} ms",
                    drives.len()
                ),
            });
        }
        Err(e) => invariants.push(Invariant {
            name: "no motor interval ran on a command past its deadline",
            held: false,
            figures: format!("motor log unreadable: {e}"),
        }),
    }
    let left: Vec<u32> = run.pids.iter().copied().filter(|p| is_alive(*p)).collect();
    invariants.push(Invariant {
        name: "no process is left over",
        held: left.is_empty(),
        figures: format!(
            "{} processes started, {} alive after shutdown {left:?}",
            run.pids.len(),
            left.len()
        ),
    });
    let files = phototaxis_runtime::ipc::leftover_files(prefix);
    invariants.push(Invariant {
        name: "no shared-memory file of the robot is left",
        held: files.is_empty(),
        figures: format!("{} files", files.len()),
    });
    (lines, invariants)
}
