//! Another user naming a robot of theirs like the owner's, or making the folder a run
//! would write into: the owner's commands reach the owner's robot or refuse, naming what
//! belongs to whom, and never follow, write into or remove what that user made.
//!
//! Root's iceoryx2 folders are 0750, so uid 65534 cannot create a node in them at all:
//! the impostor's set is started here and its files, registry entry among them, handed to
//! uid 65534 with `chown` — what the owner's commands judge by is the owner of each file.
//! The folders are made by uid 65534 itself (`setpriv`).

use std::os::unix::fs::chown;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use phototaxis_runtime::ipc::{alive_node_names, alive_nodes, leftover_files};
use phototaxis_runtime::registry::every_entry;
use phototaxis_system_tests::*;
use phototaxis_types::names;

const BOUND: Duration = Duration::from_secs(30);
const NOBODY: u32 = 65534;

fn require_root_and_setpriv() {
    let root = phototaxis_runtime::owner::my_uid() == 0;
    let setpriv = Command::new("setpriv").arg("--version").output().is_ok();
    assert!(
        root && setpriv,
        "this test needs root and setpriv (util-linux) to play another uid"
    );
}

fn phototaxis(args: &[&str]) -> Output {
    Command::new(bin("phototaxis"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run phototaxis")
}

fn said(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// Hands `path` (and what is below it) to uid 65534.
fn give_to_nobody(path: &Path) {
    let _ = chown(path, Some(NOBODY), Some(NOBODY));
    if path.is_dir() {
        for entry in std::fs::read_dir(path).expect("read dir").flatten() {
            give_to_nobody(&entry.path());
        }
    }
}

/// The names of the tool nodes a `phototaxis` process of `pid` has under `prefix`.
fn tools_of(pid: u32, prefix: &str) -> Vec<String> {
    alive_node_names(prefix)
        .unwrap_or_default()
        .into_iter()
        .filter(|n| n.starts_with("phototaxis-tool/") && n.ends_with(&format!("-{pid}")))
        .collect()
}

/// Starts `phototaxis VERB --robot ROBOT ARGS` and reports which prefix its tool node
/// joined within the bound (then ends it).
fn prefix_joined(verb: &str, robot: &str, args: &[&str], prefixes: [&str; 2]) -> [usize; 2] {
    let mut child = Command::new(bin("phototaxis"))
        .arg(verb)
        .args(["--robot", robot])
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start phototaxis");
    let pid = child.id();
    let mut seen = [0, 0];
    wait_until(BOUND, || {
        seen = prefixes.map(|p| tools_of(pid, p).len());
        seen != [0, 0] || matches!(child.try_wait(), Ok(Some(_)))
    });
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(pid as i32),
        nix::sys::signal::Signal::SIGINT,
    );
    let ended = wait_until(BOUND, || matches!(child.try_wait(), Ok(Some(_))));
    if !ended {
        let _ = child.kill();
    }
    let _ = child.wait();
    seen
}

#[test]
fn an_impostors_robot_of_the_same_name_is_never_followed() {
    require_root_and_setpriv();
    let robot = unique_robot("twin");
    let owner_prefix = names::default_prefix(&robot);
    let evil_prefix = format!("evil{}_", std::process::id());
    let dir = tempfile::tempdir().expect("temp dir");
    let evil_config = dir.path().join("impostor.toml");
    std::fs::write(
        &evil_config,
        format!("robot = \"{robot}\"\n[ipc]\nprefix = \"{evil_prefix}\"\n"),
    )
    .expect("write the impostor's config");

    let owner = LauncherGuard::realtime(&robot, 50);
    owner.wait_up(BOUND);
    let config_arg = evil_config.display().to_string();
    let impostor = LauncherGuard::run(
        &robot,
        &[
            "--config",
            &config_arg,
            "--clock",
            "realtime",
            "--period-ms",
            "50",
            "--episodes",
            "1000",
        ],
    );
    let up = wait_until(BOUND, || {
        alive_nodes(&robot, &evil_prefix).is_ok_and(|n| n.len() >= 6)
    });
    assert!(up, "the impostor's set did not come up");
    // The impostor's entry and files, as uid 65534 would have made them.
    let entries = every_entry().expect("the registry");
    let evil_entry = entries
        .iter()
        .find(|e| e.robot == robot && e.prefix == evil_prefix)
        .unwrap_or_else(|| panic!("no impostor entry among {entries:?}"))
        .clone();
    give_to_nobody(&evil_entry.entry);
    let evil_files = leftover_files(&evil_prefix);
    for file in &evil_files {
        give_to_nobody(file);
    }
    let named: Vec<_> = every_entry()
        .expect("the registry")
        .into_iter()
        .filter(|e| e.robot == robot && e.alive)
        .map(|e| (e.prefix, e.owner))
        .collect();
    assert_eq!(named.len(), 2, "two live entries named {robot}: {named:?}");

    // With both running, every tool of the owner's lands on the owner's robot.
    let prefixes = [owner_prefix.as_str(), evil_prefix.as_str()];
    let mcap = dir.path().join("owner.mcap").display().to_string();
    for (verb, args) in [
        ("echo", vec!["sample"]),
        ("record", vec!["--out", mcap.as_str()]),
    ] {
        let seen = prefix_joined(verb, &robot, &args, prefixes);
        assert_eq!(
            seen,
            [1, 0],
            "{verb}: tool nodes under [the owner's, the impostor's] prefix"
        );
    }
    let status = phototaxis(&["status", "--robot", &robot, "--json"]);
    let doc: serde_json::Value =
        serde_json::from_slice(&status.stdout).unwrap_or_else(|_| panic!("{}", said(&status)));
    assert_eq!(doc["launcher_pid"], owner.pid(), "status answered by {doc}");
    let list = phototaxis(&["list", "--json"]);
    let doc: serde_json::Value =
        serde_json::from_slice(&list.stdout).unwrap_or_else(|_| panic!("{}", said(&list)));
    let listed: Vec<&serde_json::Value> = doc["robots"]
        .as_array()
        .expect("robots")
        .iter()
        .filter(|r| r["robot"] == robot.as_str())
        .collect();
    assert_eq!(listed.len(), 1, "list shows {listed:?}");
    assert_eq!(listed[0]["prefix"], owner_prefix.as_str());

    // The owner's robot gone, only the impostor's has the name: refused, naming it.
    let owner = owner.interrupt(BOUND);
    drop(owner);
    let entry = evil_entry.entry.display().to_string();
    for args in [
        vec!["echo", "--robot", &robot, "sample", "--count", "1"],
        vec!["record", "--robot", &robot, "--out", &mcap],
    ] {
        let output = phototaxis(&args);
        let text = said(&output);
        assert!(!output.status.success(), "{args:?} worked: {text}");
        for part in [
            format!("robot {robot:?}: its registry entry {entry}"),
            "belongs to uid 65534, not to you (uid 0)".to_string(),
        ] {
            assert!(text.contains(&part), "{args:?}: no {part:?} in: {text}");
        }
    }
    // Told the impostor's prefix outright, the owner's commands refuse its files.
    for verb in ["status", "stop"] {
        let output = phototaxis(&[verb, "--robot", &robot, "--config", &config_arg]);
        let text = said(&output);
        assert!(!output.status.success(), "{verb} worked: {text}");
        assert!(
            text.contains(&format!("iceoryx2 file of prefix {evil_prefix:?}"))
                && text.contains("belongs to uid 65534, not to you (uid 0)"),
            "{verb}: {text}"
        );
    }
    // ...and `run` under it ends, removes or writes nothing of the impostor's.
    let out = dir.path().join("owner-run");
    let output = phototaxis(&[
        "run",
        "--config",
        &config_arg,
        "--out",
        &out.display().to_string(),
        "--episodes",
        "1",
    ]);
    let text = said(&output);
    assert!(
        !output.status.success(),
        "run under the impostor's prefix: {text}"
    );
    assert!(text.contains("belongs to uid 65534"), "run: {text}");
    assert!(!out.exists(), "run made its folder before refusing");
    let alive = alive_nodes(&robot, &evil_prefix).unwrap_or_default();
    assert!(
        alive.len() >= 6,
        "the impostor's set was disturbed: {alive:?}"
    );
    eprintln!(
        "{} files of the impostor handed to uid 65534; echo and record joined the owner's \
         prefix only, status and list showed the owner's robot; alone, the impostor was \
         refused by echo, record, status, stop and run",
        evil_files.len()
    );
    drop(impostor);
    let gone = wait_until(BOUND, || leftover_files(&evil_prefix).is_empty());
    assert!(
        gone,
        "the impostor's files are left: {:?}",
        leftover_files(&evil_prefix)
    );
    assert_no_leftovers(&robot);
}

/// `program args` as uid and gid 65534.
fn as_nobody(program: &str, args: &[&str]) {
    let status = Command::new("setpriv")
        .args([
            "--reuid",
            "65534",
            "--regid",
            "65534",
            "--clear-groups",
            program,
        ])
        .args(args)
        .status()
        .expect("setpriv");
    assert!(status.success(), "as nobody: {program} {args:?}");
}

/// Every file below `dir` with its content.
fn contents(dir: &Path) -> Vec<(PathBuf, Vec<u8>, u32)> {
    use std::os::unix::fs::MetadataExt;
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let meta = std::fs::symlink_metadata(&d).expect("metadata");
        found.push((d.clone(), Vec::new(), meta.uid()));
        for entry in std::fs::read_dir(&d).expect("read dir").flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let uid = entry.metadata().expect("metadata").uid();
                found.push((path.clone(), std::fs::read(&path).expect("read"), uid));
            }
        }
    }
    found.sort();
    found
}

