//! The paths without IPC, measured in the bench's own process: the library path (the
//! whole experiment in one process) and the learner's decide + update on its own.

use std::time::Instant;

use phototaxis_learner::Learner;
use phototaxis_runtime::measure::Distribution;
use phototaxis_types::config::{RobotConfig, SeedStream};

/// The in-process figures.
#[derive(Debug, Clone, Copy)]
pub(crate) struct InProcess {
    /// Steps per second of the library path.
    pub(crate) library_rate: f64,
    /// Nanoseconds per learner step, median and p99.
    pub(crate) learner_p50: f64,
    pub(crate) learner_p99: f64,
}

/// Measures both, the library path over `library_runs` runs, and prints them.
pub(crate) fn measure(library_runs: u32) -> InProcess {
    let (library_steps, library_rate) = library_steps_per_s(library_runs);
    println!(
        "library path (one process, no IPC): {library_steps} steps, {library_rate:.0} steps/s"
    );
    let (learner_p50, learner_p99) = learner_ns();
    println!("learner decide + update: median {learner_p50:.0} ns, p99 {learner_p99:.0} ns");
    InProcess {
        library_rate,
        learner_p50,
        learner_p99,
    }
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
pub(crate) fn learner_ns() -> (f64, f64) {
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
