//! The performance targets and their verdicts, each judged by ratios and limits from this
//! run only: the set's loop against the rings measured beside it, the throughput of runs
//! in flight, the library path, the blocking sets' rates and CPU, the idle robot, the
//! real-time period, the learner and the services' memory.

use phototaxis_types::config::{WaitMode, Wake};
use phototaxis_types::Role;

use crate::measured::{Measured, Waiting};
use crate::rings::{Shape, Transport};
use crate::sets::PACED_PERIOD_MS;
use crate::{Results, IN_FLIGHT, RING_NODES, SET_PROCESSES};

/// One line per target, `[met] ...` or `[missed] ...`, with the figures it was judged by.
pub(crate) fn judge(results: &Results) -> Vec<String> {
    let Results {
        rings,
        sets,
        realtime,
        paced,
        idle,
        inprocess,
    } = results;
    let (library_rate, learner_p50) = (inprocess.library_rate, inprocess.learner_p50);
    let ring_p50 = |waiting: Waiting, shape: Shape| {
        rings
            .iter()
            .find(|(t, w, s, _)| *t == Transport::Iceoryx2 && *w == waiting && *s == shape)
            .and_then(|(_, _, _, m)| m.p("loop"))
            .map(|r| r.p50_us)
    };
    let mut targets = Vec::new();
    let mut target = |met: bool, text: String| {
        targets.push(format!("[{}] {text}", if met { "met" } else { "missed" }));
    };
    // The baseline is the ring of four woken by iceoryx2's own events on any CPU. Beside it:
    // the ring that waits the same way (futex-woken or pinned), the one of as many
    // processes as the set's loop, and the bare set's shape.
    // With runs in flight a step waits for the others' hops: only the sets of one run at a
    // time are compared with the rings.
    for (waiting, _, m) in sets.iter().filter(|(_, n, _)| *n == 1) {
        let loop_p50 = m.p("sense->act").map_or(f64::NAN, |r| r.p50_us);
        let baseline_way = Waiting::new(waiting.wait, Wake::Event);
        let baseline = ring_p50(baseline_way, Shape::Ring(RING_NODES)).unwrap_or(f64::NAN);
        let ratio = loop_p50 / baseline;
        // Polling never waits on a wake-up: one yield ring stands for both.
        let same_way = match waiting.wait {
            WaitMode::Yield => baseline_way,
            _ => *waiting,
        };
        let beside: String = [
            Shape::Ring(RING_NODES),
            Shape::Ring(SET_PROCESSES),
            Shape::Fork,
        ]
        .into_iter()
        .filter(|&shape| shape != Shape::Ring(RING_NODES) || same_way != baseline_way)
        .filter_map(|shape| {
            ring_p50(same_way, shape).map(|p50| {
                format!(
                    "; {:.2} x the {} ring",
                    loop_p50 / p50,
                    same_way.ring_name(Transport::Iceoryx2, shape)
                )
            })
        })
        .collect();
        target(
            ratio <= 1.3,
            format!(
                "{}: set loop p50 {loop_p50:.1} us = {ratio:.2} x the iceoryx2 ring's {baseline:.1} us (target <= 1.3 x){beside}",
                waiting.label()
            ),
        );
    }
    let best = |in_flight: u32| {
        sets.iter()
            .filter(|(_, n, _)| *n == in_flight)
            .filter_map(|(w, _, m)| m.steps_per_s.map(|s| (w.label(), s)))
            .fold((String::new(), 0.0), |a, b| if b.1 > a.1 { b } else { a })
    };
    let (alone, flight) = (best(1), best(IN_FLIGHT));
    target(
        flight.1 >= 100_000.0,
        format!(
            "lockstep through the set, {IN_FLIGHT} runs in flight: {:.0} steps/s ({}) = {:.2} x one run at a time, {:.0} steps/s ({}) (target >= 100000)",
            flight.1,
            flight.0,
            flight.1 / alone.1,
            alone.1,
            alone.0
        ),
    );
    target(
        library_rate >= 1_000_000.0,
        format!("library path: {library_rate:.0} steps/s (target >= 1000000)"),
    );
    // The busiest process, and whether all five were measured: a process left out must not
    // pass for an idle one.
    let busiest = |m: &Measured| {
        let (name, cpu) = largest(&m.cpu, 0.0);
        (
            name.to_string(),
            cpu,
            m.cpu.len() == Role::SERVICE_SET.len(),
        )
    };
    for (waiting, _, m) in sets
        .iter()
        .filter(|(w, n, _)| w.wait == WaitMode::Block && *n == 1)
    {
        let rate = m.steps_per_s.unwrap_or(0.0);
        let (_, worst, all) = busiest(m);
        let (costliest, us) = largest(&m.cpu_us_per_step, 0.0);
        target(
            all && rate >= 7000.0 && worst < 25.0,
            format!(
                "{} at full speed: {rate:.0} steps/s, busiest service {worst:.0}% of a core (target >= 7000 and < 25%); \
                 its CPU per step: {us:.1} us ({costliest})",
                waiting.label(),
            ),
        );
    }
    for (waiting, m) in paced {
        let rate = m.steps_per_s.unwrap_or(0.0);
        let (name, worst, all) = busiest(m);
        target(
            all && rate >= 7000.0 && worst < 25.0,
            format!(
                "{} paced at {PACED_PERIOD_MS} ms: {rate:.0} steps/s, busiest service {worst:.0}% of a core ({name}) (target >= 7000 and < 25%)",
                waiting.label(),
            ),
        );
    }
    let (_, idle_worst, all) = busiest(idle);
    target(
        all && idle_worst < 1.0,
        format!("idle robot at 450 ms: busiest process {idle_worst:.2}% of a core (target < 1%)"),
    );
    for (period, wait, m) in realtime {
        if *period == 1 {
            let p99 = m.p("period-deviation").map_or(f64::NAN, |r| r.p99_us);
            target(
                p99 <= 100.0,
                format!(
                    "real time 1 ms ({wait}): period deviation p99 {p99:.1} us (target <= 100 us)"
                ),
            );
        }
    }
    target(
        learner_p50 <= 200.0,
        format!("learner decide + update: median {learner_p50:.0} ns (target <= 200 ns)"),
    );
    let peak = largest(sets.iter().flat_map(|(_, _, m)| m.rss_kib.iter()), 0);
    target(
        peak.1 <= 16 * 1024,
        format!(
            "peak RSS of a service: {:.1} MiB ({}) (target <= 16 MiB)",
            peak.1 as f64 / 1024.0,
            peak.0
        ),
    );

    targets
}

/// The process with the largest figure in a per-process list (`("", zero)` when empty).
fn largest<'a, V: PartialOrd + Copy + 'a>(
    list: impl IntoIterator<Item = &'a (String, V)>,
    zero: V,
) -> (&'a str, V) {
    list.into_iter().fold(
        ("", zero),
        |a, (name, v)| if *v > a.1 { (name, *v) } else { a },
    )
}
