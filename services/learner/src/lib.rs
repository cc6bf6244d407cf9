//! The paper's learner: a linear Adaline, 5 actions x 3 light inputs, no bias, trained online
//! by NLMS towards the forward reading after the action, acting epsilon-greedy; or, with
//! `learner.algorithm = "sarsa-lambda"`, the same Adaline as action values trained from a
//! delayed reward ([`delayed`]).
//!
//! Hot path ([`Learner::on_sample`]): no heap allocation. The process around it is
//! [`service`], its hand-over [`handover`], its checkpoints [`checkpoint`].

pub mod checkpoint;
pub mod delayed;
pub mod fleet;
pub mod handover;
pub mod service;

#[cfg(test)]
mod checkpoint_bad_input;

use nalgebra::{SMatrix, SVector, Vector3};
use phototaxis_types::config::{Algorithm, LearnerConfig, Policy, WeightInit};
use phototaxis_types::payloads::learner_to_actuator::{ACTION_COUNT, ACTION_STOP};
use phototaxis_types::payloads::learner_to_all::LEARNER_DELAYED_REWARD;
use phototaxis_types::payloads::{LearnerState, SensorSample, FORWARD};
use rand::{Rng, SeedableRng};
// The algorithm of rand's StdRng, with a seed and a stream position that can be saved.
use rand_chacha::ChaCha12Rng;

pub type Weights = SMatrix<f64, ACTION_COUNT, 3>;
pub type Values = SVector<f64, ACTION_COUNT>;

/// The inputs an action was chosen on, not yet learned from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pending {
    pub inputs: Vector3<f64>,
    pub action: usize,
    pub seq: u64,
}

/// What the learner answers to a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decision {
    /// Action index, or [`ACTION_STOP`] when the sample was not valid.
    pub action: u32,
    pub explored: bool,
    /// An NLMS update was applied before deciding.
    pub learned: bool,
}

#[derive(Debug)]
pub struct Learner {
    weights: Weights,
    alpha: f64,
    policy: Policy,
    epsilon: f64,
    tau: f64,
    rng: ChaCha12Rng,
    pending: Option<Pending>,
    /// The last sample answered and the answer, repeated if that sample comes again.
    last_answer: Option<(u64, Decision)>,
    updates: u64,
    decisions: u64,
    explorations: u64,
    /// The set's run these weights belong to.
    run: u32,
    /// How far apart the sequence numbers of two consecutive frames of its run are: the
    /// set's lanes (`run.in_flight`), as every lane numbers its frames `lane + k * lanes`.
    frame_stride: u64,
    /// The delayed-reward learner's parameters and traces; `None` for the paper's NLMS.
    sarsa: Option<delayed::Sarsa>,
}

impl Learner {
    pub fn new(config: &LearnerConfig, seed: u64) -> Self {
        let mut rng = ChaCha12Rng::seed_from_u64(seed);
        let weights = match config.init {
            WeightInit::Uniform => Weights::from_fn(|_, _| rng.random::<f64>()),
            WeightInit::Zero => Weights::zeros(),
            WeightInit::Optimistic => Weights::from_element(2.0 / 3.0),
        };
        let sarsa = (config.algorithm == Algorithm::SarsaLambda)
            .then(|| delayed::Sarsa::new(&config.sarsa));
        // The delayed-reward learner has its own step size and exploration.
        let (alpha, epsilon) = match config.algorithm {
            Algorithm::Nlms => (config.alpha, config.epsilon),
            Algorithm::SarsaLambda => (config.sarsa.alpha, config.sarsa.epsilon),
        };
        Self {
            weights,
            alpha,
            policy: config.policy,
            epsilon,
            tau: config.tau,
            rng,
            pending: None,
            last_answer: None,
            updates: 0,
            decisions: 0,
            explorations: 0,
            run: 0,
            frame_stride: 1,
            sarsa,
        }
    }

    /// The same learner judging the goal at `reading` (the watchdog's `goal_reading`): the
    /// delayed-reward learner's reward comes from the same test as the watchdog's verdict.
    pub fn with_goal_reading(mut self, reading: f64) -> Self {
        if let Some(sarsa) = &mut self.sarsa {
            sarsa.goal_reading = reading;
        }
        self
    }

    /// How it learns.
    pub fn algorithm(&self) -> Algorithm {
        match self.sarsa {
            Some(_) => Algorithm::SarsaLambda,
            None => Algorithm::Nlms,
        }
    }

