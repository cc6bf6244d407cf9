//! The fleet experiment (`phototaxis experiment fleet`): fleets of 1, 2, 4 and 8 robots,
//! each robot a set of its own with its own seeds and start pose, learning alone or sharing
//! their weights (`[learner.share]`); then the same with robot 0 given the paper's faulty
//! left sensor from episode 4. This module says what each robot of a fleet is, aggregates
//! the episodes per fleet, writes `fleet.csv`, draws the figures and gives the verdict; the
//! runs go through the process set (the CLI).
//!
//! Learning alone, the robots of a fleet are independent, so the fleet of `n` alone is
//! robots 0 to `n - 1` of one group of the largest size: each robot is run once, alone.
//!
//! The verdict's measures, stated with every figure:
//! - **the paper's level**: [`PAPER_LEVEL`] steps, criterion 3 of docs/paper.md (by episode
//!   10 the paper's robot needs at most 65 steps without a fault); a fleet reaches it at the
//!   first episode whose mean is at or below it;
//! - **faster**: total steps over the ten episodes, sharing over alone, and episode 1;
//! - **the faulty robot's re-adaptation**: its steps over episodes 4-10 (the fault is on from
//!   4), sharing over alone; and the first episode from 5 on at which it is back within
//!   [`BACK_RATIO`] x its own episode 3;
//! - **the healthy robots**: their ten episodes' total beside a faulty peer over the same
//!   fleet's without one.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{anyhow, Result};
use phototaxis_plots::ensure_font;
use phototaxis_runtime::decimals::decimals;
use plotters::prelude::*;
use serde::Serialize;

use phototaxis_types::config::{Channel, FaultConfig, RobotConfig, ShareConfig};

use crate::{aggregate, Episode, EpisodeStats};

/// The fleet sizes of the experiment.
pub const SIZES: [u32; 4] = [1, 2, 4, 8];
/// The paper's level: at most this many steps to the goal (criterion 3, no fault).
pub const PAPER_LEVEL: f64 = 65.0;
/// Back from the fault: within this factor of its own episode 3.
pub const BACK_RATIO: f64 = 1.2;
/// The faulty robot's fault starts in this episode.
pub const FAULT_FROM: u32 = 4;
/// Seeds of robot `i` start at `seed + i * SEED_STRIDE`: no two robots share a run's seed.
pub const SEED_STRIDE: u64 = 1_000_003;

/// Whether robot 0 of the fleet is faulty.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FleetCase {
    Healthy,
    OneFaulty,
}

impl FleetCase {
    pub const ALL: [FleetCase; 2] = [FleetCase::Healthy, FleetCase::OneFaulty];

    pub fn name(self) -> &'static str {
        match self {
            FleetCase::Healthy => "healthy",
            FleetCase::OneFaulty => "one-faulty",
        }
    }
}

/// The start pose of robot `index`: 0, +5, -5, +10, ... cm beside the paper's start, facing
/// the lamp.
pub fn start_pose(base: &RobotConfig, index: u32) -> [f64; 3] {
    let [x, y, _] = base.world.start_pose;
    let side = f64::from(index.div_ceil(2)) * 5.0;
    let dy = if index % 2 == 1 { side } else { -side };
    let [lx, ly] = base.world.lamp_position;
    let heading = (ly - (y + dy)).atan2(lx - x).to_degrees();
    [x, y + dy, heading]
}

/// Robot `index`'s config in a fleet of `robots`: its start pose, robot 0's fault in the
/// faulty case, and its share of the fleet when `share` names one.
pub fn robot_config(
    base: &RobotConfig,
    case: FleetCase,
    index: u32,
    robots: u32,
    share: Option<&ShareConfig>,
) -> RobotConfig {
    let mut config = base.clone();
    config.world.start_pose = start_pose(base, index);
    config.sensor.faults = match (case, index) {
        (FleetCase::OneFaulty, 0) => vec![FaultConfig {
            channel: Channel::Left,
            gain: 0.1,
            from_episode: FAULT_FROM,
        }],
        _ => Vec::new(),
    };
    config.learner.share = match share {
        Some(share) => ShareConfig {
            index,
            robots,
            ..share.clone()
        },
        None => ShareConfig::default(),
    };
    config
}

/// Which robots of a fleet a line of the CSV is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Who {
    /// Every robot (the healthy case).
    All,
    /// Robot 0 with its fault.
    Faulty,
    /// The others, beside it.
    Healthy,
}

impl Who {
    fn name(self) -> &'static str {
        match self {
            Who::All => "all",
            Who::Faulty => "faulty",
            Who::Healthy => "healthy",
        }
    }
}

/// One fleet's statistics: each robot's runs, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetStats {
    pub case: FleetCase,
    pub robots: u32,
    pub sharing: bool,
    pub who: Who,
    pub stats: Vec<EpisodeStats>,
}

