//! The learner-service's side of fleet learning: its ports on the fleet's stream, and
//! where [`LearnerService`] hands samples and the fleet's rounds to [`FleetShare`].

use phototaxis_runtime::ipc::{Inbox, Outbox, RobotIpc};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::RobotConfig;
use phototaxis_types::payloads::{FleetWeights, SensorSample};
use phototaxis_types::Role;

use super::{LearnerPorts, LearnerService};
use crate::fleet::{FleetShare, Gate};

/// A learner's way to its fleet: the fleet's stream under the fleet's prefix, and the
/// rounds ([`FleetShare`]).
#[derive(Debug)]
pub(super) struct FleetLink {
    share: FleetShare,
    inbox: Inbox<FleetWeights>,
    outbox: Outbox<FleetWeights>,
    /// Last: its node goes after its ports.
    _node: RobotIpc,
    prefix: String,
}

impl FleetLink {
    pub(super) fn open(config: &RobotConfig) -> Option<Self> {
        let share = FleetShare::from_config(config)?;
        let fleet = share.config().fleet.clone();
        let prefix = share.config().fleet_prefix();
        // A fleet stream another user made first would let that user's weights into the
        // merge: refused, as a robot's own prefix is.
        let opened = phototaxis_runtime::ipc::check_owners(&fleet, &prefix)
            .and_then(|()| RobotIpc::open_helper(&fleet, &prefix, Role::Learner, &config.robot))
            .and_then(|ipc| Ok((ipc.inbox()?, ipc.outbox()?, ipc)));
        match opened {
            Ok((inbox, outbox, ipc)) => {
                tracing::info!(
                    fleet,
                    index = share.config().index,
                    robots = share.config().robots,
                    "fleet learning on"
                );
                Some(Self {
                    share,
                    inbox,
                    outbox,
                    _node: ipc,
                    prefix,
                })
            }
            Err(e) => {
                // Sharing is not on the loop's path: the robot learns alone.
                tracing::error!("cannot open fleet {fleet:?}: {e}; learning alone");
                None
            }
        }
    }

    fn publish(&self, message: FleetWeights) {
        if let Err(e) = self.outbox.send(message) {
            tracing::warn!("cannot publish to the fleet: {e}");
        }
    }
}

impl LearnerService {
    /// After `sample` is answered: the run's end, said to the fleet when it just came.
    pub(super) fn fleet_answered(&mut self, sample: &SensorSample) {
        if let Some(link) = &mut self.fleet {
            let lane = self.config.run.lane_of(sample.run);
            if let Some(done) = link.share.answered(lane, sample) {
                link.publish(done);
            }
        }
    }

    /// Whether a held round may wait for peers (then the loop ticks to look for them).
    pub(super) fn fleet_waits(&self) -> bool {
        self.fleet.as_ref().is_some_and(|f| f.share.waits())
    }

    /// Fleet learning before `sample` is answered: a fresh learner for a new run (so a
    /// run that joins the fleet starts from its weights), and the round the sample ends.
    pub(super) fn fleet_gate(&mut self, sample: &SensorSample) -> Gate {
        let lane = self.config.run.lane_of(sample.run);
        if sample.run > self.learners[lane].run() {
            self.learners[lane] = self.fresh(sample.run);
            self.answered[lane] = 0;
        }
        let Some(link) = &mut self.fleet else {
            return Gate::Go;
        };
        let (gate, message) = link.share.gate(lane, sample, &mut self.learners[lane]);
        if let Some(message) = message {
            link.publish(message);
        }
        gate
    }

    /// Takes what the fleet sent, and answers the held samples whose rounds are complete.
    pub(super) fn fleet_rounds(&mut self, ports: &LearnerPorts) -> Result<(), String> {
        let Some(link) = &mut self.fleet else {
            return Ok(());
        };
        let share = &mut link.share;
        link.inbox
            .drain(|m| share.receive(m))
            .map_err(|e| e.to_string())?;
        let now = monotonic_ns();
        let lanes: Vec<usize> = share.lanes_holding().collect();
        if !lanes.is_empty() {
            // A peer that subscribed since the last round gets the rounds it missed now,
            // not at the next one: it may be the one this learner waits for.
            link.outbox.connect_new_receivers();
        }
        for lane in lanes {
            let Some(link) = &mut self.fleet else { break };
            if let Some(sample) = link.share.complete(lane, &mut self.learners[lane], now) {
                self.send(ports, &sample)?;
            }
        }
        Ok(())
    }

    /// Leaves the fleet's stream (the last of the host's learners to go removes its files),
    /// with `farewell` first saying to the fleet that every run of this learner is over.
    pub(super) fn leave_fleet(&mut self, farewell: bool) {
        let Some(link) = self.fleet.take() else {
            return;
        };
        if farewell {
            for message in link.share.farewell() {
                link.publish(message);
            }
        }
        let (merged, joined) = link.share.counts();
        tracing::info!(merged, joined, "left the fleet");
        let prefix = link.prefix.clone();
        drop(link);
        phototaxis_runtime::ipc::clean_up_after_dead(&prefix);
    }
}
