//! `[learner.share]`: fleet learning, opt-in. The learners of one fleet share what they
//! learn in rounds: every `every_steps` answered samples of a run, each publishes its
//! weights on the fleet's stream and moves its own towards the mean of the fleet's
//! (`w += weight * (mean - w)`, the mean over itself and every peer of the same run and
//! round, summed in robot-index order). In lockstep a round waits up to `wait_ms` for each
//! peer, so a run is deterministic for its seeds; a peer that stays silent that long is
//! left out until it is heard again, and the robot goes on learning alone. See
//! docs/fleet-learning.md.

use serde::{Deserialize, Serialize};

use super::validation::check;
use super::{Clock, FieldError};

/// The most robots a fleet's rounds wait for.
pub const MAX_FLEET_ROBOTS: u32 = 64;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShareConfig {
    /// The fleet this learner shares with (`[A-Za-z0-9-]`); empty: it learns alone.
    pub fleet: String,
    /// This robot's place in the fleet, 0 to `robots - 1`: the order of every merge.
    pub index: u32,
    /// How many robots the fleet has: the peers a lockstep round waits for.
    pub robots: u32,
    /// A round every this many samples answered in a run.
    pub every_steps: u32,
    /// How far a round moves the weights towards the fleet's mean (0 excluded, 1: onto it).
    pub weight: f64,
    /// How long a round waits for a peer before going on without it (default: 2000 ms in
    /// lockstep; in real time it must be 0: a round never holds the loop, it merges what
    /// has come).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wait_ms: Option<u64>,
    /// A fresh learner starts from the fleet's weights (the mean of what each peer last
    /// published) when any peer has published.
    pub join: bool,
    /// The iceoryx2 prefix of the fleet's stream on this host (default `pxf_<fleet>_`).
    /// Robots of a fleet on one host share it; hosts are joined by their gateways.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prefix: Option<String>,
    /// The fleet's robots by name in index order (`members[i]` is the robot of `index = i`;
    /// this robot's own name at its `index`). A gateway takes a round from another host
    /// only when the robot whose key carried it is the member of the index it claims; with
    /// no members it takes none (nothing would tell one robot from another).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub members: Vec<String>,
}

impl Default for ShareConfig {
    fn default() -> Self {
        Self {
            fleet: String::new(),
            index: 0,
            robots: 1,
            every_steps: 10,
            weight: 1.0,
            wait_ms: None,
            join: false,
            prefix: None,
            members: Vec::new(),
        }
    }
}

/// The longest a lockstep round may hold a sample, as a share of the watchdog's lockstep
/// deadline (`watchdog.lockstep_stale_ms`): the rest is the margin for the sample's way to
/// the learner and the answer's to the actuator, whose deadlines count from before the
/// hold began.
pub const MAX_HOLD_SHARE: f64 = 0.8;

/// A lockstep round's default wait for a peer.
pub const DEFAULT_SHARE_WAIT_MS: u64 = 2000;

impl ShareConfig {
    /// Whether the learner shares at all.
    pub fn enabled(&self) -> bool {
        !self.fleet.is_empty()
    }

    /// How long a round waits for a peer under `clock`.
    pub fn wait_ms(&self, clock: Clock) -> u64 {
        self.wait_ms.unwrap_or(match clock {
            Clock::Lockstep => DEFAULT_SHARE_WAIT_MS,
            Clock::Realtime => 0,
        })
    }

    /// The iceoryx2 prefix of the fleet's stream on this host.
    pub fn fleet_prefix(&self) -> String {
        self.prefix
            .clone()
            .unwrap_or_else(|| format!("pxf_{}_", self.fleet))
    }

    /// Why `members` cannot bind rounds to robots for `robot`: it does not name `robot` at
    /// its `index`. Checked where the robot's name is final (`run --robot` and a fleet
    /// file name it after the file is read), by the gateway that binds the rounds.
    pub fn members_refusal(&self, robot: &str) -> Option<String> {
        let at = self.members.get(self.index as usize)?;
        (at != robot).then(|| {
            format!(
                "learner.share.members[{}] is {at:?}, not this robot {robot:?}",
                self.index
            )
        })
    }

