//! `[learner]`: the NLMS learner's step size, action policy, initial weights, how often it
//! publishes, checkpoints and hands over, and where it runs (on the robot, or on another
//! host behind the robot's learner proxy).

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum WeightInit {
    /// U[0, 1) per weight, like the paper.
    Uniform,
    Zero,
    /// Every weight 2/3: at the start pose every action predicts about 120, more than any
    /// reading can be, so each action is tried before the learner settles (optimism in the
    /// face of uncertainty).
    Optimistic,
}

/// How the learner picks its action from the predicted values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    /// The paper's: a uniformly random action with probability `epsilon`, else the best.
    EpsilonGreedy,
    /// Boltzmann: P(a) proportional to exp(value_a / tau).
    Softmax,
}

/// Where the learner runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Placement {
    /// `learner-service` on the robot.
    #[default]
    Local,
    /// On another host (`phototaxis learner serve`), reached over Zenoh through the robot's
    /// gateway; `learner-proxy` holds the learner's slot on the robot.
    Remote,
}

impl Placement {
    pub fn as_str(self) -> &'static str {
        match self {
            Placement::Local => "local",
            Placement::Remote => "remote",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// NLMS step size: w += alpha / |s|^2 * (t - w.s) * s.
    pub alpha: f64,
    pub policy: Policy,
    /// Probability of a uniformly random action (epsilon-greedy).
    pub epsilon: f64,
    /// Temperature in reading units (softmax).
    pub tau: f64,
    pub init: WeightInit,
    /// Generation of the learner the launcher starts; a hand-over increments it.
    pub generation: u64,
    /// Publish the learner state every this many steps (and at every episode end).
    pub state_every_steps: u64,
    /// Write the checkpoint every this many steps (and on exit).
    pub checkpoint_every_steps: u64,
    /// A successor waits this long for the running learner's hand-over, then starts from
    /// the last checkpoint.
    pub handover_timeout_ms: u64,
    /// Where the learner runs; `remote` needs the robot's `[zenoh]` section.
    pub placement: Placement,
    /// A remote learner that leaves a sample unanswered this long is given up: the proxy
    /// goes on as a local learner from the newest state the remote sent (0: never; the
    /// robot stays stopped while the remote is silent, and the launcher restarts the proxy
    /// as hung after its hang timeout).
    pub remote_fallback_ms: u64,
    /// A learner class in Python holds the slot: `MODULE:CLASS` (a module Python can
    /// import) or `FILE.py:CLASS`. The launcher runs it with `phototaxis-python-learner`
    /// from the PATH (`python3 -m pip install ./python`); see docs/learners.md.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub python: Option<String>,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            alpha: 0.5,
            policy: Policy::EpsilonGreedy,
            epsilon: 0.2,
            tau: 1.0,
            init: WeightInit::Uniform,
            generation: 1,
            state_every_steps: 1,
            checkpoint_every_steps: 500,
            handover_timeout_ms: 1000,
            placement: Placement::Local,
            remote_fallback_ms: 500,
            python: None,
        }
    }
}
