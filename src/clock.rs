//! The injected clock. Real-time runs read a monotonic clock; lockstep runs and tests
//! advance a simulated one by hand, so the same loop code runs in both. Also the process's
//! CPU time, for the simulated-seconds-per-CPU-second figure of evaluations.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Seconds since the start of the run.
pub trait Clock: Send + Sync {
    fn now_s(&self) -> f64;

    /// Blocks until `now_s() >= t_s`, or for at most `max_wait_s` (so a caller can check
    /// its stop flag). A real clock sleeps; a simulated one waits for whoever moves it.
    fn sleep_until(&self, t_s: f64, max_wait_s: f64) {
        let wait_s = (t_s - self.now_s()).min(max_wait_s);
        if wait_s > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(wait_s));
        }
    }
}

/// Wall-clock time from a monotonic source.
#[derive(Debug, Clone)]
pub struct MonotonicClock {
    start: Instant,
}

impl MonotonicClock {
    pub fn new() -> Self {
        Self {
            start: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

/// A clock that moves only when told to; clones share the same time. It holds the `f64`
/// it was set to, bit for bit, so a driver reading it sees exactly the times a lockstep run
/// used.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    t_bits: Arc<AtomicU64>,
}

impl SimClock {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn advance(&self, dt_s: f64) {
        // One writer at a time in practice; the loop keeps concurrent advances exact.
        let _ = self
            .t_bits
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |b| {
                Some((f64::from_bits(b) + dt_s).to_bits())
            });
    }
    pub fn set(&self, t_s: f64) {
        self.t_bits.store(t_s.to_bits(), Ordering::SeqCst);
    }
}

impl Clock for SimClock {
    fn now_s(&self) -> f64 {
        f64::from_bits(self.t_bits.load(Ordering::SeqCst))
    }

    /// Polls every 50 µs of wall time: the simulated time moves only when another thread
    /// sets it.
    fn sleep_until(&self, t_s: f64, max_wait_s: f64) {
        let deadline = Instant::now() + Duration::from_secs_f64(max_wait_s.clamp(0.0, 1.0));
        while self.now_s() < t_s && Instant::now() < deadline {
            std::thread::sleep(Duration::from_micros(50));
        }
    }
}

/// CPU time this process has used so far, all threads, user and system (s), from
/// `/proc/self/stat` (fields 14 and 15, in the kernel's user-visible tick of 1/100 s, an ABI
/// constant on Linux); `None` where that file is not there or does not parse.
pub fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: split after it.
    let after_name = &stat[stat.rfind(')')? + 1..];
    let mut fields = after_name.split_whitespace();
    // After the name: state is field 3, so utime (14) and stime (15) are the 12th and 13th.
    let utime: u64 = fields.nth(11)?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some((utime + stime) as f64 / 100.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_is_shared_and_reads_back_what_it_was_set_to() {
        let c = SimClock::new();
        let d = c.clone();
        // 0.1 + 0.2 is not 0.3 in binary: the clock keeps the exact bits it was given.
        c.set(0.1 + 0.2);
        assert_eq!(d.now_s().to_bits(), (0.1f64 + 0.2).to_bits());
        c.advance(0.7);
        assert_eq!(d.now_s().to_bits(), (0.1f64 + 0.2 + 0.7).to_bits());
    }

    #[test]
    fn sim_clock_sleep_returns_when_another_thread_moves_it() {
        let c = SimClock::new();
        let d = c.clone();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            d.set(2.0);
        });
        let t0 = Instant::now();
        c.sleep_until(1.5, 1.0);
        assert!(c.now_s() >= 1.5, "woke at {}", c.now_s());
        assert!(
            t0.elapsed() < Duration::from_millis(900),
            "woke by the set, not the cap"
        );
        t.join().unwrap();
    }

    #[test]
    fn process_cpu_time_grows_by_the_work_done() {
        // This thread's own CPU clock, independent of how loaded the machine is.
        let thread_cpu_s = || {
            let mut t = libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            };
            // SAFETY: a valid clock id and a pointer to a live timespec.
            assert_eq!(
                unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) },
                0
            );
            t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
        };
        let before = super::process_cpu_s().expect("/proc/self/stat on Linux");
        // 0.3 s of arithmetic on this thread's CPU clock (the sum keeps it from being
        // optimised out), however long that takes in wall time.
        let start_s = thread_cpu_s();
        let mut x = 0u64;
        while thread_cpu_s() - start_s < 0.3 {
            for k in 0..10_000u64 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(k);
            }
        }
        std::hint::black_box(x);
        let used = super::process_cpu_s().unwrap() - before;
        // The process clock counts in 10 ms ticks: at least 0.3 s less two ticks, and other
        // test threads can only add.
        assert!(
            used >= 0.28,
            "{used} s of process CPU for 0.3 s of this thread's"
        );
    }
}
