//! Whether other processes are alive, and what they use: a pid's state in /proc, a process
//! watched through a pidfd, its CPU-time clock, its children and executable. The watchdog
//! watches the set's processes this way between iceoryx2 node lists; the bench and the
//! tests measure and find processes with it.

/// The fields of `/proc/<pid>/stat` after the command, the state (field 3 in proc(5)) first.
fn stat_fields(pid: u32) -> Option<Vec<String>> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    Some(
        stat.rsplit(')')
            .next()?
            .split_whitespace()
            .map(String::from)
            .collect(),
    )
}

/// True while process `pid` exists and is not a zombie (it has not ended).
pub fn is_alive(pid: u32) -> bool {
    let fields = stat_fields(pid).unwrap_or_default();
    !matches!(
        fields.first().map(String::as_str),
        None | Some("Z") | Some("X")
    )
}

/// A process watched through a pidfd: the descriptor turns readable when the process ends
/// (a zombie included), so a look is one `poll` instead of a /proc read, and once it is open
/// a new process that got the same pid is not taken for the one that ended. Where pidfds
/// are not to be had (Linux before 5.3, a seccomp filter, no descriptors left) the process
/// is looked at through /proc instead.
#[derive(Debug)]
pub struct Watched {
    pid: u32,
    fd: Option<std::os::fd::OwnedFd>,
}

impl Watched {
    /// Watches process `pid`; `None` when there is no such process.
    pub fn open(pid: u32) -> Option<Self> {
        let id = rustix::process::Pid::from_raw(i32::try_from(pid).ok()?)?;
        match rustix::process::pidfd_open(id, rustix::process::PidfdFlags::empty()) {
            Ok(fd) => Some(Self { pid, fd: Some(fd) }),
            Err(rustix::io::Errno::SRCH) => None,
            Err(e) => {
                static WARNED: std::sync::Once = std::sync::Once::new();
                WARNED.call_once(|| {
                    tracing::warn!("cannot open a pidfd ({e}): processes are watched through /proc")
                });
                is_alive(pid).then_some(Self { pid, fd: None })
            }
        }
    }

    /// True once the process has ended. A look that fails asks /proc.
    pub fn has_ended(&self) -> bool {
        use rustix::event::{poll, PollFd, PollFlags, Timespec};
        let Some(fd) = &self.fd else {
            return !is_alive(self.pid);
        };
        let mut fds = [PollFd::new(fd, PollFlags::IN)];
        let now = Timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        match poll(&mut fds, Some(&now)) {
            Ok(_) => !fds[0].revents().is_empty(),
            Err(_) => !is_alive(self.pid),
        }
    }
}

/// CPU time process `pid` has used so far (every thread's, those that ended included), in
/// nanoseconds: its CPU-time clock, not the 10 ms ticks of `/proc/<pid>/stat`, which are too
/// coarse for an idle process over a few seconds.
pub fn cpu_time_ns(pid: u32) -> Option<u64> {
    let pid = nix::unistd::Pid::from_raw(i32::try_from(pid).ok()?);
    read_ns(nix::time::clock_getcpuclockid(pid).ok()?)
}

/// Nanoseconds on `clock` (a process's or thread's CPU-time clock).
pub fn read_ns(clock: nix::time::ClockId) -> Option<u64> {
    let now = nix::time::clock_gettime(clock).ok()?;
    Some(now.tv_sec() as u64 * 1_000_000_000 + now.tv_nsec() as u64)
}

/// Resident memory of process `pid` in kB (`VmRSS`: shared pages count in every process
/// that maps them).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    first_number(&status, "VmRSS:")
}

/// Proportional memory of process `pid` in kB (`Pss`: each shared page divided among the
/// processes that map it, so the figures of many processes add up to what they use).
pub fn pss_kib(pid: u32) -> Option<u64> {
    let rollup = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")).ok()?;
    first_number(&rollup, "Pss:")
}

/// Context switches of every thread of process `pid` so far, voluntary (it waited) and
/// not (it was preempted): how often it was woken or put aside.
pub fn context_switches(pid: u32) -> Option<u64> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    let mut total = 0;
    for task in tasks.flatten() {
        let Ok(status) = std::fs::read_to_string(task.path().join("status")) else {
            continue; // a thread that just ended
        };
        total += first_number(&status, "voluntary_ctxt_switches:").unwrap_or(0)
            + first_number(&status, "nonvoluntary_ctxt_switches:").unwrap_or(0);
    }
    Some(total)
}

/// The first number after `field` in a `/proc` status text.
fn first_number(status: &str, field: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// Pids of the direct children of `pid`.
pub fn children_of(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// File name of the executable process `pid` runs.
pub fn exe_name(pid: u32) -> Option<String> {
    std::fs::read_link(format!("/proc/{pid}/exe"))
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn this_process_has_memory_and_has_been_switched() {
        let me = std::process::id();
        assert!(rss_kib(me).expect("VmRSS") > 100);
        let pss = pss_kib(me).expect("Pss");
        assert!(pss > 0 && pss <= rss_kib(me).unwrap() + 1024, "{pss} kB");
        std::thread::sleep(Duration::from_millis(2));
        assert!(context_switches(me).expect("switches") > 0);
    }

    #[test]
    fn cpu_time_grows_by_the_time_spent_computing() {
        let me = std::process::id();
        let before = cpu_time_ns(me).expect("this process's CPU clock");
        // Until this thread has had 20 ms of CPU, however busy the machine is.
        let thread_ns =
            || read_ns(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID).expect("thread clock");
        let (start, deadline) = (thread_ns(), Instant::now() + Duration::from_secs(60));
        let mut x = 0u64;
        while thread_ns() - start < 20_000_000 && Instant::now() < deadline {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        let spent = cpu_time_ns(me).unwrap().checked_sub(before);
        assert!(
            spent.is_some_and(|ns| ns >= 20_000_000),
            "the process's CPU clock went from {before} by {spent:?} ns"
        );
        assert!(cpu_time_ns(u32::MAX).is_none());
    }

    #[test]
    fn a_watched_process_is_seen_to_end_and_a_missing_one_cannot_be_watched() {
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .expect("sleep");
        let watched = Watched::open(child.id()).expect("a running child");
        assert!(!watched.has_ended());
        child.kill().unwrap();
        // Not reaped yet: a zombie has ended too.
        let deadline = Instant::now() + Duration::from_secs(30);
        while !watched.has_ended() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(watched.has_ended(), "the killed child, not reaped yet");
        child.wait().unwrap();
        assert!(Watched::open(child.id()).is_none(), "a reaped pid");
    }
}
