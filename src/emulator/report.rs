//! What each emulator process measures and hands back to the launcher: HDR latency
//! histograms per path and counters, written as one JSON report per process.

pub use crate::output::Fault;
use crate::output::{LatencyPath, LatencyStats};
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use thiserror::Error;

/// Reading or writing a process report failed.
#[derive(Debug, Error)]
pub enum ReportError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
    /// Malformed report.
    #[error("{path}: malformed report: {reason}")]
    Malformed {
        /// File.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

/// HDR histogram of one latency path, in nanoseconds (1 ns .. 60 s, 3 significant digits).
#[derive(Debug, Clone)]
pub struct LatencyRecorder {
    hist: Histogram<u64>,
}

impl Default for LatencyRecorder {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyRecorder {
    /// Empty histogram; allocates once here, never while recording.
    pub fn new() -> Self {
        let hist = Histogram::new_with_bounds(1, 60_000_000_000, 3)
            .unwrap_or_else(|_| Histogram::new(3).unwrap_or_else(|_| unreachable!()));
        Self { hist }
    }

    /// Records one sample (clamped into the histogram's range).
    #[inline]
    pub fn record_ns(&mut self, ns: u64) {
        self.hist.saturating_record(ns.max(1));
    }

    /// Number of samples.
    pub fn len(&self) -> u64 {
        self.hist.len()
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.hist.is_empty()
    }

    /// Adds another recorder's samples.
    pub fn merge(&mut self, other: &LatencyRecorder) {
        let _ = self.hist.add(&other.hist);
    }

    /// Percentiles in microseconds.
    pub fn stats(&self) -> LatencyStats {
        let us = |ns: u64| ns as f64 / 1000.0;
        LatencyStats {
            p50: us(self.hist.value_at_quantile(0.50)),
            p90: us(self.hist.value_at_quantile(0.90)),
            p99: us(self.hist.value_at_quantile(0.99)),
            p999: us(self.hist.value_at_quantile(0.999)),
            max: us(self.hist.max()),
            samples: self.hist.len(),
        }
    }

    /// Histogram as hex of its V2 serialisation (so reports can be merged exactly).
    pub fn to_hex(&self) -> String {
        let mut bytes = Vec::new();
        if V2Serializer::new()
            .serialize(&self.hist, &mut bytes)
            .is_err()
        {
            return String::new();
        }
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Parses `to_hex` output.
    pub fn from_hex(hex: &str) -> Option<Self> {
        if !hex.len().is_multiple_of(2) {
            return None;
        }
        let bytes: Option<Vec<u8>> = (0..hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(hex.get(i..i + 2)?, 16).ok())
            .collect();
        let bytes = bytes?;
        let hist: Histogram<u64> = Deserializer::new()
            .deserialize(&mut bytes.as_slice())
            .ok()?;
        Some(Self { hist })
    }
}

/// One process's report, `processes/<name>.json` in the run folder.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ProcessReport {
    /// `plant`, `gate` or `vehicle-<i>`.
    pub process: String,
    /// OS process id.
    pub pid: u32,
    /// Histograms per path (hex V2 serialisation).
    pub histograms: BTreeMap<LatencyPath, String>,
    /// Counters (deadline misses, forwarded/withheld packets, dropped invalid packets...).
    pub counters: BTreeMap<String, u64>,
    /// Notes worth showing the user (e.g. a refused SCHED_FIFO).
    pub notes: Vec<String>,
    /// CPU time of the process (user + system), microseconds.
    pub cpu_us: u64,
    /// Peers lost during the run (the plant records them).
    #[serde(default)]
    pub faults: Vec<Fault>,
}

impl ProcessReport {
    /// Report of this process.
    pub fn new(process: &str) -> Self {
        Self {
            process: process.to_string(),
            pid: std::process::id(),
            ..Self::default()
        }
    }

    /// Adds a histogram under `path`.
    pub fn add_histogram(&mut self, path: LatencyPath, rec: &LatencyRecorder) {
        self.histograms.insert(path, rec.to_hex());
    }

    /// Records the allocations made since `baseline` (from `ipc::alloc::allocations`): the
    /// process's own requests, those inside iceoryx2 calls, and how many of all reached the
    /// system allocator.
    pub fn add_allocations(&mut self, baseline: Option<crate::ipc::alloc::AllocationCount>) {
        if let Some(then) = baseline {
            let now = crate::ipc::alloc::allocations();
            let c = &mut self.counters;
            c.insert("steady_state_allocations".into(), now.own - then.own);
            c.insert(
                "steady_state_iceoryx2_allocations".into(),
                now.iceoryx2 - then.iceoryx2,
            );
            c.insert(
                "steady_state_system_allocations".into(),
                now.system - then.system,
            );
        }
    }

    /// Writes `dir/<process>.json`.
    pub fn write(&self, dir: &Path) -> Result<(), ReportError> {
        let path = dir.join(format!("{}.json", self.process));
        let text = serde_json::to_string_pretty(self).map_err(|e| ReportError::Malformed {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        std::fs::write(&path, text).map_err(|source| ReportError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads a report written by `write`.
    pub fn read(path: &Path) -> Result<Self, ReportError> {
        let text = std::fs::read_to_string(path).map_err(|source| ReportError::Io {
            path: path.display().to_string(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| ReportError::Malformed {
            path: path.display().to_string(),
            reason: e.to_string(),
        })
    }
}

/// The fault of a seat that sent `count` invalid `what` (commands, V2V packets) by `step`.
pub fn invalid_packets_fault(seat: &str, count: u64, what: &str, step: u64, time: f64) -> Fault {
    Fault {
        process: seat.to_string(),
        step,
        time,
        action: format!("{count} invalid {what} dropped"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_round_trips_and_merges() {
        let mut a = LatencyRecorder::new();
        for v in 1..=1000u64 {
            a.record_ns(v * 1000);
        }
        let b = LatencyRecorder::from_hex(&a.to_hex()).unwrap_or_default();
        assert_eq!(b.len(), 1000);
        let mut c = a.clone();
        c.merge(&b);
        assert_eq!(c.len(), 2000);
        let s = a.stats();
        assert!((s.p50 - 500.0).abs() < 2.0, "{s:?}");
        assert!((s.max - 1000.0).abs() < 2.0, "{s:?}");
        assert!(LatencyRecorder::from_hex("zz").is_none());
    }
}