    /// The same learner for a run whose consecutive frames are numbered `stride` apart.
    pub fn with_frame_stride(self, stride: u64) -> Self {
        Self {
            frame_stride: stride,
            ..self
        }
    }

    /// A fresh learner for run `run` of the set, seeded for that run.
    pub fn for_run(config: &LearnerConfig, seed: u64, run: u32) -> Self {
        Self {
            run,
            ..Self::new(config, seed)
        }
    }

    pub fn run(&self) -> u32 {
        self.run
    }

    pub fn weights(&self) -> &Weights {
        &self.weights
    }

    pub fn set_weights(&mut self, weights: Weights) {
        self.weights = weights;
    }

    pub fn pending(&self) -> Option<Pending> {
        self.pending
    }

    /// Actions chosen so far in its run (a resumed learner goes on counting).
    pub fn decisions(&self) -> u64 {
        self.decisions
    }

    /// Predicted forward reading after each action.
    pub fn values(&self, inputs: &Vector3<f64>) -> Values {
        self.weights * inputs
    }

    /// NLMS: `w_a += alpha / |s|^2 * (t - w_a . s) * s`. Zero inputs carry no information and
    /// leave the weights unchanged.
    pub fn update(&mut self, inputs: &Vector3<f64>, action: usize, target: f64) {
        let norm = inputs.norm_squared();
        if norm <= 0.0 || !norm.is_finite() || !target.is_finite() {
            return;
        }
        let error = target - self.weights.row(action).dot(&inputs.transpose());
        let step = self.alpha / norm * error;
        for i in 0..3 {
            self.weights[(action, i)] += step * inputs[i];
        }
        // Saturating: a restored state may carry any count (a checkpoint is a file).
        self.updates = self.updates.saturating_add(1);
    }

    /// The action for `inputs` under the configured policy, and whether it explored (was
    /// not the greedy choice).
    pub fn choose(&mut self, inputs: &Vector3<f64>) -> (usize, bool) {
        match self.policy {
            Policy::EpsilonGreedy => self.choose_epsilon_greedy(inputs),
            Policy::Softmax => self.choose_softmax(inputs),
        }
    }

    /// Boltzmann exploration: P(a) proportional to exp(value_a / tau).
    fn choose_softmax(&mut self, inputs: &Vector3<f64>) -> (usize, bool) {
        self.decisions = self.decisions.saturating_add(1);
        let values = self.values(inputs);
        let best = values.max();
        let weights = values.map(|v| ((v - best) / self.tau).exp());
        let mut pick = self.rng.random::<f64>() * weights.sum();
        let mut action = ACTION_COUNT - 1;
        for (i, w) in weights.iter().enumerate() {
            if pick < *w {
                action = i;
                break;
            }
            pick -= w;
        }
        let explored = values[action] < best;
        self.explorations = self.explorations.saturating_add(explored as u64);
        (action, explored)
    }

    /// Epsilon-greedy: with probability epsilon a uniformly random action (all five), else
    /// the greedy one with ties broken at random.
    fn choose_epsilon_greedy(&mut self, inputs: &Vector3<f64>) -> (usize, bool) {
        self.decisions = self.decisions.saturating_add(1);
        if self.rng.random::<f64>() < self.epsilon {
            self.explorations = self.explorations.saturating_add(1);
            return (self.rng.random_range(0..ACTION_COUNT), true);
        }
        let values = self.values(inputs);
        let best = values.max();
        let ties = values.iter().filter(|v| **v == best).count();
        let pick = if ties > 1 {
            self.rng.random_range(0..ties)
        } else {
            0
        };
        let action = values
            .iter()
            .enumerate()
            .filter(|(_, v)| **v == best)
            .nth(pick)
            .map(|(i, _)| i)
            .unwrap_or(0);
        (action, false)
    }

