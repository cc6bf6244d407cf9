//! How the bench shows what it measured: the printed table rows and the CSV files of the
//! bench's folder (latency.csv, usage.csv, throughput.csv, learner.csv, targets.txt).

use std::path::Path;

use anyhow::{Context, Result};
use phototaxis_runtime::decimals::decimals;
use phototaxis_runtime::measure::LatencyRow;

use crate::measured::Measured;
use crate::sets::PACED_PERIOD_MS;
use crate::Results;

/// The header of the printed latency tables.
pub(crate) fn header() -> String {
    format!(
        "{:<34} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "us", "p50", "p99", "p99.9", "max", "count"
    )
}

/// One row of a printed latency table.
pub(crate) fn fmt_row(name: &str, r: &LatencyRow) -> String {
    format!(
        "{name:<34} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9}",
        r.p50_us, r.p99_us, r.p999_us, r.max_us, r.count
    )
}

/// CPU % per process, as printed after a ring or set.
pub(crate) fn fmt_cpu(cpu: &[(String, f64)]) -> String {
    // Whole percents, but an idle process's fraction of one shows.
    cpu.iter()
        .map(|(n, c)| {
            if *c < 1.0 {
                format!("{n} {c:.2}%")
            } else {
                format!("{n} {c:.0}%")
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// One row of the bench's latency.csv: a hop of a ring or set.
#[derive(Debug, serde::Serialize)]
struct LatencyLine {
    section: String,
    name: String,
    metric: String,
    count: u64,
    #[serde(serialize_with = "decimals::<2, _>")]
    p50_us: f64,
    #[serde(serialize_with = "decimals::<2, _>")]
    p99_us: f64,
    #[serde(serialize_with = "decimals::<2, _>")]
    p999_us: f64,
    #[serde(serialize_with = "decimals::<2, _>")]
    max_us: f64,
}

/// One row of usage.csv: a process of a ring or set. The paced and idle sets have no CPU
/// per step (an empty field).
#[derive(Debug, serde::Serialize)]
struct UsageLine<'a> {
    run: &'a str,
    process: &'a str,
    #[serde(serialize_with = "decimals::<2, _>")]
    cpu_percent: f64,
    peak_rss_kib: u64,
    #[serde(serialize_with = "optional_decimals::<2, _>")]
    cpu_us_per_step: Option<f64>,
}

/// One row of throughput.csv.
#[derive(Debug, serde::Serialize)]
struct ThroughputLine<'a> {
    path: &'a str,
    wait: String,
    wake: String,
    /// The CPU the set was pinned to, or `any`.
    cpu: String,
    in_flight: u32,
    #[serde(serialize_with = "decimals::<0, _>")]
    steps_per_s: f64,
}

/// The row of learner.csv.
#[derive(Debug, serde::Serialize)]
struct LearnerLine {
    metric: &'static str,
    #[serde(serialize_with = "decimals::<1, _>")]
    median_ns: f64,
    #[serde(serialize_with = "decimals::<1, _>")]
    p99_ns: f64,
}

fn optional_decimals<const N: usize, S: serde::Serializer>(
    x: &Option<f64>,
    s: S,
) -> Result<S::Ok, S::Error> {
    match x {
        Some(x) => decimals::<N, S>(x, s),
        None => s.serialize_str(""),
    }
}

/// The latency rows of every ring and set, in the order they were measured: latency.csv.
#[derive(Debug, Default)]
pub(crate) struct LatencyCsv(Vec<LatencyLine>);

impl LatencyCsv {
    pub(crate) fn new() -> Self {
        Self::default()
    }

    /// Adds `m`'s rows under `section` (ring, lockstep, realtime, paced, idle).
    pub(crate) fn push(&mut self, section: &str, m: &Measured) {
        for r in &m.rows {
            self.0.push(LatencyLine {
                section: section.to_string(),
                name: m.name.clone(),
                metric: r.metric.clone(),
                count: r.count,
                p50_us: r.p50_us,
                p99_us: r.p99_us,
                p999_us: r.p999_us,
                max_us: r.max_us,
            });
        }
    }
}

/// `rows` as CSV under their field names (the header is written even without a row).
fn csv_of<R: serde::Serialize>(header: &str, rows: impl IntoIterator<Item = R>) -> Result<String> {
    let mut out = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(format!("{header}\n").into_bytes());
    for row in rows {
        out.serialize(row)?;
    }
    let bytes = out.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(String::from_utf8(bytes)?)
}

/// Prints the targets' verdicts and writes them and the CSV files into `out`.
pub(crate) fn write(
    out: &Path,
    latency: &LatencyCsv,
    results: &Results,
    targets: &[String],
) -> Result<()> {
    let Results {
        sets,
        paced,
        idle,
        inprocess,
        ..
    } = results;
    let mut usage = Vec::new();
    for (_, _, m) in sets {
        for (role, cpu) in &m.cpu {
            usage.push(UsageLine {
                run: &m.name,
                process: role,
                cpu_percent: *cpu,
                peak_rss_kib: of_role(&m.rss_kib, role).unwrap_or(0),
                cpu_us_per_step: Some(of_role(&m.cpu_us_per_step, role).unwrap_or(f64::NAN)),
            });
        }
    }
    for m in paced.iter().map(|(_, m)| m).chain([idle]) {
        for (role, cpu) in &m.cpu {
            usage.push(UsageLine {
                run: &m.name,
                process: role,
                cpu_percent: *cpu,
                peak_rss_kib: 0,
                cpu_us_per_step: None,
            });
        }
    }
    let usage_csv = csv_of(
        "run,process,cpu_percent,peak_rss_kib,cpu_us_per_step",
        usage,
    )?;
    let paced_path = format!("process-set-paced-{PACED_PERIOD_MS}ms");
    let set_rows = sets.iter().map(|(w, n, m)| ("process-set", w, *n, m));
    let mut throughput: Vec<ThroughputLine> = set_rows
        .chain(paced.iter().map(|(w, m)| (paced_path.as_str(), w, 1, m)))
        .map(|(path, waiting, in_flight, m)| ThroughputLine {
            path,
            wait: waiting.wait.to_string(),
            wake: waiting.wake.to_string(),
            cpu: waiting.cpu.map_or("any".to_string(), |c| c.to_string()),
            in_flight,
            steps_per_s: m.steps_per_s.unwrap_or(0.0),
        })
        .collect();
    throughput.push(ThroughputLine {
        path: "library",
        wait: "none".into(),
        wake: "none".into(),
        cpu: "none".into(),
        in_flight: 1,
        steps_per_s: inprocess.library_rate,
    });
    let throughput_csv = csv_of("path,wait,wake,cpu,in_flight,steps_per_s", throughput)?;
    let learner_csv = csv_of(
        "metric,median_ns,p99_ns",
        [LearnerLine {
            metric: "learner_decide_update",
            median_ns: inprocess.learner_p50,
            p99_ns: inprocess.learner_p99,
        }],
    )?;
    let latency_csv = csv_of(
        "section,name,metric,count,p50_us,p99_us,p999_us,max_us",
        &latency.0,
    )?;
    let text = targets.join("\n") + "\n";
    println!("\n{text}");
    for (file, contents) in [
        ("latency.csv", &latency_csv),
        ("usage.csv", &usage_csv),
        ("throughput.csv", &throughput_csv),
        ("learner.csv", &learner_csv),
        ("targets.txt", &text),
    ] {
        let path = out.join(file);
        std::fs::write(&path, contents)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    println!(
        "wrote {}: latency.csv, usage.csv, throughput.csv, learner.csv, targets.txt",
        out.display()
    );
    Ok(())
}

/// The figure of `role` in a per-process list.
fn of_role<V: Copy>(list: &[(String, V)], role: &str) -> Option<V> {
    list.iter().find(|(r, _)| r == role).map(|(_, v)| *v)
}
