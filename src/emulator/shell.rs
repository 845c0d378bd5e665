//! The shell every emulator process runs in, the same for plant, gate and vehicles: it reads
//! the run's scenario, opens the node and the control ports, runs the start-up handshake
//! (counterparts attached, then `Ready` to the launcher) and at the end writes the report and
//! says `Done`.

use super::error::EmulatorError;
use super::report::ProcessReport;
pub use super::role::Role;
use super::{
    apply_batch, apply_realtime, apply_short_slice, die_with_parent, ProcessArgs,
    HANDSHAKE_TIMEOUT, START_TIMEOUT,
};
use crate::config::EmulatorSettings;
use crate::core::Scenario;
use crate::ipc::{
    monotonic_ns, own_cpu_us, Control, ControlKind, Counterpart, IpcError, Pollable, Receiver,
    RunNode, Sender, TimerFd, Waiter, Wake, WakeListener, WakeNotifier, WakeTarget,
};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ZeroCopySend;
use std::cell::Cell;
use std::fmt::Debug;

/// Heartbeat period of every process: four per `peer_timeout`, at most 250 ms apart, so
/// that the launcher's liveness rule never mistakes a working process for a silent one.
pub fn heartbeat_period_ns(peer_timeout_s: f64) -> u64 {
    ((peer_timeout_s / 4.0).clamp(1e-3, 0.25) * 1e9) as u64
}