    /// Continues from the state a previous learner published: weights, counters, the pending
    /// transition and the last answer.
    pub fn restore(&mut self, state: &LearnerState) {
        self.weights = Weights::from_fn(|a, i| state.weights[a * 3 + i]);
        self.updates = state.updates;
        self.decisions = state.decisions;
        self.explorations = state.explorations;
        self.run = state.run;
        let mut seed = [0u8; 32];
        for (bytes, word) in seed.chunks_exact_mut(4).zip(state.rng_seed) {
            bytes.copy_from_slice(&word.to_le_bytes());
        }
        let pos = state
            .rng_word_pos
            .iter()
            .rev()
            .fold(0u128, |acc, w| (acc << 32) | u128::from(*w));
        self.rng = ChaCha12Rng::from_seed(seed);
        self.rng.set_word_pos(pos);
        self.pending = (state.pending_action != u32::MAX).then(|| Pending {
            inputs: Vector3::from(state.pending_inputs),
            action: state.pending_action as usize,
            seq: state.last_answered_seq,
        });
        let action = self.pending.map_or(ACTION_STOP, |p| p.action as u32);
        self.last_answer = (state.decisions > 0).then_some((
            state.last_answered_seq,
            Decision {
                action,
                explored: false,
                learned: false,
            },
        ));
    }

    /// The answer to `sample`: for a new sample, learn from the pending transition if the
    /// sample is its outcome, then pick the action; for the sample answered last, the same
    /// answer again; for an older one, `None`.
    pub fn on_sample(&mut self, sample: &SensorSample) -> Option<Decision> {
        if let Some((seq, decision)) = self.last_answer {
            if sample.seq == seq {
                return Some(decision);
            }
            if sample.seq < seq {
                return None;
            }
        }
        let decision = self.decide(sample);
        self.last_answer = Some((sample.seq, decision));
        Some(decision)
    }

    fn decide(&mut self, sample: &SensorSample) -> Decision {
        if self.sarsa.is_some() {
            return self.decide_delayed(sample);
        }
        let mut learned = false;
        if let Some(p) = self.pending.take() {
            if sample.follows_action()
                && sample.is_valid()
                // A restored pending step may be the last number there is.
                && p.seq.checked_add(self.frame_stride) == Some(sample.seq)
            {
                self.update(&p.inputs, p.action, sample.readings[FORWARD]);
                learned = true;
            }
        }
        if !sample.is_valid() {
            return Decision {
                action: ACTION_STOP,
                explored: false,
                learned,
            };
        }
        let inputs = Vector3::from(sample.inputs);
        let (action, explored) = self.choose(&inputs);
        self.pending = Some(Pending {
            inputs,
            action,
            seq: sample.seq,
        });
        Decision {
            action: action as u32,
            explored,
            learned,
        }
    }

