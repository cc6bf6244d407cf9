//! The paper's experiment: three cases (no fault; left sensor x 0.1 from the start; from
//! episode 4), N runs each, aggregated per episode, and the 12 criteria of
//! the reference world (`docs/paper.md`) that say whether Fig. 3 and Fig. 4 are reproduced;
//! and the same three cases with the delayed-reward learner ([`delayed`]).
//!
//! This module only aggregates and judges; the runs themselves go through the process set
//! (`phototaxis experiment paper`) or, for fast statistics in tests, the in-process path.

pub mod delayed;
pub mod fleet;
pub mod inprocess;
pub mod plots;

use phototaxis_runtime::decimals::decimals;
use std::fmt::Write as _;

use serde::Serialize;

use phototaxis_types::config::{Algorithm, Channel, FaultConfig, RobotConfig};

/// One case of the experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Case {
    NoFault,
    FaultFromStart,
    FaultFromEpisode4,
    /// Beyond the paper: the lamp moves to [`MOVED_LAMP`] from episode [`LAMP_MOVES_FROM`] on.
    LampMoves,
    /// Beyond the paper: the paper's three cases with the delayed-reward learner
    /// (`learner.algorithm = "sarsa-lambda"`).
    DelayedNoFault,
    DelayedFaultFromStart,
    DelayedFaultFromEpisode4,
}

/// Where the lamp moves in the moving-lamp experiment: ahead and to the left of the start.
pub const MOVED_LAMP: [f64; 2] = [100.0, 45.0];
/// The first episode with the lamp at [`MOVED_LAMP`] (it moves after episode 5).
pub const LAMP_MOVES_FROM: u32 = 6;

impl Case {
    /// The paper's three cases.
    pub const ALL: [Case; 3] = [Case::NoFault, Case::FaultFromStart, Case::FaultFromEpisode4];
    /// The moving-lamp experiment: the lamp stays (no fault) or moves.
    pub const MOVING_LAMP: [Case; 2] = [Case::NoFault, Case::LampMoves];
    /// The delayed-reward experiment: the paper's cases with the paper's learner, then
    /// with the delayed-reward learner.
    pub const DELAYED_REWARD: [Case; 6] = [
        Case::NoFault,
        Case::FaultFromStart,
        Case::FaultFromEpisode4,
        Case::DelayedNoFault,
        Case::DelayedFaultFromStart,
        Case::DelayedFaultFromEpisode4,
    ];

    /// The paper's case a delayed-reward case repeats (itself for the others).
    pub fn paper_twin(self) -> Case {
        match self {
            Case::DelayedNoFault => Case::NoFault,
            Case::DelayedFaultFromStart => Case::FaultFromStart,
            Case::DelayedFaultFromEpisode4 => Case::FaultFromEpisode4,
            other => other,
        }
    }

    /// The case is run by the delayed-reward learner.
    pub fn is_delayed(self) -> bool {
        self.paper_twin() != self
    }

    pub fn name(self) -> &'static str {
        match self {
            Case::NoFault => "no-fault",
            Case::FaultFromStart => "fault-from-start",
            Case::FaultFromEpisode4 => "fault-from-episode-4",
            Case::LampMoves => "lamp-moves",
            Case::DelayedNoFault => "delayed-no-fault",
            Case::DelayedFaultFromStart => "delayed-fault-from-start",
            Case::DelayedFaultFromEpisode4 => "delayed-fault-from-episode-4",
        }
    }

    /// The paper's faulty left sensor for this case, and the delayed-reward learner for
    /// the delayed cases.
    pub fn apply(self, config: &mut RobotConfig) {
        if self.is_delayed() {
            config.learner.algorithm = Algorithm::SarsaLambda;
            return self.paper_twin().apply(config);
        }
        let from_episode = match self {
            Case::NoFault => return,
            Case::LampMoves => {
                config.world.lamp_moves = Some(phototaxis_types::config::LampMove {
                    from_episode: LAMP_MOVES_FROM,
                    position: MOVED_LAMP,
                });
                return;
            }
            Case::FaultFromStart => 1,
            Case::FaultFromEpisode4 => 4,
            Case::DelayedNoFault | Case::DelayedFaultFromStart | Case::DelayedFaultFromEpisode4 => {
                unreachable!("a delayed case applies its paper twin")
            }
        };
        config.sensor.faults = vec![FaultConfig {
            channel: Channel::Left,
            gain: 0.1,
            from_episode,
        }];
    }
}

