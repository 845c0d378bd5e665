//! What each emulator process measures and hands back to the launcher: HDR latency
//! histograms per path, the plant's per-second control-loop timeline and counters, written
//! as one JSON report per process; and the latency figures' inputs read back from them.

use super::role::Role;
use crate::core::Scenario;
use crate::output::latency_figure::{self, LatencyRecord, TimelineSecond};
pub use crate::output::Fault;
use crate::output::{LatencyPath, LatencyStats, MissCauses, OutputError, Summary};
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

    /// The percentile curve `(quantile, latency in µs)` of the HDR plot: `per_decade` points
    /// per decade of 1 / (1 - quantile), from quantile 0 up to 1 - 1/n for n samples (beyond
    /// it the histogram holds no information), then the largest sample at 1 - 1/n.
    pub fn quantile_curve(&self, per_decade: usize) -> Vec<(f64, f64)> {
        let n = self.hist.len();
        if n == 0 {
            return Vec::new();
        }
        let us = |ns: u64| ns as f64 / 1000.0;
        let top = (n as f64).log10();
        let steps = (top * per_decade.max(1) as f64).floor() as usize;
        let mut curve: Vec<(f64, f64)> = (0..=steps)
            .map(|i| {
                let q = 1.0 - 10f64.powf(-(i as f64) / per_decade.max(1) as f64);
                (q, us(self.hist.value_at_quantile(q)))
            })
            .collect();
        curve.push((1.0 - 1.0 / n as f64, us(self.hist.max())));
        curve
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
    /// Plant, real time only: the control loop per second of the run.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub timeline: Vec<TimelineSecond>,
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

/// Every path's histograms merged over the processes that measured it (a histogram that
/// does not parse is skipped); the vehicle paths of the `external` seats under their own
/// names ([`LatencyPath::outside`]).
pub fn merge_histograms(
    reports: &[ProcessReport],
    external: &[usize],
) -> BTreeMap<LatencyPath, LatencyRecorder> {
    let outside: Vec<String> = external.iter().map(|&i| Role::Vehicle(i).name()).collect();
    let mut merged: BTreeMap<LatencyPath, LatencyRecorder> = BTreeMap::new();
    for r in reports {
        let is_outside = outside.contains(&r.process);
        for (path, hex) in &r.histograms {
            if let Some(h) = LatencyRecorder::from_hex(hex) {
                let path = if is_outside { path.outside() } else { *path };
                merged.entry(path).or_default().merge(&h);
            }
        }
    }
    merged.retain(|_, h| !h.is_empty());
    merged
}

/// Points per decade of the HDR percentile curves.
const CURVE_POINTS_PER_DECADE: usize = 20;

/// The latency figures' inputs from the reports of `run_dir` (plant, gate and `followers`
/// vehicles, the `external` ones outside seats; a missing report is skipped): each path's
/// percentile curve and the plant's timeline.
pub fn latency_record(run_dir: &Path, followers: usize, external: &[usize]) -> LatencyRecord {
    let names = [Role::Plant, Role::Gate]
        .into_iter()
        .chain((1..=followers).map(Role::Vehicle))
        .map(Role::name);
    let reports: Vec<ProcessReport> = names
        .filter_map(|n| ProcessReport::read(&super::report_path(run_dir, &n)).ok())
        .collect();
    LatencyRecord {
        curves: merge_histograms(&reports, external)
            .into_iter()
            .map(|(p, h)| (p, h.quantile_curve(CURVE_POINTS_PER_DECADE)))
            .collect(),
        timeline: reports
            .iter()
            .find(|r| r.process == Role::Plant.name())
            .map(|r| r.timeline.clone())
            .unwrap_or_default(),
    }
}

/// Writes the latency files of a run (`output::latency_figure`) into `dir` from the reports
/// in `run_dir` (`external`: the outside seats); the deadline is the control period in wall
/// time (`speed` paces the clock).
pub fn write_latency_files(
    dir: &Path,
    run_dir: &Path,
    scn: &Scenario,
    speed: f64,
    external: &[usize],
    summary: &Summary,
) -> Result<(), OutputError> {
    let record = latency_record(run_dir, scn.followers(), external);
    let deadline_us = scn.timing.control_dt / speed * 1e6;
    latency_figure::write_latency(dir, summary.latency.as_ref(), &record, deadline_us)
}

/// Octaves of [`SecondLatency`]'s bins: 2^10 ns (about 1 µs) to 2^30 ns (about 1 s).
const TIMELINE_OCTAVES: (u32, u32) = (10, 30);
/// Bins per octave (9 % wide).
const TIMELINE_BINS_PER_OCTAVE: usize = 8;
const TIMELINE_BINS: usize =
    (TIMELINE_OCTAVES.1 - TIMELINE_OCTAVES.0) as usize * TIMELINE_BINS_PER_OCTAVE;

/// One second of control-loop latencies: a fixed log histogram (8 bins per octave, so its
/// percentiles are within 9 % of the true ones), the largest sample and the deadline misses
/// by cause (indexed by [`MissCause`]), plus the V2V packets late at the gate (gate only).
#[derive(Debug, Clone, Copy)]
struct SecondLatency {
    counts: [u32; TIMELINE_BINS],
    samples: u64,
    max_ns: u64,
    misses: [u64; MissCause::ALL.len()],
    gate_late: u64,
}

impl SecondLatency {
    const EMPTY: Self = Self {
        counts: [0; TIMELINE_BINS],
        samples: 0,
        max_ns: 0,
        misses: [0; MissCause::ALL.len()],
        gate_late: 0,
    };

    /// The bin of a latency (clamped into the bins' range).
    fn bin(ns: u64) -> usize {
        let lo = 1u64 << TIMELINE_OCTAVES.0;
        let v = ns.clamp(lo, (1u64 << TIMELINE_OCTAVES.1) - 1);
        let e = 63 - v.leading_zeros();
        let m = ((v >> (e - 3)) & 7) as usize;
        (e - TIMELINE_OCTAVES.0) as usize * TIMELINE_BINS_PER_OCTAVE + m
    }

    /// Upper edge of bin `b` (ns).
    fn upper_edge(b: usize) -> u64 {
        let (e, m) = (b / TIMELINE_BINS_PER_OCTAVE, b % TIMELINE_BINS_PER_OCTAVE);
        (9 + m as u64) << (e as u32 + TIMELINE_OCTAVES.0 - 3)
    }

    /// The quantile `q` (ns): the upper edge of the bin holding it, at most the largest
    /// sample; None without samples.
    fn quantile_ns(&self, q: f64) -> Option<u64> {
        let rank = ((self.samples as f64 * q).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if c > 0 && seen >= rank {
                return Some(Self::upper_edge(b).min(self.max_ns));
            }
        }
        None
    }
}

/// The plant's per-second record of the control loop in real time: allocated once for the
/// whole run, so recording never allocates.
#[derive(Debug, Clone)]
pub struct LatencyTimeline {
    seconds: Vec<SecondLatency>,
    control_dt: f64,
}

impl LatencyTimeline {
    /// A timeline of `duration` seconds of steps `control_dt` apart (empty when `enabled`
    /// is false: lockstep runs have no real-time second to speak of).
    pub fn new(enabled: bool, duration: f64, control_dt: f64) -> Self {
        // The last step, at t = duration, joins the last whole second.
        let len = if enabled && duration.is_finite() && duration >= 0.0 {
            (duration.ceil() as usize).max(1)
        } else {
            0
        };
        Self {
            seconds: vec![SecondLatency::EMPTY; len],
            control_dt,
        }
    }

    /// The second of step k (the last one for steps beyond the duration).
    fn second_mut(&mut self, k: u64) -> Option<&mut SecondLatency> {
        let s = (k as f64 * self.control_dt + 1e-9).floor() as usize;
        let last = self.seconds.len().checked_sub(1)?;
        self.seconds.get_mut(s.min(last))
    }

    /// Records the control-loop latency of a command answering step k.
    #[inline]
    pub fn record(&mut self, k: u64, ns: u64) {
        if let Some(s) = self.second_mut(k) {
            s.counts[SecondLatency::bin(ns)] += 1;
            s.samples += 1;
            s.max_ns = s.max_ns.max(ns);
        }
    }

    /// Records `count` deadline misses of `cause` at step k.
    #[inline]
    pub fn miss(&mut self, k: u64, cause: MissCause, count: u64) {
        if let Some(s) = self.second_mut(k) {
            s.misses[cause as usize] += count;
        }
    }

    /// Records a V2V packet of step k late at the gate.
    #[inline]
    pub fn gate_late(&mut self, k: u64) {
        if let Some(s) = self.second_mut(k) {
            s.gate_late += 1;
        }
    }

    /// The timeline as the report carries it, one entry per second.
    pub fn seconds(&self) -> Vec<TimelineSecond> {
        let us = |ns: u64| ns as f64 / 1000.0;
        self.seconds
            .iter()
            .enumerate()
            .map(|(i, s)| TimelineSecond {
                second: i as u64,
                samples: s.samples,
                p50_us: s.quantile_ns(0.50).map(us),
                p99_us: s.quantile_ns(0.99).map(us),
                max_us: (s.samples > 0).then(|| us(s.max_ns)),
                deadline_misses: s.misses.iter().sum(),
                misses_stall: s.misses[MissCause::Stall as usize],
                misses_vehicle_late: s.misses[MissCause::VehicleLate as usize],
                misses_other: s.misses[MissCause::Other as usize],
                gate_late: s.gate_late,
            })
            .collect()
    }
}

/// Why a command missed its period (real time; the rule is in docs/benchmarks.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissCause {
    /// The machine held the step: the plant woke more than one control period late in it,
    /// or published this follower's sample more than half a period late (also when it was
    /// held between two followers' samples), or the follower says the machine held it (bit 1
    /// of its answer), so no process of the chain could have been on time.
    Stall = 0,
    /// The plant was on time and the vehicle's answer came after the period's end (or it
    /// skipped the sample and answered a later one), on its own account: its computation
    /// was slow, it was stopped, or it does not say why.
    VehicleLate = 1,
    /// Neither: no answer to that step or a later one ever came.
    Other = 2,
}