    pub fn state(&self, generation: u64, stamp_ns: u64) -> LearnerState {
        let mut weights = [0.0; 15];
        for a in 0..ACTION_COUNT {
            for i in 0..3 {
                weights[a * 3 + i] = self.weights[(a, i)];
            }
        }
        let (pending_inputs, pending_action) = match self.pending {
            Some(p) => ([p.inputs[0], p.inputs[1], p.inputs[2]], p.action as u32),
            None => ([f64::NAN; 3], u32::MAX),
        };
        let seed = self.rng.get_seed();
        let mut rng_seed = [0u32; 8];
        for (word, bytes) in rng_seed.iter_mut().zip(seed.chunks_exact(4)) {
            *word = u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
        }
        let pos = self.rng.get_word_pos();
        let rng_word_pos = [0, 1, 2, 3].map(|i| (pos >> (32 * i)) as u32);
        LearnerState {
            generation,
            stamp_ns,
            rng_seed,
            rng_word_pos,
            last_answered_seq: self.last_answer.map_or(0, |(seq, _)| seq),
            updates: self.updates,
            decisions: self.decisions,
            explorations: self.explorations,
            weights,
            pending_inputs,
            pending_action,
            flags: if self.sarsa.is_some() {
                LEARNER_DELAYED_REWARD
            } else {
                0
            },
            run: self.run,
            reserved: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phototaxis_types::payloads::bridge_to_sensor::FRAME_PLACED;

    fn config(epsilon: f64) -> LearnerConfig {
        LearnerConfig {
            epsilon,
            ..LearnerConfig::default()
        }
    }

    fn sample(seq: u64, inputs: [f64; 3], flags: u32) -> SensorSample {
        SensorSample {
            flags,
            ..SensorSample::healthy(seq, inputs)
        }
    }

    #[test]
    fn initial_weights_are_uniform_in_unit_interval() {
        let l = Learner::new(&config(0.2), 1);
        assert!(l.weights().iter().all(|w| (0.0..1.0).contains(w)));
        assert_ne!(l.weights(), Learner::new(&config(0.2), 2).weights());
        assert_eq!(l.weights(), Learner::new(&config(0.2), 1).weights());
    }

    #[test]
    fn nlms_update_matches_hand_computation() {
        let mut l = Learner::new(
            &LearnerConfig {
                init: WeightInit::Zero,
                ..config(0.0)
            },
            1,
        );
        let mut w = Weights::zeros();
        w.set_row(2, &nalgebra::RowVector3::new(0.1, 0.2, 0.3));
        l.set_weights(w);
        // s = (1, 2, 2): |s|^2 = 9, prediction = 0.1 + 0.4 + 0.6 = 1.1, target 10:
        // error 8.9, step = 0.5 / 9 * 8.9 = 0.494444..., w += step * s.
        l.update(&Vector3::new(1.0, 2.0, 2.0), 2, 10.0);
        let step = 0.5 / 9.0 * 8.9;
        let want = [0.1 + step, 0.2 + 2.0 * step, 0.3 + 2.0 * step];
        for (i, want) in want.iter().enumerate() {
            assert!((l.weights()[(2, i)] - want).abs() < 1e-12, "w[2][{i}]");
        }
        // Other rows untouched.
        assert_eq!(
            l.weights().row(0).iter().copied().collect::<Vec<_>>(),
            vec![0.0; 3]
        );
        // After the update the prediction moved half way (alpha 0.5) to the target.
        let prediction = l.values(&Vector3::new(1.0, 2.0, 2.0))[2];
        assert!((prediction - (1.1 + 0.5 * 8.9)).abs() < 1e-12);
    }

    #[test]
    fn zero_input_does_not_update() {
        let mut l = Learner::new(&config(0.0), 1);
        let before = *l.weights();
        l.update(&Vector3::zeros(), 0, 50.0);
        assert_eq!(*l.weights(), before);
    }

    #[test]
    fn greedy_choice_takes_the_largest_value() {
        let mut l = Learner::new(
            &LearnerConfig {
                init: WeightInit::Zero,
                ..config(0.0)
            },
            1,
        );
        let mut w = Weights::zeros();
        w[(3, 1)] = 1.0;
        l.set_weights(w);
        for _ in 0..20 {
            assert_eq!(l.choose(&Vector3::new(60.0, 60.0, 60.0)), (3, false));
        }
    }

    #[test]
    fn ties_are_broken_at_random() {
        let mut l = Learner::new(
            &LearnerConfig {
                init: WeightInit::Zero,
                ..config(0.0)
            },
            1,
        );
        let mut seen = [0; ACTION_COUNT];
        for _ in 0..500 {
            seen[l.choose(&Vector3::new(60.0, 60.0, 60.0)).0] += 1;
        }
        assert!(seen.iter().all(|n| *n > 50), "{seen:?}");
    }

    #[test]
    fn epsilon_explores_at_its_rate() {
        let mut l = Learner::new(&config(0.2), 9);
        let n = 20_000;
        let explored = (0..n)
            .filter(|_| l.choose(&Vector3::new(60.0, 61.0, 59.0)).1)
            .count();
        let rate = explored as f64 / n as f64;
        assert!((rate - 0.2).abs() < 0.015, "{rate}");
    }

    #[test]
    fn learns_from_the_outcome_of_its_own_action_only() {
        let mut l = Learner::new(&config(0.2), 3);
        let first = l
            .on_sample(&sample(0, [60.0, 60.0, 60.0], FRAME_PLACED))
            .unwrap();
        assert!(!first.learned);
        let pending = l.pending().unwrap();
        let before = *l.weights();
        let second = l.on_sample(&sample(1, [61.0, 65.0, 62.0], 0)).unwrap();
        assert!(second.learned);
        let mut expected = Learner::new(&config(0.2), 3);
        expected.set_weights(before);
        expected.update(&pending.inputs, pending.action, 65.0);
        assert_eq!(l.weights(), expected.weights());
        // A placed frame does not follow the pending action: nothing is learned.
        let w = *l.weights();
        let third = l
            .on_sample(&sample(2, [60.0, 60.0, 60.0], FRAME_PLACED))
            .unwrap();
        assert!(!third.learned);
        assert_eq!(*l.weights(), w);
    }

    #[test]
    fn invalid_sample_gets_a_stop_and_is_not_learned_from() {
        use phototaxis_types::payloads::sensor_to_services::SAMPLE_INVALID_LEFT;
        let mut l = Learner::new(&config(0.2), 3);
        l.on_sample(&sample(0, [60.0, 60.0, 60.0], FRAME_PLACED));
        let w = *l.weights();
        let d = l
            .on_sample(&sample(1, [f64::NAN, 60.0, 60.0], SAMPLE_INVALID_LEFT))
            .unwrap();
        assert_eq!(d.action, ACTION_STOP);
        assert!(!d.learned);
        assert_eq!(*l.weights(), w);
        assert!(l.pending().is_none());
    }

    #[test]
    fn a_repeated_sample_gets_the_same_answer_and_is_not_learned_twice() {
        let mut l = Learner::new(&config(0.2), 5);
        l.on_sample(&sample(0, [60.0, 60.0, 60.0], FRAME_PLACED))
            .unwrap();
        let first = l.on_sample(&sample(1, [61.0, 64.0, 60.0], 0)).unwrap();
        let w = *l.weights();
        let again = l.on_sample(&sample(1, [61.0, 64.0, 60.0], 0)).unwrap();
        assert_eq!(first, again);
        assert_eq!(*l.weights(), w);
        assert!(l
            .on_sample(&sample(0, [60.0, 60.0, 60.0], FRAME_PLACED))
            .is_none());
    }

    #[test]
    fn a_restored_learner_explores_exactly_as_the_one_it_replaces() {
        let inputs = |seq: u64| {
            let x = seq as f64;
            [
                50.0 + (x * 0.7).sin() * 20.0,
                55.0 + (x * 0.3).cos() * 20.0,
                50.0 + x % 7.0,
            ]
        };
        let mut a = Learner::new(&config(0.5), 11);
        for seq in 0..20 {
            a.on_sample(&sample(seq, inputs(seq), 0)).unwrap();
        }
        let mut b = Learner::new(&config(0.5), 12345);
        b.restore(&a.state(1, 0));
        for seq in 20..200 {
            let (da, db) = (
                a.on_sample(&sample(seq, inputs(seq), 0)),
                b.on_sample(&sample(seq, inputs(seq), 0)),
            );
            assert_eq!(da, db, "seq {seq}");
        }
        let bits = |l: &Learner| l.weights().iter().map(|w| w.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.state(1, 0), b.state(1, 0));
    }

    #[test]
    fn restored_learner_continues_exactly() {
        let mut a = Learner::new(&config(0.0), 5);
        a.on_sample(&sample(0, [60.0, 60.0, 60.0], FRAME_PLACED))
            .unwrap();
        let answer = a.on_sample(&sample(1, [61.0, 64.0, 60.0], 0)).unwrap();
        let state = a.state(1, 0);
        let mut b = Learner::new(&config(0.0), 99);
        b.restore(&state);
        assert_eq!(b.weights(), a.weights());
        assert_eq!(b.pending(), a.pending());
        // The sample answered last gets the same action from the restored learner.
        assert_eq!(
            b.on_sample(&sample(1, [61.0, 64.0, 60.0], 0))
                .unwrap()
                .action,
            answer.action
        );
        // And it learns from the pending transition exactly as the original would.
        a.on_sample(&sample(2, [62.0, 66.0, 61.0], 0)).unwrap();
        b.on_sample(&sample(2, [62.0, 66.0, 61.0], 0)).unwrap();
        assert_eq!(b.weights(), a.weights());
    }

    #[test]
    fn softmax_prefers_higher_values_by_their_temperature() {
        let softmax = |tau| LearnerConfig {
            policy: Policy::Softmax,
            tau,
            init: WeightInit::Zero,
            ..config(0.0)
        };
        let mut w = Weights::zeros();
        w[(1, 1)] = 1.0 / 60.0; // action 1 predicts 1 more than the others at forward 60
        let counts = |tau: f64| {
            let mut l = Learner::new(&softmax(tau), 4);
            l.set_weights(w);
            let mut seen = [0u32; ACTION_COUNT];
            for _ in 0..20_000 {
                seen[l.choose(&Vector3::new(0.0, 60.0, 0.0)).0] += 1;
            }
            seen
        };
        // tau = 1: P(1) = e / (e + 4) = 0.405.
        let hot = counts(1.0);
        let p = hot[1] as f64 / 20_000.0;
        assert!((p - 0.405).abs() < 0.02, "{hot:?}");
        // A small tau is nearly greedy.
        assert!(counts(0.05)[1] > 19_900);
    }
}