#[test]
fn folders_another_user_made_are_refused_before_anything_is_written() {
    require_root_and_setpriv();
    use std::os::unix::fs::PermissionsExt;
    let robot = unique_robot("folder");
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o1777)).expect("chmod");
    // Nobody's run folder, with a config and an episode log of nobody's in it.
    let theirs = dir.path().join("theirs");
    let theirs_arg = theirs.display().to_string();
    as_nobody("mkdir", &["-p", &format!("{theirs_arg}/state")]);
    as_nobody("sh", &["-c", &format!("echo forged > {theirs_arg}/config.toml; echo x > {theirs_arg}/state/learner.checkpoint.toml")]);
    // Nobody's fleet folder, one robot's run folder in it.
    let fleet_out = dir.path().join("fleet-out");
    let fleet_arg = fleet_out.display().to_string();
    as_nobody("mkdir", &["-p", &format!("{fleet_arg}/{robot}")]);
    let before = [contents(&theirs), contents(&fleet_out)];

    let run = phototaxis(&[
        "run",
        "--robot",
        &robot,
        "--episodes",
        "1",
        "--out",
        &theirs_arg,
    ]);
    let text = said(&run);
    assert!(!run.status.success(), "run into nobody's folder: {text}");
    let expected = format!("run folder {theirs_arg}: it belongs to uid 65534, not to you (uid 0)");
    assert!(text.contains(&expected), "run: no {expected:?} in: {text}");

    let deeper = theirs.join("mine");
    let run = phototaxis(&[
        "run",
        "--robot",
        &robot,
        "--episodes",
        "1",
        "--out",
        &deeper.display().to_string(),
    ]);
    let text = said(&run);
    assert!(
        !run.status.success(),
        "run into a folder made in nobody's: {text}"
    );
    let expected = format!("would be made in {theirs_arg}: it belongs to uid 65534");
    assert!(
        text.contains(&expected),
        "run below: no {expected:?} in: {text}"
    );

    let fleet_file = dir.path().join("fleet.toml");
    std::fs::write(
        &fleet_file,
        format!("[fleet]\nout = \"{fleet_arg}\"\n[defaults]\nrun.episodes = 1\n[[robot]]\nname = \"{robot}\"\n"),
    )
    .expect("write the fleet file");
    let up = phototaxis(&["up", &fleet_file.display().to_string()]);
    let text = said(&up);
    assert!(
        !up.status.success(),
        "up into nobody's fleet folder: {text}"
    );
    let expected = format!("fleet folder {fleet_arg}: it belongs to uid 65534, not to you (uid 0)");
    assert!(text.contains(&expected), "up: no {expected:?} in: {text}");

    let after = [contents(&theirs), contents(&fleet_out)];
    assert_eq!(before, after, "nobody's folders were changed");
    eprintln!(
        "run (into and below nobody's folder) and up (into nobody's fleet folder) refused; \
         {} files and folders of nobody's unchanged",
        before[0].len() + before[1].len()
    );
    assert_no_leftovers(&robot);
}

