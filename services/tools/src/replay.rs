//! `phototaxis replay`: feeds the sensor samples of a recording to a learner and checks that
//! it reproduces the recorded actions and learner states (weights bit for bit, counters, and
//! the exploration generator's position). The learner is built from the recorded config
//! exactly as `learner-service` builds it when the recording holds the run from its start;
//! a recording that joined a running set starts from the learner state it recorded first,
//! and every step after the one that state answered is checked. [`replay_set`] is the other
//! way to replay: the config of a set that plays a recording's frames into live services
//! (`phototaxis run --replay`).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use phototaxis_recording::json::{sample_of, state_of, u64_of};
use phototaxis_recording::reader::Recording;
use phototaxis_recording::session::Start;
use phototaxis_types::config::{RobotConfig, SeedStream};
use phototaxis_types::payloads::{LearnerState, SensorSample};

use phototaxis_learner::Learner;

/// What a replay compared.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReplayReport {
    pub samples: u64,
    pub actions_equal: u64,
    pub states_equal: u64,
    /// The run and step of the learner state a recording that joined a running set starts
    /// from (None: it holds the run from its start).
    pub start: Option<(u32, u64)>,
    /// Samples recorded up to that step: not checked, the learner's state before them was
    /// not recorded.
    pub before_start: u64,
    /// The first difference, if any: the replay did not reproduce the recording.
    pub mismatch: Option<String>,
}

/// What of two states must be equal: weights to the bit, counters, the generator.
fn same_learning(a: &LearnerState, b: &LearnerState) -> bool {
    a.weights.map(f64::to_bits) == b.weights.map(f64::to_bits)
        && (a.updates, a.decisions, a.explorations) == (b.updates, b.decisions, b.explorations)
        && (a.rng_seed, a.rng_word_pos) == (b.rng_seed, b.rng_word_pos)
        && a.last_answered_seq == b.last_answered_seq
}

/// The config of the recording at `path`: `config` if given, else the one it holds.
fn config_of(recording: &Recording, config: Option<&Path>) -> Result<RobotConfig> {
    let path = recording.path();
    match config {
        Some(file) => Ok(RobotConfig::load(file)?),
        None => {
            let text = recording.config()?.ok_or_else(|| {
                anyhow!(
                    "{} holds no config (a recording of `phototaxis record` holds it; for an older file pass --config RUN_DIR/config.toml)",
                    path.display()
                )
            })?;
            Ok(RobotConfig::parse(&text, path)?)
        }
    }
}

/// The config of a set that plays the recording at `path` into live services: the
/// recorded config (or `config`), its bridge playing the file, and as many runs and
/// episodes as the recording holds finished — all its runs if each was finished, else the
/// finished episodes of its first run.
pub fn replay_set(path: &Path, config: Option<&Path>) -> Result<RobotConfig> {
    let recording = Recording::read(path)?;
    let mut config = config_of(&recording, config)?;
    // Per run: its finished episodes, and whether the run was finished.
    let mut runs: std::collections::BTreeMap<u64, (u32, bool)> = Default::default();
    for message in recording.messages()? {
        let message = message?;
        if !message.is("summary") {
            continue;
        }
        let value = message.json()?;
        // A field's error names the field; the file and the stream are added here.
        let at = || format!("{}: {}", path.display(), message.topic);
        let run = runs
            .entry(u64_of(&value, "run").with_context(at)?)
            .or_default();
        run.0 += 1;
        run.1 |= u64_of(&value, "run_complete").with_context(at)? != 0;
    }
    let finished: Vec<u32> = runs
        .values()
        .take_while(|(_, finished)| *finished)
        .map(|(episodes, _)| *episodes)
        .collect();
    let (count, episodes) = match (finished.first(), runs.get(&0)) {
        (Some(&episodes), _) => (finished.len() as u32, episodes),
        (None, Some(&(episodes, _))) => (1, episodes),
        (None, None) => bail!("{}: no finished episode to replay", path.display()),
    };
    if let Some(other) = finished.iter().find(|&&e| e != episodes) {
        bail!(
            "{}: its runs finished {episodes} and {other} episodes; a set runs the same number in each",
            path.display()
        );
    }
    config.run.runs = count;
    config.run.episodes = episodes;
    let absolute =
        std::path::absolute(path).with_context(|| format!("cannot resolve {}", path.display()))?;
    config.bridge.kind = phototaxis_types::config::BridgeKind::Replay;
    config.bridge.recording = absolute.display().to_string();
    Ok(config)
}