impl MissCause {
    /// Every cause, in index order.
    pub const ALL: [MissCause; 3] = [MissCause::Stall, MissCause::VehicleLate, MissCause::Other];

    /// The counter name in the plant's report.
    pub fn counter(self) -> &'static str {
        match self {
            MissCause::Stall => "misses_stall",
            MissCause::VehicleLate => "misses_vehicle_late",
            MissCause::Other => "misses_other",
        }
    }
}

/// Steps at the start of a run whose misses are also counted on their own (the start-up).
pub const START_STEPS: u64 = 100;

/// Misses of one follower still waiting for its late answer to tell their cause.
#[derive(Debug, Clone, Copy, Default)]
struct PendingMisses {
    first_step: u64,
    count: u64,
}

/// The plant's account of the deadline misses in real time, each with its cause: a stall is
/// known at once, a vehicle's lateness once its late answer (or a later one) comes; what is
/// still unanswered at the end is `other`. Allocates only in [`MissLedger::new`].
#[derive(Debug, Clone)]
pub struct MissLedger {
    /// One control period in wall time (ns): lateness beyond it is a stall.
    period_ns: u64,
    /// The plant's largest lateness over the waits of the current step.
    step_lateness_ns: u64,
    /// How late the plant published each follower's sample of the current step (a plant
    /// held between two samples leaves the later followers too little of the period).
    publish_lateness_ns: Vec<u64>,
    /// The longest stall: lateness (ns) and step.
    longest_stall: Option<(u64, u64)>,
    pending: Vec<Option<PendingMisses>>,
    counts: [u64; MissCause::ALL.len()],
    /// Misses in the first [`START_STEPS`] steps: every cause, and the stalls among them.
    first_steps: u64,
    first_steps_stall: u64,
    /// The first step with a miss of any cause.
    first_miss_step: Option<u64>,
}

