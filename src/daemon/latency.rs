//! Latency from the arrival of the record that completes a cycle to its result leaving the
//! core, in a fixed logarithmic histogram (no allocation per cycle, bounded memory).

use std::time::Duration;

/// Buckets per factor of two: 16 gives a resolution of about 4.4 %.
const PER_OCTAVE: usize = 16;
/// From 1 us to 2^24 us (about 17 s).
const OCTAVES: usize = 24;

/// A latency histogram with percentiles.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    counts: Vec<u64>,
    n: u64,
    max_ns: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            counts: vec![0; PER_OCTAVE * OCTAVES + 1],
            n: 0,
            max_ns: 0,
        }
    }
}

/// The percentiles of a histogram, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct LatencySummary {
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl LatencyHistogram {
    fn bucket(ns: u64) -> usize {
        let us = ns as f64 / 1e3;
        if us <= 1.0 {
            return 0;
        }
        let b = (us.log2() * PER_OCTAVE as f64).ceil() as usize;
        b.min(PER_OCTAVE * OCTAVES)
    }

    /// The upper edge of bucket `b` (us).
    fn upper_us(b: usize) -> f64 {
        (b as f64 / PER_OCTAVE as f64).exp2()
    }

    pub fn add(&mut self, d: Duration) {
        let ns = d.as_nanos().min(u64::MAX as u128) as u64;
        self.counts[Self::bucket(ns)] += 1;
        self.n += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// The smallest bucket edge below which a fraction `q` of the values lie (us).
    fn quantile_us(&self, q: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let target = (q * self.n as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= target {
                return Self::upper_us(b).min(self.max_ns as f64 / 1e3);
            }
        }
        self.max_ns as f64 / 1e3
    }

    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            count: self.n,
            p50_us: self.quantile_us(0.5),
            p99_us: self.quantile_us(0.99),
            max_us: self.max_ns as f64 / 1e3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_within_the_bucket_resolution() {
        let mut h = LatencyHistogram::default();
        // 1..=1000 us: p50 500 us, p99 990 us.
        for us in 1..=1000u64 {
            h.add(Duration::from_micros(us));
        }
        let s = h.summary();
        assert_eq!(s.count, 1000);
        assert!((s.p50_us / 500.0 - 1.0).abs() < 0.05, "{s:?}");
        assert!((s.p99_us / 990.0 - 1.0).abs() < 0.05, "{s:?}");
        assert_eq!(s.max_us, 1000.0);
        assert_eq!(LatencyHistogram::default().summary().p99_us, 0.0);
    }
}
