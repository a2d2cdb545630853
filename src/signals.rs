//! SIGINT and SIGTERM as a stop flag: a long-running command (the wheel station, a run, the
//! ARCOS server) installs [`StopSignals`] once, its loops poll the flag and wind down
//! cleanly (the robot stopped, files closed) instead of the process dying mid-write. The
//! handlers are removed when the guard is dropped, so a second command in the same process
//! starts from the default behaviour again.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

use anyhow::Context;

/// SIGINT and SIGTERM raise a stop flag and note which signal it was, while this lives.
pub struct StopSignals {
    ids: Vec<signal_hook::SigId>,
    received: Arc<AtomicUsize>,
}

impl StopSignals {
    /// Installs the handlers: each of the two signals sets `stop` (and is noted).
    pub fn install(stop: &Arc<AtomicBool>) -> anyhow::Result<Self> {
        let received = Arc::new(AtomicUsize::new(0));
        // Built before the first handler goes in, so a failure leaves none behind.
        let mut guard = Self {
            ids: Vec::with_capacity(4),
            received,
        };
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            guard.ids.push(
                signal_hook::flag::register_usize(sig, guard.received.clone(), sig as usize)
                    .context("installing the signal handler")?,
            );
            guard.ids.push(
                signal_hook::flag::register(sig, stop.clone())
                    .context("installing the signal handler")?,
            );
        }
        Ok(guard)
    }

    /// The signal that raised the flag (the last one if both came), if any.
    pub fn received(&self) -> Option<&'static str> {
        match self.received.load(Ordering::Relaxed) as i32 {
            0 => None,
            signal_hook::consts::SIGINT => Some("SIGINT"),
            signal_hook::consts::SIGTERM => Some("SIGTERM"),
            _ => Some("a signal"),
        }
    }
}

impl Drop for StopSignals {
    fn drop(&mut self) {
        for id in self.ids.drain(..) {
            signal_hook::low_level::unregister(id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A SIGTERM delivered to this process while the guard lives raises the flag and is
    /// named, and does not end the process.
    #[test]
    fn sigterm_raises_the_stop_flag() {
        let stop = Arc::new(AtomicBool::new(false));
        let signals = StopSignals::install(&stop).unwrap();
        assert_eq!(signals.received(), None);
        signal_hook::low_level::raise(signal_hook::consts::SIGTERM).unwrap();
        assert!(stop.load(Ordering::Relaxed));
        assert_eq!(signals.received(), Some("SIGTERM"));
    }
}
