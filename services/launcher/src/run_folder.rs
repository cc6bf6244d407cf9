//! The run folder: what a run writes there (the resolved config, `episodes.csv`), how an
//! earlier run's results in the same folder are kept, and the reader of `episodes.csv`.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use phototaxis_types::config::RobotConfig;
use phototaxis_types::payloads::EpisodeSummary;

/// A run folder made ready for a new run: the earlier run's results kept aside, the
/// resolved config written, the episode log created.
pub(crate) struct RunFolder {
    /// The resolved config every process of the run reads.
    pub(crate) config_file: PathBuf,
    pub(crate) episodes: EpisodeLog,
}

impl RunFolder {
    pub(crate) fn prepare(config: &RobotConfig, out_dir: &Path, quiet: bool) -> Result<Self> {
        std::fs::create_dir_all(out_dir)
            .with_context(|| format!("cannot create {}", out_dir.display()))?;
        if let Some(kept) = keep_earlier_run(out_dir)? {
            tracing::info!("kept the earlier run's results in {}", kept.display());
            if !quiet {
                println!("kept the earlier run's results in {}", kept.display());
            }
        }
        let config_file = config_path(out_dir);
        std::fs::write(&config_file, config.to_toml())
            .with_context(|| format!("cannot write {}", config_file.display()))?;
        let episodes = EpisodeLog::create(&episodes_path(out_dir))?;
        let _ = std::fs::remove_dir_all(out_dir.join("resume"));
        // A checkpoint of an earlier run in this folder is kept, under another name.
        let checkpoint = phototaxis_learner::checkpoint::path(out_dir);
        if checkpoint.exists() {
            let aside = phototaxis_learner::checkpoint::set_aside(&checkpoint, "previous-run")
                .with_context(|| format!("cannot move {} aside", checkpoint.display()))?;
            tracing::info!("kept the earlier run's checkpoint as {}", aside.display());
        }
        Ok(Self {
            config_file,
            episodes,
        })
    }
}

/// Episode rows written as they arrive, flushed each time, so an interrupted run keeps every
/// finished episode.
pub(crate) struct EpisodeLog {
    pub(crate) file: std::fs::File,
}

impl EpisodeLog {
    pub(crate) const HEADER: &'static str =
        "run,episode,steps,resets,capped,safe_stops,idle_steps,duration_ms,first_seq,last_seq";

    pub(crate) fn create(path: &Path) -> Result<Self> {
        let mut file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        writeln!(file, "{}", Self::HEADER)?;
        Ok(Self { file })
    }

    pub(crate) fn append(&mut self, s: &EpisodeSummary) -> Result<()> {
        writeln!(
            self.file,
            "{},{},{},{},{},{},{},{:.3},{},{}",
            s.run,
            s.episode,
            s.steps,
            s.resets,
            s.capped,
            s.safe_stops,
            s.idle_steps,
            s.duration_ns as f64 / 1e6,
            s.first_seq,
            s.last_seq
        )?;
        self.file.flush()?;
        Ok(())
    }
}

/// One row of `episodes.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRow {
    /// The set's run (0-based; see `run.runs`).
    pub run: u32,
    pub episode: u32,
    pub steps: u32,
    pub resets: u32,
    pub capped: u32,
    pub safe_stops: u32,
    pub idle_steps: u32,
    /// Wall time from the episode's first to its last sample.
    pub duration_ms: f64,
    /// The numbers of the episode's first and last frame.
    pub first_seq: u64,
    pub last_seq: u64,
}

/// The `episodes.csv` of the run folder `dir`.
pub fn episodes_path(dir: &Path) -> PathBuf {
    dir.join("episodes.csv")
}

/// The resolved `config.toml` that every process of the run in `dir` reads.
pub fn config_path(dir: &Path) -> PathBuf {
    dir.join("config.toml")
}

/// Reads an `episodes.csv` written by [`run`]; the error names the file, line and column.
pub fn read_episodes(path: &Path) -> std::result::Result<Vec<EpisodeRow>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    match lines.next() {
        Some(header) if header == EpisodeLog::HEADER => {}
        other => {
            return Err(format!(
                "{}: header {other:?}, expected {:?}",
                path.display(),
                EpisodeLog::HEADER
            ))
        }
    }
    lines
        .enumerate()
        .map(|(n, line)| {
            let f: Vec<&str> = line.split(',').collect();
            fn column<T: std::str::FromStr>(f: &[&str], i: usize) -> Option<T> {
                f.get(i).and_then(|v| v.parse().ok())
            }
            let bad = |i: usize| {
                format!(
                    "{} line {}: bad column {i}: {line:?}",
                    path.display(),
                    n + 2
                )
            };
            let field = |i: usize| -> std::result::Result<u32, String> {
                column(&f, i).ok_or_else(|| bad(i))
            };
            Ok(EpisodeRow {
                run: field(0)?,
                episode: field(1)?,
                steps: field(2)?,
                resets: field(3)?,
                capped: field(4)?,
                safe_stops: field(5)?,
                idle_steps: field(6)?,
                duration_ms: column(&f, 7).ok_or_else(|| bad(7))?,
                first_seq: column(&f, 8).ok_or_else(|| bad(8))?,
                last_seq: column(&f, 9).ok_or_else(|| bad(9))?,
            })
        })
        .collect()
}

/// The folder, inside a run folder, where the results of earlier runs in it are kept.
pub const EARLIER_RUNS: &str = "earlier-runs";

/// Moves what an earlier run wrote to `out_dir` (its config, episodes, motor log, latencies
/// and usage) to `out_dir/earlier-runs/<ms since 1970>/`, so a new run into the same folder
/// loses nothing; returns that folder, or `None` when there was nothing to keep.
pub(crate) fn keep_earlier_run(out_dir: &Path) -> Result<Option<PathBuf>> {
    let results = [
        config_path(out_dir),
        episodes_path(out_dir),
        phototaxis_runtime::motor_log::path(out_dir),
        phototaxis_runtime::measure::latency_path(out_dir),
        phototaxis_runtime::measure::usage_dir(out_dir),
    ];
    let present: Vec<&PathBuf> = results.iter().filter(|p| p.exists()).collect();
    if present.is_empty() {
        return Ok(None);
    }
    let kept = out_dir
        .join(EARLIER_RUNS)
        .join(phototaxis_learner::checkpoint::unix_ms().to_string());
    std::fs::create_dir_all(&kept).with_context(|| format!("cannot create {}", kept.display()))?;
    for path in present {
        let name = path.file_name().expect("a file name");
        std::fs::rename(path, kept.join(name))
            .with_context(|| format!("cannot move {} to {}", path.display(), kept.display()))?;
    }
    Ok(Some(kept))
}
