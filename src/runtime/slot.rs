//! Latest-value hand-off between threads: the writer never blocks, the reader always gets
//! the newest complete value (a wait-free triple buffer; older values are overwritten,
//! which is what a controller wants from a sensor).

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

#[cfg(test)]
mod tests {
    use super::*;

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
