//! The robot's `zenoh-gateway` process, when its config has a `[zenoh]` section: started
//! with the set, started again when it dies, ended after the set. It is not part of the
//! service set: the watchdog does not watch it, its death is no safe stop, and the set's
//! loop never waits for it (it reads the streams through taps).

use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use nix::sys::signal::Signal;
use phototaxis_types::config::RobotConfig;
use phototaxis_types::exit;

use crate::spawn::{describe_status, end_child, spawn, status_code};

/// The executable, beside the launcher's own.
pub const EXECUTABLE: &str = "zenoh-gateway";
const BACKOFF_FIRST: Duration = Duration::from_millis(100);
const BACKOFF_MAX: Duration = Duration::from_secs(5);

/// The gateway process and its restarts.
#[derive(Debug)]
pub struct GatewayProcess {
    exe: PathBuf,
    config_file: PathBuf,
    child: Option<Child>,
    pub restarts: u32,
    respawn_at: Option<Instant>,
    backoff: Duration,
    /// Every pid it had, to check none is left over.
    pub all_pids: Vec<u32>,
}

impl GatewayProcess {
    /// Starts the gateway if the config asks for one.
    pub fn start(config: &RobotConfig, config_file: &Path) -> Result<Option<Self>> {
        if config.zenoh.is_none() {
            return Ok(None);
        }
        let me = std::env::current_exe().context("cannot find the launcher's own executable")?;
        let exe = me.with_file_name(EXECUTABLE);
        if !exe.exists() {
            bail!(
                "cannot find {} beside {} (build the whole workspace)",
                exe.display(),
                me.display()
            );
        }
        let mut gateway = Self {
            exe,
            config_file: config_file.to_path_buf(),
            child: None,
            restarts: 0,
            respawn_at: None,
            backoff: BACKOFF_FIRST,
            all_pids: Vec::new(),
        };
        gateway.spawn()?;
        Ok(Some(gateway))
    }

    fn spawn(&mut self) -> Result<()> {
        let child = spawn(EXECUTABLE, &self.exe, &self.config_file, None, &[])?;
        self.all_pids.push(child.id());
        self.child = Some(child);
        Ok(())
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Notices an exit and starts the gateway again after a backoff; a gateway whose config
    /// is refused (exit status 2) is not started again, as no restart would help.
    pub fn supervise(&mut self) {
        if let Some(child) = self.child.as_mut() {
            let Ok(Some(status)) = child.try_wait() else {
                return;
            };
            self.child = None;
            if status_code(status) == exit::BAD_CONFIG {
                tracing::error!(
                    "the zenoh gateway refused its config ({}): the robot runs without it",
                    describe_status(status)
                );
                return;
            }
            tracing::warn!(
                "the zenoh gateway ended ({}): starting it again in {:?}; the robot goes on",
                describe_status(status),
                self.backoff
            );
            self.respawn_at = Some(Instant::now() + self.backoff);
            self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
        }
        if self.respawn_at.is_some_and(|t| t <= Instant::now()) {
            self.respawn_at = None;
            self.restarts += 1;
            if let Err(e) = self.spawn() {
                tracing::warn!("cannot start the zenoh gateway again: {e:#}");
                self.respawn_at = Some(Instant::now() + self.backoff);
            }
        }
    }

    /// Ends the gateway (SIGTERM, then SIGKILL after a grace period).
    pub fn shutdown(mut self) {
        self.respawn_at = None;
        if let Some(child) = self.child.take() {
            end_child(child, Signal::SIGTERM, Duration::from_secs(3), EXECUTABLE);
        }
    }
}