/// The experiment's results from each robot's runs: `alone[case][i]` robot `i` of the
/// group that learns alone, `shared[case][n]` (for each size above 1) the robots of the
/// fleet of `sizes[n]` that shares.
pub fn results(
    sizes: &[u32],
    alone: &[Vec<Vec<Vec<Episode>>>],
    shared: &[Vec<Vec<Vec<Vec<Episode>>>>],
) -> Vec<FleetStats> {
    let mut out = Vec::new();
    for (c, case) in FleetCase::ALL.iter().enumerate().take(alone.len()) {
        let mut add = |robots: u32, sharing: bool, group: &[Vec<Vec<Episode>>]| {
            let pick = |from: usize, to: usize| -> Vec<Vec<Episode>> {
                group[from..to].iter().flatten().cloned().collect()
            };
            let n = robots as usize;
            let parts = match case {
                FleetCase::Healthy => vec![(Who::All, pick(0, n))],
                FleetCase::OneFaulty if n == 1 => vec![(Who::Faulty, pick(0, 1))],
                FleetCase::OneFaulty => {
                    vec![(Who::Faulty, pick(0, 1)), (Who::Healthy, pick(1, n))]
                }
            };
            for (who, runs) in parts {
                out.push(FleetStats {
                    case: *case,
                    robots,
                    sharing,
                    who,
                    stats: aggregate(&runs),
                });
            }
        };
        let mut shared_groups = shared[c].iter();
        for &robots in sizes {
            add(robots, false, &alone[c][..robots as usize]);
            if robots > 1 {
                if let Some(group) = shared_groups.next() {
                    add(robots, true, group);
                }
            }
        }
    }
    out
}

/// One line of `fleet.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct CsvRow {
    case: &'static str,
    robots: u32,
    sharing: &'static str,
    who: &'static str,
    episode: u32,
    runs: u32,
    #[serde(serialize_with = "decimals::<3, _>")]
    mean_steps: f64,
    #[serde(serialize_with = "decimals::<3, _>")]
    sd_steps: f64,
    #[serde(serialize_with = "decimals::<4, _>")]
    mean_resets: f64,
    #[serde(serialize_with = "decimals::<4, _>")]
    sd_resets: f64,
    capped_episodes: u32,
}

const HEADER: &str = "case,robots,sharing,who,episode,runs,mean_steps,sd_steps,mean_resets,\
                      sd_resets,capped_episodes";

/// `fleet.csv`: a line per fleet, robots' group and episode.
pub fn csv(results: &[FleetStats]) -> String {
    let mut writer = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(Vec::new());
    let mut write = || -> csv::Result<()> {
        writer.write_record(HEADER.split(','))?;
        for f in results {
            for s in &f.stats {
                writer.serialize(CsvRow {
                    case: f.case.name(),
                    robots: f.robots,
                    sharing: if f.sharing { "on" } else { "off" },
                    who: f.who.name(),
                    episode: s.episode,
                    runs: s.runs,
                    mean_steps: s.mean_steps,
                    sd_steps: s.sd_steps,
                    mean_resets: s.mean_resets,
                    sd_resets: s.sd_resets,
                    capped_episodes: s.capped,
                })?;
            }
        }
        Ok(())
    };
    write().expect("rows of numbers always go into memory");
    let bytes = writer.into_inner().expect("memory takes every byte");
    String::from_utf8(bytes).expect("every field is UTF-8")
}

fn steps(stats: &[EpisodeStats], episode: u32) -> f64 {
    stats
        .get(episode as usize - 1)
        .map_or(f64::NAN, |s| s.mean_steps)
}

fn total(stats: &[EpisodeStats], from: u32, to: u32) -> f64 {
    (from..=to).map(|e| steps(stats, e)).sum()
}

/// The first episode at or below the paper's level.
pub fn reaches_level(stats: &[EpisodeStats]) -> Option<u32> {
    stats
        .iter()
        .find(|s| s.mean_steps <= PAPER_LEVEL)
        .map(|s| s.episode)
}

fn find(
    results: &[FleetStats],
    case: FleetCase,
    robots: u32,
    sharing: bool,
    who: Who,
) -> Option<&[EpisodeStats]> {
    results
        .iter()
        .find(|f| f.case == case && f.robots == robots && f.sharing == sharing && f.who == who)
        .map(|f| f.stats.as_slice())
}

fn episode_text(e: Option<u32>) -> String {
    e.map_or("never".into(), |e| format!("episode {e}"))
}

