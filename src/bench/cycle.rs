//! `platoon bench loop`: the full emulator cycle (plant -> every vehicle -> gate -> plant) at
//! 1 kHz through [`launcher::run`], next to a bare 1 kHz timerfd tick measured alone with the
//! same scheduling, so the emulator's jitter can be told apart from the machine's.

use super::{
    check_selectors, selected, BenchEntry, BenchError, BenchReport, Environment, Ratio, Target,
};
use crate::config::{effective_text, parse_scenario_file};
use crate::emulator::launcher::{self, EmulatorRun, RunOptions};
use crate::emulator::report::LatencyRecorder;
use crate::ipc::monotonic_ns;
use crate::output::{LatencyPath, Summary};
use std::path::{Path, PathBuf};

/// Run configurations: plain, and SCHED_FIFO plus pinning.
pub const CONFIGS: [&str; 2] = ["default", "fifo-pin"];

/// The scenario every loop bench starts from (only N, rates and duration are changed).
const BASE: &str = include_str!("../../config/thesis_no_attack.toml");
const BASE_FILE: &str = "config/thesis_no_attack.toml";

/// What `platoon bench loop` was asked to do.
#[derive(Debug, Clone)]
pub struct LoopOptions {
    /// Output folder (each configuration's emulator run goes to `out/<config>/`).
    pub out: PathBuf,
    /// Number of followers N.
    pub followers: usize,
    /// Emulated seconds per configuration.
    pub duration_s: f64,
    /// SCHED_FIFO priority of the `fifo-pin` configuration.
    pub fifo: i32,
    /// `--only` selectors ([`CONFIGS`]); empty = all.
    pub only: Vec<String>,
    /// The `platoon` binary, which runs the [`super::floor`] roles.
    pub exe: PathBuf,
}

/// The 1 kHz scenario with `n` followers and `duration_s` seconds, as TOML text.
pub fn scenario_text(n: usize, duration_s: f64) -> Result<String, BenchError> {
    let mut raw = parse_scenario_file(BASE, BASE_FILE)?;
    raw.scenario.name = format!("bench-loop-n{n}");
    raw.scenario.duration = (duration_s * 1000.0).round() / 1000.0;
    raw.scenario.plant_dt = 0.001;
    raw.scenario.control_dt = 0.001;
    raw.scenario.v2v_dt = Some(0.001);
    raw.platoon.followers = n as i64;
    raw.platoon.initial_positions = Some(
        (1..=n)
            .map(|i| -(i as f64) * raw.platoon.gap - 1.0)
            .collect(),
    );
    raw.platoon.initial_speeds = None;
    raw.vehicle.taus = None;
    toml::to_string(&raw).map_err(|e| BenchError::Write {
        path: "bench loop scenario".into(),
        reason: e.to_string(),
    })
}

/// Lateness of a bare 1 kHz tick on absolute deadlines, `ticks` ticks: the plant's own timer
/// (`ipc::TimerFd` in an iceoryx2 WaitSet) with no work attached, the jitter floor.
pub fn bare_tick(ticks: u64, period_ns: u64) -> Result<LatencyRecorder, BenchError> {
    use crate::ipc::{new_waitset, TimerFd, Waiter};
    let ipc = |e: crate::ipc::IpcError| BenchError::Peer(format!("bare tick: {e}"));
    let timer = TimerFd::new().map_err(ipc)?;
    let waitset = new_waitset().map_err(ipc)?;
    let mut waiter = Waiter::blocking(&waitset, &[], Some(&timer)).map_err(ipc)?;
    let mut rec = LatencyRecorder::new();
    let t0 = monotonic_ns() + 10 * period_ns;
    for k in 0..ticks {
        let deadline = t0 + k * period_ns;
        waiter.set_deadline(deadline).map_err(ipc)?;
        while !waiter.wait().map_err(ipc)?.deadline_reached {}
        rec.record_ns(monotonic_ns().saturating_sub(deadline));
    }
    Ok(rec)
}

