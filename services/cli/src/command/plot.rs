//! `phototaxis plot`: the figures of a recording, the robot's paths and its learning curve.

use std::path::PathBuf;

use clap::Args;
use phototaxis_tools::plot as recording;
use phototaxis_types::config::RobotConfig;

use crate::error::Failure;

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// An MCAP file from `phototaxis record` or `run --record`.
    pub recording: PathBuf,
    /// Folder for the PNG files (default: beside the recording).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The run of the set to draw the paths of.
    #[arg(long, default_value_t = 0)]
    pub run: u32,
    /// Episodes to draw the paths of (default: the first three and the last three).
    #[arg(long, value_delimiter = ',')]
    pub episodes: Vec<u32>,
    /// The run's config (its arena and lamp; default: the reference world).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

pub fn execute(args: PlotArgs) -> Result<(), Failure> {
    let text = plot(args).map_err(|e| Failure::runtime(format!("plot: {e:#}")))?;
    println!("{text}");
    Ok(())
}

/// Writes the figures and says where.
fn plot(args: PlotArgs) -> anyhow::Result<String> {
    let PlotArgs {
        recording: file,
        out,
        run,
        mut episodes,
        config,
    } = args;
    let world = match config {
        Some(path) => RobotConfig::load(&path)?.world,
        None => RobotConfig::default().world,
    };
    let recorded = recording::read(&file)?;
    if episodes.is_empty() {
        let all: Vec<u32> = recorded
            .paths
            .keys()
            .filter(|(r, _)| *r == run)
            .map(|(_, e)| *e)
            .collect();
        episodes = all
            .iter()
            .take(3)
            .chain(all.iter().rev().take(3).rev())
            .copied()
            .collect();
        episodes.dedup();
    }
    let out = out.unwrap_or_else(|| file.parent().map(PathBuf::from).unwrap_or_default());
    std::fs::create_dir_all(&out)?;
    let (trajectory, learning) = (out.join("trajectory.png"), out.join("learning.png"));
    recording::trajectory_figure(&recorded, run, &episodes, &world, &trajectory)?;
    recording::learning_curve_figure(&recorded, &learning)?;
    Ok(format!(
        "wrote {} (run {run}, episodes {episodes:?}) and {}",
        trajectory.display(),
        learning.display()
    ))
}
