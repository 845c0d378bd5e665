//! `platoon bench`: latency benchmarks of the emulator against its alternatives, on the
//! machine at hand.
//!
//! - [`ipc`]: two-process round trips over the emulator's own iceoryx2 path ([`pingpong`]),
//!   raw iceoryx2 (busy poll and WaitSet), Unix datagram sockets, UDP on loopback, and
//!   crossbeam channels between two threads;
//! - [`cycle`]: the full emulator cycle at 1 kHz (through [`crate::emulator::launcher::run`])
//!   next to a bare timerfd tick and the machine's [`floor`] for the same wake-up pattern;
//! - [`sim`]: offline simulator timing (thesis run, N-scaling);
//! - [`soak`]: the 1 kHz emulator for a long run, its latency and misses by cause per second.
//!
//! Every bench produces [`BenchEntry`] rows, [`Ratio`]s and an [`Environment`] record;
//! [`BenchReport::write`] writes `bench.json` (the list of entries), `bench-meta.json`
//! (environment, ratios, warnings) and `bench.md`.

pub mod cycle;
pub mod floor;
pub mod ipc;
pub mod pingpong;
pub mod sim;
pub mod soak;

use crate::emulator::report::LatencyRecorder;
use crate::output::Provenance;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Every failure of a benchmark.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// An iceoryx2 or system-call failure in the emulator's IPC layer.
    #[error(transparent)]
    Ipc(#[from] crate::ipc::IpcError),
    /// A raw iceoryx2 call failed (the `iceoryx2-*` variants).
    #[error("iceoryx2: {0}")]
    Iceoryx2(String),
    /// A socket or file operation failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The ping-pong child or its protocol failed (the `emulator` variant).
    #[error("ping-pong: {0}")]
    PingPong(String),
    /// The peer process or thread misbehaved (exited, timed out, answered wrongly).
    #[error("peer: {0}")]
    Peer(String),
    /// Bad arguments (e.g. an unknown `--only` variant or peer specification).
    #[error("{0}")]
    Usage(String),
    /// The emulator run of `bench loop` failed.
    #[error("emulator run")]
    Emulator(#[source] crate::emulator::EmulatorError),
    /// A scenario could not be built or validated.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The simulator failed.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// Writing the results failed.
    #[error("writing {path}: {reason}")]
    Write {
        /// File.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

impl BenchError {
    pub(crate) fn io(what: impl Into<String>, source: std::io::Error) -> Self {
        BenchError::Io {
            what: what.into(),
            source,
        }
    }
}

/// One row of `bench.json`: latency percentiles of one variant in microseconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchEntry {
    /// Variant family (`emulator`, `iceoryx2-busy`, `iceoryx2-waitset`, `unix-dgram`, `udp`,
    /// `crossbeam`, `crossbeam-spin`; loop paths; `sim-*`).
    pub name: String,
    /// Unique id of the row, e.g. `emulator/blocking/56B/other-cpu`.
    pub id: String,
    /// Wait strategy (`blocking`, `busy`) where it applies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wait: Option<String>,
    /// Payload bytes where it applies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bytes: Option<usize>,
    /// CPU placement (`none`, `same-cpu`, `other-cpu`) or run configuration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<String>,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest sample.
    pub max_us: f64,
    /// Number of samples.
    pub samples: u64,
    /// CPU time of every process involved per operation (round trip, cycle, run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_us_per_op: Option<f64>,
    /// Deadline misses (loop bench).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub misses: Option<u64>,
    /// Anything that qualifies the numbers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

impl BenchEntry {
    /// A row from a histogram (ns samples).
    pub fn from_recorder(name: &str, id: String, rec: &LatencyRecorder) -> Self {
        let s = rec.stats();
        Self {
            name: name.to_string(),
            id,
            wait: None,
            bytes: None,
            config: None,
            p50_us: s.p50,
            p90_us: s.p90,
            p99_us: s.p99,
            p999_us: s.p999,
            max_us: s.max,
            samples: s.samples,
            cpu_us_per_op: None,
            misses: None,
            note: None,
        }
    }
}

/// A ratio between two rows of the same run, with its target where the issue sets one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ratio {
    /// What is compared, e.g. `emulator / iceoryx2-waitset (p50, 64 B vs 56 B, none)`.
    pub what: String,
    /// Numerator row id.
    pub numerator: String,
    /// Denominator row id.
    pub denominator: String,
    /// The ratio.
    pub value: f64,
    /// Target, e.g. `<= 1.5`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<f64>,
}

impl Ratio {
    /// Whether the target (an upper bound) holds; `None` without a target.
    pub fn met(&self) -> Option<bool> {
        self.target.map(|t| self.value <= t)
    }
}

/// A target check that is not a ratio (e.g. cycle p99 <= 250 us).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Target {
    /// What is checked.
    pub what: String,
    /// Measured value.
    pub value: f64,
    /// Upper bound.
    pub limit: f64,
    /// Unit of both.
    pub unit: String,
}

impl Target {
    /// Whether the measured value is within the limit.
    pub fn met(&self) -> bool {
        self.value <= self.limit
    }
}

/// `/proc/loadavg`: 1/5/15-minute load and runnable/total scheduling entities.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LoadAvg {
    /// 1-minute load average.
    pub one: f64,
    /// 5-minute load average.
    pub five: f64,
    /// 15-minute load average.
    pub fifteen: f64,
    /// Runnable entities at the time of reading (this process included).
    pub running: u32,
}

