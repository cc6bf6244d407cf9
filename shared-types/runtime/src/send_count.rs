//! A count of the samples sent on one stream, in shared memory beside the stream: what a
//! polling receiver looks at instead of asking iceoryx2, and the futex a blocking receiver
//! sleeps on when the set is woken by futexes ([`phototaxis_types::config::Wake::Futex`]; see
//! [`crate::ipc`]). The futex calls go through rustix; the mapping is this module's own,
//! hence its `unsafe`.
#![allow(unsafe_code)]

use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use rustix::io::Errno;
use rustix::thread::futex;

use crate::ipc::{ipc_error, IpcError};

/// The shared word pair: how many samples were sent (wrapping), and how many receivers are
/// asleep on that count (a sender makes the wake-up system call only when one is).
#[repr(C)]
struct Shared {
    sent: AtomicU32,
    sleepers: AtomicU32,
}

/// One stream's send count, mapped from its shared-memory object.
///
/// A sender adds one after each sample ([`SendCount::add_one`]); a receiver compares the
/// count with what it read before its last drain. iceoryx2's `has_samples` looks at every
/// publisher's connection; this is one load. A receiver killed while asleep leaves its
/// sleeper mark behind: the stream's senders then make a wake-up call that wakes nobody
/// (a cost, never a lost wake-up).
#[derive(Debug)]
pub struct SendCount {
    map: std::ptr::NonNull<core::ffi::c_void>,
}

// SAFETY: the mapping is shared memory used only through atomic operations.
unsafe impl Send for SendCount {}
// SAFETY: as for Send.
unsafe impl Sync for SendCount {}

/// The mapped size: one cache line, so counts of different streams never share one.
const SEND_COUNT_BYTES: usize = 64;

/// The most counts one wait can watch (the kernel's limit is 128).
const MAX_WATCHED: usize = 16;

impl SendCount {
    /// Opens `name` (see [`phototaxis_types::names::send_count_name`]), creating it when it does not
    /// exist.
    pub fn open(name: &str) -> Result<Self, IpcError> {
        use nix::sys::mman::{mmap, shm_open, MapFlags, ProtFlags};
        use nix::sys::stat::Mode;
        let fd = shm_open(
            name,
            nix::fcntl::OFlag::O_CREAT | nix::fcntl::OFlag::O_RDWR,
            Mode::S_IRUSR | Mode::S_IWUSR,
        )
        .map_err(|e| ipc_error(format!("cannot open the send count {name:?}"), e))?;
        // Every opener sets the same size: a second one changes nothing.
        nix::unistd::ftruncate(&fd, SEND_COUNT_BYTES as i64)
            .map_err(|e| ipc_error(format!("cannot size the send count {name:?}"), e))?;
        let length = std::num::NonZeroUsize::new(SEND_COUNT_BYTES).expect("not zero");
        // SAFETY: a fresh shared mapping of a file of that size, used only through atomics.
        let map = unsafe {
            mmap(
                None,
                length,
                ProtFlags::PROT_READ | ProtFlags::PROT_WRITE,
                MapFlags::MAP_SHARED,
                &fd,
                0,
            )
        }
        .map_err(|e| ipc_error(format!("cannot map the send count {name:?}"), e))?;
        Ok(Self { map })
    }

    fn shared(&self) -> &Shared {
        // SAFETY: the mapping is page-aligned, larger than Shared, and lives as long as self.
        unsafe { &*(self.map.as_ptr() as *const Shared) }
    }

    /// Counts one sent sample and wakes the receivers asleep on the count, if any.
    pub fn add_one(&self) {
        let shared = self.shared();
        // SeqCst on both sides: either this sees the sleeper, or the sleeper's kernel check
        // sees the new count.
        shared.sent.fetch_add(1, Ordering::SeqCst);
        if shared.sleepers.load(Ordering::SeqCst) != 0 {
            // Not `Flags::PRIVATE`: the sleepers are other processes mapping the same count.
            // A wake-up that fails wakes nobody, and the sleepers' timeout covers that.
            let _ = futex::wake(&shared.sent, futex::Flags::empty(), i32::MAX as u32);
        }
    }

    pub fn read(&self) -> u32 {
        self.shared().sent.load(Ordering::SeqCst)
    }
}

impl Drop for SendCount {
    fn drop(&mut self) {
        // SAFETY: mapped in `open` with this length, and no reference outlives self.
        let _ = unsafe { nix::sys::mman::munmap(self.map, SEND_COUNT_BYTES) };
    }
}

/// How a [`wait_for_change`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woken {
    /// A count differs from the one it was paired with (or may: wake-ups can be spurious).
    Changed,
    TimedOut,
    /// A signal may have come: the caller looks for it. A signal interrupts the wait
    /// (`EINTR`) only where its handler lacks `SA_RESTART`; iceoryx2's has it, so the kernel
    /// restarts the wait and the signal is seen only when the wait ends, which is at the
    /// latest after [`SIGNAL_LOOK`].
    Interrupted,
}

/// The longest one wait sleeps, so that a SIGTERM or SIGINT flagged by a handler that
/// restarts the wait is looked at soon (20 wake-ups a second of a process with nothing to do).
pub const SIGNAL_LOOK: Duration = Duration::from_millis(50);

