//! `[learner]`: the learning algorithm (the paper's NLMS, or the delayed-reward Sarsa(λ) of
//! `[learner.sarsa]`), its step size, action policy, initial weights, how often it
//! publishes, checkpoints and hands over, and where it runs (on the robot, or on another
//! host behind the robot's learner proxy); and `[learners.NAME]`, the learners the robot's
//! owner names for a swap (the only ones a remote `swap-learner` may choose).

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

/// How the learner learns from what its actions did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// The paper's: NLMS towards the forward reading after each action (immediate reward).
    #[default]
    Nlms,
    /// The same Adaline as action values, trained by Sarsa(λ) with replacing traces from a
    /// reward given only when the goal is reached or the robot must be reset
    /// (`[learner.sarsa]`, docs/delayed-reward.md).
    SarsaLambda,
}

impl Algorithm {
    pub fn as_str(self) -> &'static str {
        match self {
            Algorithm::Nlms => "nlms",
            Algorithm::SarsaLambda => "sarsa-lambda",
        }
    }
}

/// `[learner.sarsa]`: the delayed-reward learner's own parameters (used when
/// `learner.algorithm = "sarsa-lambda"`; the paper's `alpha` and `epsilon` are NLMS's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SarsaConfig {
    /// Step size, normalised like NLMS: w += alpha / |s|^2 * delta * e.
    pub alpha: f64,
    /// Probability of a uniformly random action (epsilon-greedy).
    pub epsilon: f64,
    /// Discount per step.
    pub gamma: f64,
    /// Trace decay: how far back along the way a reward is credited.
    pub lambda: f64,
    /// Reward when the goal is reached, in reading units (the value scale of the paper's
    /// weights, so weights carry over between the two learners).
    pub goal_reward: f64,
    /// Reward when the robot hits a wall or leaves the arena and is reset.
    pub reset_reward: f64,
}

impl Default for SarsaConfig {
    fn default() -> Self {
        Self {
            alpha: 0.5,
            epsilon: 0.1,
            gamma: 0.97,
            lambda: 0.3,
            goal_reward: 100.0,
            reset_reward: 0.0,
        }
    }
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
    /// How it learns: `nlms` (the paper's) or `sarsa-lambda` (delayed reward).
    pub algorithm: Algorithm,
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
    /// The delayed-reward learner's parameters.
    pub sarsa: SarsaConfig,
    /// Fleet learning: what it shares with the learners of its fleet (off by default).
    pub share: super::ShareConfig,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::Nlms,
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
            sarsa: SarsaConfig::default(),
            share: super::ShareConfig::default(),
        }
    }
}

/// `learner.algorithm` and `[learner.sarsa]`: each parameter in its range, and the
/// delayed-reward learner only where it is the Rust learner on the robot.
pub(super) fn validate_algorithm(l: &LearnerConfig) -> Result<(), super::FieldError> {
    use super::validation::check;
    let s = &l.sarsa;
    check(
        s.alpha.is_finite() && s.alpha > 0.0 && s.alpha <= 1.0,
        "learner.sarsa.alpha",
        s.alpha,
        "must be above 0 and at most 1",
    )?;
    check(
        (0.0..=1.0).contains(&s.epsilon),
        "learner.sarsa.epsilon",
        s.epsilon,
        "must be between 0 and 1",
    )?;
    check(
        s.gamma > 0.0 && s.gamma <= 1.0,
        "learner.sarsa.gamma",
        s.gamma,
        "must be above 0 and at most 1",
    )?;
    check(
        (0.0..=1.0).contains(&s.lambda),
        "learner.sarsa.lambda",
        s.lambda,
        "must be between 0 and 1",
    )?;
    for (field, value) in [
        ("learner.sarsa.goal_reward", s.goal_reward),
        ("learner.sarsa.reset_reward", s.reset_reward),
    ] {
        check(value.is_finite(), field, value, "must be a finite number")?;
    }
    if l.algorithm == Algorithm::SarsaLambda {
        // A remote or Python learner is another program; it runs the paper's NLMS.
        check(
            l.placement == Placement::Local && l.python.is_none(),
            "learner.algorithm",
            "\"sarsa-lambda\"",
            "the delayed-reward learner is the robot's own learner-service: it needs \
             learner.placement = \"local\" and no learner.python",
        )?;
    }
    Ok(())
}

/// A learner the robot's owner names in `[learners.NAME]`: what a swap to `NAME` runs in the
/// learner's slot. A swap over Zenoh chooses among these by name and can run nothing else.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NamedLearner {
    /// The learner's executable on the robot's host (an absolute path).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exe: Option<std::path::PathBuf>,
    /// Or a learner class in Python, as `learner.python` takes it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub python: Option<String>,
}