impl MissLedger {
    /// A ledger for `n` followers and a control period of `period_ns` wall-clock ns.
    pub fn new(n: usize, period_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            step_lateness_ns: 0,
            publish_lateness_ns: vec![0; n],
            longest_stall: None,
            pending: vec![None; n],
            counts: [0; MissCause::ALL.len()],
            first_steps: 0,
            first_steps_stall: 0,
            first_miss_step: None,
        }
    }

    /// The plant woke `lateness_ns` after a deadline of step k.
    #[inline]
    pub fn woke(&mut self, k: u64, lateness_ns: u64) {
        self.step_lateness_ns = self.step_lateness_ns.max(lateness_ns);
        if lateness_ns > self.period_ns && self.longest_stall.is_none_or(|(l, _)| lateness_ns > l) {
            self.longest_stall = Some((lateness_ns, k));
        }
    }

    /// The plant published follower i's (0-based) sample of the current step `lateness_ns`
    /// after the step's start.
    #[inline]
    pub fn published(&mut self, i: usize, lateness_ns: u64) {
        if let Some(l) = self.publish_lateness_ns.get_mut(i) {
            *l = lateness_ns;
        }
    }

    /// The machine held follower i (0-based) in the current step: the plant was more than a
    /// period late in it or published i's sample more than half a period late.
    #[inline]
    pub fn held(&self, i: usize) -> bool {
        self.step_lateness_ns > self.period_ns
            || self
                .publish_lateness_ns
                .get(i)
                .is_some_and(|&l| l > self.period_ns / 2)
    }

    /// End of step k: `missed[i]` says follower i (0-based) missed it.
    pub fn end_step(
        &mut self,
        k: u64,
        missed: impl Iterator<Item = bool>,
        t: &mut LatencyTimeline,
    ) {
        for (i, _) in missed.enumerate().filter(|(_, m)| *m) {
            self.first_miss_step.get_or_insert(k);
            if k < START_STEPS {
                self.first_steps += 1;
            }
            if self.held(i) {
                self.count(MissCause::Stall, k, 1, t);
            } else if let Some(p) = self.pending.get_mut(i) {
                let run = p.get_or_insert(PendingMisses {
                    first_step: k,
                    count: 0,
                });
                run.count += 1;
            }
        }
        self.step_lateness_ns = 0;
        self.publish_lateness_ns.iter_mut().for_each(|l| *l = 0);
    }

    /// Follower i (0-based) answered `step`: its pending misses up to that step were late
    /// answers, the machine's if it says it `woke_late` (more than half a period after the
    /// first sample it took, not stopped), else its own.
    #[inline]
    pub fn answered(&mut self, i: usize, step: u64, woke_late: bool, t: &mut LatencyTimeline) {
        let Some(slot) = self.pending.get_mut(i) else {
            return;
        };
        if let Some(p) = slot.filter(|p| step >= p.first_step) {
            *slot = None;
            let cause = if woke_late {
                MissCause::Stall
            } else {
                MissCause::VehicleLate
            };
            self.count(cause, p.first_step, p.count, t);
        }
    }

    /// End of the run: what is still unanswered has no cause.
    pub fn finish(&mut self, t: &mut LatencyTimeline) {
        for i in 0..self.pending.len() {
            if let Some(p) = self.pending[i].take() {
                self.count(MissCause::Other, p.first_step, p.count, t);
            }
        }
    }

    /// `count` misses of `cause`, the steps from `first_step` on.
    fn count(&mut self, cause: MissCause, first_step: u64, count: u64, t: &mut LatencyTimeline) {
        self.counts[cause as usize] += count;
        if cause == MissCause::Stall {
            self.first_steps_stall += START_STEPS.saturating_sub(first_step).min(count);
        }
        for k in first_step..first_step + count {
            t.miss(k, cause, 1);
        }
    }

    /// Every miss so far with a cause.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// The counters of the plant's report (read back by [`miss_causes`]).
    pub fn write(&self, counters: &mut BTreeMap<String, u64>) {
        for c in MissCause::ALL {
            counters.insert(c.counter().into(), self.counts[c as usize]);
        }
        counters.insert("misses_first_100_steps".into(), self.first_steps);
        counters.insert(
            "misses_first_100_steps_stall".into(),
            self.first_steps_stall,
        );
        if let Some(k) = self.first_miss_step {
            counters.insert("first_miss_step".into(), k);
        }
        if let Some((ns, k)) = self.longest_stall {
            counters.insert("longest_stall_us".into(), ns / 1000);
            counters.insert("longest_stall_step".into(), k);
        }
    }
}

