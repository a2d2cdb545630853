//! The injected clock. Real-time runs read a monotonic clock; lockstep runs and tests
//! advance a simulated one by hand, so the same loop code runs in both.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Seconds since the start of the run.
pub trait Clock: Send + Sync {
    fn now_s(&self) -> f64;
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

/// A clock that moves only when told to; clones share the same time.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    t_ns: Arc<AtomicU64>,
}

impl SimClock {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn advance(&self, dt_s: f64) {
        self.t_ns
            .fetch_add((dt_s * 1e9).round() as u64, Ordering::SeqCst);
    }
    pub fn set(&self, t_s: f64) {
        self.t_ns
            .store((t_s * 1e9).round() as u64, Ordering::SeqCst);
    }
}

impl Clock for SimClock {
    fn now_s(&self) -> f64 {
        self.t_ns.load(Ordering::SeqCst) as f64 * 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_is_shared_and_exact_in_nanoseconds() {
        let c = SimClock::new();
        let d = c.clone();
        for _ in 0..1000 {
            c.advance(0.01);
        }
        // 1000 × 10 ms in integer nanoseconds: exactly 10 s, no float drift.
        assert_eq!(d.now_s(), 10.0);
    }
}
