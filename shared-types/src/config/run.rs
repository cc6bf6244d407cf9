//! `[run]`: how many episodes and runs the set does, their seeds, and the clock that paces
//! them.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::time::Duration;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Frame n+1 is produced only once frame n is answered: as fast as the processes go,
    /// deterministic for a seed.
    Lockstep,
    /// One frame per `run.period_ms` of wall time.
    Realtime,
}

impl fmt::Display for Clock {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        })
    }
}

/// The shortest real-time control period, in ms: 50 us, about what one step takes through
/// a blocking set.
pub const MIN_PERIOD_MS: f64 = 0.05;
/// The longest real-time control period, in ms: an hour.
pub const MAX_PERIOD_MS: f64 = 3_600_000.0;

/// The most runs a set takes at once (`run.in_flight`); the lockstep streams are sized for
/// one sample per run in flight.
pub const MAX_IN_FLIGHT: u32 = 8;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub episodes: u32,
    /// Independent runs the set does back to back, each from a fresh world and a fresh
    /// learner: run `i` is seeded `seed + i`, so it equals a set started with that seed.
    pub runs: u32,
    /// Lockstep, simulated world: how many of the runs go through the set at once, one per
    /// lane (run `i` in lane `i % in_flight`, each lane's runs back to back). While one run
    /// waits for the hop to the next process, the others keep every process busy: the set's
    /// throughput grows, every run stays exactly what it is alone. A dead bridge, learner or
    /// watchdog is then not resumed (their state is per lane): the set stops.
    pub in_flight: u32,
    /// Seeds every random choice of the run (world noise, learner init and exploration).
    pub seed: u64,
    pub clock: Clock,
    /// Control period in real-time mode (the paper's actions take 450 ms); a fraction of a
    /// millisecond is allowed, down to [`MIN_PERIOD_MS`].
    pub period_ms: f64,
    /// An episode that has not reached the goal after this many steps ends as capped.
    pub max_steps_per_episode: u32,
    /// Lockstep: the bridge publishes its current frame again when it is not answered within
    /// this time (a sample lost while a process was being respawned); every service answers
    /// a repeated frame with its earlier answer.
    pub lockstep_resend_ms: u64,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            episodes: 10,
            runs: 1,
            in_flight: 1,
            seed: 1,
            clock: Clock::Lockstep,
            period_ms: 450.0,
            max_steps_per_episode: 1000,
            lockstep_resend_ms: 100,
        }
    }
}

/// Independent seeds for each random source of a run, all fixed by `run.seed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeedStream {
    World = 1,
    Learner = 2,
}

impl RunConfig {
    /// The real-time control period.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.period_ms / 1e3)
    }

    /// `periods` control periods in whole milliseconds, rounded up: what the millisecond
    /// timeouts derived from the period (command validity, no-action timeout, stale
    /// samples) count in. Counted in nanoseconds, so 25 x 0.28 ms is 7 ms, not 8.
    pub(super) fn periods_ms(&self, periods: u32) -> u64 {
        (self.period().as_nanos() * periods as u128).div_ceil(1_000_000) as u64
    }

    /// How many lanes the set's runs go through at once: `in_flight`, at most `runs`.
    pub fn lanes(&self) -> usize {
        self.in_flight.min(self.runs) as usize
    }

    /// The lane run `run` goes through (each lane's runs follow one another).
    pub fn lane_of(&self, run: u32) -> usize {
        run as usize % self.lanes()
    }

    /// The seed of one random source of the set's first run.
    pub fn seed_for(&self, stream: SeedStream) -> u64 {
        self.seed_for_run(stream, 0)
    }

    /// The seed of one random source of run `run` (SplitMix64 of the run's seed and the
    /// source).
    pub fn seed_for_run(&self, stream: SeedStream, run: u32) -> u64 {
        let seed = self.seed.wrapping_add(run as u64);
        let mut z = seed ^ (stream as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}