/// The gate's account of V2V packets late at the gate (real time): a packet is late when it
/// is in its receivers' channels more than one control period after its step began (the
/// leader's beacon of that step was sent), so its receivers read it a step late.
#[derive(Debug, Clone)]
pub struct GateLateness {
    /// One control period in wall time (ns); None in lockstep (no deadlines).
    period_ns: Option<u64>,
    /// The newest leader beacon: its step and when the plant sent it.
    beacon: Option<(u64, u64)>,
    late: u64,
    timeline: LatencyTimeline,
}

impl GateLateness {
    /// The account of a run (`period_ns` None in lockstep), sized for `duration` seconds of
    /// steps `control_dt` apart.
    pub fn new(period_ns: Option<u64>, duration: f64, control_dt: f64) -> Self {
        Self {
            period_ns,
            beacon: None,
            late: 0,
            timeline: LatencyTimeline::new(period_ns.is_some(), duration, control_dt),
        }
    }

    /// A packet of `step` from sender `j` (0: the leader, sent at `sent_ns`) was forwarded
    /// at once, in every receiver's channel at `done_ns`.
    #[inline]
    pub fn forwarded(&mut self, j: usize, step: u64, sent_ns: u64, done_ns: u64) {
        let Some(period) = self.period_ns else {
            return;
        };
        if j == 0 {
            self.beacon = Some((step, sent_ns));
        }
        // Before its step's beacon has come, the packet's own sending time stands in.
        let began = match self.beacon {
            Some((s, t)) if s == step => t.min(sent_ns),
            _ => sent_ns,
        };
        if done_ns.saturating_sub(began) > period {
            self.late += 1;
            self.timeline.gate_late(step);
        }
    }