/// `verdict.txt`: the answer, with its figures.
pub fn verdict(results: &[FleetStats], sizes: &[u32], runs: u32, episodes: u32) -> String {
    let mut out = format!(
        "fleet learning, {runs} runs per robot, {episodes} episodes; the paper's level is \
         {PAPER_LEVEL} steps (criterion 3)\n\nhealthy fleets:\n"
    );
    for &n in sizes {
        let Some(off) = find(results, FleetCase::Healthy, n, false, Who::All) else {
            continue;
        };
        let _ = write!(
            out,
            "- {n} robot(s) alone: episode 1 {:.1} steps, total {:.1}, paper's level at {}",
            steps(off, 1),
            total(off, 1, episodes),
            episode_text(reaches_level(off))
        );
        if let Some(on) = find(results, FleetCase::Healthy, n, true, Who::All) {
            let _ = write!(
                out,
                "; sharing: episode 1 {:.1}, total {:.1} ({:.2} x alone), paper's level at {}",
                steps(on, 1),
                total(on, 1, episodes),
                total(on, 1, episodes) / total(off, 1, episodes),
                episode_text(reaches_level(on))
            );
        }
        out.push('\n');
    }
    let back = |s: &[EpisodeStats]| {
        let limit = BACK_RATIO * steps(s, FAULT_FROM - 1);
        s.iter()
            .find(|e| e.episode > FAULT_FROM && e.mean_steps <= limit)
            .map(|e| e.episode)
    };
    let after = |s: &[EpisodeStats]| total(s, FAULT_FROM, episodes);
    // Robot 0 alone is the same robot in every fleet.
    let alone = sizes
        .iter()
        .find_map(|n| find(results, FleetCase::OneFaulty, *n, false, Who::Faulty));
    if let Some(alone) = alone {
        let _ = writeln!(
            out,
            "\nrobot 0 with the left sensor x 0.1 from episode {FAULT_FROM}:"
        );
        let _ = writeln!(
            out,
            "- the faulty robot alone: episode {} {:.1} steps, episode {FAULT_FROM} {:.1}, \
             episodes {FAULT_FROM}-{episodes} {:.1}, back within {BACK_RATIO} x its episode {} \
             at {}",
            FAULT_FROM - 1,
            steps(alone, FAULT_FROM - 1),
            steps(alone, FAULT_FROM),
            after(alone),
            FAULT_FROM - 1,
            episode_text(back(alone))
        );
    }
    for &n in sizes.iter().filter(|n| **n > 1) {
        let Some(alone) = alone else { break };
        let _ = write!(out, "- fleet of {n} sharing");
        if let Some(on) = find(results, FleetCase::OneFaulty, n, true, Who::Faulty) {
            let _ = write!(
                out,
                ": the faulty robot's episode {} {:.1}, episode {FAULT_FROM} {:.1}, episodes \
                 {FAULT_FROM}-{episodes} {:.1} ({:.2} x alone), back at {}",
                FAULT_FROM - 1,
                steps(on, FAULT_FROM - 1),
                steps(on, FAULT_FROM),
                after(on),
                after(on) / after(alone),
                episode_text(back(on))
            );
        }
        let healthy_beside = find(results, FleetCase::OneFaulty, n, true, Who::Healthy);
        let healthy_only = find(results, FleetCase::Healthy, n, true, Who::All);
        if let (Some(beside), Some(only)) = (healthy_beside, healthy_only) {
            // The healthy robots of this fleet are robots 1..n; the healthy fleet's mean
            // includes robot 0, so they are compared with their own runs alone too.
            let alone_healthy = find(results, FleetCase::OneFaulty, n, false, Who::Healthy);
            let _ = write!(
                out,
                "; its healthy peers sharing with it: total {:.1} over episodes 1-{episodes} \
                 ({:.2} x the healthy fleet sharing, {:.2} x alone), episodes \
                 {FAULT_FROM}-{episodes} {:.1} ({:.2} x the healthy fleet's)",
                total(beside, 1, episodes),
                total(beside, 1, episodes) / total(only, 1, episodes),
                alone_healthy.map_or(f64::NAN, |a| total(beside, 1, episodes)
                    / total(a, 1, episodes)),
                after(beside),
                after(beside) / after(only)
            );
        }
        out.push('\n');
    }
    out
}

fn size_colour(robots: u32) -> RGBColor {
    match robots {
        1 => RGBColor(0, 0, 0),
        2 => RGBColor(31, 119, 180),
        4 => RGBColor(44, 160, 44),
        8 => RGBColor(214, 39, 40),
        _ => RGBColor(148, 103, 189),
    }
}

type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

/// A figure of mean steps per episode: one line per (fleet, who) of `pick`, solid when it
/// shares, dashed alone, coloured by fleet size; the paper's level as a grey line.
pub fn figure(
    results: &[FleetStats],
    pick: impl Fn(&FleetStats) -> bool,
    caption: &str,
    path: &Path,
) -> Result<()> {
    ensure_font()?;
    let lines: Vec<&FleetStats> = results.iter().filter(|f| pick(f)).collect();
    draw(&lines, caption, path).map_err(|e| anyhow!("cannot draw {}: {e}", path.display()))
}

