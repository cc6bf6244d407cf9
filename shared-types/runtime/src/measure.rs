//! What a run measures about itself, for `phototaxis bench` and anyone reading a run folder:
//! the time of every hop of the sense→act loop and the control period (timed by the bridge
//! from the stamps the samples carry), and what each process used (CPU, peak memory).
//!
//! Both files are written when the process ends: `latency.csv` by the bridge and
//! `usage/<role>-<pid>.toml` by every process of the set. Recording a step allocates nothing.

use crate::decimals::decimals;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use phototaxis_types::payloads::MotorCommand;

/// The loop's timings, in the order they are reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// Frame published → sample published (sensor-service's wake-up and work).
    BridgeToSensor,
    /// Sample published → action published (learner-service's wake-up and decision).
    SensorToLearner,
    /// Action published → motor command published (actuator-service).
    LearnerToActuator,
    /// Motor command published → taken by the bridge.
    ActuatorToBridge,
    /// Frame published → its motor command taken by the bridge: the whole sense→act loop.
    SenseToAct,
    /// Frame n → frame n+1 in lockstep (the loop plus the watchdog's verdict).
    Step,
    /// Real time: |interval between frames − period|.
    PeriodDeviation,
    /// Real time: a period that ended with its frame unanswered (no command to drive, or
    /// no verdict): the frame's age then. Its count is the periods the set missed.
    Unanswered,
}

impl Metric {
    pub const ALL: [Metric; 8] = [
        Metric::BridgeToSensor,
        Metric::SensorToLearner,
        Metric::LearnerToActuator,
        Metric::ActuatorToBridge,
        Metric::SenseToAct,
        Metric::Step,
        Metric::PeriodDeviation,
        Metric::Unanswered,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Metric::BridgeToSensor => "bridge->sensor",
            Metric::SensorToLearner => "sensor->learner",
            Metric::LearnerToActuator => "learner->actuator",
            Metric::ActuatorToBridge => "actuator->bridge",
            Metric::SenseToAct => "sense->act",
            Metric::Step => "step",
            Metric::PeriodDeviation => "period-deviation",
            Metric::Unanswered => "unanswered",
        }
    }
}

/// A latency distribution with 1 % resolution from 1 ns to 60 s.
#[derive(Debug, Clone)]
pub struct Distribution(Histogram<u64>);

impl Default for Distribution {
    fn default() -> Self {
        Self(Histogram::new_with_bounds(1, 60_000_000_000, 2).expect("valid histogram bounds"))
    }
}

impl Distribution {
    pub fn record_ns(&mut self, ns: u64) {
        self.0.saturating_record(ns.max(1));
    }

    pub fn count(&self) -> u64 {
        self.0.len()
    }

    /// Median, p99, p99.9 and max in microseconds (zeros when empty).
    pub fn summary(&self, metric: &str) -> LatencyRow {
        let us = |ns: u64| ns as f64 / 1000.0;
        let q = |q: f64| us(self.0.value_at_quantile(q));
        LatencyRow {
            metric: metric.to_string(),
            count: self.count(),
            p50_us: q(0.5),
            p99_us: q(0.99),
            p999_us: q(0.999),
            max_us: us(self.0.max()),
        }
    }
}

/// The bridge's timer of the loop.
#[derive(Debug, Default)]
pub struct LoopTimer {
    metrics: [Distribution; 8],
    last_frame_ns: Option<u64>,
}

impl LoopTimer {
    fn record(&mut self, metric: Metric, ns: u64) {
        self.metrics[metric as usize].record_ns(ns);
    }

    /// A motor command for the frame published at `frame_ns`, taken at `now_ns`.
    pub fn command_taken(&mut self, frame_ns: u64, command: &MotorCommand, now_ns: u64) {
        if command.action_stamp_ns == 0 {
            return; // a stop that no action asked for
        }
        let hops = [
            (Metric::BridgeToSensor, frame_ns, command.sample_stamp_ns),
            (
                Metric::SensorToLearner,
                command.sample_stamp_ns,
                command.action_stamp_ns,
            ),
            (
                Metric::LearnerToActuator,
                command.action_stamp_ns,
                command.stamp_ns,
            ),
            (Metric::ActuatorToBridge, command.stamp_ns, now_ns),
            (Metric::SenseToAct, frame_ns, now_ns),
        ];
        for (metric, from, to) in hops {
            self.record(metric, to.saturating_sub(from));
        }
    }