/// `learner.python` and `learners.NAME.python`: `MODULE:CLASS` or `FILE.py:CLASS` of a file
/// that exists.
pub(super) fn check_python(field: &str, spec: &str) -> Result<(), super::FieldError> {
    let value = format!("{spec:?}");
    let (module, class) = spec.rsplit_once(':').unwrap_or(("", ""));
    let identifier = |s: &str| {
        s.chars()
            .next()
            .is_some_and(|c| c.is_alphabetic() || c == '_')
            && s.chars().all(|c| c.is_alphanumeric() || c == '_')
    };
    super::validation::check(
        !module.is_empty() && identifier(class),
        field,
        &value,
        "must be MODULE:CLASS or FILE.py:CLASS",
    )?;
    super::validation::check(
        !module.ends_with(".py") || std::path::Path::new(module).is_file(),
        field,
        &value,
        &format!("no such file {module}"),
    )
}

/// Each `[learners.NAME]`: a name of `[A-Za-z0-9_-]`, and one of `exe` (absolute) or
/// `python`.
pub(super) fn validate_named(
    learners: &std::collections::BTreeMap<String, NamedLearner>,
) -> Result<(), super::FieldError> {
    use super::validation::check;
    for (name, learner) in learners {
        let field = format!("learners.{name}");
        check(
            !name.is_empty()
                && name.len() <= 64
                && name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'),
            &field,
            format!("{name:?}"),
            "a learner's name is 1 to 64 of A-Z, a-z, 0-9, - and _",
        )?;
        match (&learner.exe, &learner.python) {
            (Some(exe), None) => check(
                exe.is_absolute(),
                &format!("{field}.exe"),
                exe.display(),
                "must be an absolute path",
            )?,
            (None, Some(spec)) => check_python(&format!("{field}.python"), spec)?,
            _ => check(
                false,
                &field,
                "{ .. }",
                "needs exactly one of exe and python",
            )?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::config::RobotConfig;
    use std::path::Path;

    fn refusal(text: &str) -> String {
        RobotConfig::parse(text, Path::new("robot.toml"))
            .expect_err("refused")
            .to_string()
    }

    #[test]
    fn named_learners_are_checked_by_name() {
        let ok = RobotConfig::parse(
            "[learners.own]\nexe = \"/opt/learner\"\n[learners.py]\npython = \"m:C\"\n",
            Path::new("robot.toml"),
        )
        .expect("valid");
        assert_eq!(ok.learners.len(), 2);
        let back = RobotConfig::parse(&ok.to_toml(), Path::new("back")).expect("round trip");
        assert_eq!(back.learners, ok.learners);
        let bad = refusal("[learners.own]\nexe = \"learner\"\n");
        assert!(
            bad.contains("learners.own.exe") && bad.contains("absolute"),
            "{bad}"
        );
        let bad = refusal("[learners.both]\nexe = \"/a\"\npython = \"m:C\"\n");
        assert!(
            bad.contains("learners.both") && bad.contains("exactly one"),
            "{bad}"
        );
        let bad = refusal("[learners.none]\n");
        assert!(bad.contains("exactly one"), "{bad}");
        let bad = refusal("[learners.\"a b\"]\nexe = \"/a\"\n");
        assert!(bad.contains("learner's name"), "{bad}");
        let bad = refusal("[learners.py]\npython = \"/nonexistent/x.py:C\"\n");
        assert!(
            bad.contains("learners.py.python") && bad.contains("no such file"),
            "{bad}"
        );
    }

    #[test]
    fn the_delayed_reward_learner_is_checked_field_by_field() {
        let ok = RobotConfig::parse(
            "[learner]\nalgorithm = \"sarsa-lambda\"\n[learner.sarsa]\ngamma = 0.9\n",
            Path::new("robot.toml"),
        )
        .expect("valid");
        assert_eq!(ok.learner.algorithm, super::Algorithm::SarsaLambda);
        assert_eq!(ok.learner.sarsa.gamma, 0.9);
        let back = RobotConfig::parse(&ok.to_toml(), Path::new("back")).expect("round trip");
        assert_eq!(back.learner, ok.learner);
        for (text, field, value) in [
            ("gamma = 1.5", "learner.sarsa.gamma", "1.5"),
            ("gamma = 0.0", "learner.sarsa.gamma", "0"),
            ("lambda = -0.1", "learner.sarsa.lambda", "-0.1"),
            ("alpha = 0.0", "learner.sarsa.alpha", "0"),
            ("epsilon = 2.0", "learner.sarsa.epsilon", "2"),
            ("goal_reward = nan", "learner.sarsa.goal_reward", "NaN"),
        ] {
            let bad = refusal(&format!("[learner.sarsa]\n{text}\n"));
            assert!(
                bad.contains(&format!("`{field}` = {value}:")),
                "{text}: {bad}"
            );
        }
        let bad = refusal("[learner]\nalgorithm = \"sarsa-lambda\"\npython = \"m:C\"\n");
        assert!(
            bad.contains("learner.algorithm") && bad.contains("placement"),
            "{bad}"
        );
        let bad = refusal("[learner]\nalgorithm = \"q\"\n");
        assert!(bad.contains("algorithm"), "{bad}");
    }
}