fn draw(lines: &[&FleetStats], caption: &str, path: &Path) -> DrawResult {
    let episodes = lines.iter().map(|f| f.stats.len()).max().unwrap_or(1) as f64;
    let top = lines
        .iter()
        .flat_map(|f| f.stats.iter().map(|s| s.mean_steps))
        .fold(PAPER_LEVEL, f64::max)
        * 1.1;
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.5f64..episodes + 0.5, 0f64..top)?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc("mean steps to goal")
        .x_labels(episodes as usize)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .label_style(("sans-serif", 16))
        .draw()?;
    let grey = RGBColor(150, 150, 150);
    chart
        .draw_series(DashedLineSeries::new(
            vec![(0.5, PAPER_LEVEL), (episodes + 0.5, PAPER_LEVEL)],
            4,
            4,
            grey.stroke_width(1),
        ))?
        .label(format!("the paper's level, {PAPER_LEVEL} steps"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 25, y)], grey.stroke_width(1)));
    for f in lines {
        let c = size_colour(f.robots);
        let width = if f.who == Who::Healthy { 1 } else { 3 };
        let points: Vec<(f64, f64)> = f
            .stats
            .iter()
            .map(|s| (f64::from(s.episode), s.mean_steps))
            .collect();
        let who = match f.who {
            Who::All => "",
            Who::Faulty => ", the faulty robot",
            Who::Healthy => ", its healthy peers",
        };
        let label = format!(
            "{} robot{}{}{who}",
            f.robots,
            if f.robots == 1 { "" } else { "s" },
            if f.sharing { " sharing" } else { " alone" }
        );
        let style = c.stroke_width(width);
        if f.sharing {
            chart
                .draw_series(LineSeries::new(points.clone(), style))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 25, y)], style));
        } else {
            chart
                .draw_series(DashedLineSeries::new(points.clone(), 8, 5, style))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 10, y)], style));
        }
        chart.draw_series(points.iter().map(|p| Circle::new(*p, 3, c.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runs(steps: &[u32]) -> Vec<Vec<Episode>> {
        vec![steps
            .iter()
            .map(|s| Episode {
                steps: *s,
                resets: 0,
                capped: false,
            })
            .collect()]
    }

    #[test]
    fn robots_get_their_own_pose_fault_and_place_in_the_fleet() {
        let base = RobotConfig::default();
        let share = ShareConfig {
            fleet: "f".into(),
            ..ShareConfig::default()
        };
        let c = robot_config(&base, FleetCase::OneFaulty, 0, 4, Some(&share));
        assert_eq!(c.sensor.faults.len(), 1);
        assert_eq!((c.learner.share.index, c.learner.share.robots), (0, 4));
        let c3 = robot_config(&base, FleetCase::OneFaulty, 3, 4, None);
        assert!(c3.sensor.faults.is_empty() && !c3.learner.share.enabled());
        assert_eq!(c3.world.start_pose[1], 10.0);
        assert!(
            c3.world.start_pose[2] < 0.0,
            "turned to the lamp on its right"
        );
        assert_eq!(start_pose(&base, 0), [0.0, 0.0, 0.0]);
        c3.validate().expect("a valid robot");
    }

    #[test]
    fn alone_fleets_are_the_first_robots_of_the_alone_group_and_the_verdict_says_so() {
        let slow = runs(&[200, 100, 80, 70, 60, 60, 60, 60, 60, 60]);
        let fast = runs(&[100, 60, 60, 60, 60, 60, 60, 60, 60, 60]);
        let alone = vec![vec![slow.clone(), slow.clone()], vec![slow.clone(), slow]];
        let shared = vec![
            vec![vec![fast.clone(), fast.clone()]],
            vec![vec![fast.clone(), fast]],
        ];
        let r = results(&[1, 2], &alone, &shared);
        // healthy: 1 alone, 2 alone, 2 sharing; one faulty: 1 alone (faulty), 2 alone
        // (faulty, healthy), 2 sharing (faulty, healthy).
        assert_eq!(r.len(), 8);
        assert_eq!(reaches_level(&r[0].stats), Some(5));
        assert_eq!(reaches_level(&r[2].stats), Some(2));
        let text = verdict(&r, &[1, 2], 1, 10);
        assert!(text.contains("paper's level at episode 2"), "{text}");
        assert!(text.contains("(0.79 x alone)"), "{text}");
        let table = csv(&r);
        assert_eq!(table.lines().next(), Some(HEADER));
        assert!(table.contains("healthy,2,on,all,1,2,100.000,0.000,0.0000,0.0000,0"));
    }
}