    /// A new frame published at `now_ns`; `period_ns` is the real-time period (0 in
    /// lockstep).
    pub fn frame_published(&mut self, now_ns: u64, period_ns: u64) {
        if let Some(last) = self.last_frame_ns.replace(now_ns) {
            let interval = now_ns.saturating_sub(last);
            if period_ns == 0 {
                self.record(Metric::Step, interval);
            } else {
                self.record(Metric::PeriodDeviation, interval.abs_diff(period_ns));
            }
        }
    }

    /// Real time: the tick at `now_ns` found the frame published at `frame_ns` without an
    /// answer it could carry out.
    pub fn unanswered(&mut self, frame_ns: u64, now_ns: u64) {
        self.record(Metric::Unanswered, now_ns.saturating_sub(frame_ns));
    }

    /// Forgets the last frame (the robot was stopped: the next interval is not a period).
    pub fn pause(&mut self) {
        self.last_frame_ns = None;
    }

    pub fn rows(&self) -> Vec<LatencyRow> {
        Metric::ALL
            .iter()
            .map(|m| self.metrics[*m as usize].summary(m.as_str()))
            .filter(|row| row.count > 0)
            .collect()
    }

    /// Writes `latency.csv` into the run folder.
    pub fn write(&self, run_dir: &Path) -> std::io::Result<()> {
        write_latency_csv(&latency_path(run_dir), &self.rows())
    }
}

/// One line of a latency table (the times written with 2 decimals).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyRow {
    pub metric: String,
    pub count: u64,
    #[serde(serialize_with = "decimals::<2, _>")]
    pub p50_us: f64,
    #[serde(serialize_with = "decimals::<2, _>")]
    pub p99_us: f64,
    #[serde(serialize_with = "decimals::<2, _>")]
    pub p999_us: f64,
    #[serde(serialize_with = "decimals::<2, _>")]
    pub max_us: f64,
}

/// The header of a latency table, written even when it has no row; [`LatencyRow`]'s field
/// names.
pub const LATENCY_HEADER: &str = "metric,count,p50_us,p99_us,p999_us,max_us";

pub fn latency_path(run_dir: &Path) -> PathBuf {
    run_dir.join("latency.csv")
}

pub fn write_latency_csv(path: &Path, rows: &[LatencyRow]) -> std::io::Result<()> {
    let mut writer = csv::WriterBuilder::new()
        .has_headers(false)
        .from_path(path)?;
    writer.write_record(LATENCY_HEADER.split(','))?;
    for row in rows {
        writer.serialize(row)?;
    }
    writer.flush()
}

/// Reads a `latency.csv`; the error names the file, line and field.
pub fn read_latency_csv(path: &Path) -> Result<Vec<LatencyRow>, String> {
    let failed = |e: csv::Error| format!("{}: {e}", path.display());
    let mut reader = csv::Reader::from_path(path).map_err(failed)?;
    if reader
        .headers()
        .map_err(failed)?
        .iter()
        .ne(LATENCY_HEADER.split(','))
    {
        return Err(format!(
            "{}: header is not {LATENCY_HEADER:?}",
            path.display()
        ));
    }
    reader
        .deserialize()
        .map(|row| row.map_err(failed))
        .collect()
}

/// What one process used over its life.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Usage {
    pub role: String,
    pub pid: u32,
    pub wall_s: f64,
    pub user_s: f64,
    pub system_s: f64,
    pub peak_rss_kib: u64,
}

impl Usage {
    /// This process, `started` being when it began.
    pub fn of_this_process(role: &str, started: std::time::Instant) -> Self {
        use nix::sys::resource::{getrusage, UsageWho};
        let (user_s, system_s, peak_rss_kib) = match getrusage(UsageWho::RUSAGE_SELF) {
            Ok(u) => {
                let s = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 / 1e6;
                (s(u.user_time()), s(u.system_time()), u.max_rss() as u64)
            }
            Err(_) => (f64::NAN, f64::NAN, 0),
        };
        Self {
            role: role.to_string(),
            pid: std::process::id(),
            wall_s: started.elapsed().as_secs_f64(),
            user_s,
            system_s,
            peak_rss_kib,
        }
    }

