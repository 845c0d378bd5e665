//! `platoon run`: creates the run's services, starts plant, gate and one process per follower,
//! runs the start-up handshake, waits, collects every report, writes the same outputs as
//! `platoon sim` plus the latency report, and removes every shared-memory file of the run.

use super::error::EmulatorError;
use super::report::{Fault, ProcessReport};
use super::shell::Role;
use super::stream::{read_stream, STREAM_FILE};
use super::ProcessArgs;
use crate::config::{self, ConfigError, ScenarioFile};
use crate::core::{Divergence, OnCollision, RunMetrics, Scenario, Strategy, Trajectory};
use crate::ipc::{
    clean_stale_runs, cleanup_dead_nodes, monotonic_ns, new_waitset, remove_prefix_files,
    restrict_file_modes, unique_run_id, Control, ControlKind, IpcError, Receiver, RunLock, RunNode,
    RunPrefix, Sender, ServiceNames, TimerFd, TryLock, Waiter, WakeListener, WakeNotifier,
    WakeTarget, PROCESS_LAUNCHER,
};
use crate::output::{
    self, EmulatorSummary, LatencyPath, LatencyStats, ProcessSummary, SpawnedProcess, Summary,
};
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Tag of default run ids (`pe_<unique id>`), so stale runs can be found and removed.
pub const DEFAULT_RUN_TAG: &str = "pe";

/// What `platoon run` was asked to do.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Scenario file.
    pub scenario: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// `--set KEY=VALUE` (with `--seed`, `--duration`), applied before the flags below.
    pub set: config::Overrides,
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
    /// How long to wait for the `--external` seats to be ready (default 300 s).
    pub seat_wait: Option<Duration>,
    /// Print progress.
    pub progress: bool,
    /// Wall-clock limit of the whole run (start-up included): the run is stopped when it
    /// is reached and counts as ended early.
    pub timeout: Option<Duration>,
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
    /// Where the outputs are: `--out` when committed, else the kept partial folder.
    pub out: PathBuf,
    /// The run finished (every step, not interrupted) and its outputs replaced `--out`.
    pub committed: bool,
}

/// Applies the command-line overrides to the file and validates the result.
pub fn effective_scenario(opts: &RunOptions) -> Result<(ScenarioFile, Scenario), ConfigError> {
    let overrides = config::RunOverrides {
        set: opts.set.clone(),
        ..config::RunOverrides::new(opts.strategy, opts.control_rate, opts.plant_rate)
    }
    .at_speed(opts.speed);
    let (raw, scn) = config::effective_scenario(&opts.scenario, &overrides)?;
    if scn.on_collision == OnCollision::Stop {
        // The processes run to the configured end; a run cut short would not be complete.
        return Err(ConfigError::Invalid {
            file: opts.scenario.display().to_string(),
            key: "scenario.on_collision".into(),
            reason: "\"stop\" is for the offline simulator and campaigns (`platoon sim`, `platoon campaign`); the emulator runs to the configured duration: use \"continue\"".into(),
        });
    }
    Ok((raw, scn))
}

/// A process the launcher started.
struct Spawned {
    role: Role,
    child: Child,
}

