//! Parallel maps over independent training runs whose results, and the progress they
//! report, do not depend on the number of threads: each item is computed from its index
//! alone (its own seed; never a shared RNG drawn in order), results are collected in index
//! order, and progress reaches the caller's callback in the order a sequential loop
//! produces it — every event of item 0, then of item 1, … — the lowest unfinished item's
//! as they happen, later items' held until their turn. So an epoch callback of the
//! hidden-size search sees one sequence for any thread count while the sizes train side by
//! side. (The command line's progress counts finished items instead, as they finish:
//! `crate::progress`.)
//!
//! [`for_each_ordered`] hands each result to the caller, in index order, as soon as it and
//! all before it are done: the EM sweep runs its sequential chain over K on them while the
//! k-means++ starts of larger K are still being computed.
//!
//! Runs on the current rayon pool (the global one, or the one a caller `install`s). The
//! callback is `FnMut` and stays on the calling thread; when that thread is itself a pool
//! worker it runs pending items while it waits, so a one-thread pool cannot deadlock.

use std::time::Duration;

use crossbeam_channel::{Receiver, TryRecvError};

enum Message<P, R> {
    Progress(usize, P),
    Done(usize, R),
    /// The item's work panicked; the scope re-raises the panic once every item has ended.
    Panicked,
}

/// Sends [`Message::Panicked`] if dropped before being disarmed (an unwinding item).
struct PanicGuard<'a, P, R> {
    tx: &'a crossbeam_channel::Sender<Message<P, R>>,
    armed: bool,
}

impl<P, R> Drop for PanicGuard<'_, P, R> {
    fn drop(&mut self) {
        if self.armed {
            let _ = self.tx.send(Message::Panicked);
        }
    }
}

/// How long a pool worker waiting for progress sleeps between looks for pending work
/// (only while every remaining item runs on another thread).
const IDLE_WAIT: Duration = Duration::from_millis(1);

/// The next message, running pending pool work while none has arrived; `None` once every
/// sender is gone.
fn next_message<M>(rx: &Receiver<M>) -> Option<M> {
    loop {
        match rx.try_recv() {
            Ok(m) => return Some(m),
            Err(TryRecvError::Disconnected) => return None,
            Err(TryRecvError::Empty) => {}
        }
        match rayon::yield_now() {
            Some(rayon::Yield::Executed) => {}
            Some(rayon::Yield::Idle) => match rx.recv_timeout(IDLE_WAIT) {
                Ok(m) => return Some(m),
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => return None,
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
            },
            // Not a pool thread: the pool runs the items; wait for them.
            None => return rx.recv().ok(),
        }
    }
}

/// `work(index, item, report)` for every item in parallel; the results in index order.
/// `report(p)` from inside `work` reaches `on_progress` as described in the module doc.
pub fn map_ordered<T, R, P, F>(items: &[T], work: F, on_progress: &mut dyn FnMut(P)) -> Vec<R>
where
    T: Sync,
    R: Send,
    P: Send,
    F: Fn(usize, &T, &dyn Fn(P)) -> R + Sync,
{
    let mut results = Vec::with_capacity(items.len());
    run_ordered(items, work, on_progress, &mut |_, r| results.push(r));
    results
}

/// `work(index, item)` for every item in parallel; `on_result(index, result)` on the
/// calling thread in index order, each as soon as it and every earlier item are done, so
/// the caller can go on with them (a sequential chain over the results) while later items
/// still run.
pub fn for_each_ordered<T, R, F>(items: &[T], work: F, on_result: &mut dyn FnMut(usize, R))
where
    T: Sync,
    R: Send,
    F: Fn(usize, &T) -> R + Sync,
{
    run_ordered(items, |i, t, _| work(i, t), &mut |_: ()| {}, on_result);
}

