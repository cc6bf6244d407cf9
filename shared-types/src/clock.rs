//! The one clock every sample is stamped with: `CLOCK_MONOTONIC`, which all processes on the
//! machine share, so a timestamp from one process can be compared with another's.

use rustix::time::{clock_gettime, ClockId};

/// Nanoseconds on the system-wide monotonic clock.
pub fn monotonic_ns() -> u64 {
    let now = clock_gettime(ClockId::Monotonic);
    now.tv_sec as u64 * 1_000_000_000 + now.tv_nsec as u64
}

/// Milliseconds elapsed since `stamp_ns`, saturating at zero.
pub fn age_ms(stamp_ns: u64) -> f64 {
    monotonic_ns().saturating_sub(stamp_ns) as f64 / 1e6
}