impl LoadAvg {
    /// Reads `/proc/loadavg` (zeros if unreadable).
    pub fn read() -> Self {
        let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
        let mut it = text.split_whitespace();
        let mut f = || it.next().and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
        let (one, five, fifteen) = (f(), f(), f());
        let running = text
            .split_whitespace()
            .nth(3)
            .and_then(|rt| rt.split('/').next())
            .and_then(|r| r.parse().ok())
            .unwrap_or(0);
        Self {
            one,
            five,
            fifteen,
            running,
        }
    }
}

/// Busy (non-idle, non-iowait) CPU time of the whole machine, ns, from `/proc/stat`.
fn machine_busy_ns() -> u64 {
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let Some(line) = text.lines().find(|l| l.starts_with("cpu ")) else {
        return 0;
    };
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal (guest is already in user)
    let busy: u64 = v
        .iter()
        .take(8)
        .enumerate()
        .filter(|(i, _)| *i != 3 && *i != 4)
        .map(|(_, x)| x)
        .sum();
    // SAFETY: sysconf has no memory side effects.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as u64;
    busy * (1_000_000_000 / hz)
}

/// CPU time of this process plus its reaped children, ns.
fn ours_ns() -> u64 {
    crate::ipc::own_cpu_ns() + crate::ipc::children_cpu_ns()
}

/// Machine state around a bench: started by [`Environment::begin`], closed by `finish`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Environment {
    /// CPU model.
    pub machine: String,
    /// CPUs available to this process.
    pub cpus: usize,
    /// Kernel (`/proc/sys/kernel/osrelease`).
    pub kernel: String,
    /// UTC start time, ISO 8601.
    pub date: String,
    /// Versions of platoon-emu, iceoryx2, rustc.
    pub versions: String,
    /// Load before.
    pub load_before: LoadAvg,
    /// Load after.
    pub load_after: LoadAvg,
    /// Share of the machine's CPU time (all CPUs) used by other processes during the bench.
    pub foreign_cpu_share: f64,
    /// Wall time of the bench, seconds.
    pub wall_s: f64,
    /// Whether running as root (SCHED_FIFO and mlockall are then usually allowed).
    pub root: bool,
    #[serde(skip)]
    start: Option<(std::time::Instant, u64, u64)>,
}

fn iceoryx2_version() -> &'static str {
    // from the lock file the binary was built with, so it cannot drift from the real one
    let lock = include_str!("../../Cargo.lock");
    lock.split("[[package]]")
        .find(|p| p.contains("name = \"iceoryx2\"\n"))
        .and_then(|p| p.split("version = \"").nth(1))
        .and_then(|v| v.split('"').next())
        .unwrap_or("?")
}