    /// Each field in its range, checked only when sharing is on.
    /// `own_learner`: the slot holds the robot's own learner-service (the one that shares);
    /// `stale_ms`: the watchdog's lockstep deadline, which a held round must stay inside.
    pub(super) fn validate(
        &self,
        clock: Clock,
        own_learner: bool,
        stale_ms: u64,
    ) -> Result<(), FieldError> {
        if !self.enabled() {
            return Ok(());
        }
        let fleet = format!("{:?}", self.fleet);
        if let Err(why) = crate::names::validate_robot_name(&self.fleet) {
            check(
                false,
                "learner.share.fleet",
                &fleet,
                &why.replace("robot name", "name"),
            )?;
        }
        check(
            own_learner,
            "learner.share.fleet",
            &fleet,
            "fleet learning is the robot's own learner-service: it needs learner.placement = \
             \"local\" and no learner.python",
        )?;
        check(
            (1..=MAX_FLEET_ROBOTS).contains(&self.robots),
            "learner.share.robots",
            self.robots,
            &format!("must be 1 to {MAX_FLEET_ROBOTS}"),
        )?;
        check(
            self.index < self.robots,
            "learner.share.index",
            self.index,
            &format!("must be below learner.share.robots ({})", self.robots),
        )?;
        check(
            self.every_steps >= 1,
            "learner.share.every_steps",
            self.every_steps,
            "must be at least 1",
        )?;
        check(
            self.weight.is_finite() && self.weight > 0.0 && self.weight <= 1.0,
            "learner.share.weight",
            self.weight,
            "must be above 0 and at most 1",
        )?;
        if let Some(wait) = self.wait_ms {
            check(
                wait <= super::MAX_WAIT_S * 1000,
                "learner.share.wait_ms",
                wait,
                &format!("must be at most {} (a day)", super::MAX_WAIT_S * 1000),
            )?;
            check(
                wait == 0 || clock == Clock::Lockstep,
                "learner.share.wait_ms",
                wait,
                "must be 0 under run.clock = \"realtime\": a round never holds a real-time loop",
            )?;
            let most = (stale_ms as f64 * MAX_HOLD_SHARE) as u64;
            check(
                clock != Clock::Lockstep || wait <= most,
                "learner.share.wait_ms",
                wait,
                &format!(
                    "must be at most {most}, {:.0} % of watchdog.lockstep_stale_ms ({stale_ms}): \
                     a held round must not look like a stalled learner",
                    MAX_HOLD_SHARE * 100.0
                ),
            )?;
        }
        if !self.members.is_empty() {
            let members = format!("{:?}", self.members);
            check(
                self.members.len() == self.robots as usize,
                "learner.share.members",
                &members,
                &format!("must name learner.share.robots ({}) robots", self.robots),
            )?;
            for (i, member) in self.members.iter().enumerate() {
                if let Err(why) = crate::names::validate_robot_name(member) {
                    check(false, "learner.share.members", &members, &why)?;
                }
                check(
                    !self.members[..i].contains(member),
                    "learner.share.members",
                    &members,
                    &format!("names {member:?} twice: a robot has one index"),
                )?;
            }
        }
        if let Some(prefix) = &self.prefix {
            check(
                !prefix.is_empty()
                    && prefix.len() <= 64
                    && prefix
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-'),
                "learner.share.prefix",
                format!("{prefix:?}"),
                "must be 1 to 64 of A-Z, a-z, 0-9, _ and -",
            )?;
        }
        Ok(())
    }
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
    fn sharing_is_off_by_default_and_round_trips() {
        let config = RobotConfig::default();
        assert!(!config.learner.share.enabled());
        let ok = RobotConfig::parse(
            "[learner.share]\nfleet = \"lab\"\nindex = 2\nrobots = 4\nevery_steps = 5\n",
            Path::new("robot.toml"),
        )
        .expect("valid");
        assert!(ok.learner.share.enabled());
        assert_eq!(ok.learner.share.fleet_prefix(), "pxf_lab_");
        let back = RobotConfig::parse(&ok.to_toml(), Path::new("back")).expect("round trip");
        assert_eq!(back.learner.share, ok.learner.share);
    }

    #[test]
    fn each_field_is_refused_by_name_and_value() {
        for (text, field, value) in [
            ("fleet = \"a b\"", "learner.share.fleet", "\"a b\""),
            ("fleet = \"lab\"\nrobots = 0", "learner.share.robots", "0"),
            (
                "fleet = \"lab\"\nrobots = 2\nindex = 2",
                "learner.share.index",
                "2",
            ),
            (
                "fleet = \"lab\"\nevery_steps = 0",
                "learner.share.every_steps",
                "0",
            ),
            ("fleet = \"lab\"\nweight = 0.0", "learner.share.weight", "0"),
            (
                "fleet = \"lab\"\nweight = 1.5",
                "learner.share.weight",
                "1.5",
            ),
            (
                "fleet = \"lab\"\nprefix = \"a/b\"",
                "learner.share.prefix",
                "\"a/b\"",
            ),
        ] {
            let bad = refusal(&format!("[learner.share]\n{text}\n"));
            assert!(
                bad.contains(&format!("`{field}` = {value}:")),
                "{text}: {bad}"
            );
        }
        let bad = refusal(
            "[run]\nclock = \"realtime\"\n[learner.share]\nfleet = \"lab\"\nwait_ms = 100\n",
        );
        assert!(
            bad.contains("`learner.share.wait_ms` = 100:") && bad.contains("realtime"),
            "{bad}"
        );
        let bad = refusal("[learner.share]\nfleet = \"lab\"\nwait_ms = 4001\n");
        assert!(
            bad.contains("`learner.share.wait_ms` = 4001:")
                && bad.contains("at most 4000")
                && bad.contains("lockstep_stale_ms"),
            "{bad}"
        );
        for (members, why) in [
            ("[\"robot\"]", "must name learner.share.robots (2) robots"),
            ("[\"robot\", \"robot\"]", "names \"robot\" twice"),
            ("[\"robot\", \"a b\"]", ""),
        ] {
            let bad = refusal(&format!(
                "[learner.share]\nfleet = \"lab\"\nrobots = 2\n\
                 members = {members}\n"
            ));
            assert!(
                bad.contains("`learner.share.members` = ") && bad.contains(why),
                "{members}: {bad}"
            );
        }
        let bad = refusal("[learner.share]\nfleet = \"lab\"\nevery = 3\n");
        assert!(bad.contains("every"), "{bad}");
    }

    #[test]
    fn members_bind_this_robot_to_its_index() {
        let config = RobotConfig::parse(
            "[learner.share]\nfleet = \"lab\"\nindex = 1\nrobots = 2\nmembers = [\"a\", \"b\"]\n",
            Path::new("robot.toml"),
        )
        .expect("valid");
        let share = &config.learner.share;
        assert_eq!(share.members_refusal("b"), None);
        let why = share.members_refusal("a").expect("a is index 0");
        assert!(why.contains("learner.share.members[1] is \"b\""), "{why}");
        assert_eq!(
            RobotConfig::default().learner.share.members_refusal("a"),
            None
        );
    }
}
