//! `platoon run`: creates the run's services, starts plant, gate and one process per follower,
//! runs the start-up handshake, waits, collects every report, writes the same outputs as
//! `platoon sim` plus the latency report, and removes every shared-memory file of the run.

use super::report::{Fault, LatencyRecorder, ProcessReport};
use super::stream::{read_stream, STREAM_FILE};
use super::{ProcessArgs, SCENARIO_FILE};
use crate::config::{self, ConfigError, ScenarioFile};
use crate::core::{RunMetrics, Scenario, Strategy, Trajectory};
use crate::ipc::{
    clean_stale_runs, cleanup_dead_nodes, monotonic_ns, new_waitset, remove_prefix_files,
    restrict_file_modes, unique_run_id, Control, ControlKind, RunNode, RunPrefix, ServiceNames,
    TimerFd, Waiter, WakeTarget, PROCESS_GATE, PROCESS_LAUNCHER, PROCESS_PLANT,
};
use crate::output::{self, plot, LatencyStats, Summary};
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Tag of default run ids (`pe_<unique id>_`), so stale runs can be found and removed.
pub const DEFAULT_RUN_TAG: &str = "pe";

/// What `platoon run` was asked to do.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Scenario file.
    pub scenario: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// Override `[controller] strategy`.
    pub strategy: Option<Strategy>,
    /// Plant waits for every command each step.
    pub lockstep: bool,
    /// Control rate (Hz), overriding `control_dt`.
    pub control_rate: Option<f64>,
    /// Plant rate (Hz), overriding `plant_dt`.
    pub plant_rate: Option<f64>,
    /// Real-time speed factor.
    pub speed: f64,
    /// Spin instead of blocking.
    pub busy_poll: bool,
    /// Pin processes to CPUs.
    pub pin: bool,
    /// SCHED_FIFO priority.
    pub fifo: Option<i32>,
    /// Run id (prefix of every service); unique by default.
    pub run_id: Option<String>,
    /// Followers whose controller is started from outside.
    pub external: Vec<usize>,
    /// Print progress.
    pub progress: bool,
}

/// A finished emulator run.
#[derive(Debug, Clone)]
pub struct EmulatorRun {
    /// The effective scenario.
    pub scenario: Scenario,
    /// Rows rebuilt from the plant's stream.
    pub trajectory: Trajectory,
    /// What was written to `summary.json`.
    pub summary: Summary,
    /// The readable latency table.
    pub latency_table: String,
    /// Processes lost during the run (the launcher exits non-zero when there are any).
    pub faults: Vec<Fault>,
}

/// Applies the command-line overrides to the file and validates the result.
pub fn effective_scenario(opts: &RunOptions) -> Result<(ScenarioFile, Scenario), ConfigError> {
    let overrides = config::RunOverrides::new(opts.strategy, opts.control_rate, opts.plant_rate);
    config::effective_scenario(&opts.scenario, &overrides)
}

struct Proc {
    name: String,
    child: Child,
}

fn spawn(exe: &Path, name: &str, args: &[String], log: &Path) -> Result<Proc> {
    if !exe.exists() {
        bail!(
            "{} not found: build every binary first (`cargo build --release`)",
            exe.display()
        );
    }
    let log_file =
        std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    let err_file = log_file.try_clone()?;
    let child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(log_file)
        .stderr(err_file)
        // Own process group: a terminal's Ctrl-C reaches only the launcher, which then stops
        // every process cleanly.
        .process_group(0)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    Ok(Proc {
        name: name.to_string(),
        child,
    })
}

