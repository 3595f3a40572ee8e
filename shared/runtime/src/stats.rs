use depthflow_contract::{LATENCY_BUCKET_COUNT, LATENCY_BUCKETS_MS, LatencySummary};
use hdrhistogram::Histogram;

/// A latency distribution in ns: an HDR histogram (3 significant digits, 1 µs to 1 h) for
/// the percentiles plus the fixed buckets Prometheus wants.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: Histogram<u64>,
    buckets: [u64; LATENCY_BUCKET_COUNT],
    sum_ns: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    const LOW_NS: u64 = 1_000;
    const HIGH_NS: u64 = 3_600_000_000_000;

    pub fn new() -> Self {
        // Bounds are constants that hdrhistogram accepts, so this cannot fail.
        let hist = Histogram::new_with_bounds(Self::LOW_NS, Self::HIGH_NS, 3)
            .unwrap_or_else(|_| Histogram::new(3).unwrap_or_else(|_| unreachable!()));
        Self {
            hist,
            buckets: [0; LATENCY_BUCKET_COUNT],
            sum_ns: 0,
        }
    }

    pub fn record(&mut self, ns: u64) {
        let v = ns.clamp(Self::LOW_NS, Self::HIGH_NS);
        let _ = self.hist.record(v);
        self.sum_ns = self.sum_ns.saturating_add(ns);
        let ms = ns as f64 / 1e6;
        let i = LATENCY_BUCKETS_MS
            .iter()
            .position(|&b| ms <= b)
            .unwrap_or(LATENCY_BUCKETS_MS.len());
        self.buckets[i] += 1;
    }

    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    pub fn summary(&self) -> LatencySummary {
        if self.hist.is_empty() {
            return LatencySummary::default();
        }
        LatencySummary {
            count: self.hist.len(),
            p50_ns: self.hist.value_at_quantile(0.50),
            p90_ns: self.hist.value_at_quantile(0.90),
            p99_ns: self.hist.value_at_quantile(0.99),
            max_ns: self.hist.max(),
            sum_ns: self.sum_ns,
            buckets: self.buckets,
        }
    }
}

/// User + system CPU time of this process, ns.
pub fn process_cpu_ns() -> u64 {
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage fills the struct we own.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) } != 0 {
        return 0;
    }
    let tv = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1_000;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// Resident set size of this process, bytes (from `/proc/self/statm`).
pub fn process_rss_bytes() -> u64 {
    let Ok(text) = std::fs::read_to_string("/proc/self/statm") else {
        return 0;
    };
    let pages: u64 = text
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    pages * page.max(0) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_buckets() {
        let mut h = LatencyHistogram::new();
        for i in 1..=100u64 {
            h.record(i * 1_000_000); // 1..100 ms
        }
        let s = h.summary();
        assert_eq!(s.count, 100);
        let close = |a: u64, b: u64| (a as f64 - b as f64).abs() / b as f64 <= 0.01;
        assert!(close(s.p50_ns, 50_000_000), "{}", s.p50_ns);
        assert!(close(s.p99_ns, 99_000_000), "{}", s.p99_ns);
        assert!(close(s.max_ns, 100_000_000));
        assert_eq!(s.buckets.iter().sum::<u64>(), 100);
        // 1 ms lands in the `<= 1 ms` bucket (index 3), 100 ms in `<= 100 ms` (index 10)
        assert_eq!(s.buckets[3], 1);
        assert_eq!(s.buckets[10], 50);
    }

    #[test]
    fn cpu_and_rss_are_read() {
        assert!(process_rss_bytes() > 0);
        let mut x = 0u64;
        for i in 0..1_000_000u64 {
            x = x.wrapping_add(i * i);
        }
        assert!(x > 0);
        assert!(process_cpu_ns() > 0);
    }
}