fn spawn(
    exe_dir: &Path,
    role: Role,
    args: &[String],
    run_dir: &Path,
) -> Result<Spawned, EmulatorError> {
    let exe = exe_dir.join(role.binary());
    if !exe.exists() {
        return Err(EmulatorError::MissingBinary(exe));
    }
    let log = run_dir.join(format!("{}.log", role.name()));
    let log_file =
        std::fs::File::create(&log).map_err(|e| EmulatorError::io("creating", &log, e))?;
    let err_file = log_file
        .try_clone()
        .map_err(|e| EmulatorError::io("opening", &log, e))?;
    let child = Command::new(&exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(log_file)
        .stderr(err_file)
        // Own process group: a terminal's Ctrl-C reaches only the launcher, which then stops
        // every process cleanly.
        .process_group(0)
        .spawn()
        .map_err(|e| EmulatorError::io("starting", &exe, e))?;
    Ok(Spawned { role, child })
}

/// Runs the scenario as a multi-process emulation and writes the run folder.
///
/// Everything (scenario, flags, run id, `--out`) is checked before a file is written; the
/// processes and the outputs work in a staging folder next to `--out` ([`output::Staging`]).
/// A run that recorded every step is committed into `--out`, faults or not; an interrupted
/// or early-ended run, and every error, leave `--out` as it was and keep the staging folder
/// as the partial output ([`EmulatorRun::out`] says where; on an error a line on stderr when
/// `progress` is set).
///
/// A closed loop that diverges is [`EmulatorError::Diverged`] (with the rows up to it), as
/// the simulator's `SimError::Diverged`; every other error means the run itself failed.
pub fn run(opts: &RunOptions) -> Result<EmulatorRun, EmulatorError> {
    let began = Instant::now();
    let (raw, scn) = effective_scenario(opts)?;
    let file = opts.scenario.display().to_string();
    let settings = config::emulator_settings(&raw, &file)?;
    // The folder's own description: what every process reads, and where it came from.
    let origin = output::RunOrigin {
        scenario_toml: config::effective_text(&raw, &file)?,
        provenance: output::Provenance::capture(Some(&opts.scenario))?,
    };
    check_external(&opts.external, scn.followers())?;
    let run_id = opts
        .run_id
        .clone()
        .unwrap_or_else(|| format!("{DEFAULT_RUN_TAG}_{}", unique_run_id()));
    let prefix = RunPrefix::new(&run_id).map_err(|source| EmulatorError::RunId {
        run_id: run_id.clone(),
        source,
    })?;
    // First the lock: nothing of a live run with this id (not even --out) is touched.
    let lock = lock_run(&prefix)?;
    let staging = output::Staging::begin(&opts.out)?;
    let run_dir = staging.path().join("processes");
    let limits = Limits {
        silence_ns: (settings.peer_timeout * 1e9) as u64,
        give_up: opts.timeout.map(|t| began + t),
    };
    let outcome = (|| {
        // Before the run folder: an external controller can join only once its scenario
        // is there.
        remove_leftovers(&prefix, opts.progress)?;
        prepare_run_dir(&run_dir, &origin.scenario_toml)?;
        let result = run_with_prefix(opts, &scn, &run_dir, &run_id, &prefix, limits);
        // Whatever happened, the run's shared memory goes (the lock file with the lock).
        let _ = cleanup_dead_nodes(&prefix);
        let removed = remove_prefix_files(&prefix);
        let mut run = result?;
        removed.map_err(EmulatorError::Cleanup)?;
        output::write_run(staging.path(), &scn, &run.trajectory, &run.summary, &origin)?;
        super::report::write_latency_files(
            staging.path(),
            &run_dir,
            &scn,
            opts.speed,
            &opts.external,
            &run.summary,
        )?;
        run.scenario = scn.clone();
        Ok(run)
    })();
    drop(lock);
    match outcome {
        Ok(mut run) => {
            let finished = run
                .summary
                .emulator
                .as_ref()
                .is_some_and(|e| e.complete && !e.interrupted);
            if finished {
                staging.commit()?;
                run.out = opts.out.clone();
                run.committed = true;
            } else {
                run.out = staging.keep().unwrap_or_default();
            }
            Ok(run)
        }
        Err(e) => {
            if let (Some(partial), true) = (staging.keep(), opts.progress) {
                eprintln!(
                    "{} left as it was; the partial output is in {}",
                    opts.out.display(),
                    partial.display()
                );
            }
            Err(e)
        }
    }
}

/// Every `--external` follower exists.
fn check_external(external: &[usize], n: usize) -> Result<(), ConfigError> {
    match external.iter().find(|&&e| e == 0 || e > n) {
        Some(e) => Err(ConfigError::Invalid {
            file: "--external".into(),
            key: "external".into(),
            reason: format!("follower {e} does not exist (1..={n})"),
        }),
        None => Ok(()),
    }
}

/// The `processes/` folder (inside the fresh staging folder) holding the effective scenario
/// (the same text as the run folder's `scenario.toml`).
fn prepare_run_dir(run_dir: &Path, scenario_toml: &str) -> Result<(), EmulatorError> {
    std::fs::create_dir(run_dir).map_err(|e| EmulatorError::io("creating", run_dir, e))?;
    output::write_scenario(run_dir, scenario_toml)?;
    Ok(())
}

/// Takes the run's lock, or fails with [`EmulatorError::RunIdInUse`] naming the live holder.
fn lock_run(prefix: &RunPrefix) -> Result<RunLock, EmulatorError> {
    match RunLock::try_acquire(prefix)? {
        TryLock::Acquired(lock) => Ok(lock),
        TryLock::Held { pid } => Err(EmulatorError::RunIdInUse {
            run_id: prefix.as_str().to_string(),
            pid,
        }),
    }
}

/// Leftovers of crashed runs, with the lock held: this id's files (not the lock file), and
/// those of every default-id run that is dead. Live nodes of this id (an earlier run's
/// processes still exiting, or an external controller) would join this run's services: after
/// a second of grace they stop the start.
fn remove_leftovers(prefix: &RunPrefix, progress: bool) -> Result<(), EmulatorError> {
    let until = Instant::now() + Duration::from_secs(1);
    loop {
        let alive = cleanup_dead_nodes(prefix).map_or(0, |r| r.alive);
        if alive == 0 {
            break;
        }
        if Instant::now() > until {
            return Err(EmulatorError::RunIdNodesAlive {
                run_id: prefix.as_str().to_string(),
                alive,
            });
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = remove_prefix_files(prefix);
    if let Ok(c) = clean_stale_runs(&[DEFAULT_RUN_TAG], &[]) {
        if !c.removed_runs.is_empty() && progress {
            eprintln!(
                "removed {} files of {} stale run(s): {}",
                c.removed_files,
                c.removed_runs.len(),
                c.removed_runs.join(", ")
            );
        }
    }
    Ok(())
}

/// The launcher's ports: control down to every process, one control channel up from each
/// (so a message's channel names its sender), its own wake-up and every process's.
struct LauncherPorts {
    ctrl_down: Sender<Control>,
    ctrl_up: Vec<(Role, Receiver<Control>)>,
    my_wake: WakeListener,
    wakes: Vec<WakeNotifier>,
    _node: RunNode,
}

impl LauncherPorts {
    fn open(prefix: &RunPrefix, n: usize) -> Result<Self, IpcError> {
        let node = RunNode::new(ServiceNames::new(prefix.clone(), n as u32), "launcher")?;
        let mut wakes = vec![
            node.wake_notifier(WakeTarget::Plant)?,
            node.wake_notifier(WakeTarget::Gate)?,
        ];
        for i in 1..=n {
            wakes.push(node.wake_notifier(WakeTarget::Vehicle(i as u32))?);
        }
        let ctrl_up = seats(n)
            .map(|role| Ok((role, node.control_up_receiver(role.process_id())?)))
            .collect::<Result<_, IpcError>>()?;
        Ok(Self {
            // Created before any process starts: the one publisher of `control_down`.
            ctrl_down: node.control_down_sender()?,
            ctrl_up,
            my_wake: node.wake_listener(WakeTarget::Launcher)?,
            wakes,
            _node: node,
        })
    }

    /// Every message that has come up, with its sender.
    fn receive(&self, mut on: impl FnMut(Role, Control)) -> Result<(), IpcError> {
        for (role, rx) in &self.ctrl_up {
            while let Some(c) = rx.receive()? {
                on(*role, c);
            }
        }
        Ok(())
    }

    /// Sends `kind` about `process` at `step` to every process and wakes them all.
    fn tell_all(&self, kind: ControlKind, process: u32, step: u64) -> Result<(), IpcError> {
        self.ctrl_down
            .send(Control::new(kind, process, step, monotonic_ns()))?;
        for w in &self.wakes {
            w.notify()?;
        }
        Ok(())
    }

    /// Sends `kind` from the launcher to everyone.
    fn broadcast(&self, kind: ControlKind) -> Result<(), IpcError> {
        self.tell_all(kind, PROCESS_LAUNCHER, 0)
    }
}

/// The launcher's bounds: the liveness rule and `--timeout`.
#[derive(Debug, Clone, Copy)]
struct Limits {
    /// A seat that has sent nothing for this long is lost (`[emulator] peer_timeout`).
    silence_ns: u64,
    /// When `--timeout` stops the run.
    give_up: Option<Instant>,
}

impl Limits {
    /// The `--timeout` reason, once it has passed.
    fn timed_out(&self, opts: &RunOptions) -> Option<String> {
        let limit = opts.timeout?;
        self.give_up
            .is_some_and(|g| Instant::now() >= g)
            .then(|| format!("timed out after {} s (--timeout)", limit.as_secs_f64()))
    }
}

/// A failure before the start signal: the run could not start (exit code 3).
fn not_started(e: impl Into<EmulatorError>) -> EmulatorError {
    match e.into() {
        // Ending on purpose is not a failure to start.
        e @ (EmulatorError::InterruptedAtStart | EmulatorError::EndedEarly { .. }) => e,
        e => EmulatorError::NotStarted(Box::new(e)),
    }
}

fn run_with_prefix(
    opts: &RunOptions,
    scn: &Scenario,
    run_dir: &Path,
    run_id: &str,
    prefix: &RunPrefix,
    limits: Limits,
) -> Result<EmulatorRun, EmulatorError> {
    let ports = LauncherPorts::open(prefix, scn.followers()).map_err(not_started)?;
    // The launcher's node is the run's first: iceoryx2 made `global_mgmt` world-writable
    // just now; close that before any other process starts (and again after the handshake,
    // for the node folders of the others).
    let _ = restrict_file_modes(prefix);
    let args = ProcessArgs {
        run_dir: run_dir.to_path_buf(),
        run_id: run_id.to_string(),
        lockstep: opts.lockstep,
        busy_poll: opts.busy_poll,
        pin: None,
        fifo: opts.fifo,
        speed: opts.speed,
        launcher_pid: Some(std::process::id()),
    };
    let mut procs = Vec::new();
    let outcome = (|| -> Result<EmulatorRun, EmulatorError> {
        let exe_dir = std::env::current_exe()
            .map_err(|source| EmulatorError::Io {
                what: "locating the platoon binary".into(),
                source,
            })
            .map_err(not_started)?
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        start_processes(opts, scn.followers(), &args, &exe_dir, &mut procs).map_err(not_started)?;
        let waitset = new_waitset().map_err(not_started)?;
        let timer = TimerFd::new().map_err(not_started)?;
        let mut waiter =
            Waiter::blocking(&waitset, &[&ports.my_wake], Some(&timer)).map_err(not_started)?;
        let mut run = Supervisor {
            opts,
            scn,
            prefix,
            ports: &ports,
            procs: &mut procs,
            limits,
        };
        run.await_ready(&mut waiter, run_dir).map_err(not_started)?;
        let _ = restrict_file_modes(prefix);
        let wall = Instant::now();
        ports.broadcast(ControlKind::Start)?;
        let seen = run.supervise(&mut waiter)?;
        ports.broadcast(ControlKind::Stop)?;
        run.await_outside_done(&mut waiter)?;
        stop_all(&mut procs);
        let ending = Ending {
            wall_s: wall.elapsed().as_secs_f64(),
            interrupted: seen.interrupted,
            ended_early: seen.ended_early,
            lockstep: opts.lockstep,
            run_stopping: seen.run_stopping,
            external: opts.external.clone(),
        };
        collect(scn, run_dir, run_id, &procs, ending)
    })();
    if outcome.is_err() {
        let _ = ports.broadcast(ControlKind::Stop);
        stop_all(&mut procs);
    }
    outcome
}

/// Starts plant, gate and every follower not `--external`; writes `pids.json`, a seat file
/// per external follower, and tells the user how to start the external controllers.
fn start_processes(
    opts: &RunOptions,
    n: usize,
    args: &ProcessArgs,
    exe_dir: &Path,
    procs: &mut Vec<Spawned>,
) -> Result<(), EmulatorError> {
    let cpus = std::thread::available_parallelism().map_or(1, |c| c.get());
    let role_args = |role: Role| {
        let mut a = args.to_args();
        if let Role::Vehicle(i) = role {
            a.push("--id".into());
            a.push(i.to_string());
        }
        a
    };
    let mut roles = vec![Role::Plant, Role::Gate];
    roles.extend(
        (1..=n)
            .filter(|i| !opts.external.contains(i))
            .map(Role::Vehicle),
    );
    for role in roles {
        let mut a = role_args(role);
        if opts.pin {
            let cpu = match role {
                Role::Plant => 0,
                Role::Gate => 1,
                Role::Vehicle(i) => i + 1,
            };
            a.push("--pin".into());
            a.push((cpu % cpus).to_string());
        }
        procs.push(spawn(exe_dir, role, &a, &args.run_dir)?);
    }
    let pids: BTreeMap<String, u32> = procs
        .iter()
        .map(|p| (p.role.name(), p.child.id()))
        .collect();
    output::write_json(&args.run_dir, "pids.json", &pids)?;
    for &i in &opts.external {
        // Written before the message: a controller may start as soon as it reads it.
        let seat = super::seat::SeatFile::for_seat(args, i)?.write(&args.run_dir)?;
        eprintln!(
            "waiting for the external controller of follower {i} (seat file {}); start it with:\n  {} {}\n\
             or a seat of your own: a Python seat with --seat {}, a Rust run_seat binary with \
             the arguments above (docs/seat-protocol.md)",
            seat.display(),
            exe_dir.join(Role::Vehicle(i).binary()).display(),
            role_args(Role::Vehicle(i)).join(" "),
            seat.display()
        );
    }
    Ok(())
}

/// The seats of a run with `n` followers: plant, gate, vehicles 1..=n.
fn seats(n: usize) -> impl Iterator<Item = Role> {
    [Role::Plant, Role::Gate]
        .into_iter()
        .chain((1..=n).map(Role::Vehicle))
}

/// The launcher between spawning the processes and stopping them.
struct Supervisor<'a> {
    opts: &'a RunOptions,
    scn: &'a Scenario,
    prefix: &'a RunPrefix,
    ports: &'a LauncherPorts,
    procs: &'a mut Vec<Spawned>,
    limits: Limits,
}

/// What the launcher saw while the run went on.
#[derive(Default)]
struct Supervision {
    interrupted: bool,
    ended_early: Option<String>,
    /// Losses that ended the run (the plant's; any seat's in lockstep).
    run_stopping: Vec<Fault>,
}

impl Supervisor<'_> {
    /// The start-up handshake: waits until every seat (n + 2) has sent `Ready`.
    fn await_ready(&mut self, waiter: &mut Waiter, run_dir: &Path) -> Result<(), EmulatorError> {
        let expected = self.scn.followers() + 2;
        let mut ready = BTreeSet::new();
        let limit_s = if self.opts.external.is_empty() {
            40
        } else {
            self.opts.seat_wait.map_or(300, |w| w.as_secs().max(1))
        };
        let t_start = Instant::now();
        let mut last_note = t_start;
        let mut outside = OutsideSeats::default();
        while ready.len() < expected {
            waiter.set_deadline(monotonic_ns() + 100_000_000)?;
            if waiter.wait()?.terminate {
                return Err(EmulatorError::InterruptedAtStart);
            }
            self.ports.receive(|role, c| {
                if c.kind() == Some(ControlKind::Ready) {
                    ready.insert(role);
                }
            })?;
            check_children(self.procs, run_dir)?;
            outside.check(self, &ready)?;
            if let Some(reason) = self.limits.timed_out(self.opts) {
                return Err(EmulatorError::EndedEarly {
                    reason: format!("{reason}, during start-up"),
                });
            }
            let missing = || -> Vec<String> {
                seats(self.scn.followers())
                    .filter(|r| !ready.contains(r))
                    .map(|r| match r {
                        Role::Vehicle(i) if self.opts.external.contains(&i) => {
                            format!("{} (external)", r.name())
                        }
                        _ => r.name(),
                    })
                    .collect()
            };
            // Say who is awaited every few seconds: an outside seat may take its time.
            if self.opts.progress && last_note.elapsed() > Duration::from_secs(5) {
                eprintln!(
                    "waiting for {} ({:.0} of {limit_s} s)",
                    missing().join(", "),
                    t_start.elapsed().as_secs_f64()
                );
                last_note = Instant::now();
            }
            if t_start.elapsed() > Duration::from_secs(limit_s) {
                let missing = missing();
                return Err(EmulatorError::HandshakeTimeout {
                    limit_s,
                    ready: ready.len(),
                    expected,
                    missing: missing.join(", "),
                });
            }
        }
        Ok(())
    }

    /// From the start signal until the plant is done (or lost, or the launcher interrupted
    /// or out of time): shows progress, and applies the liveness rule to every seat: one
    /// that exits, or sends nothing for `peer_timeout`, is lost, and every process is told.
    fn supervise(&mut self, waiter: &mut Waiter) -> Result<Supervision, EmulatorError> {
        let scn = self.scn;
        let mut seen = Supervision::default();
        let mut progress = Progress::new(self.opts.progress, scn.timing.duration);
        let mut plant_done = false;
        let mut lost = BTreeSet::new();
        let mut heard: BTreeMap<Role, u64> = seats(scn.followers())
            .map(|r| (r, monotonic_ns()))
            .collect();
        while !plant_done {
            waiter.set_deadline(monotonic_ns() + 100_000_000)?;
            if waiter.wait()?.terminate {
                seen.interrupted = true;
                seen.ended_early = Some("interrupted by a signal".into());
                eprintln!(
                    "{}interrupted: stopping every process",
                    progress.fresh_line()
                );
                break;
            }
            // Drained before judging: after a pause of the launcher itself, what the seats
            // sent meanwhile is waiting here, and nobody is taken for silent.
            let now = monotonic_ns();
            let mut unanswered = Vec::new();
            self.ports.receive(|role, c| {
                heard.insert(role, now);
                if role == Role::Plant {
                    match c.kind() {
                        Some(ControlKind::Done) => plant_done = true,
                        Some(ControlKind::Heartbeat) => progress.heartbeat(scn, c.step),
                        Some(ControlKind::Lost) => unanswered.push((c.process, c.step)),
                        _ => {}
                    }
                }
            })?;
            if plant_done {
                break;
            }
            // Each loss with the step it is known at: the unanswered step itself, else the
            // plant's last heartbeat.
            let near = progress.last_step;
            let mut newly_lost: Vec<(Role, u64, String)> = reap(self.procs, &mut lost)
                .into_iter()
                .map(|(role, status)| (role, near, format!("exited during the run ({status})")))
                .collect();
            let timeout_s = self.limits.silence_ns as f64 / 1e9;
            for (process, step) in unanswered {
                let seat = seats(scn.followers()).find(|r| r.process_id() == process);
                if let Some(role) = seat.filter(|r| *r != Role::Plant && lost.insert(*r)) {
                    let why = format!("did not answer step {step} within {timeout_s} s");
                    newly_lost.push((role, step, why));
                }
            }
            for (role, at) in &heard {
                if !lost.contains(role) && now.saturating_sub(*at) > self.limits.silence_ns {
                    lost.insert(*role);
                    let why = format!("sent nothing for {timeout_s} s (peer_timeout)");
                    newly_lost.push((*role, near, why));
                }
            }
            for (role, step, why) in newly_lost {
                self.on_loss(&mut seen, &progress, role, step, &why)?;
            }
            if !seen.run_stopping.is_empty() {
                break;
            }
            if let Some(reason) = self.limits.timed_out(self.opts) {
                eprintln!("{}{reason}: stopping every process", progress.fresh_line());
                seen.ended_early = Some(reason);
                break;
            }
        }
        // The plant's last heartbeat came just before its `Done`, on the same channel.
        progress.finish();
        Ok(seen)
    }

    /// After Stop: waits (at most 2 s) for every outside seat's `Done`, which follows its
    /// report, so that in real time (the plant does not wait for the last command) the
    /// report is there when the launcher reads the reports.
    fn await_outside_done(&self, waiter: &mut Waiter) -> Result<(), EmulatorError> {
        let mut waiting: BTreeSet<Role> = self
            .opts
            .external
            .iter()
            .map(|&i| Role::Vehicle(i))
            .collect();
        let until = Instant::now() + Duration::from_secs(2);
        while !waiting.is_empty() && Instant::now() < until {
            waiter.set_deadline(monotonic_ns() + 50_000_000)?;
            if waiter.wait()?.terminate {
                break;
            }
            self.ports.receive(|role, c| {
                if c.kind() == Some(ControlKind::Done) {
                    waiting.remove(&role);
                }
            })?;
        }
        Ok(())
    }

    /// A seat is lost at `step`: the plant's loss ends the run; so does any seat's in
    /// lockstep, whose promise (the run `platoon sim` computes) no longer holds without it,
    /// at a step that depends on the wall clock. In real time every process is told, and
    /// the plant applies the fail-safe.
    fn on_loss(
        &self,
        seen: &mut Supervision,
        progress: &Progress,
        role: Role,
        step: u64,
        why: &str,
    ) -> Result<(), EmulatorError> {
        let time = self.scn.timing.time_of(step);
        let name = role.name();
        eprintln!(
            "{}{name} lost near step {step} (t = {time:.2} s): {why}",
            progress.fresh_line()
        );
        if role != Role::Plant && !self.opts.lockstep {
            return Ok(self
                .ports
                .tell_all(ControlKind::Lost, role.process_id(), step)?);
        }
        let action = if role == Role::Plant {
            "run stopped"
        } else {
            "lockstep run stopped"
        };
        seen.run_stopping.push(Fault {
            process: name.clone(),
            step,
            time,
            action: action.into(),
        });
        if seen.ended_early.is_none() {
            seen.ended_early = Some(if role == Role::Plant {
                format!("the plant was lost: {why}")
            } else {
                format!("{name} was lost at step {step} (lockstep stops): {why}")
            });
        }
        Ok(())
    }
}

/// The outside seats during start-up: one that has attached (its `control_up` publisher
/// appeared) and left again before `Ready` will not come back, so the wait ends there
/// instead of at `--seat-wait`.
#[derive(Default)]
struct OutsideSeats {
    attached: BTreeSet<Role>,
    last_check: Option<Instant>,
}

impl OutsideSeats {
    fn check(&mut self, run: &Supervisor, ready: &BTreeSet<Role>) -> Result<(), EmulatorError> {
        let due = self
            .last_check
            .is_none_or(|t| t.elapsed() > Duration::from_millis(500));
        if run.opts.external.is_empty() || !due {
            return Ok(());
        }
        self.last_check = Some(Instant::now());
        // A killed seat's ports stay listed until its dead node is cleaned up.
        let _ = cleanup_dead_nodes(run.prefix);
        let waiting = run.ports.ctrl_up.iter().filter(|(role, _)| {
            matches!(role, Role::Vehicle(i) if run.opts.external.contains(i))
                && !ready.contains(role)
        });
        for (role, rx) in waiting {
            if rx.publishers() > 0 {
                self.attached.insert(*role);
            } else if self.attached.contains(role) {
                return Err(EmulatorError::SeatLeft { seat: role.name() });
            }
        }
        Ok(())
    }
}

/// The plant's last heartbeat, shown as a progress line: rewritten in place at most twice
/// a second on a terminal, one line every 5 s when stderr is a file (a log has no `\r`).
struct Progress {
    enabled: bool,
    terminal: bool,
    duration: f64,
    last_step: u64,
    last_t: f64,
    last_print: Instant,
}

impl Progress {
    fn new(enabled: bool, duration: f64) -> Self {
        use std::io::IsTerminal;
        Self {
            enabled,
            terminal: std::io::stderr().is_terminal(),
            duration,
            last_step: 0,
            last_t: 0.0,
            last_print: Instant::now(),
        }
    }

    fn heartbeat(&mut self, scn: &Scenario, step: u64) {
        self.last_step = step;
        self.last_t = scn.timing.time_of(step);
        let every = Duration::from_millis(if self.terminal { 500 } else { 5000 });
        if self.enabled && self.last_print.elapsed() > every {
            let t = scn.timing.time_of(step);
            if self.terminal {
                eprint!("\r  t = {t:7.2} / {:.2} s", self.duration);
                let _ = std::io::stderr().flush();
            } else {
                eprintln!("  t = {t:7.2} / {:.2} s", self.duration);
            }
            self.last_print = Instant::now();
        }
    }

    /// What starts a message on stderr: a line break after a progress line on a terminal.
    fn fresh_line(&self) -> &'static str {
        if self.enabled && self.terminal {
            "\n"
        } else {
            ""
        }
    }

    /// The last line: the last step the plant reached.
    fn finish(&self) {
        if self.enabled {
            let start = if self.terminal { "\r" } else { "" };
            eprintln!("{start}  t = {:7.2} / {:.2} s", self.last_t, self.duration);
        }
    }
}

