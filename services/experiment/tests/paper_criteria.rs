//! The reference model reproduces the paper: all 12 criteria of docs/paper.md at 200
//! runs per case, on the library path (the same code the processes run; the experiment
//! command runs the same through the process set).

use phototaxis_experiment::inprocess;
use phototaxis_experiment::{self as experiment, Case, Episode, Results};
use phototaxis_types::config::RobotConfig;

#[test]
fn all_twelve_criteria_hold_at_200_runs() {
    let runs = 200;
    let mut cases = Vec::new();
    for case in Case::ALL {
        let per_run: Vec<Vec<Episode>> = (0..runs)
            .map(|run| {
                let mut config = RobotConfig::default();
                config.run.seed = 1000 + run;
                case.apply(&mut config);
                inprocess::run(&config)
                    .0
                    .iter()
                    .map(|s| Episode {
                        steps: s.steps,
                        resets: s.resets,
                        capped: s.capped != 0,
                    })
                    .collect()
            })
            .collect();
        cases.push((case, experiment::aggregate(&per_run)));
    }
    let results = Results { cases };
    let criteria = experiment::criteria(&results);
    let text = experiment::criteria_text(&criteria, runs as u32);
    eprintln!("{}\n{text}", results.table());
    assert!(criteria.iter().all(|c| c.holds), "{text}");
}