    /// The counter and the per-second record into the gate's report.
    pub fn write(&self, report: &mut ProcessReport) {
        if self.period_ns.is_some() {
            report.counters.insert("late_packets".into(), self.late);
            report.timeline = self.timeline.seconds();
        }
    }
}

/// `summary.emulator.misses` from the reports: the plant's counters by cause and the gate's
/// late packets; None when the plant counted none (lockstep, or no plant report).
pub fn miss_causes(reports: &[ProcessReport]) -> Option<MissCauses> {
    let plant = reports.iter().find(|r| r.process == Role::Plant.name())?;
    let c = &plant.counters;
    let get = |name: &str| c.get(name).copied();
    let gate_late = reports
        .iter()
        .find(|r| r.process == Role::Gate.name())
        .and_then(|g| g.counters.get("late_packets").copied())
        .unwrap_or(0);
    Some(MissCauses {
        first_100_steps: get("misses_first_100_steps")?,
        first_100_steps_stall: get("misses_first_100_steps_stall")?,
        first_miss_step: get("first_miss_step"),
        gate_late,
        longest_stall_ms: get("longest_stall_us").map_or(0.0, |us| us as f64 / 1000.0),
        longest_stall_step: get("longest_stall_step"),
        other: get(MissCause::Other.counter())?,
        stall: get(MissCause::Stall.counter())?,
        vehicle_late: get(MissCause::VehicleLate.counter())?,
    })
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

    #[test]
    fn quantile_curve_climbs_to_the_largest_sample() {
        let mut h = LatencyRecorder::new();
        for v in 1..=10_000u64 {
            h.record_ns(v * 1000);
        }
        let c = h.quantile_curve(20);
        // 4 decades of 1 / (1 - q) at 20 points each, q = 0 and the max.
        assert_eq!(c.len(), 82, "{c:?}");
        assert!(c.windows(2).all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1));
        assert!((c[20].0 - 0.9).abs() < 1e-12 && (c[20].1 - 9000.0).abs() < 10.0);
        assert!((c[81].1 - 10_000.0).abs() < 10.0);
        assert!(LatencyRecorder::new().quantile_curve(20).is_empty());
    }

    #[test]
    fn timeline_p99_per_second_and_misses() {
        let mut t = LatencyTimeline::new(true, 2.0, 0.01);
        // Second 0: 99 fast samples and one slow; second 1: 100 at 50 µs, 2 misses.
        for k in 0..99 {
            t.record(k, 20_000);
        }
        t.record(99, 5_000_000);
        for k in 100..200 {
            t.record(k, 50_000);
        }
        t.miss(150, MissCause::Stall, 2);
        t.miss(160, MissCause::VehicleLate, 1);
        t.record(500, 30_000);
        let s = t.seconds();
        assert_eq!(s.len(), 2);
        let p99 = |i: usize| s[i].p99_us.unwrap_or(f64::NAN);
        assert!(p99(0) >= 20.0 && p99(0) < 20.0 * 1.1, "{s:?}");
        assert_eq!(s[0].max_us, Some(5000.0));
        assert!(p99(1) >= 50.0 && p99(1) < 55.0, "{s:?}");
        assert_eq!((s[1].deadline_misses, s[0].deadline_misses), (3, 0));
        assert_eq!((s[1].misses_stall, s[1].misses_vehicle_late), (2, 1));
        let p50 = s[1].p50_us.unwrap_or(f64::NAN);
        assert!((50.0..55.0).contains(&p50), "{s:?}");
        // Beyond the duration: the last second.
        assert_eq!(s[1].samples, 101);
        assert!(LatencyTimeline::new(false, 2.0, 0.01).seconds().is_empty());
    }

    #[test]
    fn misses_get_their_cause() {
        let period = 1_000_000;
        let mut t = LatencyTimeline::new(true, 2.0, 0.001);
        let mut m = MissLedger::new(2, period);
        // Step 5: the plant woke 40 ms late, both followers missed: two stalls.
        m.woke(5, 40_000_000);
        m.end_step(5, [true, true].into_iter(), &mut t);
        // Steps 6, 7: the plant on time, follower 1 silent; its answer to step 8 comes.
        for k in 6..8 {
            m.woke(k, 20_000);
            m.end_step(k, [true, false].into_iter(), &mut t);
        }
        m.answered(0, 8, false, &mut t);
        // Step 9: follower 2's sample published 600 us late (the plant held after follower
        // 1's, on time), follower 2 missed: the plant left it too little.
        m.woke(9, 20_000);
        m.published(0, 20_000);
        m.published(1, 600_000);
        assert!(m.held(1) && !m.held(0));
        m.end_step(9, [false, true].into_iter(), &mut t);
        assert!(!m.held(1), "a new step starts unheld");
        // Step 10: follower 1's sample 600 us late, follower 2's 400 us: follower 2 had more
        // than half the period, missed and does not say the machine held it: its own.
        m.published(0, 600_000);
        m.published(1, 400_000);
        m.end_step(10, [false, true].into_iter(), &mut t);
        m.answered(1, 11, false, &mut t);
        // Step 1200: follower 2 misses and never answers again.
        m.woke(1200, 10_000);
        m.end_step(1200, [false, true].into_iter(), &mut t);
        // An old answer does not explain a newer miss.
        m.answered(1, 1199, true, &mut t);
        m.finish(&mut t);
        let mut c = BTreeMap::new();
        m.write(&mut c);
        let get = |k: &str| c.get(k).copied();
        assert_eq!(get("misses_stall"), Some(3));
        assert_eq!(get("misses_vehicle_late"), Some(3));
        assert_eq!(get("misses_other"), Some(1));
        assert_eq!(get("misses_first_100_steps"), Some(6));
        assert_eq!(get("misses_first_100_steps_stall"), Some(3));
        assert_eq!(
            (get("longest_stall_us"), get("longest_stall_step")),
            (Some(40_000), Some(5))
        );
        assert_eq!(m.total(), 7);
        assert_eq!(get("first_miss_step"), Some(5));
        let s = t.seconds();
        assert_eq!((s[0].misses_stall, s[0].misses_vehicle_late), (3, 3));
        assert_eq!((s[1].misses_other, s[1].deadline_misses), (1, 1));
    }

    #[test]
    fn late_packets_are_judged_from_their_step_s_beacon() {
        let mut g = GateLateness::new(Some(1_000_000), 1.0, 0.001);
        // Beacon of step 3 sent at 10 ms; a follower's packet of step 3 forwarded at
        // 10.5 ms is in time, at 11.5 ms late; a late beacon (a stalled plant) is not.
        g.forwarded(0, 3, 10_000_000, 10_010_000);
        g.forwarded(2, 3, 10_400_000, 10_500_000);
        g.forwarded(2, 3, 10_400_000, 11_500_000);
        g.forwarded(0, 4, 50_000_000, 50_010_000);
        let mut r = ProcessReport::new("gate");
        g.write(&mut r);
        assert_eq!(r.counters.get("late_packets"), Some(&1));
        assert_eq!(r.timeline[0].gate_late, 1);
        let mut lockstep = GateLateness::new(None, 1.0, 0.001);
        lockstep.forwarded(0, 3, 0, 5_000_000_000);
        let mut r = ProcessReport::new("gate");
        lockstep.write(&mut r);
        assert!(r.counters.is_empty() && r.timeline.is_empty());
    }
}
