//! Fleet learning (`[learner.share]`): the rounds in which the learners of a fleet share
//! their weights, without IPC (the service sends what [`FleetShare`] gives it and hands it
//! what arrives).
//!
//! The scheme, per lane (a run in flight): every `every_steps` actions the learner chose
//! in the run (its decisions, which a resumed learner goes on counting) a round `r` ends. At the sample that ends it, before answering it, the learner publishes
//! its weights for `(run, r)` and holds the sample until every peer of the fleet has
//! published its own `(run, r)`, has said its run is over ([`FLEET_RUN_DONE`]) or has been
//! silent for `wait_ms` (a peer never heard yet: for [`FIRST_CONTACT_SHARE`] of the
//! watchdog's lockstep deadline, since the sets of a fleet start one after the other).
//! Both stay inside that deadline, so a held round never looks like a stalled learner. Then it moves its weights towards the mean of all the round's
//! weights, its own included, summed in robot-index order: `w += weight * (mean - w)`, and
//! answers the sample. Each learner's weights at a round depend only on earlier rounds and
//! its own samples, so a lockstep fleet is deterministic for its seeds. With `wait_ms = 0`
//! (real time) nothing is held: a round merges the newest weights each peer sent in the
//! run. A peer silent for a whole wait is left out (and not waited for) until it is heard
//! again: a robot whose peers vanish learns on alone. A peer out of step (its newest round
//! of the run more than one from this learner's: it joined late, or its round was lost) is
//! not waited for either; its newest weights of the run are merged, as in real time. With
//! `join`, a fresh run starts from the mean of the newest weights each peer has published,
//! when any has.
//!
//! The run ends where the watchdog's judge says so (a goal or a capped episode in the
//! run's last episode): the learner follows the same tests on the samples it answers, so
//! that it can say [`FLEET_RUN_DONE`] at once, and says it for every lane when it ends.
//!
//! Per step it allocates nothing: received rounds go into a list reserved at start, and a
//! round's work (a scan of that list) happens once every `every_steps` samples.

use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{RobotConfig, ShareConfig};
use phototaxis_types::payloads::learner_to_fleet::{FLEET_RELAYED, FLEET_RUN_DONE};
use phototaxis_types::payloads::{FleetWeights, SensorSample};

use crate::{Learner, Weights};

/// Rounds kept before the oldest are dropped (a peer far ahead, or one that never merges).
const MAX_RECEIVED: usize = 4096;

/// A lockstep round waits for a peer it has never heard this share of the watchdog's
/// lockstep deadline (at least `wait_ms`): the sets of a fleet start one after the other.
/// The longest hold the config allows.
pub const FIRST_CONTACT_SHARE: f64 = phototaxis_types::config::MAX_HOLD_SHARE;

/// A sample held until its round is complete.
#[derive(Debug, Clone, Copy)]
struct Held {
    sample: SensorSample,
    since_ns: u64,
}

/// One lane's place in its run's rounds.
#[derive(Debug, Clone, Default)]
struct LaneRounds {
    /// A sample of its run has come.
    started: bool,
    run: u32,
    /// The newest sample answered in the run.
    last_seq: Option<u64>,
    /// The round whose weights were published last (0: none yet).
    opened: u64,
    held: Option<Held>,
    /// Per robot index: the newest round of this run it was heard to publish (0: none).
    peer_rounds: Vec<u64>,
    /// The judge's tests, followed: the episode and its steps so far.
    episode: u32,
    episode_steps: u32,
    done: bool,
}

/// What the service does with a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gate {
    /// Answer it now.
    Go,
    /// It waits for its round (or is a resend of the sample that waits).
    Hold,
}

/// The learner's side of fleet learning, for every lane.
#[derive(Debug)]
pub struct FleetShare {
    config: ShareConfig,
    wait_ns: u64,
    first_contact_ns: u64,
    goal_reading: f64,
    max_steps: u32,
    episodes: u32,
    lanes: Vec<LaneRounds>,
    /// Peers' rounds and run ends not merged yet.
    received: Vec<FleetWeights>,
    /// Per robot index: left out after a whole wait without a word.
    silent: Vec<bool>,
    /// Per robot index: heard at least once.
    heard: Vec<bool>,
    /// Per robot index: found out of step (said once, until it is in step again).
    astray: Vec<bool>,
    /// Per robot index: the newest weights it published (for a run that joins).
    newest: Vec<Option<[f64; 15]>>,
    joined_runs: u64,
    merged_rounds: u64,
}

