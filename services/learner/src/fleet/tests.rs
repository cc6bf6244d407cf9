//! The rounds of [`super::FleetShare`] without IPC: holding, merging, silent and
//! out-of-step peers, the run's end and joining.

use super::*;
use phototaxis_types::config::Clock;
use phototaxis_types::payloads::learner_to_fleet::MAX_FLEET_WEIGHT;

fn config(index: u32, robots: u32, clock: Clock) -> RobotConfig {
    let mut c = RobotConfig::default();
    c.run.clock = clock;
    c.learner.share = ShareConfig {
        fleet: "lab".into(),
        index,
        robots,
        every_steps: 2,
        ..ShareConfig::default()
    };
    c
}

fn sample(seq: u64) -> SensorSample {
    SensorSample::healthy(seq, [60.0, 60.0, 60.0])
}

fn peer(index: u32, round: u64, w: f64) -> FleetWeights {
    FleetWeights {
        stamp_ns: 0,
        round,
        weights: [w; 15],
        run: 0,
        index,
        flags: 0,
        reserved: 0,
    }
}

/// Gates `sample`; when it may go, the learner answers it and the share counts it.
fn step(share: &mut FleetShare, learner: &mut Learner, seq: u64) -> (Gate, Option<FleetWeights>) {
    let s = sample(seq);
    let out = share.gate(0, &s, learner);
    if out.0 == Gate::Go {
        learner.on_sample(&s).expect("answered");
        share.answered(0, &s);
    }
    out
}

#[test]
fn a_round_holds_until_every_peer_has_sent_it_then_moves_to_the_mean() {
    let c = config(1, 3, Clock::Lockstep);
    let mut share = FleetShare::from_config(&c).expect("on");
    let mut learner = Learner::new(&c.learner, 1);
    for seq in 0..2 {
        assert_eq!(step(&mut share, &mut learner, seq), (Gate::Go, None));
    }
    learner.set_weights(Weights::from_element(3.0));
    let (gate, sent) = step(&mut share, &mut learner, 2);
    assert_eq!(gate, Gate::Hold);
    let sent = sent.expect("its round's weights");
    assert_eq!((sent.round, sent.index, sent.weights[0]), (1, 1, 3.0));
    // A resend of the held sample is held, and publishes nothing again.
    assert_eq!(step(&mut share, &mut learner, 2), (Gate::Hold, None));
    share.receive(&peer(0, 1, 0.0));
    assert!(
        share.complete(0, &mut learner, 0).is_none(),
        "robot 2 missing"
    );
    share.receive(&peer(2, 1, 6.0));
    assert_eq!(share.complete(0, &mut learner, 0).map(|s| s.seq), Some(2));
    assert_eq!(
        *learner.weights(),
        Weights::from_element(3.0),
        "mean of 0, 3, 6"
    );
    assert_eq!(share.counts().0, 1);
    // The released sample is answered as any other, and opens no round again.
    assert_eq!(step(&mut share, &mut learner, 2), (Gate::Go, None));
}

#[test]
fn a_silent_peer_is_left_out_after_the_wait_and_a_finished_one_at_once() {
    let c = config(0, 3, Clock::Lockstep);
    let mut share = FleetShare::from_config(&c).expect("on");
    let mut learner = Learner::new(&c.learner, 1);
    for seq in 0..2 {
        step(&mut share, &mut learner, seq);
    }
    share.receive(&FleetWeights {
        flags: FLEET_RUN_DONE,
        ..peer(1, 0, 0.0)
    });
    // Heard once (in another run): its wait is wait_ms.
    share.receive(&FleetWeights {
        run: 1,
        ..peer(2, 1, 0.0)
    });
    learner.set_weights(Weights::from_element(2.0));
    assert_eq!(step(&mut share, &mut learner, 2).0, Gate::Hold);
    let soon = monotonic_ns() + 1_000_000_000;
    assert!(
        share.complete(0, &mut learner, soon).is_none(),
        "within 2 s"
    );
    let late = monotonic_ns() + 3_000_000_000;
    assert_eq!(
        share.complete(0, &mut learner, late).map(|s| s.seq),
        Some(2)
    );
    assert_eq!(*learner.weights(), Weights::from_element(2.0), "alone");
    // Robot 2 is not waited for again until it is heard.
    step(&mut share, &mut learner, 2);
    step(&mut share, &mut learner, 3);
    assert_eq!(step(&mut share, &mut learner, 4).0, Gate::Go);
}

#[test]
fn a_peer_out_of_step_is_not_waited_for_and_its_newest_weights_are_merged() {
    let c = config(0, 2, Clock::Lockstep);
    let mut share = FleetShare::from_config(&c).expect("on");
    let mut learner = Learner::new(&c.learner, 1);
    for seq in 0..2 {
        step(&mut share, &mut learner, seq);
    }
    // A peer far ahead in the run (it joined earlier): round 1 will never come from it.
    share.receive(&peer(1, 40, 4.0));
    share.receive(&peer(1, 41, 6.0));
    learner.set_weights(Weights::from_element(2.0));
    let (gate, sent) = step(&mut share, &mut learner, 2);
    assert!(sent.is_some());
    assert_eq!(gate, Gate::Go, "not held for a peer out of step");
    // Onto the mean of 2 and 6; the answer's update then moved one action's row.
    let at_mean = learner.weights().iter().filter(|w| **w == 4.0).count();
    assert!(at_mean >= 12, "{}", learner.weights());
}