/// Whether process `pid` exists (a stopped or paused one does: it is late, not gone).
fn process_exists(pid: u32) -> bool {
    let Ok(pid) = i32::try_from(pid) else {
        return false;
    };
    // SAFETY: kill with signal 0 only checks for the process.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Stack the loops may use, touched before step 0 so that no page fault lands in a step.
const STACK_PREFAULT_BYTES: usize = 256 * 1024;

/// Writes every page of [`STACK_PREFAULT_BYTES`] of stack below the caller.
#[inline(never)]
fn prefault_stack() {
    let mut stack = [0u8; STACK_PREFAULT_BYTES];
    for page in stack.chunks_mut(4096) {
        page[0] = 1;
    }
    std::hint::black_box(&mut stack);
}

/// Locks (and so faults in) every page mapped now: code, heap, the shared-memory segments.
/// Only current pages, so a later mapping cannot fail on the limit; false when refused
/// (no privilege, RLIMIT_MEMLOCK), which only costs the first touches their faults.
fn lock_current_pages() -> bool {
    // SAFETY: plain system call on this process.
    unsafe { libc::mlockall(libc::MCL_CURRENT) == 0 }
}

/// A port of the start-up handshake: waited for, then warmed up before step 0.
pub trait HandshakePort: Counterpart {
    /// Connects to the counterparts now and takes the path of a first send or receive once,
    /// moving no data (best effort: a failure shows up again at the first real use).
    fn warm_up(&self);
}

impl<T: Debug + Copy + ZeroCopySend + 'static> HandshakePort for Sender<T> {
    fn warm_up(&self) {
        let _ = self.port().update_connections();
        // A loan returned unsent: the chunk, the sample's state and its allocation are warm.
        let _ = crate::ipc::alloc::in_ipc(|| self.port().loan_uninit().map(drop));
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static> HandshakePort for Receiver<T> {
    fn warm_up(&self) {
        // Maps the publishers' data segments (nothing is sent before the start).
        let _ = crate::ipc::alloc::in_ipc(|| self.port().has_samples());
    }
}

impl HandshakePort for WakeNotifier {
    fn warm_up(&self) {
        let _ = self.port().update_connections();
    }
}

impl HandshakePort for WakeListener {
    /// Nothing to take: draining could swallow a notification meant for later.
    fn warm_up(&self) {}
}

/// Node, scenario and control ports of one emulator process.
pub struct ProcessShell {
    /// This process.
    pub role: Role,
    /// The run's effective scenario.
    pub scn: Scenario,
    /// The run's `[emulator]` settings.
    pub settings: EmulatorSettings,
    /// The node every port of the process is created on.
    pub node: RunNode,
    /// Launcher -> every process.
    pub ctrl_down: Receiver<Control>,
    /// This process's wake-up event.
    pub my_wake: WakeListener,
    ctrl_up: Sender<Control>,
    wake_launcher: WakeNotifier,
    /// Heartbeat period and the next one due (CLOCK_MONOTONIC ns).
    heartbeat_ns: u64,
    heartbeat_due: Cell<u64>,
    /// The launcher, looked at with every heartbeat; set once it is gone.
    launcher_pid: Option<u32>,
    launcher_gone: Cell<bool>,
}

impl ProcessShell {
    /// Start of every process: exits with the launcher, reads the run's scenario, opens the
    /// node and the control ports.
    pub fn open(args: &ProcessArgs, role: Role) -> Result<Self, EmulatorError> {
        die_with_parent();
        crate::ipc::alloc::reserve_recycled_blocks();
        let (scn, settings) = args.load().map_err(EmulatorError::RunScenario)?;
        let n = scn.followers();
        if let Role::Vehicle(id) = role {
            if id == 0 || id > n {
                return Err(EmulatorError::NotAFollower { id, followers: n });
            }
        }
        let node = RunNode::new(args.names(n)?, &role.name())?;
        Ok(Self {
            role,
            scn,
            settings,
            ctrl_down: node.control_down_receiver()?,
            ctrl_up: node.control_up_sender(role.process_id())?,
            wake_launcher: node.wake_notifier(WakeTarget::Launcher)?,
            my_wake: node.wake_listener(role.wake())?,
            node,
            heartbeat_ns: heartbeat_period_ns(settings.peer_timeout),
            heartbeat_due: Cell::new(0),
            launcher_pid: args.launcher_pid,
            launcher_gone: Cell::new(false),
        })
    }

    /// One bounded wait of the process's loop: until `deadline` (absolute CLOCK_MONOTONIC
    /// ns), a wake-up or a termination signal, but never past the next heartbeat, which it
    /// then sends (at `step`). `deadline_reached` of the result refers to `deadline` only;
    /// `terminate` is also set once the launcher is gone.
    pub fn wait(
        &self,
        waiter: &mut Waiter,
        deadline: Option<u64>,
        step: u64,
    ) -> Result<Wake, IpcError> {
        let due = self.heartbeat_due.get();
        waiter.set_deadline(deadline.map_or(due, |d| d.min(due)))?;
        let mut wake = waiter.wait()?;
        let now = self.keep_alive(step)?;
        wake.deadline_reached = deadline.is_some_and(|d| now >= d);
        wake.terminate |= self.launcher_gone.get();
        Ok(wake)
    }

    /// Sends the heartbeat (at `step`) if one is due; returns the time it looked (ns). Every
    /// loop that may go on without waiting calls it once per step.
    pub fn keep_alive(&self, step: u64) -> Result<u64, IpcError> {
        let now = monotonic_ns();
        if now >= self.heartbeat_due.get() {
            self.tell_launcher(ControlKind::Heartbeat, step, false)?;
            self.heartbeat_due.set(now + self.heartbeat_ns);
            if !self.launcher_gone.get() && self.launcher_pid.is_some_and(|p| !process_exists(p)) {
                eprintln!("{}: the launcher is gone, stopping", self.role.name());
                self.launcher_gone.set(true);
            }
        }
        Ok(now)
    }

    /// Before the start signal: waits for `Start` (sending heartbeats), at most
    /// [`START_TIMEOUT`]; a `Stop`, a signal or the time limit end the process.
    pub fn wait_for_start(&self, waiter: &mut Waiter) -> Result<(), EmulatorError> {
        let give_up = monotonic_ns() + START_TIMEOUT.as_nanos() as u64;
        loop {
            let wake = self.wait(waiter, Some(give_up), 0)?;
            if wake.terminate {
                return Err(EmulatorError::StoppedBeforeStart);
            }
            while let Some(c) = self.ctrl_down.receive()? {
                match c.kind() {
                    Some(ControlKind::Start) => return Ok(()),
                    Some(ControlKind::Stop) => return Err(EmulatorError::StoppedBeforeStart),
                    _ => {}
                }
            }
            if wake.deadline_reached {
                return Err(EmulatorError::NoStartSignal {
                    waited_s: START_TIMEOUT.as_secs(),
                });
            }
        }
    }

    /// The start-up handshake in one for a seat of its own: applies `--pin`/`--fifo`, waits
    /// for the counterpart of every port, then [`ProcessShell::ready`]. The project's
    /// processes use [`ProcessShell::connect`], which also warms the ports up.
    pub fn handshake(
        &self,
        args: &ProcessArgs,
        ports: &[&dyn Counterpart],
    ) -> Result<ProcessReport, EmulatorError> {
        let mut report = self.scheduled(args);
        for p in ports {
            p.wait_for_counterpart(HANDSHAKE_TIMEOUT)?;
        }
        self.ready(args, &mut report)?;
        Ok(report)
    }

    /// First half of the handshake: applies `--pin`/`--fifo` (refusals become notes of the
    /// returned report), waits for the counterpart of every port and warms each up.
    pub fn connect(
        &self,
        args: &ProcessArgs,
        ports: &[&dyn HandshakePort],
    ) -> Result<ProcessReport, EmulatorError> {
        let report = self.scheduled(args);
        for p in ports {
            p.wait_for_counterpart(HANDSHAKE_TIMEOUT)?;
        }
        for p in ports {
            p.warm_up();
        }
        Ok(report)
    }

    /// A new report after applying `--pin`/`--fifo`, or without `--fifo` SCHED_BATCH for
    /// the gate and a short time slice for the plant (refusals become notes).
    fn scheduled(&self, args: &ProcessArgs) -> ProcessReport {
        let mut report = ProcessReport::new(&self.role.name());
        report.notes = apply_realtime(args.pin, args.fifo);
        if args.fifo.is_none() {
            match self.role {
                Role::Gate => report.notes.extend(apply_batch()),
                Role::Plant => report.notes.extend(apply_short_slice()),
                Role::Vehicle(_) => {}
            }
        }
        report
    }

    /// Second half, once the process has built its loop: touches its memory (stack
    /// pre-faulted, every mapped page locked where permitted: `counters.memory_locked`),
    /// then tells the launcher this process is ready, so step 0 finds it warm.
    pub fn ready(
        &self,
        args: &ProcessArgs,
        report: &mut ProcessReport,
    ) -> Result<(), EmulatorError> {
        prefault_stack();
        // `--fifo` has locked current and future pages already.
        let locked = args.fifo.is_some() || lock_current_pages();
        report
            .counters
            .insert("memory_locked".into(), u64::from(locked));
        self.tell_launcher(ControlKind::Ready, 0, true)?;
        Ok(())
    }

    /// The waiter of the process's loop: busy polling on `pollables` (the channels whose
    /// senders wake this process) and the control channel, or blocking on the wake-up event
    /// with `timer` for deadlines, looking at the same channels before it blocks.
    pub fn waiter<'a>(
        &'a self,
        args: &ProcessArgs,
        pollables: &[&'a dyn Pollable],
        waitset: &'a crate::ipc::EpollSet,
        timer: &'a TimerFd,
    ) -> Result<Waiter<'a>, EmulatorError> {
        let mut all = pollables.to_vec();
        all.push(&self.ctrl_down);
        if args.busy_poll {
            Ok(Waiter::busy(&all))
        } else {
            Ok(Waiter::blocking(waitset, &[&self.my_wake], Some(timer))?.watching(&all))
        }
    }

    /// Sends `kind` for `step` to the launcher, waking it if `wake`.
    pub fn tell_launcher(&self, kind: ControlKind, step: u64, wake: bool) -> Result<(), IpcError> {
        self.ctrl_up.send(Control::new(
            kind,
            self.role.process_id(),
            step,
            monotonic_ns(),
        ))?;
        if wake {
            self.wake_launcher.notify()?;
        }
        Ok(())
    }

    /// Plant only: reports seat `process` lost at `step` (it did not answer in lockstep);
    /// the launcher decides and tells everyone.
    pub fn report_lost(&self, process: u32, step: u64) -> Result<(), IpcError> {
        self.ctrl_up.send(Control::new(
            ControlKind::Lost,
            process,
            step,
            monotonic_ns(),
        ))?;
        self.wake_launcher.notify()?;
        Ok(())
    }

    /// End of every process: CPU time into the report, the report into the run folder, then
    /// `Done` (with `step`) to the launcher.
    pub fn finish(
        &self,
        args: &ProcessArgs,
        mut report: ProcessReport,
        step: u64,
    ) -> Result<(), EmulatorError> {
        report.cpu_us = own_cpu_us();
        report
            .counters
            .insert("wakeups".into(), crate::ipc::wakeups());
        report.write(&args.run_dir)?;
        self.tell_launcher(ControlKind::Done, step, true)?;
        Ok(())
    }
}
