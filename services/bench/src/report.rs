//! How the bench shows what it measured: the printed table rows and the CSV files of the
//! bench's folder (latency.csv, usage.csv, throughput.csv, learner.csv, targets.txt).

use std::path::Path;

use anyhow::{Context, Result};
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

/// The latency rows of every ring and set, in the order they were measured: latency.csv.
#[derive(Debug)]
pub(crate) struct LatencyCsv(String);

impl LatencyCsv {
    pub(crate) fn new() -> Self {
        Self(String::from(
            "section,name,metric,count,p50_us,p99_us,p999_us,max_us\n",
        ))
    }

    /// Adds `m`'s rows under `section` (ring, lockstep, realtime, paced, idle).
    pub(crate) fn push(&mut self, section: &str, m: &Measured) {
        for r in &m.rows {
            self.0 += &format!(
                "{section},{},{},{},{:.2},{:.2},{:.2},{:.2}\n",
                m.name, r.metric, r.count, r.p50_us, r.p99_us, r.p999_us, r.max_us
            );
        }
    }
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
    let mut usage_csv = String::from("run,process,cpu_percent,peak_rss_kib,cpu_us_per_step\n");
    for (_, _, m) in sets {
        for (role, cpu) in &m.cpu {
            let rss = of_role(&m.rss_kib, role).unwrap_or(0);
            let per_step = of_role(&m.cpu_us_per_step, role).unwrap_or(f64::NAN);
            usage_csv += &format!("{},{role},{cpu:.2},{rss},{per_step:.2}\n", m.name);
        }
    }
    for m in paced.iter().map(|(_, m)| m).chain([idle]) {
        for (role, cpu) in &m.cpu {
            usage_csv += &format!("{},{role},{cpu:.2},0,\n", m.name);
        }
    }
    let mut throughput_csv = String::from("path,wait,wake,cpu,in_flight,steps_per_s\n");
    let paced_path = format!("process-set-paced-{PACED_PERIOD_MS}ms");
    let set_rows = sets.iter().map(|(w, n, m)| ("process-set", w, *n, m));
    for (path, waiting, in_flight, m) in
        set_rows.chain(paced.iter().map(|(w, m)| (paced_path.as_str(), w, 1, m)))
    {
        throughput_csv += &format!(
            "{path},{},{},{},{in_flight},{:.0}\n",
            waiting.wait,
            waiting.wake,
            waiting.cpu.map_or("any".to_string(), |c| c.to_string()),
            m.steps_per_s.unwrap_or(0.0)
        );
    }
    throughput_csv += &format!("library,none,none,none,1,{:.0}\n", inprocess.library_rate);
    let learner_csv = format!(
        "metric,median_ns,p99_ns\nlearner_decide_update,{:.1},{:.1}\n",
        inprocess.learner_p50, inprocess.learner_p99
    );
    let text = targets.join("\n") + "\n";
    println!("\n{text}");
    for (file, contents) in [
        ("latency.csv", &latency.0),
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