impl Environment {
    /// Records the machine and its load at the start of a bench.
    pub fn begin() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let machine = cpuinfo
            .lines()
            .find(|l| l.starts_with("model name"))
            .and_then(|l| l.split(':').nth(1))
            .map(|m| m.trim().to_string())
            .unwrap_or_else(|| std::env::consts::ARCH.to_string());
        let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|k| format!("Linux {}", k.trim()))
            .unwrap_or_else(|_| std::env::consts::OS.to_string());
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let versions = format!(
            "platoon-emu {}, iceoryx2 {}, {}",
            env!("CARGO_PKG_VERSION"),
            iceoryx2_version(),
            env!("PE_RUSTC_VERSION")
        );
        Self {
            machine,
            cpus: std::thread::available_parallelism().map_or(1, |c| c.get()),
            kernel,
            date: crate::output::provenance::utc_from_secs(now),
            versions,
            load_before: LoadAvg::read(),
            // SAFETY: geteuid cannot fail.
            root: unsafe { libc::geteuid() } == 0,
            start: Some((std::time::Instant::now(), machine_busy_ns(), ours_ns())),
            ..Self::default()
        }
    }

    /// Records the load after the bench and the CPU share other processes took meanwhile.
    pub fn finish(&mut self) {
        self.load_after = LoadAvg::read();
        if let Some((t0, busy0, ours0)) = self.start.take() {
            let wall = t0.elapsed();
            self.wall_s = wall.as_secs_f64();
            let busy = machine_busy_ns().saturating_sub(busy0);
            let ours = ours_ns().saturating_sub(ours0);
            let capacity = wall.as_nanos() as f64 * self.cpus as f64;
            if capacity > 0.0 {
                self.foreign_cpu_share = (busy.saturating_sub(ours) as f64 / capacity).min(1.0);
            }
        }
    }

    /// Warnings when the machine was busy: load average above 0.5 per CPU, or other processes
    /// taking more than 10 % of the CPU time meanwhile.
    pub fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        let per_cpu = |l: &LoadAvg| l.one / self.cpus.max(1) as f64;
        for (when, l) in [("before", &self.load_before), ("after", &self.load_after)] {
            if per_cpu(l) > 0.5 {
                w.push(format!(
                    "machine busy {when}: load average {:.2} on {} CPUs ({:.2} per CPU > 0.5)",
                    l.one,
                    self.cpus,
                    per_cpu(l)
                ));
            }
        }
        if self.foreign_cpu_share > 0.10 {
            w.push(format!(
                "other processes used {:.0} % of the machine's CPU time during the bench",
                self.foreign_cpu_share * 100.0
            ));
        }
        w
    }
}

/// Everything one `platoon bench` command produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    /// `ipc`, `loop` or `sim`.
    pub bench: String,
    /// The command line that produced it.
    pub command: String,
    /// Machine and load.
    pub environment: Environment,
    /// Rows.
    pub entries: Vec<BenchEntry>,
    /// Ratios that matter, measured in this run.
    pub ratios: Vec<Ratio>,
    /// Absolute targets.
    pub targets: Vec<Target>,
    /// Busy-machine warnings and skipped variants.
    pub warnings: Vec<String>,
    /// Explanations shown under the table.
    pub notes: Vec<String>,
    /// The effective scenario the bench ran (`scenario.toml`; none for `ipc`).
    #[serde(skip)]
    pub scenario: Option<String>,
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.2}"))
}

impl BenchReport {
    /// The markdown table of the entries.
    pub fn table(&self) -> String {
        let mut t = String::from(
            "| variant | p50 us | p90 us | p99 us | p99.9 us | max us | samples | CPU us/op |\n\
             |---|---:|---:|---:|---:|---:|---:|---:|\n",
        );
        for e in &self.entries {
            t.push_str(&format!(
                "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} |\n",
                e.id,
                e.p50_us,
                e.p90_us,
                e.p99_us,
                e.p999_us,
                e.max_us,
                e.samples,
                opt(e.cpu_us_per_op)
            ));
        }
        t
    }

    /// Ratio, target and warning lines (printed under the table).
    pub fn conclusions(&self) -> String {
        let mut s = String::new();
        if !self.ratios.is_empty() {
            s.push_str("Ratios (same run):\n");
        }
        for r in &self.ratios {
            let verdict = match (r.target, r.met()) {
                (Some(t), Some(true)) => format!(" (target <= {t}: met)"),
                (Some(t), _) => format!(" (target <= {t}: MISSED)"),
                _ => String::new(),
            };
            s.push_str(&format!("- {} = {:.2}{verdict}\n", r.what, r.value));
        }
        if !self.targets.is_empty() {
            s.push_str("Targets:\n");
        }
        for t in &self.targets {
            s.push_str(&format!(
                "- {} = {:.3} {} (limit {} {}: {})\n",
                t.what,
                t.value,
                t.unit,
                t.limit,
                t.unit,
                if t.met() { "met" } else { "MISSED" }
            ));
        }
        for n in &self.notes {
            s.push_str(&format!("Note: {n}\n"));
        }
        for w in &self.warnings {
            s.push_str(&format!("WARNING: {w}\n"));
        }
        s
    }

    /// The whole `bench.md`.
    pub fn markdown(&self) -> String {
        let e = &self.environment;
        let load = |l: &LoadAvg| {
            format!(
                "{:.2} {:.2} {:.2} ({} runnable)",
                l.one, l.five, l.fifteen, l.running
            )
        };
        format!(
            "# platoon bench {}\n\n`{}`\n\n\
             - machine: {} ({} CPUs){}\n- kernel: {}\n- date: {}\n- versions: {}\n\
             - load average before: {}\n- load average after: {}\n\
             - other processes' share of the CPU time during the bench: {:.0} %\n\
             - wall time: {:.1} s\n\n{}\n{}",
            self.bench,
            self.command,
            e.machine,
            e.cpus,
            if e.root { ", root" } else { "" },
            e.kernel,
            e.date,
            e.versions,
            load(&e.load_before),
            load(&e.load_after),
            e.foreign_cpu_share * 100.0,
            e.wall_s,
            self.table(),
            self.conclusions()
        )
    }