/// Runs the scenario as a multi-process emulation and writes the run folder.
pub fn run(opts: &RunOptions) -> Result<EmulatorRun> {
    let (raw, scn) = effective_scenario(opts)?;
    let n = scn.followers();
    for &e in &opts.external {
        if e == 0 || e > n {
            return Err(ConfigError::Invalid {
                file: "--external".into(),
                key: "external".into(),
                reason: format!("follower {e} does not exist (1..={n})"),
            }
            .into());
        }
    }
    let run_dir = opts.out.join("processes");
    if run_dir.exists() {
        std::fs::remove_dir_all(&run_dir)
            .with_context(|| format!("clearing {}", run_dir.display()))?;
    }
    std::fs::create_dir_all(&run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    let toml_text = toml::to_string(&raw).context("encoding the effective scenario")?;
    std::fs::write(run_dir.join(SCENARIO_FILE), toml_text)?;

    let run_id = opts
        .run_id
        .clone()
        .unwrap_or_else(|| format!("{DEFAULT_RUN_TAG}_{}_", unique_run_id()));
    let prefix = RunPrefix::new(&run_id).with_context(|| format!("--run-id {run_id:?}"))?;
    // Leftovers of crashed runs: this id, and every default-id run whose processes are dead.
    let _ = cleanup_dead_nodes(&prefix);
    let _ = remove_prefix_files(&prefix);
    if let Ok(c) = clean_stale_runs(&[DEFAULT_RUN_TAG]) {
        if !c.removed_runs.is_empty() && opts.progress {
            eprintln!(
                "removed {} files of {} stale run(s): {}",
                c.removed_files,
                c.removed_runs.len(),
                c.removed_runs.join(", ")
            );
        }
    }
    let result = run_with_prefix(opts, &scn, &run_dir, &run_id, &prefix);
    // Whatever happened, the run's shared memory goes.
    let _ = cleanup_dead_nodes(&prefix);
    let removed = remove_prefix_files(&prefix);
    let mut run = result?;
    removed.context("removing the run's iceoryx2 files")?;
    output::write_run(&opts.out, &scn, &run.trajectory, &run.summary)?;
    write_latency(&opts.out, run.summary.latency.as_ref())?;
    run.scenario = scn;
    Ok(run)
}

fn run_with_prefix(
    opts: &RunOptions,
    scn: &Scenario,
    run_dir: &Path,
    run_id: &str,
    prefix: &RunPrefix,
) -> Result<EmulatorRun> {
    let n = scn.followers();
    let names = ServiceNames::new(prefix.clone(), n as u32);
    let node = RunNode::new(names, "launcher")?;
    let ctrl_down = node.control_down_sender()?;
    let ctrl_up = node.control_up_receiver()?;
    let my_wake = node.wake_listener(WakeTarget::Launcher)?;
    let mut wakes = vec![
        node.wake_notifier(WakeTarget::Plant)?,
        node.wake_notifier(WakeTarget::Gate)?,
    ];
    for i in 1..=n {
        wakes.push(node.wake_notifier(WakeTarget::Vehicle(i as u32))?);
    }
    let broadcast = |kind: ControlKind| -> Result<()> {
        ctrl_down.send(Control::new(kind, PROCESS_LAUNCHER, 0, monotonic_ns()))?;
        for w in &wakes {
            w.notify()?;
        }
        Ok(())
    };

    let args = ProcessArgs {
        run_dir: run_dir.to_path_buf(),
        run_id: run_id.to_string(),
        lockstep: opts.lockstep,
        busy_poll: opts.busy_poll,
        pin: None,
        fifo: opts.fifo,
        speed: opts.speed,
    };
    let exe_dir = std::env::current_exe()
        .context("locating the platoon binary")?
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let cpus = std::thread::available_parallelism().map_or(1, |c| c.get());
    let with_pin = |mut a: Vec<String>, cpu: usize| {
        if opts.pin {
            a.push("--pin".into());
            a.push((cpu % cpus).to_string());
        }
        a
    };
    let mut procs = Vec::new();
    let start = |procs: &mut Vec<Proc>| -> Result<()> {
        procs.push(spawn(
            &exe_dir.join("plant"),
            "plant",
            &with_pin(args.to_args(), 0),
            &run_dir.join("plant.log"),
        )?);
        procs.push(spawn(
            &exe_dir.join("gate"),
            "gate",
            &with_pin(args.to_args(), 1),
            &run_dir.join("gate.log"),
        )?);
        for i in 1..=n {
            if opts.external.contains(&i) {
                continue;
            }
            let mut a = args.to_args();
            a.push("--id".into());
            a.push(i.to_string());
            let name = format!("vehicle-{i}");
            procs.push(spawn(
                &exe_dir.join("vehicle"),
                &name,
                &with_pin(a, i + 1),
                &run_dir.join(format!("{name}.log")),
            )?);
        }
        Ok(())
    };
    let outcome = (|| -> Result<EmulatorRun> {
        start(&mut procs)?;
        let pids: BTreeMap<&str, u32> = procs
            .iter()
            .map(|p| (p.name.as_str(), p.child.id()))
            .collect();
        output::write_json(run_dir, "pids.json", &pids)?;
        for &i in &opts.external {
            let mut a = args.to_args();
            a.push("--id".into());
            a.push(i.to_string());
            eprintln!(
                "waiting for the external controller of follower {i}; start it with:\n  {} {}",
                exe_dir.join("vehicle").display(),
                a.join(" ")
            );
        }
        let waitset = new_waitset()?;
        let timer = TimerFd::new()?;
        let mut waiter = Waiter::blocking(&waitset, &[&my_wake], Some(&timer))?;
        // Handshake: every process has connected all its ports.
        let expected = n + 2;
        let mut ready = std::collections::BTreeSet::new();
        let handshake_limit = if opts.external.is_empty() { 40 } else { 300 };
        let t_start = Instant::now();
        while ready.len() < expected {
            waiter.set_deadline(monotonic_ns() + 100_000_000)?;
            if waiter.wait()?.terminate {
                bail!("interrupted during start-up");
            }
            while let Some(c) = ctrl_up.receive()? {
                if c.kind() == Some(ControlKind::Ready) {
                    ready.insert(c.process);
                }
            }
            check_children(&mut procs, run_dir)?;
            if t_start.elapsed() > Duration::from_secs(handshake_limit) {
                bail!(
                    "start-up handshake timed out after {handshake_limit} s: {} of {expected} processes ready",
                    ready.len()
                );
            }
        }
        let _ = restrict_file_modes(prefix);
        let wall = Instant::now();
        broadcast(ControlKind::Start)?;
        let mut interrupted = false;
        let mut plant_done = false;
        let mut lost = std::collections::BTreeSet::new();
        let mut plant_lost: Option<Fault> = None;
        let mut last_step = 0u64;
        let mut last_print = Instant::now();
        let duration = scn.timing.duration;
        while !plant_done {
            waiter.set_deadline(monotonic_ns() + 200_000_000)?;
            if waiter.wait()?.terminate {
                interrupted = true;
                eprintln!("\ninterrupted: stopping every process");
                break;
            }
            while let Some(c) = ctrl_up.receive()? {
                match (c.kind(), c.process) {
                    (Some(ControlKind::Done), PROCESS_PLANT) => plant_done = true,
                    (Some(ControlKind::Heartbeat), PROCESS_PLANT) => {
                        last_step = c.step;
                        if opts.progress && last_print.elapsed() > Duration::from_millis(500) {
                            let t = scn.timing.time_of(c.step);
                            eprint!("\r  t = {t:7.2} / {duration:.2} s");
                            let _ = std::io::stderr().flush();
                            last_print = Instant::now();
                        }
                    }
                    _ => {}
                }
            }
            // A process that exits before the plant is done has crashed or been killed.
            for (name, status) in reap(&mut procs, &mut lost) {
                let step = last_step;
                eprintln!(
                    "\n{name} exited during the run ({status}) near step {step} (t = {:.2} s)",
                    scn.timing.time_of(step)
                );
                let id = match name.as_str() {
                    "plant" => None,
                    "gate" => Some(PROCESS_GATE),
                    v => v
                        .strip_prefix("vehicle-")
                        .and_then(|i| i.parse::<u32>().ok()),
                };
                match id {
                    None => {
                        plant_lost = Some(Fault {
                            process: name.clone(),
                            step,
                            time: scn.timing.time_of(step),
                            action: "run stopped".into(),
                        });
                    }
                    Some(id) => {
                        ctrl_down.send(Control::new(
                            ControlKind::Lost,
                            id,
                            step,
                            monotonic_ns(),
                        ))?;
                        for w in &wakes {
                            w.notify()?;
                        }
                    }
                }
            }
            if plant_lost.is_some() {
                break;
            }
        }
        if opts.progress {
            eprintln!("\r  t = {duration:7.2} / {duration:.2} s");
        }
        broadcast(ControlKind::Stop)?;
        stop_all(&mut procs);
        let wall_s = wall.elapsed().as_secs_f64();
        collect(
            scn,
            run_dir,
            run_id,
            &procs,
            Ending {
                wall_s,
                interrupted,
                lockstep: opts.lockstep,
                plant_lost,
            },
        )
    })();
    if outcome.is_err() {
        let _ = broadcast(ControlKind::Stop);
        stop_all(&mut procs);
    }
    outcome
}

fn log_tail(run_dir: &Path, name: &str) -> String {
    let text = std::fs::read_to_string(run_dir.join(format!("{name}.log"))).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(8)..].join("\n")
}