/// A file of a fleet's learning stream that another user of the host made first: the
/// learner refuses the stream, naming the file, and the robot learns alone (its run ends
/// with every episode), so no weights of that user's reach its merge.
#[test]
fn a_fleet_stream_another_user_made_is_refused_and_the_robot_learns_alone() {
    require_root_and_setpriv();
    let fleet = format!("fi{}", std::process::id());
    let planted = Path::new("/dev/shm").join(format!("pxf_{fleet}_planted"));
    std::fs::write(&planted, b"").expect("plant a file");
    give_to_nobody(&planted);
    struct Removed<'a>(&'a Path);
    impl Drop for Removed<'_> {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(self.0);
        }
    }
    let _planted = Removed(&planted);

    let dir = tempfile::tempdir().expect("temp dir");
    let config = dir.path().join("config.toml");
    std::fs::write(
        &config,
        format!("[learner.share]\nfleet = {fleet:?}\nindex = 0\nrobots = 2\n"),
    )
    .expect("write the config");
    let robot = unique_robot("fli");
    let out = dir.path().join("run");
    let run = phototaxis(&[
        "run",
        "--robot",
        &robot,
        "--config",
        &config.display().to_string(),
        "--episodes",
        "3",
        "--out",
        &out.display().to_string(),
    ]);
    let text = said(&run);
    assert!(run.status.success(), "the run failed: {text}");
    assert!(
        text.contains("cannot open fleet") && text.contains("belongs to uid 65534"),
        "the learner did not refuse the planted fleet stream: {text}"
    );
    assert!(
        text.contains(&planted.display().to_string()),
        "the refusal does not name {}: {text}",
        planted.display()
    );
    assert_eq!(
        std::fs::metadata(&planted).map(|m| m.len()).ok(),
        Some(0),
        "the planted file was written to"
    );
}
