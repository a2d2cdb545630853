//! Threads of a run: named spawning and the text of a panic, so that a thread that dies is
//! reported by name and with its message instead of silently.
//!
//! A run watches panics ([`watch_panics`]) and stops on the first one. Its threads carry its
//! scope: the thread that starts watching and every thread spawned from a scoped thread by
//! [`spawn_named`]. A panic in a thread of a run stops that run; a panic in any other thread
//! (unscoped: a library's pool, a thread spawned directly) stops every run of the process,
//! as a bug whose owner is unknown. On the robot one run is the whole process, so any panic
//! stops it; in a test binary two runs in one process do not stop each other.

/// The text of a panic payload (`&str` or `String`; anything else says so).
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// Spawns `f` on a thread called `name`, in the run scope of the calling thread.
pub fn spawn_named<T: Send + 'static>(
    name: &str,
    f: impl FnOnce() -> T + Send + 'static,
) -> std::io::Result<std::thread::JoinHandle<T>> {
    let scope = RUN_SCOPE.with(Cell::get);
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            RUN_SCOPE.with(|s| s.set(scope));
            f()
        })
}

use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Once, Weak};

/// No run: the scope of threads no run spawned.
const NO_RUN: u64 = 0;

thread_local! {
    /// The run this thread belongs to, or [`NO_RUN`].
    static RUN_SCOPE: Cell<u64> = const { Cell::new(NO_RUN) };
}

/// The next run scope handed out.
static NEXT_SCOPE: AtomicU64 = AtomicU64::new(NO_RUN + 1);

/// A run's view of the panics that concern it (its own threads' and unowned ones, see the
/// module doc): the stop flag a panic raises (before the panic message and backtrace are
/// printed, which can take hundreds of milliseconds) and the first panic's description.
struct PanicWatch {
    stop: Arc<AtomicBool>,
    /// `thread 'NAME' panicked at FILE:LINE: MESSAGE`.
    first: Mutex<Option<String>>,
    /// The run's scope (see the module doc).
    scope: u64,
}

impl PanicWatch {
    fn first(&self) -> Option<String> {
        self.first.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

static WATCHES: Mutex<Vec<Weak<PanicWatch>>> = Mutex::new(Vec::new());
static HOOK: Once = Once::new();

/// Raises `stop` on the first panic of a thread of this run, or of a thread of no run,
/// while the returned watch lives; the previous panic hook still prints the message. A
/// panic in a robot's process is a bug wherever it happens. Puts the calling thread into
/// a new run scope, which the threads it spawns by [`spawn_named`] inherit, until the
/// guard drops.
pub fn watch_panics(stop: &Arc<AtomicBool>) -> PanicScope {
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
            let scope = RUN_SCOPE.with(Cell::get);
            let watches: Vec<Arc<PanicWatch>> = {
                let mut w = WATCHES.lock().unwrap_or_else(|e| e.into_inner());
                w.retain(|x| x.strong_count() > 0);
                w.iter()
                    .filter_map(Weak::upgrade)
                    .filter(|w| scope == NO_RUN || w.scope == scope)
                    .collect()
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
    let scope = NEXT_SCOPE.fetch_add(1, Ordering::Relaxed);
    let watch = Arc::new(PanicWatch {
        stop: stop.clone(),
        first: Mutex::new(None),
        scope,
    });
    WATCHES
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .push(Arc::downgrade(&watch));
    PanicScope {
        previous: RUN_SCOPE.with(|s| s.replace(scope)),
        watch,
        _same_thread: std::marker::PhantomData,
    }
}

/// A run's panic watch and its scope on the thread that started it: dropping it ends the
/// watch and gives the thread its previous scope back (so it must drop on that thread).
pub struct PanicScope {
    watch: Arc<PanicWatch>,
    previous: u64,
    /// Not `Send`: the scope was set on this thread.
    _same_thread: std::marker::PhantomData<*const ()>,
}

impl PanicScope {
    /// The first panic seen since the watch started: `thread 'NAME' panicked at FILE:LINE:
    /// MESSAGE`.
    pub fn first(&self) -> Option<String> {
        self.watch.first()
    }
}

impl Drop for PanicScope {
    fn drop(&mut self) {
        RUN_SCOPE.with(|s| s.set(self.previous));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One test, not three: the unowned panic it raises stops every watch of the process,
    /// which would race with another test's own watch.
    #[test]
    fn a_panic_stops_its_own_run_with_its_message_and_an_unowned_panic_stops_every_run() {
        // Two runs, each started on its own thread as `run` does, each with a thread of its
        // own spawned by `spawn_named`.
        let start = |name: &'static str| {
            std::thread::spawn(move || {
                let stop = Arc::new(AtomicBool::new(false));
                let watch = watch_panics(&stop);
                // A worker of this run panics when told to.
                let (tx, rx) = std::sync::mpsc::channel::<bool>();
                let worker = spawn_named(name, move || {
                    if rx.recv().unwrap_or(false) {
                        panic!("{name} fails");
                    }
                })
                .unwrap();
                (stop, watch.watch.clone(), tx, worker)
            })
            .join()
            .unwrap()
        };
        let (stop_a, watch_a, fail_a, worker_a) = start("worker-a");
        let (stop_b, watch_b, fail_b, worker_b) = start("worker-b");
        fail_a.send(true).unwrap();
        assert!(worker_a.join().is_err());
        assert!(
            stop_a.load(Ordering::SeqCst),
            "run a stops on its own worker's panic"
        );
        assert!(!stop_b.load(Ordering::SeqCst), "run b drives on");
        assert!(watch_b.first().is_none());
        let first = watch_a.first().expect("recorded");
        assert!(
            first.contains("'worker-a'") && first.contains("worker-a fails"),
            "{first}"
        );
        // A thread of no run (spawned directly) panics: run b stops too.
        assert!(std::thread::spawn(|| panic!("nobody's")).join().is_err());
        assert!(stop_b.load(Ordering::SeqCst));
        assert!(watch_b.first().unwrap().contains("nobody's"));
        fail_b.send(false).unwrap();
        worker_b.join().unwrap();
    }

    #[test]
    fn the_scope_ends_with_its_guard() {
        let stop = Arc::new(AtomicBool::new(false));
        let before = RUN_SCOPE.with(Cell::get);
        {
            let _watch = watch_panics(&stop);
            assert_ne!(RUN_SCOPE.with(Cell::get), before);
            let inherited = spawn_named("child", || RUN_SCOPE.with(Cell::get))
                .unwrap()
                .join()
                .unwrap();
            assert_eq!(inherited, RUN_SCOPE.with(Cell::get));
        }
        assert_eq!(RUN_SCOPE.with(Cell::get), before);
    }
}