fn log_tail(run_dir: &Path, name: &str) -> String {
    let text = std::fs::read_to_string(run_dir.join(format!("{name}.log"))).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(8)..].join("\n")
}

/// Fails if a child has exited with an error.
fn check_children(procs: &mut [Spawned], run_dir: &Path) -> Result<(), EmulatorError> {
    for p in procs.iter_mut() {
        if let Ok(Some(status)) = p.child.try_wait() {
            if !status.success() {
                let name = p.role.name();
                return Err(EmulatorError::ProcessFailed {
                    log_tail: log_tail(run_dir, &name),
                    name,
                    pid: p.child.id(),
                    status,
                });
            }
        }
    }
    Ok(())
}

/// Children that have exited since the last call (any status).
fn reap(procs: &mut [Spawned], lost: &mut BTreeSet<Role>) -> Vec<(Role, ExitStatus)> {
    let mut out = Vec::new();
    for p in procs.iter_mut() {
        if lost.contains(&p.role) {
            continue;
        }
        if let Ok(Some(status)) = p.child.try_wait() {
            lost.insert(p.role);
            out.push((p.role, status));
        }
    }
    out
}

/// Waits up to 5 s for every child to exit, then kills what is left.
fn stop_all(procs: &mut [Spawned]) {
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

/// How the run ended, as the launcher saw it.
struct Ending {
    wall_s: f64,
    interrupted: bool,
    ended_early: Option<String>,
    lockstep: bool,
    run_stopping: Vec<Fault>,
    /// Followers whose controller came from outside (their latency is labelled so).
    external: Vec<usize>,
}

/// Reads every report and the plant's stream and builds the run's summary; a diverged
/// closed loop is returned as [`EmulatorError::Diverged`].
fn collect(
    scn: &Scenario,
    run_dir: &Path,
    run_id: &str,
    procs: &[Spawned],
    end: Ending,
) -> Result<EmulatorRun, EmulatorError> {
    let (reports, missing) = read_reports(run_dir, scn.followers());
    let plant = reports
        .iter()
        .find(|r| r.process == Role::Plant.name())
        .cloned()
        .unwrap_or_default();
    // The plant's faults (losses, its fail-safes), then every other report's (invalid
    // packets), then the launcher's own.
    let mut faults = plant.faults.clone();
    for r in reports.iter().filter(|r| r.process != plant.process) {
        faults.extend(r.faults.iter().cloned());
    }
    faults.extend(end.run_stopping.iter().cloned());
    let stream = run_dir.join(STREAM_FILE);
    let trajectory = read_stream(&stream, scn.followers(), scn.gap)
        .map_err(|e| EmulatorError::io("reading", &stream, e))?;
    if let Some(divergence) = divergence(&plant, scn) {
        return Err(EmulatorError::Diverged {
            divergence,
            trajectory: Box::new(trajectory),
        });
    }
    let metrics = RunMetrics::from_trajectory(&trajectory, scn.gap, scn.vehicle_length);
    let engine = if end.lockstep {
        "emulator-lockstep"
    } else {
        "emulator-realtime"
    };
    let mut summary = Summary::new(scn, &metrics, &trajectory, engine);
    let complete = trajectory.steps() as u64 == scn.timing.steps + 1;
    let periods = trajectory.steps() as u64;
    let mut emulator = emulator_summary(&reports, &plant, procs, &end, complete, periods);
    emulator.run_id = run_id.to_string();
    emulator.ended_early = end.ended_early.clone();
    emulator.missing_reports = missing;
    emulator.faults = faults.clone();
    summary.emulator = Some(emulator);
    summary.deadline_misses = Some(plant.counters.get("deadline_misses").copied().unwrap_or(0));
    summary.latency = Some(merge_latency(&reports, &end.external));
    let latency_table = latency_table(&summary);
    Ok(EmulatorRun {
        scenario: scn.clone(),
        trajectory,
        summary,
        latency_table,
        faults,
        out: PathBuf::new(),
        committed: false,
    })
}

/// Every process's report; those missing (a process killed during the run leaves none) by
/// name, the others still count.
fn read_reports(run_dir: &Path, n: usize) -> (Vec<ProcessReport>, Vec<String>) {
    let mut reports = Vec::new();
    let mut missing = Vec::new();
    for role in seats(n) {
        let name = role.name();
        match ProcessReport::read(&super::report_path(run_dir, &name)) {
            Ok(r) => reports.push(r),
            Err(_) => missing.push(name),
        }
    }
    (reports, missing)
}

/// The divergence the plant noted, if any.
fn divergence(plant: &ProcessReport, scn: &Scenario) -> Option<Divergence> {
    let vehicle = *plant.counters.get("diverged_vehicle")?;
    let step = *plant.counters.get("diverged_step")?;
    Some(Divergence {
        vehicle: vehicle as usize,
        step,
        time: scn.timing.time_of(step),
    })
}

/// Every path's histograms merged over the processes that measured it; an outside seat's
/// vehicle paths under their own names ([`LatencyPath::outside`]).
fn merge_latency(
    reports: &[ProcessReport],
    external: &[usize],
) -> BTreeMap<LatencyPath, LatencyStats> {
    super::report::merge_histograms(reports, external)
        .into_iter()
        .map(|(p, h)| (p, h.stats()))
        .collect()
}

/// `summary.emulator` from the reports (run id, missing reports and faults are the caller's).
fn emulator_summary(
    reports: &[ProcessReport],
    plant: &ProcessReport,
    procs: &[Spawned],
    end: &Ending,
    complete: bool,
    periods: u64,
) -> EmulatorSummary {
    let cpu_total: u64 = reports.iter().map(|r| r.cpu_us).sum();
    let wall_s = end.wall_s;
    EmulatorSummary {
        complete,
        cpu_percent_of_one_core: if wall_s > 0.0 {
            cpu_total as f64 / 1e4 / wall_s
        } else {
            0.0
        },
        cpu_us_total: cpu_total,
        ended_early: None,
        faults: Vec::new(),
        interrupted: end.interrupted,
        invalid_packets: reports
            .iter()
            .filter_map(|r| r.counters.get("invalid_packets"))
            .sum(),
        late_commands: plant.counters.get("late_commands").copied().unwrap_or(0),
        misses: super::report::miss_causes(reports),
        missing_reports: Vec::new(),
        processes: reports
            .iter()
            .map(|r| ProcessSummary {
                counters: r.counters.clone(),
                cpu_us: r.cpu_us,
                notes: r.notes.clone(),
                pid: r.pid,
                process: r.process.clone(),
                wakeups_per_period: r
                    .counters
                    .get("wakeups")
                    .filter(|_| periods > 0)
                    .map(|&w| w as f64 / periods as f64),
            })
            .collect(),
        run_id: String::new(),
        spawned: procs
            .iter()
            .map(|p| SpawnedProcess {
                pid: p.child.id(),
                process: p.role.name(),
            })
            .collect(),
        wall_time_s: wall_s,
    }
}

/// Readable table of the latency paths.
pub fn latency_table(s: &Summary) -> String {
    let mut t = String::from(
        "path                        p50 us    p90 us    p99 us  p99.9 us    max us   samples\n",
    );
    if let Some(lat) = &s.latency {
        for (name, l) in lat {
            t.push_str(&format!(
                "{name:<24} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9}\n",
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
