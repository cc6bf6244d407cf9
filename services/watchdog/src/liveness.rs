//! Which processes of the set are alive, as the watchdog sees them. A full iceoryx2 node
//! list costs about a millisecond of CPU, too much for every check on an idle robot; between
//! lists the processes it found are watched through pidfds (one `poll` each), and any that
//! ended triggers a new list at once. The list itself is a function handed in, so the rule
//! can be tested on plain child processes.

use std::time::{Duration, Instant};

use phototaxis_runtime::liveness::Watched;
use phototaxis_types::Role;

/// The set's processes (by role and pid) that are alive, as a node list finds them.
pub type Lister = Box<dyn FnMut() -> Result<Vec<(Role, u32)>, String>>;

/// A list is made at least this often, to see processes that replaced others.
const FULL_LIST_EVERY: Duration = Duration::from_secs(5);

/// The liveness of every process of the set but the watchdog itself.
pub struct Liveness {
    list_alive: Lister,
    /// The processes alive at the last list.
    alive: Vec<(Role, Watched)>,
    listed: Option<Instant>,
    /// How often the processes are looked at (`watchdog.liveness_check_ms`), and when they were.
    check_every: Duration,
    checked: Option<Instant>,
    dead: Option<Role>,
}

impl std::fmt::Debug for Liveness {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Liveness")
            .field("alive", &self.alive)
            .field("dead", &self.dead)
            .finish_non_exhaustive()
    }
}

impl Liveness {
    pub fn new(list_alive: Lister, check_every: Duration) -> Self {
        Self {
            list_alive,
            alive: Vec::new(),
            listed: None,
            check_every,
            checked: None,
            dead: None,
        }
    }

    /// The set's processes as iceoryx2 lists the nodes of `robot` under `prefix`.
    pub fn of_robot(robot: String, prefix: String, check_every: Duration) -> Self {
        let lister = move || {
            let nodes =
                phototaxis_runtime::ipc::robot_nodes(&robot, &prefix).map_err(|e| e.to_string())?;
            Ok(nodes
                .iter()
                .filter(|n| n.alive)
                .filter_map(|n| Some((n.role?, n.pid)))
                .collect())
        };
        Self::new(Box::new(lister), check_every)
    }

    /// When the next check is due (now, before the first).
    pub fn next_check(&self) -> Instant {
        self.checked
            .map_or_else(Instant::now, |t| t + self.check_every)
    }

    /// The first process of the set (other than the watchdog) that was not alive at the
    /// last check; checks again when `check_every` has passed, or three quarters of it: a
    /// sample that wakes the watchdog a little before the check is due takes it along, so
    /// samples at about the check interval do not each bring a wake-up of their own.
    pub fn first_dead(&mut self) -> Option<Role> {
        let early = self.check_every - self.check_every / 4;
        if self.checked.is_none_or(|t| t.elapsed() >= early) {
            self.checked = Some(Instant::now());
            self.dead = self.check();
        }
        self.dead
    }

    fn check(&mut self) -> Option<Role> {
        let due = self.listed.is_none_or(|t| t.elapsed() >= FULL_LIST_EVERY);
        // An ended process is dropped at once: it counts as missing even if the list fails.
        let watched = self.alive.len();
        self.alive.retain(|(_, process)| !process.has_ended());
        let ended = self.alive.len() < watched;
        // While one is missing, every check lists: its replacement is seen as soon as it is
        // up (the launcher's node is listed too, so counting nodes would not tell).
        if due || ended || self.first_missing().is_some() {
            self.list();
        }
        self.first_missing()
    }

    fn first_missing(&self) -> Option<Role> {
        Role::SERVICE_SET
            .into_iter()
            .filter(|role| *role != Role::Watchdog)
            .find(|role| !self.alive.iter().any(|(r, _)| r == role))
    }

    fn list(&mut self) {
        match (self.list_alive)() {
            Ok(nodes) => {
                // A process that ended since the list cannot be watched: it counts as missing.
                self.alive = nodes
                    .into_iter()
                    .filter(|(role, _)| *role != Role::Watchdog)
                    .filter_map(|(role, pid)| Some((role, Watched::open(pid)?)))
                    .collect();
                self.listed = Some(Instant::now());
            }
            // Nothing is concluded from a failed look.
            Err(e) => tracing::warn!("cannot check liveness: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::{Child, Command};
    use std::sync::{Arc, Mutex};

    const WATCHED: [Role; 4] = [Role::Bridge, Role::Sensor, Role::Learner, Role::Actuator];

    fn sleeper() -> Child {
        Command::new("sleep").arg("60").spawn().expect("sleep")
    }

    /// Polls `first_dead` until it says `want` (bounded).
    fn wait_for(liveness: &mut Liveness, want: Option<Role>) -> Option<Role> {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let seen = liveness.first_dead();
            if seen == want || Instant::now() > deadline {
                return seen;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    #[test]
    fn a_process_that_ends_is_named_until_its_replacement_is_listed() {
        let mut children: Vec<Child> = WATCHED.iter().map(|_| sleeper()).collect();
        // What the node list shows: the four processes, then whatever the test says.
        let listed: Arc<Mutex<Vec<(Role, u32)>>> = Arc::new(Mutex::new(
            WATCHED
                .iter()
                .zip(&children)
                .map(|(r, c)| (*r, c.id()))
                .collect(),
        ));
        let shown = Arc::clone(&listed);
        let lister: Lister = Box::new(move || Ok(shown.lock().unwrap().clone()));
        let mut liveness = Liveness::new(lister, Duration::ZERO);
        assert_eq!(wait_for(&mut liveness, None), None, "all four alive");

        // The learner dies; its node is still listed (nobody cleaned it up yet).
        children[2].kill().unwrap();
        children[2].wait().unwrap();
        assert_eq!(
            wait_for(&mut liveness, Some(Role::Learner)),
            Some(Role::Learner)
        );

        // Its replacement comes up under a new pid.
        let replacement = sleeper();
        listed.lock().unwrap()[2] = (Role::Learner, replacement.id());
        assert_eq!(
            wait_for(&mut liveness, None),
            None,
            "the replacement is alive"
        );
        children[2] = replacement;
        for mut child in children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    #[test]
    fn a_role_missing_from_the_list_is_dead_and_a_failed_list_changes_nothing() {
        let mut children: Vec<Child> = WATCHED.iter().map(|_| sleeper()).collect();
        let mut all: Vec<(Role, u32)> = WATCHED
            .iter()
            .zip(&children)
            .map(|(r, c)| (*r, c.id()))
            .collect();
        all.retain(|(r, _)| *r != Role::Actuator);
        let calls = Arc::new(Mutex::new(0));
        let counted = Arc::clone(&calls);
        let lister: Lister = Box::new(move || {
            let mut n = counted.lock().unwrap();
            *n += 1;
            if *n == 2 {
                Err("the list failed".into())
            } else {
                Ok(all.clone())
            }
        });
        let mut liveness = Liveness::new(lister, Duration::ZERO);
        assert_eq!(liveness.first_dead(), Some(Role::Actuator), "never listed");
        assert_eq!(
            liveness.first_dead(),
            Some(Role::Actuator),
            "the failed list"
        );
        for mut child in children.drain(..) {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