/// Replays the recording at `path`; `config` overrides the config recorded in it.
pub fn replay(path: &Path, config: Option<&Path>) -> Result<ReplayReport> {
    let recording = Recording::read(path)?;
    let mut samples = Vec::new();
    // Per step (numbers count on across the set's runs): the first action and learner
    // state recorded for it.
    let mut actions: HashMap<u64, u32> = HashMap::new();
    let mut states: HashMap<u64, LearnerState> = HashMap::new();
    for message in recording.messages()? {
        let message = message?;
        // A field's error names the field; the file and the stream are added here.
        let at = || format!("{}: {}", path.display(), message.topic);
        if message.is("sample") {
            samples.push(sample_of(&message.json()?).with_context(at)?);
        } else if message.is("action") {
            let value = message.json()?;
            let seq = u64_of(&value, "seq").with_context(at)?;
            actions
                .entry(seq)
                .or_insert(u64_of(&value, "action").with_context(at)? as u32);
        } else if message.is("learner-state") {
            let state = state_of(&message.json()?).with_context(at)?;
            states.entry(state.last_answered_seq).or_insert(state);
        }
    }
    let config = config_of(&recording, config)?;
    if samples.is_empty() {
        bail!("{}: no sensor samples to replay", path.display());
    }
    let seed_for_run = |run: u32| config.run.seed_for_run(SeedStream::Learner, run);
    let mut report = ReplayReport::default();
    // A file that does not say where it starts was written by `run --record`: from the start.
    let mut learner = match recording.start()?.unwrap_or(Start::RunStart) {
        Start::RunStart => Learner::new(&config.learner, seed_for_run(0)),
        Start::Learner(state) => {
            let mut learner = Learner::for_run(&config.learner, seed_for_run(state.run), state.run);
            learner.restore(&state);
            report.start = Some((state.run, state.last_answered_seq));
            learner
        }
    };
    refuse_missing_steps(path, &samples, report.start)?;
    for sample in &samples {
        if let Some((run, step)) = report.start {
            if sample.run < run || (sample.run == run && sample.seq <= step) {
                report.before_start += 1;
                continue;
            }
        }
        if sample.run < learner.run() {
            continue;
        }
        if sample.run > learner.run() {
            learner = Learner::for_run(&config.learner, seed_for_run(sample.run), sample.run);
        }
        let Some(decision) = learner.on_sample(sample) else {
            continue;
        };
        report.samples += 1;
        let key = sample.seq;
        if let Some(&recorded) = actions.get(&key) {
            if recorded != decision.action {
                report.mismatch = Some(format!(
                    "run {} step {}: the replay chose action {}, the recording has {recorded}",
                    sample.run, sample.seq, decision.action
                ));
                break;
            }
            report.actions_equal += 1;
        }
        if let Some(recorded) = states.get(&key) {
            let replayed = learner.state(recorded.generation, recorded.stamp_ns);
            if !same_learning(&replayed, recorded) {
                report.mismatch = Some(format!(
                    "run {} step {}: the learner state differs: replayed {replayed:?}, recorded {recorded:?}",
                    sample.run, sample.seq
                ));
                break;
            }
            report.states_equal += 1;
        }
    }
    if let (Some((run, step)), 0) = (report.start, report.samples) {
        bail!(
            "{}: no sensor sample after run {run} step {step}, the learner state it starts from",
            path.display()
        );
    }
    Ok(report)
}

/// Refuses a recording that lacks sensor samples after where it starts: the learner
/// updates on every sample, so a replay without one cannot reproduce what followed, and the
/// honest answer is which steps are missing and why, not a mismatch further on.
fn refuse_missing_steps(
    path: &Path,
    samples: &[SensorSample],
    start: Option<(u32, u64)>,
) -> Result<()> {
    let mut missing = 0u64;
    let mut first: Option<(u32, u64, u64)> = None;
    // The newest step seen, from the one the starting state answered on.
    let mut last = start;
    for s in samples {
        if let Some((run, seq)) = last {
            if s.run < run || (s.run == run && s.seq <= seq) {
                // Before the start, or a resent step.
                continue;
            }
            // Step numbers count on within a run; a new run starts its own.
            if s.run == run && s.seq > seq + 1 {
                missing += s.seq - seq - 1;
                first.get_or_insert((s.run, seq + 1, s.seq - 1));
            }
        }
        last = Some((s.run, s.seq));
    }
    let Some((run, from, to)) = first else {
        return Ok(());
    };
    bail!(
        "{}: {missing} steps after where the replay starts have no sensor sample (the first \
         missing: run {run} steps {from}..={to}); replay feeds the learner every step and \
         cannot go on without them. A recording made over zenoh holds what the robot's gateway \
         sent at its per-stream rates ([zenoh.rates], 10 Hz for samples by default): set \
         frame, sample, action, motor, episode, safety and learner-state to 0 (every sample) \
         in the robot's [zenoh.rates] and record again, or record on the robot's host",
        path.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(run: u32, seq: u64) -> SensorSample {
        SensorSample {
            seq,
            stamp_ns: 0,
            frame_stamp_ns: 0,
            readings: [60.0; 3],
            inputs: [60.0; 3],
            episode: 1,
            flags: 0,
            run,
            reserved: 0,
        }
    }

    fn steps(run: u32, seqs: impl IntoIterator<Item = u64>) -> Vec<SensorSample> {
        seqs.into_iter().map(|seq| sample(run, seq)).collect()
    }

    #[test]
    fn samples_missing_after_the_start_are_named_with_the_rates_fix() {
        let path = Path::new("remote.mcap");
        // Every 5th step, as a 10 Hz gateway sends a 20 ms set's samples.
        let sparse = steps(0, (0..40).step_by(5));
        let refused = refuse_missing_steps(path, &sparse, Some((0, 4)))
            .unwrap_err()
            .to_string();
        assert!(refused.contains("24 steps"), "{refused}");
        assert!(refused.contains("run 0 steps 6..=9"), "{refused}");
        assert!(refused.contains("[zenoh.rates]"), "{refused}");
        // The first checked sample must be the step after the start's.
        let late = steps(0, 7..20);
        let refused = refuse_missing_steps(path, &late, Some((0, 4)))
            .unwrap_err()
            .to_string();
        assert!(refused.contains("run 0 steps 5..=6"), "{refused}");
    }

    #[test]
    fn steps_before_the_start_resent_steps_and_new_runs_are_not_gaps() {
        let path = Path::new("local.mcap");
        let mut samples = steps(0, [0, 3, 4, 5, 5, 6, 7]);
        samples.extend(steps(1, [8, 9]));
        refuse_missing_steps(path, &samples, Some((0, 3))).unwrap();
        refuse_missing_steps(path, &steps(0, 0..10), None).unwrap();
        assert!(refuse_missing_steps(path, &steps(0, [0, 1, 3]), None).is_err());
    }
}
