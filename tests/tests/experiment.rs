//! `phototaxis experiment paper` through the process set: a small experiment writes a CSV
//! and plots consistent with the table it printed.

use phototaxis_system_tests::*;

#[test]
fn a_small_paper_experiment_writes_csv_plots_and_criteria_consistent_with_its_table() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().to_string_lossy().into_owned();
    let stdout = phototaxis_ok(&[
        "experiment",
        "paper",
        "--runs",
        "3",
        "--episodes",
        "3",
        "--seed",
        "7",
        "--out",
        &dir,
    ]);
    let csv = std::fs::read_to_string(out.path().join("paper.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("case,episode,runs,mean_steps,sd_steps,mean_resets,sd_resets,capped_episodes")
    );
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert_eq!(rows.len(), 9, "3 cases x 3 episodes: {csv}");
    for case in ["no-fault", "fault-from-start", "fault-from-episode-4"] {
        assert_eq!(rows.iter().filter(|r| r[0] == case).count(), 3, "{case}");
    }
    // Every row's means appear in the printed table, rounded as printed.
    let table_rows: Vec<&str> = stdout
        .lines()
        .filter(|l| l.contains(" | ") && l.trim_start().starts_with(|c: char| c.is_ascii_digit()))
        .collect();
    assert_eq!(table_rows.len(), 3, "{stdout}");
    for row in &rows {
        assert_eq!(row[2], "3", "runs per episode: {row:?}");
        let episode: usize = row[1].parse().unwrap();
        let mean_steps: f64 = row[3].parse().unwrap();
        let line = table_rows[episode - 1];
        assert!(
            line.contains(&format!("{mean_steps:.1}")),
            "mean {mean_steps:.1} of {row:?} not in {line:?}"
        );
    }
    // The no-fault case and the fault-from-episode-4 case are the same runs until episode 4.
    let same: Vec<_> = rows
        .iter()
        .filter(|r| r[0] == "no-fault")
        .map(|r| r[3..].to_vec())
        .collect();
    let later: Vec<_> = rows
        .iter()
        .filter(|r| r[0] == "fault-from-episode-4")
        .map(|r| r[3..].to_vec())
        .collect();
    assert_eq!(
        same, later,
        "episodes 1-3 do not depend on a fault from episode 4"
    );
    for png in ["fig3.png", "fig4.png"] {
        let bytes = std::fs::read(out.path().join(png)).unwrap();
        assert!(
            bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 10_000,
            "{png}: {} bytes",
            bytes.len()
        );
    }
    let criteria = std::fs::read_to_string(out.path().join("criteria.txt")).unwrap();
    assert_eq!(
        criteria.lines().filter(|l| l.starts_with('[')).count(),
        12,
        "{criteria}"
    );
    assert!(
        criteria.contains("not evaluated: fewer than 10 episodes"),
        "{criteria}"
    );
    assert!(
        stdout.contains("steps/s through the process set"),
        "{stdout}"
    );
}