impl FleetShare {
    /// Sharing as `config` says, or `None` when it is off.
    pub fn from_config(config: &RobotConfig) -> Option<Self> {
        let share = &config.learner.share;
        if !share.enabled() {
            return None;
        }
        let robots = share.robots as usize;
        Some(Self {
            config: share.clone(),
            wait_ns: share.wait_ms(config.run.clock).saturating_mul(1_000_000),
            first_contact_ns: ((config.watchdog.lockstep_stale_ms as f64 * FIRST_CONTACT_SHARE)
                as u64)
                .saturating_mul(1_000_000),
            goal_reading: config.watchdog.goal_reading,
            max_steps: config.run.max_steps_per_episode,
            episodes: config.run.episodes,
            lanes: vec![LaneRounds::default(); config.run.lanes()],
            received: Vec::with_capacity(MAX_RECEIVED),
            silent: vec![false; robots],
            heard: vec![false; robots],
            astray: vec![false; robots],
            newest: vec![None; robots],
            joined_runs: 0,
            merged_rounds: 0,
        })
    }

    pub fn config(&self) -> &ShareConfig {
        &self.config
    }

    /// Rounds merged so far (every lane), and runs started from the fleet's weights.
    pub fn counts(&self) -> (u64, u64) {
        (self.merged_rounds, self.joined_runs)
    }

    /// Whether a round waits for its peers (lockstep) or merges what has come.
    pub fn waits(&self) -> bool {
        self.wait_ns > 0
    }

    /// A message from the fleet's stream. Its own, those of no robot of the fleet and
    /// unusable ones are dropped.
    pub fn receive(&mut self, message: &FleetWeights) {
        let index = message.index as usize;
        if message.index == self.config.index || index >= self.newest.len() {
            return;
        }
        if let Some(why) = message.unusable() {
            tracing::warn!(peer = index, "fleet weights dropped: {why}");
            return;
        }
        self.heard[index] = true;
        if std::mem::replace(&mut self.silent[index], false) {
            tracing::info!(peer = index, "fleet peer heard again: merging it again");
        }
        if message.flags & FLEET_RUN_DONE == 0 {
            self.newest[index] = Some(message.weights);
            for l in self
                .lanes
                .iter_mut()
                .filter(|l| l.started && l.run == message.run)
            {
                l.peer_rounds[index] = l.peer_rounds[index].max(message.round);
            }
        }
        // Two gateways may bring the same message: it is kept once.
        let same = |m: &FleetWeights| {
            m.index == message.index
                && m.run == message.run
                && m.round == message.round
                && (m.flags & FLEET_RUN_DONE) == (message.flags & FLEET_RUN_DONE)
        };
        if self.received.iter().any(same) {
            return;
        }
        // Lockstep: a round older than the lane of its run has merged is of no more use. In
        // real time rounds do not line up (a peer a few steps behind sends its round after
        // this learner merged the same one): every round is kept for the next merge.
        let stale = self.waits()
            && self.lanes.iter().any(|l| {
                l.run == message.run
                    && message.round != 0
                    && (message.round < l.opened || message.round == l.opened && l.held.is_none())
            });
        if stale || self.lanes.iter().all(|l| l.run > message.run) {
            return;
        }
        if self.received.len() >= MAX_RECEIVED {
            self.received.remove(0);
        }
        self.received.push(*message);
    }

    /// Whether the lane of `sample` holds a sample.
    pub fn holds(&self, lane: usize) -> bool {
        self.lanes[lane].held.is_some()
    }