/// One episode of one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Episode {
    pub steps: u32,
    pub resets: u32,
    pub capped: bool,
}

/// Mean and sample standard deviation.
fn mean_sd(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// Per-episode statistics of one case.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeStats {
    pub episode: u32,
    pub runs: u32,
    pub mean_steps: f64,
    pub sd_steps: f64,
    pub mean_resets: f64,
    pub sd_resets: f64,
    pub capped: u32,
}

/// Aggregates the runs of one case (each run a list of episodes in order).
pub fn aggregate(runs: &[Vec<Episode>]) -> Vec<EpisodeStats> {
    let episodes = runs.iter().map(Vec::len).max().unwrap_or(0);
    (0..episodes)
        .map(|e| {
            let present: Vec<&Episode> = runs.iter().filter_map(|r| r.get(e)).collect();
            let steps: Vec<f64> = present.iter().map(|x| x.steps as f64).collect();
            let resets: Vec<f64> = present.iter().map(|x| x.resets as f64).collect();
            let (mean_steps, sd_steps) = mean_sd(&steps);
            let (mean_resets, sd_resets) = mean_sd(&resets);
            EpisodeStats {
                episode: e as u32 + 1,
                runs: present.len() as u32,
                mean_steps,
                sd_steps,
                mean_resets,
                sd_resets,
                capped: present.iter().filter(|x| x.capped).count() as u32,
            }
        })
        .collect()
}

/// The experiment's results: statistics per case.
#[derive(Debug, Clone, PartialEq)]
pub struct Results {
    pub cases: Vec<(Case, Vec<EpisodeStats>)>,
}

impl Results {
    pub fn case(&self, case: Case) -> &[EpisodeStats] {
        self.cases
            .iter()
            .find(|(c, _)| *c == case)
            .map(|(_, s)| s.as_slice())
            .unwrap_or(&[])
    }

    /// `paper.csv` (and the moving-lamp experiment's CSV): a line per case and episode.
    pub fn csv(&self) -> String {
        let mut writer = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(Vec::new());
        self.write_csv(&mut writer)
            .expect("rows of numbers always go into memory");
        let bytes = writer.into_inner().expect("memory takes every byte");
        String::from_utf8(bytes).expect("every field is UTF-8")
    }