/// Fails if a child has exited with an error.
fn check_children(procs: &mut [Proc], run_dir: &Path) -> Result<()> {
    for p in procs.iter_mut() {
        if let Ok(Some(status)) = p.child.try_wait() {
            if !status.success() {
                bail!(
                    "process {} (pid {}) exited with {status}:\n{}",
                    p.name,
                    p.child.id(),
                    log_tail(run_dir, &p.name)
                );
            }
        }
    }
    Ok(())
}

/// Children that have exited since the last call (any status), by name.
fn reap(
    procs: &mut [Proc],
    lost: &mut std::collections::BTreeSet<String>,
) -> Vec<(String, std::process::ExitStatus)> {
    let mut out = Vec::new();
    for p in procs.iter_mut() {
        if lost.contains(&p.name) {
            continue;
        }
        if let Ok(Some(status)) = p.child.try_wait() {
            lost.insert(p.name.clone());
            out.push((p.name.clone(), status));
        }
    }
    out
}

/// Waits up to 5 s for every child to exit, then kills what is left.
fn stop_all(procs: &mut [Proc]) {
    let until = Instant::now() + Duration::from_secs(5);
    for p in procs.iter_mut() {
        loop {
            match p.child.try_wait() {
                Ok(Some(_)) | Err(_) => break,
                Ok(None) if Instant::now() > until => {
                    let _ = p.child.kill();
                    let _ = p.child.wait();
                    break;
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(5)),
            }
        }
    }
}