    /// Before `learner` answers `sample` of `lane` (a learner already fresh for the
    /// sample's run): whether to answer now, and the round's weights to publish when the
    /// sample ends a round.
    pub fn gate(
        &mut self,
        lane: usize,
        sample: &SensorSample,
        learner: &mut Learner,
    ) -> (Gate, Option<FleetWeights>) {
        let index = self.config.index;
        let every = u64::from(self.config.every_steps);
        let l = &mut self.lanes[lane];
        if l.held.is_some() {
            // The bridge sends a frame again while it waits; lockstep sends nothing newer.
            return (Gate::Hold, None);
        }
        if l.started && sample.run < l.run {
            return (Gate::Go, None); // left over from an earlier run: not answered
        }
        if !l.started || sample.run > l.run {
            let mut peer_rounds = vec![0; self.newest.len()];
            for m in self.received.iter().filter(|m| m.run == sample.run) {
                let j = m.index as usize;
                peer_rounds[j] = peer_rounds[j].max(m.round);
            }
            *l = LaneRounds {
                run: sample.run,
                started: true,
                peer_rounds,
                ..LaneRounds::default()
            };
            let oldest = self.lanes.iter().map(|l| l.run).min().unwrap_or(0);
            self.received.retain(|m| m.run >= oldest);
            // Only a learner that has decided nothing yet: a successor handed a state, or
            // one resumed or read from a checkpoint, keeps what it learned.
            if self.config.join && learner.decisions() == 0 {
                self.join(learner);
            }
        }
        let l = &mut self.lanes[lane];
        let new = l.last_seq.is_none_or(|seq| sample.seq > seq);
        let decisions = learner.decisions();
        if !new || l.done || decisions == 0 || !decisions.is_multiple_of(every) {
            return (Gate::Go, None);
        }
        let round = decisions / every;
        if round <= l.opened {
            return (Gate::Go, None);
        }
        l.opened = round;
        let message = FleetWeights {
            stamp_ns: monotonic_ns(),
            round,
            weights: flat(learner.weights()),
            run: l.run,
            index,
            flags: 0,
            reserved: 0,
        };
        l.held = Some(Held {
            sample: *sample,
            since_ns: monotonic_ns(),
        });
        match self.complete(lane, learner, monotonic_ns()) {
            Some(_) => (Gate::Go, Some(message)),
            None => (Gate::Hold, Some(message)),
        }
    }

    /// The held sample of `lane` when its round is complete at `now_ns` (merged into
    /// `learner`), to be answered now; `None` while it still waits.
    pub fn complete(
        &mut self,
        lane: usize,
        learner: &mut Learner,
        now_ns: u64,
    ) -> Option<SensorSample> {
        let held = self.lanes[lane].held?;
        let (run, round) = (self.lanes[lane].run, self.lanes[lane].opened);
        if self.waits() {
            let missing = |j: usize, received: &[FleetWeights]| {
                !received.iter().any(|m| {
                    m.index as usize == j
                        && m.run == run
                        && (m.round == round || m.flags & FLEET_RUN_DONE != 0)
                })
            };
            let peers = (0..self.silent.len()).filter(|j| *j != self.config.index as usize);
            let mut waiting = false;
            let first_contact = self.wait_ns.max(self.first_contact_ns);
            for j in peers {
                let missing = missing(j, &self.received);
                let astray = missing && self.out_of_step(lane, j);
                if astray && !std::mem::replace(&mut self.astray[j], true) {
                    tracing::warn!(
                        peer = j,
                        run,
                        round,
                        newest = self.lanes[lane].peer_rounds[j],
                        "fleet peer out of step: merging its newest weights, not waiting for it"
                    );
                }
                if !self.silent[j] && missing && !astray {
                    let wait = if self.heard[j] {
                        self.wait_ns
                    } else {
                        first_contact
                    };
                    if now_ns < held.since_ns.saturating_add(wait) {
                        waiting = true;
                    } else {
                        self.silent[j] = true;
                        tracing::warn!(
                            peer = j,
                            run,
                            round,
                            wait_ms = wait / 1_000_000,
                            "fleet peer silent: learning on without it until it is heard again"
                        );
                    }
                }
            }
            if waiting {
                return None;
            }
        }
        self.merge(lane, learner);
        self.lanes[lane].held = None;
        Some(held.sample)
    }

    /// Whether peer `j` is more than one round from `lane`'s round in its run: it will not
    /// send this round in step (it joined late, or the round was lost on the way).
    fn out_of_step(&self, lane: usize, j: usize) -> bool {
        let l = &self.lanes[lane];
        let newest = l.peer_rounds.get(j).copied().unwrap_or(0);
        newest > l.opened || newest + 1 < l.opened
    }

