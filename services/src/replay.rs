//! `phototaxis replay`: feeds the sensor samples of a recording (`phototaxis run --record`)
//! to a fresh learner, built from the recorded config exactly as `learner-service` builds
//! it, and checks that it reproduces the recorded actions and learner states (weights bit
//! for bit, counters, and the exploration generator's position).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use phototaxis_types::config::{RobotConfig, SeedStream};
use phototaxis_types::payloads::{LearnerState, SensorSample};

use crate::learner::Learner;

/// The MCAP metadata record that holds the run's resolved config.
pub const CONFIG_METADATA: &str = "phototaxis";
pub const CONFIG_KEY: &str = "config.toml";

/// What a replay compared.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReplayReport {
    pub samples: u64,
    pub actions_equal: u64,
    pub states_equal: u64,
    /// The first difference, if any: the replay did not reproduce the recording.
    pub mismatch: Option<String>,
}

fn f64_of(v: &serde_json::Value) -> f64 {
    // NaN is recorded as null.
    v.as_f64().unwrap_or(f64::NAN)
}

fn u64_of(v: &serde_json::Value, field: &str) -> Result<u64> {
    v[field]
        .as_u64()
        .ok_or_else(|| anyhow!("field {field:?} missing in {v}"))
}

fn array<const N: usize, T>(
    v: &serde_json::Value,
    field: &str,
    f: impl Fn(&serde_json::Value) -> T,
) -> Result<[T; N]> {
    let items = v[field]
        .as_array()
        .filter(|a| a.len() == N)
        .ok_or_else(|| anyhow!("field {field:?} is not {N} values in {v}"))?;
    Ok(std::array::from_fn(|i| f(&items[i])))
}

fn sample_of(v: &serde_json::Value) -> Result<SensorSample> {
    Ok(SensorSample {
        seq: u64_of(v, "seq")?,
        stamp_ns: u64_of(v, "stamp_ns")?,
        frame_stamp_ns: u64_of(v, "frame_stamp_ns")?,
        readings: array(v, "readings", f64_of)?,
        inputs: array(v, "inputs", f64_of)?,
        episode: u64_of(v, "episode")? as u32,
        flags: u64_of(v, "flags")? as u32,
        run: u64_of(v, "run")? as u32,
        reserved: 0,
    })
}

fn state_of(v: &serde_json::Value) -> Result<LearnerState> {
    let word = |x: &serde_json::Value| x.as_u64().unwrap_or(0) as u32;
    Ok(LearnerState {
        generation: u64_of(v, "generation")?,
        stamp_ns: u64_of(v, "stamp_ns")?,
        last_answered_seq: u64_of(v, "last_answered_seq")?,
        updates: u64_of(v, "updates")?,
        decisions: u64_of(v, "decisions")?,
        explorations: u64_of(v, "explorations")?,
        weights: array(v, "weights", f64_of)?,
        pending_inputs: array(v, "pending_inputs", f64_of)?,
        rng_seed: array(v, "rng_seed", word)?,
        rng_word_pos: array(v, "rng_word_pos", word)?,
        pending_action: u64_of(v, "pending_action")? as u32,
        flags: u64_of(v, "flags")? as u32,
        run: u64_of(v, "run")? as u32,
        reserved: 0,
    })
}

/// What of two states must be equal: weights to the bit, counters, the generator.
fn same_learning(a: &LearnerState, b: &LearnerState) -> bool {
    a.weights.map(f64::to_bits) == b.weights.map(f64::to_bits)
        && (a.updates, a.decisions, a.explorations) == (b.updates, b.decisions, b.explorations)
        && (a.rng_seed, a.rng_word_pos) == (b.rng_seed, b.rng_word_pos)
        && a.last_answered_seq == b.last_answered_seq
}

/// Replays the recording at `path`; `config` overrides the config recorded in it.
pub fn replay(path: &Path, config: Option<&Path>) -> Result<ReplayReport> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut recorded_config = None;
    let mut samples = Vec::new();
    // Per step (numbers count on across the set's runs): the first action and learner
    // state recorded for it.
    let mut actions: HashMap<u64, u32> = HashMap::new();
    let mut states: HashMap<u64, LearnerState> = HashMap::new();
    for record in mcap::read::LinearReader::new(&bytes)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?
    {
        if let mcap::records::Record::Metadata(m) = record? {
            if m.name == CONFIG_METADATA {
                recorded_config = m.metadata.get(CONFIG_KEY).cloned();
            }
        }
    }
    for message in mcap::MessageStream::new(&bytes)? {
        let message = message?;
        let topic = &message.channel.topic;
        let value: serde_json::Value = serde_json::from_slice(&message.data)
            .with_context(|| format!("{}: {topic}: not JSON", path.display()))?;
        if topic.ends_with("/sample") {
            samples.push(sample_of(&value).with_context(|| topic.clone())?);
        } else if topic.ends_with("/action") {
            let seq = u64_of(&value, "seq")?;
            actions
                .entry(seq)
                .or_insert(u64_of(&value, "action")? as u32);
        } else if topic.ends_with("/learner-state") {
            let state = state_of(&value).with_context(|| topic.clone())?;
            states.entry(state.last_answered_seq).or_insert(state);
        }
    }
    let config = match config {
        Some(file) => RobotConfig::load(file)?,
        None => {
            let text = recorded_config.ok_or_else(|| {
                anyhow!(
                    "{} holds no config (record with `phototaxis run --record`, or pass --config RUN_DIR/config.toml)",
                    path.display()
                )
            })?;
            RobotConfig::parse(&text, path)?
        }
    };
    if samples.is_empty() {
        bail!("{}: no sensor samples to replay", path.display());
    }
    let seed_for_run = |run: u32| config.run.seed_for_run(SeedStream::Learner, run);
    let mut learner = Learner::new(&config.learner, seed_for_run(0));
    let mut report = ReplayReport::default();
    for sample in &samples {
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
    Ok(report)
}