/// Latency paths of the report (each measured by one kind of process, merged over them).
const PATHS: [&str; 7] = [
    "control_loop",
    "v2v",
    "gate_forwarding",
    "plant_tick_lateness",
    "vehicle_wakeup",
    "vehicle_compute",
    "v2v_pickup",
];

/// How the run ended, as the launcher saw it.
struct Ending {
    wall_s: f64,
    interrupted: bool,
    lockstep: bool,
    plant_lost: Option<Fault>,
}

fn collect(
    scn: &Scenario,
    run_dir: &Path,
    run_id: &str,
    procs: &[Proc],
    end: Ending,
) -> Result<EmulatorRun> {
    let Ending {
        wall_s,
        interrupted,
        lockstep,
        plant_lost,
    } = end;
    let mut reports = Vec::new();
    let mut names = vec!["plant".to_string(), "gate".to_string()];
    names.extend((1..=scn.followers()).map(|i| format!("vehicle-{i}")));
    let mut missing = Vec::new();
    for name in &names {
        let path = super::report_path(run_dir, name);
        match ProcessReport::read(&path) {
            Ok(r) => reports.push(r),
            // A process killed during the run leaves no report; the others still count.
            Err(_) => missing.push(name.clone()),
        }
    }
    let mut merged: BTreeMap<&str, LatencyRecorder> = BTreeMap::new();
    for r in &reports {
        for (path, hex) in &r.histograms {
            if let (Some(key), Some(h)) = (
                PATHS.iter().find(|p| *p == path),
                LatencyRecorder::from_hex(hex),
            ) {
                merged.entry(key).or_default().merge(&h);
            }
        }
    }
    let latency: BTreeMap<String, LatencyStats> = PATHS
        .iter()
        .filter_map(|p| {
            merged
                .get(p)
                .filter(|h| !h.is_empty())
                .map(|h| (p.to_string(), h.stats()))
        })
        .collect();
    let empty = ProcessReport::default();
    let plant = reports
        .iter()
        .find(|r| r.process == "plant")
        .unwrap_or(&empty);
    let misses = plant.counters.get("deadline_misses").copied().unwrap_or(0);
    let mut faults = plant.faults.clone();
    faults.extend(plant_lost);
    let trajectory = read_stream(&run_dir.join(STREAM_FILE), scn.followers(), scn.gap)
        .with_context(|| format!("reading {}", run_dir.join(STREAM_FILE).display()))?;
    if let (Some(v), Some(s)) = (
        plant.counters.get("diverged_vehicle"),
        plant.counters.get("diverged_step"),
    ) {
        bail!(
            "state of vehicle {v} is not finite at step {s} (t = {:.3} s): the closed loop diverged",
            scn.timing.time_of(*s)
        );
    }
    let metrics = RunMetrics::from_trajectory(&trajectory, scn.gap, scn.vehicle_length);
    let engine = if lockstep {
        "emulator-lockstep"
    } else {
        "emulator-realtime"
    };
    let mut summary = Summary::new(scn, &metrics, &trajectory, engine);
    let cpu_total: u64 = reports.iter().map(|r| r.cpu_us).sum();
    let processes: Vec<serde_json::Value> = reports
        .iter()
        .map(|r| {
            serde_json::json!({
                "process": r.process, "pid": r.pid, "cpu_us": r.cpu_us,
                "counters": r.counters, "notes": r.notes,
            })
        })
        .collect();
    let spawned: Vec<serde_json::Value> = procs
        .iter()
        .map(|p| serde_json::json!({"process": p.name, "pid": p.child.id()}))
        .collect();
    summary.emulator = Some(serde_json::json!({
        "run_id": run_id,
        "wall_time_s": wall_s,
        "interrupted": interrupted,
        "complete": trajectory.steps() as u64 == scn.timing.steps + 1,
        "cpu_us_total": cpu_total,
        "cpu_percent_of_one_core": if wall_s > 0.0 { cpu_total as f64 / 1e4 / wall_s } else { 0.0 },
        "processes": processes,
        "spawned": spawned,
        "late_commands": plant.counters.get("late_commands").copied().unwrap_or(0),
        "invalid_packets": reports.iter().filter_map(|r| r.counters.get("invalid_packets")).sum::<u64>(),
        "missing_reports": missing,
        "faults": faults,
    }));
    summary.deadline_misses = Some(misses);
    summary.latency = Some(latency);
    let latency_table = latency_table(&summary);
    Ok(EmulatorRun {
        scenario: scn.clone(),
        trajectory,
        summary,
        latency_table,
        faults,
    })
}