    /// Lanes whose held sample may be answered now.
    pub fn lanes_holding(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.lanes.len()).filter(|l| self.lanes[*l].held.is_some())
    }

    /// Moves `learner` towards the mean of its round: its own weights and each peer's of
    /// the same run and round (real time: each peer's newest of the run), in index order.
    fn merge(&mut self, lane: usize, learner: &mut Learner) {
        let (run, round) = (self.lanes[lane].run, self.lanes[lane].opened);
        let own = *learner.weights();
        let mut sum = Weights::zeros();
        let mut count = 0u32;
        for j in 0..self.newest.len() {
            if j == self.config.index as usize {
                sum += own;
                count += 1;
                continue;
            }
            // Lockstep: the round itself when it has come (a peer may already have sent the
            // next one); else, from a peer out of step, and in real time, its newest.
            let any_round = !self.waits() || self.out_of_step(lane, j);
            let of_peer = |m: &&FleetWeights| {
                m.index as usize == j && m.run == run && m.flags & FLEET_RUN_DONE == 0
            };
            let exact = self
                .received
                .iter()
                .filter(of_peer)
                .find(|m| m.round == round && self.waits());
            let newest = || {
                self.received
                    .iter()
                    .filter(of_peer)
                    .filter(|_| any_round)
                    .max_by_key(|m| m.round)
            };
            if exact.is_some() {
                self.astray[j] = false;
            }
            if let Some(m) = exact.or_else(newest) {
                sum += unflat(&m.weights);
                count += 1;
            }
        }
        let waits = self.waits();
        self.received.retain(|m| {
            !(m.run == run && m.flags & FLEET_RUN_DONE == 0 && (m.round <= round || !waits))
        });
        if count > 1 {
            let mean = sum / f64::from(count);
            learner.set_weights(own + (mean - own) * self.config.weight);
            self.merged_rounds += 1;
        }
    }

    /// A fresh run starts from the mean of the newest weights of each peer, in index order.
    fn join(&mut self, learner: &mut Learner) {
        let mut sum = Weights::zeros();
        let mut count = 0u32;
        for weights in self.newest.iter().flatten() {
            sum += unflat(weights);
            count += 1;
        }
        if count > 0 {
            learner.set_weights(sum / f64::from(count));
            self.joined_runs += 1;
            tracing::info!(peers = count, "run starts from the fleet's weights");
        }
    }

    /// After `sample` of `lane` is answered: counts it, follows the judge's tests, and
    /// returns the message that says the run is over when it just ended.
    pub fn answered(&mut self, lane: usize, sample: &SensorSample) -> Option<FleetWeights> {
        let l = &mut self.lanes[lane];
        if sample.run != l.run || l.last_seq.is_some_and(|seq| sample.seq <= seq) {
            return None;
        }
        l.last_seq = Some(sample.seq);
        if sample.episode != l.episode {
            (l.episode, l.episode_steps) = (sample.episode, 0);
        }
        if l.done || !sample.follows_action() {
            return None;
        }
        // As the watchdog's EpisodeJudge: a goal ends the episode, a collision is a reset
        // within it, and the cap ends it; the bridge numbers the sample's episode.
        l.episode_steps += 1;
        let ends = sample.reaches_goal(self.goal_reading)
            || (!sample.collided() && l.episode_steps >= self.max_steps);
        if !ends || sample.episode < self.episodes {
            return None;
        }
        l.done = true;
        Some(FleetWeights {
            stamp_ns: monotonic_ns(),
            round: 0,
            weights: flat(&Weights::zeros()),
            run: l.run,
            index: self.config.index,
            flags: FLEET_RUN_DONE,
            reserved: 0,
        })
    }

    /// The messages that say every lane's run is over (the learner ends).
    pub fn farewell(&self) -> Vec<FleetWeights> {
        self.lanes
            .iter()
            .map(|l| FleetWeights {
                stamp_ns: monotonic_ns(),
                round: 0,
                weights: [0.0; 15],
                run: l.run,
                index: self.config.index,
                flags: FLEET_RUN_DONE,
                reserved: 0,
            })
            .collect()
    }
}

/// Whether a gateway may send `message` on to another host (it did not bring it itself).
pub fn goes_to_other_hosts(message: &FleetWeights) -> bool {
    message.flags & FLEET_RELAYED == 0
}

fn flat(w: &Weights) -> [f64; 15] {
    let mut out = [0.0; 15];
    for a in 0..5 {
        for i in 0..3 {
            out[a * 3 + i] = w[(a, i)];
        }
    }
    out
}

fn unflat(w: &[f64; 15]) -> Weights {
    Weights::from_fn(|a, i| w[a * 3 + i])
}

#[cfg(test)]
mod tests;
