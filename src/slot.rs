//! Hand-off between threads where the newest value wins. A [`latest_slot`]: the writer
//! never blocks, the reader always gets the newest complete value (a wait-free triple
//! buffer; older values are overwritten, which is what a controller wants from a sensor).
//! A [`newest_wins_queue`]: a bounded queue for a stream every item of which a consumer
//! wants (features for the recorder), whose sender, when the queue is full, drops the
//! *oldest* item and counts it, so a slow consumer loses history, never the present.

use triple_buffer::triple_buffer;

/// A value with the time it was produced and a sequence number (0 = never written).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stamped<T> {
    pub stamp_s: f64,
    pub seq: u64,
    pub value: T,
}

pub struct SlotWriter<T: Send> {
    input: triple_buffer::Input<Stamped<T>>,
    seq: u64,
}

pub struct SlotReader<T: Send> {
    output: triple_buffer::Output<Stamped<T>>,
}

/// Creates a slot holding `initial` with sequence 0 and stamp −∞.
pub fn latest_slot<T: Clone + Send>(initial: T) -> (SlotWriter<T>, SlotReader<T>) {
    let (input, output) = triple_buffer(&Stamped {
        stamp_s: f64::NEG_INFINITY,
        seq: 0,
        value: initial,
    });
    (SlotWriter { input, seq: 0 }, SlotReader { output })
}

impl<T: Clone + Send> SlotWriter<T> {
    pub fn publish(&mut self, value: T, stamp_s: f64) {
        self.seq += 1;
        self.input.write(Stamped {
            stamp_s,
            seq: self.seq,
            value,
        });
    }
}

impl<T: Clone + Send> SlotReader<T> {
    /// The newest value (a copy).
    pub fn latest(&mut self) -> Stamped<T> {
        self.output.read().clone()
    }
}

/// The sending end of a [`newest_wins_queue`].
pub struct QueueSender<T> {
    tx: crossbeam_channel::Sender<T>,
    /// A receiver of the same queue, to take the oldest item out when it is full.
    oldest: crossbeam_channel::Receiver<T>,
    dropped: u64,
}

/// A bounded queue of `capacity` items (≥ 1) where a full queue drops its oldest item.
pub fn newest_wins_queue<T>(capacity: usize) -> (QueueSender<T>, crossbeam_channel::Receiver<T>) {
    let (tx, rx) = crossbeam_channel::bounded(capacity.max(1));
    (
        QueueSender {
            tx,
            oldest: rx.clone(),
            dropped: 0,
        },
        rx,
    )
}

impl<T> QueueSender<T> {
    /// Queues `item`; never blocks and never allocates. A full queue first loses its oldest
    /// item (counted in [`Self::dropped`]).
    pub fn send(&mut self, item: T) {
        let mut item = item;
        loop {
            match self.tx.try_send(item) {
                Ok(()) => return,
                Err(crossbeam_channel::TrySendError::Full(back)) => {
                    item = back;
                    if self.oldest.try_recv().is_ok() {
                        self.dropped += 1;
                    }
                }
                // Every receiver is gone (the consumer ended): nothing to keep.
                Err(crossbeam_channel::TrySendError::Disconnected(_)) => return,
            }
        }
    }

    /// Items dropped to make room for newer ones.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_queue_drops_the_oldest_items_and_counts_them() {
        let (mut tx, rx) = newest_wins_queue(3);
        for i in 0..10 {
            tx.send(i);
        }
        assert_eq!(tx.dropped(), 7);
        let kept: Vec<i32> = rx.try_iter().collect();
        assert_eq!(kept, vec![7, 8, 9], "the newest three");
    }

    #[test]
    fn reader_sees_only_the_newest_value() {
        let (mut w, mut r) = latest_slot(0u32);
        assert_eq!(r.latest().seq, 0);
        for i in 1..=5 {
            w.publish(i, i as f64);
        }
        let l = r.latest();
        assert_eq!((l.value, l.seq, l.stamp_s), (5, 5, 5.0));
        let h = std::thread::spawn(move || {
            for i in 6..=1000 {
                w.publish(i, i as f64);
            }
        });
        h.join().unwrap();
        assert_eq!(r.latest().value, 1000);
    }
}
