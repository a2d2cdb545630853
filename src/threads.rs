//! Threads of a run: named spawning and the text of a panic, so that a thread that dies is
//! reported by name and with its message instead of silently.

/// The text of a panic payload (`&str` or `String`; anything else says so).
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// Spawns `f` on a thread called `name`.
pub fn spawn_named<T: Send + 'static>(
    name: &str,
    f: impl FnOnce() -> T + Send + 'static,
) -> std::io::Result<std::thread::JoinHandle<T>> {
    std::thread::Builder::new().name(name.into()).spawn(f)
}

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Once, Weak};

/// A run's view of panics anywhere in the process: the stop flag a panic raises (before
/// the panic message and backtrace are printed, which can take hundreds of milliseconds)
/// and the first panic's description.
pub struct PanicWatch {
    stop: Arc<AtomicBool>,
    first: Mutex<Option<String>>,
}

impl PanicWatch {
    /// The first panic seen since the watch started: `thread 'NAME' panicked at FILE:LINE:
    /// MESSAGE`.
    pub fn first(&self) -> Option<String> {
        self.first.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

static WATCHES: Mutex<Vec<Weak<PanicWatch>>> = Mutex::new(Vec::new());
static HOOK: Once = Once::new();

/// Raises `stop` on the first panic of any thread while the returned watch lives. A panic
/// in a robot's process is a bug wherever it happens, so every run stops on it; the
/// previous panic hook still prints the message.
pub fn watch_panics(stop: &Arc<AtomicBool>) -> Arc<PanicWatch> {
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let thread = std::thread::current();
            let what = format!(
                "thread '{}' panicked at {}: {}",
                thread.name().unwrap_or("unnamed"),
                info.location()
                    .map_or_else(|| "?".into(), |l| format!("{}:{}", l.file(), l.line())),
                panic_message(info.payload())
            );
            let watches: Vec<Arc<PanicWatch>> = {
                let mut w = WATCHES.lock().unwrap_or_else(|e| e.into_inner());
                w.retain(|x| x.strong_count() > 0);
                w.iter().filter_map(Weak::upgrade).collect()
            };
            for w in watches {
                w.first
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .get_or_insert_with(|| what.clone());
                w.stop.store(true, Ordering::SeqCst);
            }
            previous(info);
        }));
    });
    let watch = Arc::new(PanicWatch {
        stop: stop.clone(),
        first: Mutex::new(None),
    });
    WATCHES
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .push(Arc::downgrade(&watch));
    watch
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_in_any_thread_raises_the_watchers_stop_flag_with_its_message() {
        let stop = Arc::new(AtomicBool::new(false));
        let watch = watch_panics(&stop);
        let t = spawn_named("doomed", || panic!("on purpose")).unwrap();
        assert!(t.join().is_err());
        assert!(stop.load(Ordering::SeqCst));
        let first = watch.first().expect("recorded");
        assert!(
            first.contains("'doomed'") && first.contains("on purpose"),
            "{first}"
        );
    }
}