/// [`bare_tick`] on a thread with the given pin and SCHED_FIFO priority (refusals are notes).
fn bare_tick_with(
    ticks: u64,
    pin: Option<usize>,
    fifo: Option<i32>,
) -> Result<(LatencyRecorder, Vec<String>), BenchError> {
    std::thread::scope(|s| {
        s.spawn(move || {
            let notes = crate::emulator::apply_realtime(pin, fifo);
            bare_tick(ticks, 1_000_000).map(|r| (r, notes))
        })
        .join()
        .map_err(|_| BenchError::Peer("bare-tick thread panicked".into()))?
    })
}

/// Rows, ratios, targets and notes gathered over the configurations.
#[derive(Default)]
struct Findings {
    entries: Vec<BenchEntry>,
    ratios: Vec<Ratio>,
    targets: Vec<Target>,
    notes: Vec<String>,
}

/// Runs every selected configuration and returns the report.
pub fn bench(opts: &LoopOptions, command: &str) -> Result<BenchReport, BenchError> {
    check_options(opts)?;
    let scenario = write_scenario(opts)?;
    let n = opts.followers;
    let text = scenario_text(n, opts.duration_s)?;
    let scenario_toml = effective_text(&parse_scenario_file(&text, BASE_FILE)?, BASE_FILE)?;
    let mut env = Environment::begin();
    let mut found = Findings {
        notes: vec![format!(
            "scenario: {BASE_FILE} with N = {n}, plant_dt = control_dt = v2v_dt = 1 ms, {} s; \
         control_loop = sample published -> command published into the plant's channel (one \
         sample per vehicle and step), the emulator's cycle; bare_tick = lateness of a lone \
         1 kHz timerfd tick in a WaitSet with the same scheduling; jitter = p99 - p50",
            opts.duration_s
        )],
        ..Findings::default()
    };
    for config in CONFIGS {
        if selected(&opts.only, config, config) {
            measure(opts, config, &scenario, &mut found)?;
        }
    }
    env.finish();
    let warnings = env.warnings();
    Ok(BenchReport {
        bench: "loop".into(),
        command: command.into(),
        environment: env,
        entries: found.entries,
        ratios: found.ratios,
        targets: found.targets,
        warnings,
        notes: found.notes,
        scenario: Some(scenario_toml),
    })
}

fn check_options(opts: &LoopOptions) -> Result<(), BenchError> {
    check_selectors(&opts.only, &CONFIGS)?;
    if opts.followers == 0 || opts.followers > crate::config::MAX_FOLLOWERS {
        return Err(BenchError::Usage(format!(
            "--followers must be 1..={}, got {}",
            crate::config::MAX_FOLLOWERS,
            opts.followers
        )));
    }
    if !(opts.duration_s.is_finite() && opts.duration_s >= 0.01) {
        return Err(BenchError::Usage(format!(
            "--duration must be at least 0.01 s, got {}",
            opts.duration_s
        )));
    }
    Ok(())
}

/// Writes `out/loop-scenario.toml` and returns its path.
fn write_scenario(opts: &LoopOptions) -> Result<PathBuf, BenchError> {
    std::fs::create_dir_all(&opts.out).map_err(|e| BenchError::Write {
        path: opts.out.display().to_string(),
        reason: e.to_string(),
    })?;
    let scenario = opts.out.join("loop-scenario.toml");
    std::fs::write(&scenario, scenario_text(opts.followers, opts.duration_s)?).map_err(|e| {
        BenchError::Write {
            path: scenario.display().to_string(),
            reason: e.to_string(),
        }
    })?;
    Ok(scenario)
}

