//! A fleet file written by a test, brought up with `phototaxis up` and down again; dropping
//! the guard brings down whatever still runs and removes the robots' files, so a failing
//! test leaves no robot behind. (`up` starts each robot in a process group of its own,
//! outside the test's tied children.)

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use phototaxis_runtime::ipc;
use phototaxis_types::names;

use crate::{bin, unique_robot, TiedCommand};

/// A fleet file of robots with names of the test's own.
#[derive(Debug)]
pub struct FleetGuard {
    pub dir: tempfile::TempDir,
    pub file: PathBuf,
    /// In the file's order.
    pub robots: Vec<String>,
}

impl FleetGuard {
    /// Writes a fleet file: `head` (its `[fleet]` and `[defaults]` tables), then one
    /// `[[robot]]` per entry of `robots`, named `unique_robot(tag)` and followed by the
    /// entry's own TOML lines.
    pub fn new(head: &str, robots: &[(&str, &str)]) -> Self {
        let named: Vec<(String, &str)> = robots
            .iter()
            .map(|(tag, own)| (unique_robot(tag), *own))
            .collect();
        Self::named(head, &named)
    }

    /// [`FleetGuard::new`] with the robots' names as given (unique to the test: its pid in
    /// them).
    pub fn named(head: &str, robots: &[(String, &str)]) -> Self {
        let dir = tempfile::tempdir().expect("a temporary folder");
        let mut text = format!("{head}\n");
        let mut names = Vec::new();
        for (name, own) in robots {
            text += &format!("\n[[robot]]\nname = \"{name}\"\n{own}\n");
            names.push(name.clone());
        }
        let file = dir.path().join("fleet.toml");
        std::fs::write(&file, text).expect("write the fleet file");
        Self {
            dir,
            file,
            robots: names,
        }
    }

    /// `phototaxis <verb> FLEET.toml ARGS...` to its end.
    pub fn phototaxis(&self, verb: &str, args: &[&str]) -> Output {
        Command::new(bin("phototaxis"))
            .arg(verb)
            .arg(&self.file)
            .args(args)
            .output_tied()
            .expect("run phototaxis")
    }

    /// The run folder of robot `name` (the file puts them under `out = "runs"`).
    pub fn run_dir(&self, name: &str) -> PathBuf {
        self.dir.path().join("runs").join(name)
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for FleetGuard {
    fn drop(&mut self) {
        let _ = self.phototaxis("down", &["--grace-s", "10"]);
        for robot in &self.robots {
            ipc::remove_leftover_files(&names::default_prefix(robot));
        }
    }
}

/// stdout and stderr of a finished command, for failure messages.
pub fn said(output: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// A tmux server of the test's own (`-L socket`), for `top` in a window of its own;
/// killed when dropped.
#[derive(Debug)]
pub struct Tmux {
    pub socket: String,
}

impl Tmux {
    /// A server named `name` (made unique by the test's pid) running `phototaxis top
    /// --filter filter` in a window `top` of `width` x 24; what `top` exits with is then
    /// shown as `top-exited-<status>`.
    pub fn with_top(name: &str, filter: &str, width: u16) -> Self {
        let tmux = Self {
            socket: format!("{name}-{}", std::process::id()),
        };
        let command = format!(
            "{} top --filter {filter}; echo top-exited-$?; sleep 60",
            bin("phototaxis").display()
        );
        let width = width.to_string();
        let started = tmux.tmux(&[
            "new-session",
            "-d",
            "-s",
            "top",
            "-x",
            &width,
            "-y",
            "24",
            &command,
        ]);
        assert!(started.status.success(), "tmux: {}", said(&started));
        tmux
    }

    pub fn tmux(&self, args: &[&str]) -> Output {
        Command::new("tmux")
            .args(["-L", &self.socket])
            .args(args)
            .output_tied()
            .expect("run tmux")
    }

    /// What the window named `top` shows.
    pub fn screen(&self) -> String {
        let out = self.tmux(&["capture-pane", "-p", "-t", "top"]);
        String::from_utf8_lossy(&out.stdout).into_owned()
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.tmux(&["kill-server"]);
    }
}