#[test]
fn a_peer_never_heard_is_waited_for_longer() {
    let c = config(0, 2, Clock::Lockstep);
    let mut share = FleetShare::from_config(&c).expect("on");
    let mut learner = Learner::new(&c.learner, 1);
    for seq in 0..2 {
        step(&mut share, &mut learner, seq);
    }
    assert_eq!(step(&mut share, &mut learner, 2).0, Gate::Hold);
    let later = monotonic_ns() + 3_000_000_000;
    assert!(
        share.complete(0, &mut learner, later).is_none(),
        "3 s: still waits"
    );
    let much_later = monotonic_ns() + 5_000_000_000;
    assert!(share.complete(0, &mut learner, much_later).is_some());
}

#[test]
fn the_run_ends_where_the_judge_ends_it() {
    let mut c = config(0, 2, Clock::Lockstep);
    c.run.episodes = 2;
    let mut share = FleetShare::from_config(&c).expect("on");
    let goal = SensorSample::healthy(1, [60.0, 85.0, 60.0]);
    assert!(share.answered(0, &goal).is_none(), "episode 1 ends");
    let second = SensorSample {
        episode: 2,
        ..sample(2)
    };
    assert!(share.answered(0, &second).is_none());
    let done = share
        .answered(
            0,
            &SensorSample {
                seq: 3,
                episode: 2,
                ..goal
            },
        )
        .expect("run over");
    assert_eq!(done.flags, FLEET_RUN_DONE);
}

#[test]
fn a_joining_run_starts_from_the_mean_of_the_peers_newest_weights() {
    let mut c = config(2, 3, Clock::Realtime);
    c.learner.share.join = true;
    let mut share = FleetShare::from_config(&c).expect("on");
    share.receive(&peer(0, 4, 1.0));
    share.receive(&peer(1, 9, 3.0));
    let mut learner = Learner::new(&c.learner, 1);
    assert_eq!(share.gate(0, &sample(0), &mut learner).0, Gate::Go);
    assert_eq!(*learner.weights(), Weights::from_element(2.0));
    assert_eq!(share.counts().1, 1);
    learner.on_sample(&sample(0)).expect("answered");
    share.answered(0, &sample(0));
    step(&mut share, &mut learner, 1);
    // Real time never holds: the round merges the newest of each peer.
    learner.set_weights(Weights::from_element(5.0));
    let (gate, sent) = step(&mut share, &mut learner, 2);
    assert_eq!(gate, Gate::Go);
    assert!(sent.is_some());
    let w = learner.weights()[(0, 0)];
    assert!(
        (w - 3.0).abs() < 1.0,
        "mean of 1, 3, 5 moved by one update: {w}"
    );
}

#[test]
fn a_learner_that_has_learned_keeps_its_weights_when_it_joins() {
    let mut c = config(2, 3, Clock::Realtime);
    c.learner.share.join = true;
    let mut share = FleetShare::from_config(&c).expect("on");
    share.receive(&peer(0, 4, 1.0));
    // A successor handed a state (or one resumed, or read from a checkpoint) has decided.
    let mut learner = Learner::new(&c.learner, 1);
    learner.on_sample(&sample(0)).expect("answered");
    learner.set_weights(Weights::from_element(7.0));
    assert_eq!(share.gate(0, &sample(1), &mut learner).0, Gate::Go);
    assert_eq!(*learner.weights(), Weights::from_element(7.0));
    assert_eq!(share.counts().1, 0, "no run joined");
}

#[test]
fn rounds_of_weights_too_large_to_average_are_dropped() {
    let mut c = config(2, 3, Clock::Realtime);
    c.learner.share.join = true;
    let mut share = FleetShare::from_config(&c).expect("on");
    // Two of these would sum to infinity.
    share.receive(&peer(0, 4, 1e308));
    share.receive(&peer(1, 4, 1e308));
    assert!(peer(0, 4, 1e308).unusable().is_some());
    assert!(peer(0, 4, MAX_FLEET_WEIGHT).unusable().is_none());
    let mut learner = Learner::new(&c.learner, 1);
    let before = *learner.weights();
    share.gate(0, &sample(0), &mut learner);
    assert_eq!(*learner.weights(), before, "nothing to join");
    assert!(learner.weights().iter().all(|w| w.is_finite()));
}

#[test]
fn in_real_time_a_peer_behind_is_merged_at_the_next_round() {
    // The same steps with and without the peer's round: it moves the weights towards 4.
    let weight_after = |hear_the_peer: bool| {
        let c = config(0, 2, Clock::Realtime);
        let mut share = FleetShare::from_config(&c).expect("on");
        let mut learner = Learner::new(&c.learner, 1);
        for seq in 0..3 {
            assert_eq!(step(&mut share, &mut learner, seq).0, Gate::Go);
        }
        // This learner opened round 1 before the peer sent its round 1.
        if hear_the_peer {
            share.receive(&peer(1, 1, 4.0));
        }
        step(&mut share, &mut learner, 3);
        learner.set_weights(Weights::from_element(2.0));
        let (gate, sent) = step(&mut share, &mut learner, 4);
        assert_eq!((gate, sent.map(|m| m.round)), (Gate::Go, Some(2)));
        learner.weights()[(0, 0)]
    };
    let (alone, merged) = (weight_after(false), weight_after(true));
    assert!(
        merged > alone + 0.25,
        "the peer's round 1 (4.0) was not merged: {merged} against {alone} alone"
    );
}