/// One configuration: the bare tick, then the emulator run, its rows and their comparison.
fn measure(
    opts: &LoopOptions,
    config: &str,
    scenario: &Path,
    found: &mut Findings,
) -> Result<(), BenchError> {
    let rt = config == "fifo-pin";
    let fifo = rt.then_some(opts.fifo);
    let ticks = (opts.duration_s * 1000.0).round() as u64;
    let (tick, tick_notes) = bare_tick_with(ticks, rt.then_some(0), fifo)?;
    for t in tick_notes {
        found.notes.push(format!("{config} bare tick: {t}"));
    }
    let run_opts = RunOptions {
        scenario: scenario.to_path_buf(),
        out: opts.out.join(config),
        set: Default::default(),
        strategy: None,
        lockstep: false,
        control_rate: None,
        plant_rate: None,
        speed: 1.0,
        busy_poll: false,
        pin: rt,
        fifo,
        run_id: None,
        external: Vec::new(),
        seat_wait: None,
        progress: false,
        timeout: None,
    };
    let run = launcher::run(&run_opts).map_err(BenchError::Emulator)?;
    found.process_notes(config, &run.summary);
    let cycle = found.path_entries(config, opts.followers, &run);
    let mut t = BenchEntry::from_recorder("bare_tick", format!("{config}/bare_tick"), &tick);
    t.config = Some(config.into());
    t.wait = Some("blocking".into());
    if let Some(c) = &cycle {
        let commands = run.scenario.timing.steps.max(1) * opts.followers as u64;
        found.cycle_against_tick(config, opts.followers, commands, c, &t);
        found.machine_targets(config, commands, &run.summary);
    }
    found.tick_lateness_against_tick(config, &t);
    found.entries.push(t);
    let floor = super::floor::measure(&opts.exe, opts.followers, ticks, rt, fifo)?;
    found.floor(config, &floor, &run.summary);
    Ok(())
}

impl Findings {
    /// Every distinct note of the run's processes (e.g. a refused SCHED_FIFO).
    fn process_notes(&mut self, config: &str, s: &Summary) {
        let mut seen = std::collections::BTreeSet::new();
        for p in s.emulator.iter().flat_map(|e| &e.processes) {
            for t in &p.notes {
                if seen.insert(t.as_str()) {
                    self.notes.push(format!("{config}: {t}"));
                }
            }
        }
    }

    /// One row per measured path; returns the cycle's (`control_loop`) row.
    fn path_entries(&mut self, config: &str, n: usize, run: &EmulatorRun) -> Option<BenchEntry> {
        let s = &run.summary;
        let steps = run.scenario.timing.steps.max(1);
        let cpu_us = s.emulator.as_ref().map_or(0, |e| e.cpu_us_total);
        let misses = s.deadline_misses.unwrap_or(0);
        let commands = steps * n as u64;
        let mut cycle = None;
        for (path, l) in s.latency.iter().flatten() {
            let mut e = BenchEntry {
                name: path.to_string(),
                id: format!("{config}/{path}"),
                wait: Some("blocking".into()),
                bytes: None,
                config: Some(config.into()),
                p50_us: l.p50,
                p90_us: l.p90,
                p99_us: l.p99,
                p999_us: l.p999,
                max_us: l.max,
                samples: l.samples,
                cpu_us_per_op: None,
                misses: None,
                note: None,
            };
            if *path == LatencyPath::ControlLoop {
                e.cpu_us_per_op = Some(cpu_us as f64 / steps as f64);
                e.misses = Some(misses);
                e.note = Some(format!(
                    "{misses} of {commands} commands missed their period; CPU us/op = all \
                     {} processes per 1 ms cycle",
                    n + 2
                ));
                cycle = Some(e.clone());
            }
            self.entries.push(e);
        }
        cycle
    }

    /// The cycle's jitter against the bare tick's, and the cycle's targets (`commands`: every
    /// command the run should have sent).
    fn cycle_against_tick(
        &mut self,
        config: &str,
        n: usize,
        commands: u64,
        c: &BenchEntry,
        t: &BenchEntry,
    ) {
        let jitter_tick = (t.p99_us - t.p50_us).max(0.001);
        self.ratios.push(Ratio {
            what: format!(
                "{config}: emulator cycle jitter (control_loop p99 - p50) / bare tick jitter"
            ),
            numerator: c.id.clone(),
            denominator: t.id.clone(),
            value: (c.p99_us - c.p50_us) / jitter_tick,
            target: None,
        });
        let misses = c.misses.unwrap_or(0);
        self.targets.push(Target {
            what: format!("{config}: control_loop p50 (N = {n}, 1 kHz)"),
            value: c.p50_us,
            limit: 100.0,
            unit: "us".into(),
        });
        self.targets.push(Target {
            what: format!("{config}: control_loop p99"),
            value: c.p99_us,
            limit: 250.0,
            unit: "us".into(),
        });
        self.targets.push(Target {
            what: format!("{config}: missed commands"),
            value: misses as f64 * 100.0 / commands as f64,
            limit: 0.1,
            unit: "%".into(),
        });
    }