    fn write_csv(&self, writer: &mut csv::Writer<Vec<u8>>) -> csv::Result<()> {
        writer.write_record(CsvRow::HEADER.split(','))?;
        for (case, stats) in &self.cases {
            for s in stats {
                writer.serialize(CsvRow {
                    case: case.name(),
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
    }

    /// The table the command prints: mean ± SD of steps and resets per episode and case.
    pub fn table(&self) -> String {
        let mut out = String::from("episode");
        for (case, _) in &self.cases {
            let _ = write!(out, " | {:^28}", case.name());
        }
        out.push('\n');
        out.push_str("       ");
        for _ in &self.cases {
            let _ = write!(out, " | {:>13} {:>14}", "steps", "resets");
        }
        out.push('\n');
        let episodes = self.cases.iter().map(|(_, s)| s.len()).max().unwrap_or(0);
        for e in 0..episodes {
            let _ = write!(out, "{:>7}", e + 1);
            for (_, stats) in &self.cases {
                match stats.get(e) {
                    Some(s) => {
                        let _ = write!(
                            out,
                            " | {:>7.1} ± {:>5.1} {:>5.2} ± {:>4.2}",
                            s.mean_steps, s.sd_steps, s.mean_resets, s.sd_resets
                        );
                    }
                    None => out.push_str(" |                             "),
                }
            }
            out.push('\n');
        }
        out
    }
}

/// One line of the experiment's CSV: mean steps with 3 decimals, mean resets (a fraction of
/// one per run) with 4.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct CsvRow {
    case: &'static str,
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

impl CsvRow {
    /// The header, written even when there is no row; the field names.
    const HEADER: &'static str =
        "case,episode,runs,mean_steps,sd_steps,mean_resets,sd_resets,capped_episodes";
}

/// One criterion of the reference world (docs/paper.md) and whether it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Criterion {
    pub number: u32,
    pub text: &'static str,
    pub holds: bool,
    pub figures: String,
}

/// Evaluates the 12 criteria; needs 10 episodes per case (else every criterion fails and
/// says so).
pub fn criteria(results: &Results) -> Vec<Criterion> {
    let nf = results.case(Case::NoFault);
    let fs = results.case(Case::FaultFromStart);
    let f4 = results.case(Case::FaultFromEpisode4);
    let complete = [nf, fs, f4].iter().all(|c| c.len() >= 10);
    let steps = |c: &[EpisodeStats], e: usize| c.get(e - 1).map_or(f64::NAN, |s| s.mean_steps);
    let resets = |c: &[EpisodeStats], e: usize| c.get(e - 1).map_or(f64::NAN, |s| s.mean_resets);
    let mean_of = |c: &[EpisodeStats], from: usize, to: usize| {
        (from..=to).map(|e| steps(c, e)).sum::<f64>() / (to - from + 1) as f64
    };
    let total = |c: &[EpisodeStats]| (1..=10).map(|e| steps(c, e)).sum::<f64>();
    let mut out = Vec::new();
    let mut add = |number, text, holds: bool, figures: String| {
        out.push(Criterion {
            number,
            text,
            holds: holds && complete,
            figures,
        });
    };
    let ratios: Vec<f64> = [nf, fs, f4]
        .iter()
        .map(|c| steps(c, 1) / steps(c, 10))
        .collect();
    add(
        1,
        "every case: episode 1 mean >= 1.8 x episode 10 mean",
        ratios.iter().all(|r| *r >= 1.8),
        format!(
            "ratios {:.2} / {:.2} / {:.2}",
            ratios[0], ratios[1], ratios[2]
        ),
    );
    add(
        2,
        "no fault, episode 1 mean between 90 and 200",
        (90.0..=200.0).contains(&steps(nf, 1)),
        format!("{:.1}", steps(nf, 1)),
    );
    add(
        3,
        "episode 10: no fault <= 65, fault from start <= 85, fault from episode 4 <= 85",
        steps(nf, 10) <= 65.0 && steps(fs, 10) <= 85.0 && steps(f4, 10) <= 85.0,
        format!(
            "{:.1} / {:.1} / {:.1}",
            steps(nf, 10),
            steps(fs, 10),
            steps(f4, 10)
        ),
    );
    let highest = [nf, fs, f4]
        .iter()
        .flat_map(|c| c.iter().map(|s| s.mean_steps))
        .fold(f64::MIN, f64::max);
    add(
        4,
        "no episode mean above 220",
        highest <= 220.0,
        format!("highest {highest:.1}"),
    );
    add(
        5,
        "fault from start, total over episodes 1-10 >= 1.15 x the no-fault total",
        total(fs) >= 1.15 * total(nf),
        format!(
            "{:.1} vs {:.1} ({:.2} x)",
            total(fs),
            total(nf),
            total(fs) / total(nf)
        ),
    );
    add(
        6,
        "fault from start still improving: mean of episodes 8-10 < mean of episodes 4-6",
        mean_of(fs, 8, 10) < mean_of(fs, 4, 6),
        format!("{:.1} vs {:.1}", mean_of(fs, 8, 10), mean_of(fs, 4, 6)),
    );
    add(
        7,
        "fault from episode 4: episode 4 >= 1.5 x episode 3 and >= episode 3 + 30",
        steps(f4, 4) >= 1.5 * steps(f4, 3) && steps(f4, 4) >= steps(f4, 3) + 30.0,
        format!(
            "episode 4 {:.1}, episode 3 {:.1}",
            steps(f4, 4),
            steps(f4, 3)
        ),
    );
    add(
        8,
        "recovery: episode 6 <= 0.8 x episode 4 and episode 10 <= 0.6 x episode 4",
        steps(f4, 6) <= 0.8 * steps(f4, 4) && steps(f4, 10) <= 0.6 * steps(f4, 4),
        format!(
            "episode 4 {:.1}, 6 {:.1}, 10 {:.1}",
            steps(f4, 4),
            steps(f4, 6),
            steps(f4, 10)
        ),
    );
    let floor = |v: f64| v.max(0.05);
    add(9, "fault from episode 4: resets in episode 4 >= 3 x its episode 3 and >= 3 x no-fault episode 4 (floor 0.05 per run)",
        resets(f4, 4) >= 3.0 * floor(resets(f4, 3)) && resets(f4, 4) >= 3.0 * floor(resets(nf, 4)),
        format!("{:.3} vs {:.3} and {:.3} per run", resets(f4, 4), resets(f4, 3), resets(nf, 4)));
    add(
        10,
        "fault from episode 4: fewer resets in episode 5 than in episode 4",
        resets(f4, 5) < resets(f4, 4),
        format!("{:.3} vs {:.3} per run", resets(f4, 5), resets(f4, 4)),
    );
    add(
        11,
        "fault from episode 4: episode-4 resets between 6 and 30 per 10 runs",
        (6.0..=30.0).contains(&(10.0 * resets(f4, 4))),
        // Two decimals: at 200 runs a reset is 0.05 per 10 runs, so a figure past its
        // bound never prints as the bound.
        format!("{:.2} per 10 runs", 10.0 * resets(f4, 4)),
    );
    let worst = (6..=10)
        .map(|e| 10.0 * resets(nf, e))
        .fold(f64::MIN, f64::max);
    add(
        12,
        "no fault: episodes 6-10 each at most 2 resets per 10 runs",
        worst <= 2.0,
        format!("at most {worst:.2} per 10 runs"),
    );
    if !complete {
        for c in &mut out {
            c.figures
                .push_str(" (not evaluated: fewer than 10 episodes)");
        }
    }
    out
}

/// `criteria.txt`.
pub fn criteria_text(criteria: &[Criterion], runs: u32) -> String {
    let held = criteria.iter().filter(|c| c.holds).count();
    let mut out = format!(
        "{held} of {} criteria of docs/paper.md hold at {runs} runs per case\n",
        criteria.len()
    );
    if runs < 200 {
        out.push_str(
            "(the criteria are meant for at least 200 runs per case; fewer runs are noisy)\n",
        );
    }
    for c in criteria {
        let _ = writeln!(
            out,
            "[{}] {:>2}. {}: {}",
            if c.holds { "holds" } else { "FAILS" },
            c.number,
            c.text,
            c.figures
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aggregation_gives_mean_and_sample_sd() {
        let runs = vec![
            vec![
                Episode {
                    steps: 10,
                    resets: 0,
                    capped: false,
                },
                Episode {
                    steps: 4,
                    resets: 1,
                    capped: false,
                },
            ],
            vec![Episode {
                steps: 20,
                resets: 2,
                capped: true,
            }],
        ];
        let stats = aggregate(&runs);
        assert_eq!(stats.len(), 2);
        assert_eq!(
            (stats[0].runs, stats[0].mean_steps, stats[0].capped),
            (2, 15.0, 1)
        );
        assert!((stats[0].sd_steps - 50f64.sqrt()).abs() < 1e-12);
        assert_eq!(
            (stats[1].runs, stats[1].mean_steps, stats[1].sd_steps),
            (1, 4.0, 0.0)
        );
    }

    #[test]
    fn the_csv_has_a_line_per_case_and_episode_under_the_rows_field_names() {
        let stats = EpisodeStats {
            episode: 3,
            runs: 200,
            mean_steps: 57.125,
            sd_steps: 2.0 / 3.0,
            mean_resets: 0.015,
            sd_resets: 0.121_655_250_605_964,
            capped: 1,
        };
        let results = Results {
            cases: vec![
                (Case::NoFault, vec![stats.clone()]),
                (Case::LampMoves, vec![]),
            ],
        };
        assert_eq!(
            results.csv(),
            format!(
                "{}\nno-fault,3,200,57.125,0.667,0.0150,0.1217,1\n",
                CsvRow::HEADER
            )
        );
        assert_eq!(
            Results { cases: vec![] }.csv(),
            format!("{}\n", CsvRow::HEADER)
        );
        let mut writer = csv::Writer::from_writer(Vec::new());
        writer
            .serialize(CsvRow {
                case: "no-fault",
                episode: 1,
                runs: 1,
                mean_steps: 0.0,
                sd_steps: 0.0,
                mean_resets: 0.0,
                sd_resets: 0.0,
                capped_episodes: 0,
            })
            .unwrap();
        let text = String::from_utf8(writer.into_inner().unwrap()).unwrap();
        assert_eq!(text.lines().next(), Some(CsvRow::HEADER));
    }
}