    /// Writes `dir/bench.json` (the entries), `dir/bench-meta.json` (everything else, with
    /// the provenance keys; `command` is the argument vector there), `dir/scenario.toml`
    /// when the bench ran a scenario, and `dir/bench.md`; returns the markdown path.
    pub fn write(&self, dir: &Path, provenance: &Provenance) -> Result<PathBuf, BenchError> {
        let werr = |path: &Path, reason: String| BenchError::Write {
            path: path.display().to_string(),
            reason,
        };
        std::fs::create_dir_all(dir).map_err(|e| werr(dir, e.to_string()))?;
        let put = |name: &str, text: String| -> Result<PathBuf, BenchError> {
            let path = dir.join(name);
            std::fs::write(&path, text).map_err(|e| werr(&path, e.to_string()))?;
            Ok(path)
        };
        let json = serde_json::to_string_pretty(&self.entries)
            .map_err(|e| werr(&dir.join("bench.json"), e.to_string()))?;
        put("bench.json", json)?;
        if let Some(text) = &self.scenario {
            crate::output::write_scenario(dir, text)
                .map_err(|e| werr(&dir.join(crate::output::SCENARIO_FILE), e.to_string()))?;
        }
        let mut meta = serde_json::json!({
            "bench": self.bench, "environment": self.environment,
            "ratios": self.ratios, "targets": self.targets, "warnings": self.warnings,
            "notes": self.notes,
        });
        // Sorted keys, as before; `command` comes with the provenance.
        if let Some(m) = meta.as_object_mut() {
            m.extend(provenance.fields());
        }
        let meta = serde_json::to_string_pretty(&meta)
            .map_err(|e| werr(&dir.join("bench-meta.json"), e.to_string()))?;
        put("bench-meta.json", meta)?;
        put("bench.md", self.markdown())
    }
}

/// The CPU affinity mask of the calling thread.
pub(crate) fn thread_affinity() -> Option<libc::cpu_set_t> {
    // SAFETY: cpu_set_t is plain data; sched_getaffinity writes into it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        (libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0)
            .then_some(set)
    }
}

/// Pins the calling thread to `cpu`.
pub(crate) fn pin_thread(cpu: usize) -> Result<(), BenchError> {
    let notes = crate::emulator::apply_realtime(Some(cpu), None);
    match notes.into_iter().next() {
        None => Ok(()),
        Some(n) => Err(BenchError::Usage(n)),
    }
}

/// Restores a mask saved by [`thread_affinity`].
pub(crate) fn restore_affinity(set: &libc::cpu_set_t) {
    // SAFETY: sched_setaffinity reads the mask we own.
    unsafe {
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set);
    }
}

/// Parses `--only a,b` selectors against the known names; an unknown one is a usage error.
pub fn check_selectors(only: &[String], known: &[&str]) -> Result<(), BenchError> {
    for s in only {
        if !known
            .iter()
            .any(|k| k == s || k.starts_with(&format!("{s}/")))
        {
            return Err(BenchError::Usage(format!(
                "--only: unknown variant `{s}` (known: {})",
                known.join(", ")
            )));
        }
    }
    Ok(())
}

/// Whether row `id` (or its family `name`) is selected by `only` (empty = everything).
pub fn selected(only: &[String], name: &str, id: &str) -> bool {
    only.is_empty()
        || only
            .iter()
            .any(|s| s == name || s == id || id.starts_with(&format!("{s}/")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn selectors() {
        let only = vec!["emulator".to_string(), "udp/blocking/64B".to_string()];
        assert!(selected(&only, "emulator", "emulator/busy/56B/none"));
        assert!(selected(&only, "udp", "udp/blocking/64B/none"));
        assert!(!selected(&only, "udp", "udp/blocking/4096B/none"));
        assert!(selected(&[], "x", "x/y"));
        assert!(check_selectors(&["nope".into()], &["emulator"]).is_err());
        assert!(check_selectors(&["emulator".into()], &["emulator"]).is_ok());
    }

    #[test]
    fn ratio_targets() {
        let r = Ratio {
            what: "a".into(),
            numerator: "x".into(),
            denominator: "y".into(),
            value: 1.6,
            target: Some(1.5),
        };
        assert_eq!(r.met(), Some(false));
        assert!(iceoryx2_version().starts_with("0."));
    }
}
