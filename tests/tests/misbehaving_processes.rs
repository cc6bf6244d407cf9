//! Misbehaving processes, the fixtures of `tests/fixtures/` started in place of a process
//! of the set through `[supervisor.executables]`: what the set does with a process that
//! refuses its config.

use std::time::Duration;

use phototaxis_system_tests::*;
use phototaxis_types::{exit, Role};

const BOUND: Duration = Duration::from_secs(60);

#[test]
fn a_process_that_refuses_its_config_is_not_restarted_and_the_set_says_why() {
    let fixture = "fixture-bad-config";
    for role in [Role::Sensor, Role::Watchdog] {
        let robot = unique_robot(&format!("bad-config-{}", role.as_str()));
        let config = FixtureConfig::new(&[(role, fixture)], "", "");
        let mut args = config.run_args();
        args.extend(["--episodes", "2"].map(String::from));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let mut set = LauncherGuard::run(&robot, &args);
        let (status, _, stderr) = set.wait(BOUND);
        assert_eq!(
            status.code(),
            Some(exit::RUNTIME_FAILURE),
            "{role}: {stderr}"
        );
        assert!(
            stderr.contains(&format!(
                "{role} ({fixture}) exit status 2 (invalid configuration) before it was ready"
            )) && stderr.contains("this configuration is refused"),
            "{role}: the set did not say which process refused what:\n{stderr}"
        );
        let starts = fixture_starts(set.out.path(), fixture, role);
        assert_eq!(starts.len(), 1, "{role} was restarted: {starts:?}");
        assert_no_leftovers(&robot);
    }
}