fn run_ordered<T, R, P, F>(
    items: &[T],
    work: F,
    on_progress: &mut dyn FnMut(P),
    on_result: &mut dyn FnMut(usize, R),
) where
    T: Sync,
    R: Send,
    P: Send,
    F: Fn(usize, &T, &dyn Fn(P)) -> R + Sync,
{
    let n = items.len();
    let mut results: Vec<Option<R>> = (0..n).map(|_| None).collect();
    let mut held: Vec<Vec<P>> = (0..n).map(|_| Vec::new()).collect();
    let (tx, rx) = crossbeam_channel::unbounded::<Message<P, R>>();
    let mut delivered = 0;
    rayon::in_place_scope(|scope| {
        for (index, item) in items.iter().enumerate() {
            let tx = tx.clone();
            let work = &work;
            scope.spawn(move |_| {
                let mut guard = PanicGuard {
                    tx: &tx,
                    armed: true,
                };
                let report = |p: P| {
                    let _ = tx.send(Message::Progress(index, p));
                };
                let r = work(index, item, &report);
                guard.armed = false;
                let _ = tx.send(Message::Done(index, r));
            });
        }
        drop(tx);
        // `delivered` is the lowest item whose progress and result are not delivered yet.
        while delivered < n {
            match next_message(&rx) {
                Some(Message::Progress(i, p)) if i == delivered => on_progress(p),
                Some(Message::Progress(i, p)) => held[i].push(p),
                Some(Message::Done(i, r)) => {
                    results[i] = Some(r);
                    while let Some(r) = results.get_mut(delivered).and_then(Option::take) {
                        on_result(delivered, r);
                        delivered += 1;
                        if delivered < n {
                            held[delivered].drain(..).for_each(&mut *on_progress);
                        }
                    }
                }
                Some(Message::Panicked) | None => break,
            }
        }
    });
    // Only a panicking item (re-raised by the scope above) leaves items undelivered.
    assert_eq!(delivered, n, "every item finished");
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Item i reports (i, 0..=i) and returns i²; with 1 and 3 threads the results and the
    /// progress sequence equal the sequential loop's, even when later items finish first.
    #[test]
    fn results_and_progress_come_in_sequential_order_for_any_thread_count() {
        let items: Vec<u64> = (0..8).collect();
        let sequential: Vec<(u64, u64)> = items
            .iter()
            .flat_map(|&i| (0..=i).map(move |k| (i, k)))
            .collect();
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut seen = Vec::new();
            let out = pool.install(|| {
                map_ordered(
                    &items,
                    |index, &i, report| {
                        assert_eq!(index as u64, i);
                        // Early items take longest, so later ones finish first.
                        std::thread::sleep(Duration::from_millis(2 * (8 - i)));
                        for k in 0..=i {
                            report((i, k));
                        }
                        i * i
                    },
                    &mut |p| seen.push(p),
                )
            });
            assert_eq!(out, items.iter().map(|i| i * i).collect::<Vec<_>>());
            assert_eq!(seen, sequential, "{threads} threads");
        }
        // From a thread outside any pool (the CLI's main thread): the global pool.
        let mut seen = Vec::new();
        let out = std::thread::spawn(move || {
            let out = map_ordered(
                &[3u64, 4],
                |_, &i, r| {
                    r(i);
                    i + 1
                },
                &mut |p| seen.push(p),
            );
            (out, seen)
        })
        .join()
        .unwrap();
        assert_eq!(out, (vec![4, 5], vec![3, 4]));
    }

    /// Results reach `on_result` in index order, each once, for any thread count, even
    /// when later items finish first.
    #[test]
    fn results_are_handed_over_in_index_order() {
        let items: Vec<u64> = (0..6).collect();
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut got = Vec::new();
            pool.install(|| {
                for_each_ordered(
                    &items,
                    |_, &i| {
                        std::thread::sleep(Duration::from_millis(2 * (6 - i)));
                        10 * i
                    },
                    &mut |index, r| got.push((index, r)),
                )
            });
            assert_eq!(
                got,
                (0..6).map(|i| (i as usize, 10 * i)).collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn a_panicking_item_panics_the_caller() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.install(|| {
                map_ordered(
                    &[0, 1, 2],
                    |_, &i, _| {
                        assert_ne!(i, 1, "item 1 fails");
                        i
                    },
                    &mut |_: ()| {},
                )
            })
        }));
        assert!(r.is_err());
    }
}
