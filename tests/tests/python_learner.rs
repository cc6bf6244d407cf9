//! The Python package's paper learner (`python/phototaxis/learner.py`) answers as the Rust
//! learner does, step for step, with exploration off: the same actions and weights within
//! 1e-12 over a seeded stream of samples (placements, invalid samples, repeated and
//! skipped frames among them), starting from the Rust learner's own state.

use phototaxis_learner::Learner;
use phototaxis_system_tests::{python3, TiedCommand};
use phototaxis_types::config::LearnerConfig;
use phototaxis_types::payloads::bridge_to_sensor::FRAME_PLACED;
use phototaxis_types::payloads::sensor_to_services::SAMPLE_INVALID_LEFT;
use phototaxis_types::payloads::SensorSample;
use rand::{Rng, SeedableRng};

/// Replays the trace through the Python learner; prints what it found.
const REPLAY: &str = r#"
import json, math, sys
from phototaxis.learner import PaperLearner
from phototaxis.payloads import LearnerState, SensorSample

trace = json.load(open(sys.argv[1]))
state = LearnerState()
for name, value in trace["initial_state"].items():
    if isinstance(value, list):
        getattr(state, name)[:] = [math.nan if v is None else v for v in value]
    else:
        setattr(state, name, value)
learner = PaperLearner(alpha=trace["alpha"], epsilon=0.0)
learner.load_state(state)
mismatch, max_diff = None, 0.0
for i, (s, action, weights) in enumerate(zip(trace["samples"], trace["actions"], trace["weights"])):
    sample = SensorSample(seq=s["seq"], flags=s["flags"])
    sample.readings[:] = [math.nan if v is None else v for v in s["readings"]]
    sample.inputs[:] = [math.nan if v is None else v for v in s["inputs"]]
    answer = learner.on_sample(sample)
    answer = -1 if answer is None else answer
    if answer != action and mismatch is None:
        mismatch = {"step": i, "python": answer, "rust": action}
    got = learner.state().weights
    max_diff = max([max_diff] + [abs(got[k] - weights[k]) for k in range(15)])
print(json.dumps({"steps": len(trace["samples"]), "mismatch": mismatch, "max_diff": max_diff,
                  "updates": learner.updates}))
"#;

#[test]
fn the_python_paper_learner_answers_as_the_rust_one_step_for_step() {
    let config = LearnerConfig {
        epsilon: 0.0,
        ..LearnerConfig::default()
    };
    let mut rust = Learner::new(&config, 7);
    let initial = rust.state(0, 0);
    let mut rng = rand::rngs::StdRng::seed_from_u64(42);
    let (mut samples, mut actions, mut weights) = (Vec::new(), Vec::new(), Vec::new());
    let mut seq = 1u64;
    for step in 0..3000 {
        let readings: [f64; 3] = std::array::from_fn(|_| rng.random_range(0.0..100.0));
        let mut flags = 0;
        if step % 40 == 0 {
            flags |= FRAME_PLACED;
        }
        if rng.random_range(0..100) == 0 {
            flags |= SAMPLE_INVALID_LEFT;
        }
        // The paper's faulty left sensor, now and then.
        let mut inputs = readings;
        if step % 300 >= 150 {
            inputs[0] *= 0.1;
        }
        let sample = SensorSample {
            seq,
            flags,
            readings,
            inputs,
            ..SensorSample::healthy(seq, readings)
        };
        let action = rust.on_sample(&sample).map_or(-1, |d| i64::from(d.action));
        samples.push(serde_json::json!({
            "seq": seq, "flags": flags, "readings": readings, "inputs": inputs,
        }));
        actions.push(action);
        weights.push(rust.state(0, 0).weights.to_vec());
        // Mostly the next frame; sometimes the same one again, or one skipped.
        seq += match rng.random_range(0..50) {
            0 => 0,
            1 => 2,
            _ => 1,
        };
    }
    let trace = serde_json::json!({
        "alpha": config.alpha,
        "initial_state": initial,
        "samples": samples,
        "actions": actions,
        "weights": weights,
    });
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("trace.json");
    std::fs::write(&file, trace.to_string()).unwrap();
    let output = python3()
        .args(["-c", REPLAY])
        .arg(&file)
        .output_tied()
        .expect("run python3");
    assert!(
        output.status.success(),
        "python3 failed (numpy installed?): {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let found: serde_json::Value = serde_json::from_slice(&output.stdout).expect("JSON");
    assert_eq!(found["steps"], 3000, "{found}");
    assert!(found["mismatch"].is_null(), "actions differ: {found}");
    let max_diff = found["max_diff"].as_f64().unwrap();
    assert!(max_diff <= 1e-12, "weights differ by {max_diff}: {found}");
    let rust_updates = rust.state(0, 0).updates;
    assert_eq!(found["updates"], rust_updates, "NLMS updates: {found}");
    assert!(
        rust_updates > 2000,
        "the stream taught little: {rust_updates} updates"
    );
}