/// Sleeps until one of `watched`'s counts is no longer the value paired with it, `timeout`
/// has passed (`None`: no limit) or a signal may have come (see [`Woken::Interrupted`]): one
/// `futex_waitv` system call (Linux 5.16 or later) for all of them.
pub fn wait_for_change(
    watched: &[(&SendCount, u32)],
    timeout: Option<Duration>,
) -> Result<Woken, IpcError> {
    if watched.len() > MAX_WATCHED {
        return Err(ipc_error(
            "futex wait",
            format!("{} counts watched, at most {MAX_WATCHED}", watched.len()),
        ));
    }
    let mut waiters = [futex::Wait::new(); MAX_WATCHED];
    for (waiter, (count, seen)) in waiters.iter_mut().zip(watched) {
        waiter.val = u64::from(*seen);
        // The kernel only reads the count, through an address that `watched` keeps mapped.
        waiter.uaddr = futex::WaitPtr::new(count.shared().sent.as_ptr().cast());
        // A 32-bit futex shared between processes (no `WaitFlags::PRIVATE`).
        waiter.flags = futex::WaitFlags::SIZE_U32;
    }
    let cut_short = timeout.is_none_or(|t| t > SIGNAL_LOOK);
    let at = phototaxis_types::clock::monotonic_ns().saturating_add(
        timeout
            .map_or(SIGNAL_LOOK, |t| t.min(SIGNAL_LOOK))
            .as_nanos() as u64,
    );
    // futex_waitv takes an absolute deadline, on the clock named below.
    let deadline = futex::Timespec {
        tv_sec: (at / 1_000_000_000) as futex::Secs,
        tv_nsec: (at % 1_000_000_000) as futex::Nsecs,
    };
    for (count, _) in watched {
        count.shared().sleepers.fetch_add(1, Ordering::SeqCst);
    }
    let result = futex::waitv(
        &waiters[..watched.len()],
        futex::WaitvFlags::empty(),
        Some(&deadline),
        futex::ClockId::Monotonic,
    );
    for (count, _) in watched {
        count.shared().sleepers.fetch_sub(1, Ordering::SeqCst);
    }
    match result {
        Ok(_) | Err(Errno::AGAIN) => Ok(Woken::Changed),
        Err(Errno::TIMEDOUT) if cut_short => Ok(Woken::Interrupted),
        Err(Errno::TIMEDOUT) => Ok(Woken::TimedOut),
        Err(Errno::INTR) => Ok(Woken::Interrupted),
        Err(Errno::NOSYS) => Err(ipc_error(
            "futex wait",
            "futex_waitv is not available (it needs Linux 5.16 or later); use ipc.wake = \"event\"",
        )),
        Err(e) => Err(ipc_error("futex wait", std::io::Error::from(e))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    /// A count of its own (the names carry the test's pid), removed afterwards.
    struct Scratch(String);
    impl Scratch {
        fn new(what: &str) -> Self {
            Self(format!("/px_test_count_{}_{what}", std::process::id()))
        }
        fn open(&self) -> SendCount {
            SendCount::open(&self.0).expect("send count")
        }
    }
    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = nix::sys::mman::shm_unlink(self.0.as_str());
        }
    }

    #[test]
    fn senders_and_receivers_share_the_count() {
        let scratch = Scratch::new("share");
        let (sender, receiver) = (scratch.open(), scratch.open());
        let before = receiver.read();
        sender.add_one();
        sender.add_one();
        assert_eq!(receiver.read(), before.wrapping_add(2));
    }

    #[test]
    fn a_wait_ends_at_once_on_a_changed_count_and_after_its_timeout_on_an_unchanged_one() {
        let scratch = Scratch::new("timeout");
        let count = scratch.open();
        let now = count.read();
        let changed = wait_for_change(&[(&count, now.wrapping_sub(1))], None).unwrap();
        assert_eq!(changed, Woken::Changed);
        let started = Instant::now();
        let woken = wait_for_change(&[(&count, now)], Some(Duration::from_millis(30))).unwrap();
        assert_eq!(woken, Woken::TimedOut);
        assert!(started.elapsed() >= Duration::from_millis(30));
        assert_eq!(count.shared().sleepers.load(Ordering::SeqCst), 0);
    }

    #[test]
    fn a_wait_without_a_timeout_ends_after_signal_look_to_let_the_caller_look_for_signals() {
        let scratch = Scratch::new("look");
        let count = scratch.open();
        let (done, result) = std::sync::mpsc::channel();
        let seen = count.read();
        let started = Instant::now();
        std::thread::spawn(move || {
            let _ = done.send(wait_for_change(&[(&count, seen)], None).unwrap());
        });
        let woken = result
            .recv_timeout(Duration::from_secs(30))
            .expect("a wait with no timeout was still asleep after 30 s");
        assert_eq!(woken, Woken::Interrupted);
        assert!(started.elapsed() >= SIGNAL_LOOK, "{:?}", started.elapsed());
    }

    #[test]
    fn a_sample_sent_on_any_watched_count_wakes_the_sleeper() {
        let (a, b) = (Scratch::new("wake-a"), Scratch::new("wake-b"));
        let (quiet, busy) = (a.open(), b.open());
        let sender = b.open();
        let seen = (quiet.read(), busy.read());
        let started = Instant::now();
        let thread = std::thread::spawn(move || {
            // Until the sleeper is asleep (bounded: a wait that misses it fails below).
            let deadline = Instant::now() + Duration::from_secs(10);
            while sender.shared().sleepers.load(Ordering::SeqCst) == 0 && Instant::now() < deadline
            {
                std::thread::sleep(Duration::from_millis(1));
            }
            sender.add_one();
        });
        let woken = wait_for_change(
            &[(&quiet, seen.0), (&busy, seen.1)],
            Some(Duration::from_secs(30)),
        )
        .unwrap();
        thread.join().unwrap();
        assert_eq!(woken, Woken::Changed);
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "{:?}",
            started.elapsed()
        );
        assert_eq!(busy.read(), seen.1.wrapping_add(1));
        assert_eq!(busy.shared().sleepers.load(Ordering::SeqCst), 0);
    }
}
