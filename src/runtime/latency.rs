//! Latency figures of a run: a fixed histogram (0.1 ms bins up to 1 s, one more bin for
//! anything longer) allocated once, so recording a sample on the control or the robot thread
//! allocates nothing, and its summary (p50, p99, max) for `summary.json`.

/// Percentiles of a latency (ms).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LatencySummary {
    pub samples: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

/// A latency histogram in 0.1 ms bins up to 1 s.
pub struct LatencyHistogram {
    bins: Vec<u32>,
    samples: u64,
    max_ms: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    const BIN_MS: f64 = 0.1;
    const BINS: usize = 10_000;

    pub fn new() -> Self {
        Self {
            bins: vec![0; Self::BINS + 1],
            samples: 0,
            max_ms: 0.0,
        }
    }

    /// Counts one latency (ms; a negative one, from clocks read out of order, as 0).
    pub fn record(&mut self, ms: f64) {
        let ms = ms.max(0.0);
        let bin = ((ms / Self::BIN_MS) as usize).min(Self::BINS);
        self.bins[bin] += 1;
        self.samples += 1;
        self.max_ms = self.max_ms.max(ms);
    }

    /// The upper edge of the bin holding quantile `q`.
    fn quantile_ms(&self, q: f64) -> f64 {
        let rank = ((q * self.samples as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += u64::from(n);
            if seen >= rank {
                // Bin edges as tenths: (i + 1) / 10 prints as the decimal it is.
                return ((i + 1) as f64 / (1.0 / Self::BIN_MS)).min(self.max_ms);
            }
        }
        self.max_ms
    }

    /// `None` before the first sample.
    pub fn summary(&self) -> Option<LatencySummary> {
        (self.samples > 0).then(|| LatencySummary {
            samples: self.samples,
            p50_ms: self.quantile_ms(0.5),
            p99_ms: self.quantile_ms(0.99),
            max_ms: self.max_ms,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::LatencyHistogram;

    #[test]
    fn latency_percentiles_are_the_bins_of_the_ranks() {
        let mut h = LatencyHistogram::new();
        assert!(h.summary().is_none());
        // 1.05, 2.05, …, 100.05 ms: the median is the 50th value, p99 the 99th.
        for k in 1..=100 {
            h.record(k as f64 + 0.05);
        }
        let s = h.summary().unwrap();
        assert_eq!(s.samples, 100);
        assert!((s.p50_ms - 50.1).abs() < 1e-9, "{s:?}");
        assert!((s.p99_ms - 99.1).abs() < 1e-9, "{s:?}");
        assert_eq!(s.max_ms, 100.05);
        // Beyond the last bin: counted, and the maximum is exact.
        h.record(5000.0);
        assert_eq!(h.summary().unwrap().max_ms, 5000.0);
    }
}
