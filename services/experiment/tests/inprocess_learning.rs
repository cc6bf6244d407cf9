//! The learner learns on the reference world (library path, many seeds).

use phototaxis_experiment::inprocess;
use phototaxis_types::config::RobotConfig;

fn mean_steps_per_episode(seeds: std::ops::RangeInclusive<u64>) -> Vec<f64> {
    let n = seeds.clone().count() as f64;
    let mut sums = [0.0; 10];
    for seed in seeds {
        let mut config = RobotConfig::default();
        config.run.seed = seed;
        let (summaries, _) = inprocess::run(&config);
        assert_eq!(summaries.len(), 10);
        for s in &summaries {
            sums[s.episode as usize - 1] += s.steps as f64;
        }
    }
    sums.iter().map(|s| s / n).collect()
}

#[test]
fn steps_to_goal_fall_over_ten_episodes() {
    let means = mean_steps_per_episode(1..=40);
    eprintln!("mean steps per episode over seeds 1..=40: {means:.1?}");
    let late = (means[7] + means[8] + means[9]) / 3.0;
    assert!(
        means[0] >= 1.8 * late,
        "episode 1 {:.1} vs episodes 8-10 {late:.1}",
        means[0]
    );
}