    /// The 1 kHz aims that judge the emulator apart from the machine: misses not caused by
    /// machine stalls, the control loop of the answers the machine did not hold, and (default
    /// waits) the CPU of every process. docs/benchmarks.md measures this machine's floor.
    fn machine_targets(&mut self, config: &str, commands: u64, s: &Summary) {
        let Some(e) = &s.emulator else {
            return;
        };
        if let Some(m) = &e.misses {
            self.targets.push(Target {
                what: format!("{config}: misses not caused by machine stalls"),
                value: (m.vehicle_late + m.other) as f64 * 100.0 / commands.max(1) as f64,
                limit: 0.01,
                unit: "%".into(),
            });
        }
        let fifo_pin = config == "fifo-pin";
        let p99 = |path: LatencyPath| {
            s.latency
                .iter()
                .flatten()
                .find(|(p, _)| **p == path)
                .map(|(_, l)| l.p99)
        };
        for (path, label) in [
            (LatencyPath::ControlLoop, "control_loop"),
            (LatencyPath::ControlLoopUnstalled, "control_loop_unstalled"),
        ] {
            if let Some(v) = p99(path) {
                self.targets.push(Target {
                    what: format!("{config}: {label} p99 (1 kHz aim)"),
                    value: v,
                    limit: if fifo_pin { 80.0 } else { 120.0 },
                    unit: "us".into(),
                });
            }
        }
        if !fifo_pin {
            self.targets.push(Target {
                what: format!("{config}: CPU of every process (1 kHz aim)"),
                value: e.cpu_percent_of_one_core,
                limit: 15.0,
                unit: "% of one core".into(),
            });
        }
    }

    /// The floor's row (the vehicles' wake-up latency, CPU per period of every role) and the
    /// emulator's CPU against it.
    fn floor(&mut self, config: &str, floor: &super::floor::Floor, s: &Summary) {
        let mut e = BenchEntry::from_recorder(
            "floor_vehicle_wakeup",
            format!("{config}/floor_vehicle_wakeup"),
            &floor.vehicle_wakeup,
        );
        e.config = Some(config.into());
        e.wait = Some("blocking".into());
        e.cpu_us_per_op = Some(floor.cpu_us as f64 / floor.periods.max(1) as f64);
        e.note = Some(format!(
            "the same {} processes doing nothing but wake up: CPU {:.1} % of one core",
            self.processes(s),
            floor.cpu_percent()
        ));
        for n in &floor.notes {
            self.notes.push(format!("{config} floor: {n}"));
        }
        if let Some(em) = &s.emulator {
            self.ratios.push(Ratio {
                what: format!("{config}: CPU of the emulator / CPU of the machine's floor"),
                numerator: format!("{config}/control_loop"),
                denominator: e.id.clone(),
                value: em.cpu_percent_of_one_core / floor.cpu_percent().max(1e-9),
                target: None,
            });
        }
        self.entries.push(e);
    }

    /// Processes of the run (the plant, the gate and the vehicles).
    fn processes(&self, s: &Summary) -> usize {
        s.emulator.as_ref().map_or(0, |e| e.processes.len())
    }

    /// The plant's tick lateness against the bare tick's.
    fn tick_lateness_against_tick(&mut self, config: &str, t: &BenchEntry) {
        let id = format!("{config}/{}", LatencyPath::PlantTickLateness);
        let Some(p) = self.entries.iter().find(|e| e.id == id) else {
            return;
        };
        if t.p99_us > 0.0 {
            let ratio = Ratio {
                what: format!("{config}: plant tick lateness p99 / bare tick lateness p99"),
                numerator: p.id.clone(),
                denominator: t.id.clone(),
                value: p.p99_us / t.p99_us,
                target: None,
            };
            self.ratios.push(ratio);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_scenario_validates() {
        let text = scenario_text(6, 0.5).unwrap_or_default();
        let scn = crate::config::parse_scenario(&text, "generated");
        let scn = match scn {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(scn.followers(), 6);
        assert_eq!(scn.timing.steps, 500);
    }

    #[test]
    fn bare_tick_records_every_tick() {
        let r = bare_tick(20, 200_000).unwrap_or_default();
        assert_eq!(r.len(), 20);
    }
}