    /// CPU time as a share of one core over the process's life.
    pub fn cpu_percent(&self) -> f64 {
        100.0 * (self.user_s + self.system_s) / self.wall_s.max(1e-9)
    }

    pub fn write(&self, run_dir: &Path) -> std::io::Result<()> {
        let path = usage_dir(run_dir).join(format!("{}-{}.toml", self.role, self.pid));
        crate::resume::write(&path, self)
    }
}

pub fn usage_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("usage")
}

/// Every usage file of a run folder, by role then pid.
pub fn read_usage(run_dir: &Path) -> Vec<Usage> {
    let mut found: Vec<Usage> = std::fs::read_dir(usage_dir(run_dir))
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "toml"))
        .filter_map(|e| crate::resume::read(&e.path()).ok())
        .collect();
    found.sort_by(|a, b| (&a.role, a.pid).cmp(&(&b.role, b.pid)));
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hops_add_up_to_the_loop_and_round_trip_through_the_csv() {
        let mut timer = LoopTimer::default();
        let command = MotorCommand {
            seq: 1,
            stamp_ns: 30_000,
            deadline_ns: 0,
            generation: 1,
            sample_stamp_ns: 12_000,
            action_stamp_ns: 20_000,
            wheel_speed: [0.0; 2],
            duration_ms: 450,
            flags: 0,
        };
        timer.frame_published(10_000, 0);
        timer.command_taken(10_000, &command, 34_000);
        timer.frame_published(40_000, 0);
        let rows = timer.rows();
        let p50 = |name: &str| rows.iter().find(|r| r.metric == name).unwrap().p50_us;
        assert!((p50("bridge->sensor") - 2.0).abs() < 0.05);
        assert!((p50("sensor->learner") - 8.0).abs() < 0.1);
        assert!((p50("learner->actuator") - 10.0).abs() < 0.1);
        assert!((p50("actuator->bridge") - 4.0).abs() < 0.05);
        assert!((p50("sense->act") - 24.0).abs() < 0.3);
        assert!((p50("step") - 30.0).abs() < 0.3);
        assert!(rows.iter().all(|r| r.metric != "period-deviation"));
        let dir = std::env::temp_dir().join(format!("px-latency-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        timer.write(&dir).unwrap();
        assert_eq!(
            read_latency_csv(&latency_path(&dir)).unwrap().len(),
            rows.len()
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn latency_rows_are_written_with_two_decimals_under_their_field_names() {
        let dir = std::env::temp_dir().join(format!("px-latency-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = latency_path(&dir);
        write_latency_csv(&path, &[]).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            format!("{LATENCY_HEADER}\n")
        );
        assert_eq!(read_latency_csv(&path).unwrap(), []);
        let row = LatencyRow {
            metric: "sense->act".to_string(),
            count: 461,
            p50_us: 307.2,
            p99_us: 1011.7119,
            p999_us: 0.005,
            max_us: f64::NAN,
        };
        write_latency_csv(&path, std::slice::from_ref(&row)).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            format!("{LATENCY_HEADER}\nsense->act,461,307.20,1011.71,0.01,NaN\n")
        );
        let mut writer = csv::Writer::from_writer(Vec::new());
        writer.serialize(&row).unwrap();
        let text = String::from_utf8(writer.into_inner().unwrap()).unwrap();
        assert_eq!(text.lines().next(), Some(LATENCY_HEADER));
        std::fs::write(&path, format!("{LATENCY_HEADER}\nstep,12,1.00,x,3,4\n")).unwrap();
        let e = read_latency_csv(&path).unwrap_err();
        assert!(
            e.contains("latency.csv") && e.contains("line: 2") && e.contains("field 3"),
            "{e}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn period_deviation_is_the_distance_from_the_period() {
        let mut timer = LoopTimer::default();
        for t in [0, 1_050_000, 2_000_000, 2_990_000] {
            timer.frame_published(t, 1_000_000);
        }
        let row = &timer.rows()[0];
        assert_eq!((row.metric.as_str(), row.count), ("period-deviation", 3));
        assert!((row.max_us - 50.0).abs() < 0.6, "{row:?}");
    }
}