/// Readable table of the latency paths.
pub fn latency_table(s: &Summary) -> String {
    let mut t = String::from(
        "path                    p50 us    p90 us    p99 us  p99.9 us    max us   samples\n",
    );
    if let Some(lat) = &s.latency {
        for (name, l) in lat {
            t.push_str(&format!(
                "{name:<20} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9}\n",
                l.p50, l.p90, l.p99, l.p999, l.max, l.samples
            ));
        }
    }
    t.push_str(&format!(
        "deadline misses: {}\n",
        s.deadline_misses.unwrap_or(0)
    ));
    t
}

fn write_latency(dir: &Path, lat: Option<&BTreeMap<String, LatencyStats>>) -> Result<()> {
    let Some(lat) = lat else { return Ok(()) };
    let mut csv = String::from("path,p50_us,p90_us,p99_us,p999_us,max_us,samples\n");
    let mut series = Vec::new();
    for (name, l) in lat {
        csv.push_str(&format!(
            "{name},{},{},{},{},{},{}\n",
            l.p50, l.p90, l.p99, l.p999, l.max, l.samples
        ));
        // HDR percentile plot: x = number of nines (1 = p90, 2 = p99, 3 = p99.9).
        series.push(plot::Series {
            label: name.clone(),
            points: vec![(0.301, l.p50), (1.0, l.p90), (2.0, l.p99), (3.0, l.p999)],
        });
    }
    output::write_text(dir, "latency.csv", &csv)?;
    let panel = plot::Panel {
        title: "Latency percentiles per path".into(),
        x_label: "percentile in nines (0.3 = p50, 1 = p90, 2 = p99, 3 = p99.9)".into(),
        y_label: "latency (us, log scale)".into(),
        series,
        log_y: true,
        ..plot::Panel::default()
    };
    output::write_text(dir, "latency.svg", &plot::render(&[panel]))?;
    Ok(())
}
