//! The plant process: integrates every vehicle at the plant rate on absolute CLOCK_MONOTONIC
//! deadlines (or in lockstep), publishes sensor samples at the control rate, applies commands
//! and sends the leader's beacon. It streams the trajectory as it goes.
//!
//! Each control step k reads as its steps: wait for t_k (real time), account lost peers,
//! sample, apply the fail-safe of lost vehicles, publish, receive the commands (and
//! integrate the period tick by tick in real time), record the row, check for divergence.

use super::error::EmulatorError;
use super::report::invalid_packets_fault;
use super::report::{LatencyRecorder, LatencyTimeline, MissLedger, ProcessReport};
use super::shell::{HandshakePort, ProcessShell, Role};
use super::stream::{TrajectoryStream, STREAM_FILE};
use super::{wire, ProcessArgs, INVALID_PACKETS_FAULT, START_DELAY_NS};
use crate::config::VehicleLoss;
use crate::core::{AttackExposure, Divergence, Plant, SensorReading};
use crate::ipc::{
    monotonic_ns, new_waitset, Command, Control, ControlKind, IpcError, Pollable, Receiver,
    RunNode, Sender, SensorSample, TimerFd, V2vPacket, Waiter, WakeNotifier, WakeTarget,
    PROCESS_GATE,
};
use crate::output::{Fault, LatencyPath};
use nalgebra::Vector3;
use std::fs::File;
use std::io::BufWriter;

/// Runs the plant for the whole scenario.
pub fn run(args: &ProcessArgs) -> Result<(), EmulatorError> {
    let shell = ProcessShell::open(args, Role::Plant)?;
    let ports = PlantPorts::open(&shell.node, shell.scn.followers())?;
    let report = shell.connect(args, &ports.counterparts())?;
    let stream_path = args.run_dir.join(STREAM_FILE);
    let file =
        File::create(&stream_path).map_err(|e| EmulatorError::io("creating", &stream_path, e))?;
    // Room for a flush interval of rows (about 60 bytes per follower and step), so that the
    // stream reaches the OS only at its flushes.
    let stream = TrajectoryStream::new(BufWriter::with_capacity(1 << 16, file));
    let timer = TimerFd::new()?;
    let waitset = new_waitset()?;
    let mut pollables: Vec<&dyn Pollable> =
        ports.commands.iter().map(|c| c as &dyn Pollable).collect();
    pollables.push(&ports.gate_status);
    let waiter = shell.waiter(args, &pollables, &waitset, &timer)?;
    // Everything of the loop is built (and then touched by `ready`) before the start.
    let mut plant = PlantLoop::new(args, &shell, &ports, waiter, stream, report);
    shell.ready(args, &mut plant.report)?;
    shell.wait_for_start(&mut plant.waiter)?;
    if !args.lockstep && !args.busy_poll {
        // Real time: the clock alone paces the plant, which reads its channels at every tick
        // (commands are not notified, the launcher's messages wait for the next tick), so it
        // sleeps until each tick: one system call per tick.
        plant.waiter = Waiter::sleeping();
    }
    plant.clock.t0 = monotonic_ns() + START_DELAY_NS;
    let last_step = plant.run()?;
    // The last step reached, for the launcher's last progress line.
    shell.tell_launcher(ControlKind::Heartbeat, last_step, false)?;
    let (report, plant_steps) = plant.finish()?;
    shell.finish(args, report, plant_steps)
}

/// The plant's ports besides the shell's.
struct PlantPorts {
    sensors: Vec<Sender<SensorSample>>,
    commands: Vec<Receiver<Command>>,
    wake_vehicles: Vec<WakeNotifier>,
    leader_up: Sender<V2vPacket>,
    wake_gate: WakeNotifier,
    gate_status: Receiver<Control>,
}

impl PlantPorts {
    fn open(node: &RunNode, n: usize) -> Result<Self, IpcError> {
        let ids = || (1..=n).map(|i| i as u32);
        Ok(Self {
            sensors: ids()
                .map(|i| node.sensor_sender(i))
                .collect::<Result<_, _>>()?,
            commands: ids()
                .map(|i| node.command_receiver(i))
                .collect::<Result<_, _>>()?,
            wake_vehicles: ids()
                .map(|i| node.wake_notifier(WakeTarget::Vehicle(i)))
                .collect::<Result<_, _>>()?,
            leader_up: node.v2v_up_sender(0)?,
            wake_gate: node.wake_notifier(WakeTarget::Gate)?,
            gate_status: node.gate_status_receiver()?,
        })
    }

    /// The ports whose other side the handshake waits for, in the order it waits.
    fn counterparts(&self) -> Vec<&dyn HandshakePort> {
        let mut all: Vec<&dyn HandshakePort> = Vec::new();
        for (s, w) in self.sensors.iter().zip(&self.wake_vehicles) {
            all.push(s);
            all.push(w);
        }
        all.extend(self.commands.iter().map(|c| c as &dyn HandshakePort));
        all.push(&self.leader_up);
        all.push(&self.wake_gate);
        all.push(&self.gate_status);
        all
    }
}

/// Absolute deadlines of real time: tick j of step k is due at `t0 + (k * substeps + j) *
/// period_ns`.
#[derive(Debug, Clone, Copy)]
struct TickClock {
    t0: u64,
    period_ns: u64,
    substeps: u64,
}

impl TickClock {
    fn deadline(&self, k: u64, j: u64) -> u64 {
        self.t0 + (k * self.substeps + j) * self.period_ns
    }
}

/// The plant over the run: its state, its ports, and what it accounts for the report.
struct PlantLoop<'a> {
    args: &'a ProcessArgs,
    shell: &'a ProcessShell,
    ports: &'a PlantPorts,
    waiter: Waiter<'a>,
    stream: TrajectoryStream<BufWriter<File>>,
    report: ProcessReport,
    plant: Plant,
    readings: Vec<SensorReading>,
    ledger: CommandLedger,
    /// The row of step k, taken before the plant moves on.
    row_leader: Vector3<f64>,
    row_states: Vec<Vector3<f64>>,
    /// Which followers the attack cuts off at the row's step (the simulator's marks).
    exposure: AttackExposure,
    row_attacked: Vec<bool>,
    row_kinds: Vec<u8>,
    lateness: LatencyRecorder,
    misses: u64,
    late: u64,
    peers: Peers,
    clock: TickClock,
    /// Lockstep: the gate has forwarded every packet up to this step.
    gate_done: Option<u64>,
    notify: bool,
    /// Steady state starts once every buffer has been touched a few times.
    alloc_baseline: Option<crate::ipc::alloc::AllocationCount>,
    /// The last control step reached.
    reached: u64,
    /// The first steps with a miss, kept without allocating.
    miss_steps: [u64; 16],
    miss_steps_len: usize,
    /// The stream is flushed every this many steps.
    flush_steps: u64,
}

impl<'a> PlantLoop<'a> {
    fn new(
        args: &'a ProcessArgs,
        shell: &'a ProcessShell,
        ports: &'a PlantPorts,
        waiter: Waiter<'a>,
        stream: TrajectoryStream<BufWriter<File>>,
        report: ProcessReport,
    ) -> Self {
        let scn = &shell.scn;
        let n = scn.followers();
        let timing = scn.timing;
        let reading = SensorReading {
            y: Vector3::zeros(),
            radar: None,
        };
        let plant = Plant::new(scn);
        let readings = vec![reading; n];
        // Real time only: the per-second record, allocated here for the whole run.
        let timeline = LatencyTimeline::new(!args.lockstep, timing.duration, timing.control_dt);
        let control_ns = (timing.control_dt * 1e9 / args.speed.max(1e-6)) as u64;
        let ledger = CommandLedger::new(n, timeline, MissLedger::new(n, control_ns));
        let period_ns = args.plant_tick_ns(&timing);
        Self {
            args,
            shell,
            ports,
            waiter,
            stream,
            report,
            plant,
            readings,
            ledger,
            row_leader: Vector3::zeros(),
            row_states: vec![Vector3::zeros(); n],
            exposure: AttackExposure::new(scn),
            row_attacked: vec![false; n],
            row_kinds: vec![0; n],
            lateness: LatencyRecorder::new(),
            misses: 0,
            late: 0,
            peers: Peers::new(n),
            clock: TickClock {
                // Set again at the start signal.
                t0: monotonic_ns() + START_DELAY_NS,
                period_ns,
                substeps: timing.substeps as u64,
            },
            gate_done: None,
            notify: args.wait_mode().notifies(),
            alloc_baseline: None,
            reached: 0,
            miss_steps: [0; 16],
            miss_steps_len: 0,
            flush_steps: flush_steps(timing.control_dt),
        }
    }

    /// Control steps 0..=K, until the end, a stop, or a divergence.
    /// Returns the last step reached.
    fn run(&mut self) -> Result<u64, EmulatorError> {
        let steps = self.shell.scn.timing.steps;
        for k in 0..=steps {
            self.reached = k;
            if k == 10 {
                self.alloc_baseline = Some(crate::ipc::alloc::allocations());
            }
            // Also when no wait comes (lockstep with every answer already in).
            self.shell.keep_alive(k)?;
            if !self.args.lockstep {
                self.wait_until_step(k)?;
            }
            self.account_lost_peers(k);
            if self.peers.stopped {
                break;
            }
            self.sample();
            self.apply_fail_safe();
            self.publish(k)?;
            if self.args.lockstep {
                self.receive_lockstep(k)?;
                if self.peers.stopped {
                    break;
                }
            } else {
                self.integrate_period(k)?;
                self.account_misses(k);
            }
            self.record(k)?;
            if self.peers.stopped {
                break;
            }
            if self.args.lockstep && k < steps {
                self.plant.advance();
            }
            if self.diverged(k)? {
                break;
            }
        }
        Ok(self.reached)
    }

    /// Real time: sleeps until t_k. Commands of the previous step arriving meanwhile are too
    /// late for their period.
    fn wait_until_step(&mut self, k: u64) -> Result<(), EmulatorError> {
        let deadline = self.clock.deadline(k, 0);
        // t_k is also the last tick of step k - 1, mostly past by now: waiting for it again
        // would cost a wake-up's system calls for nothing (the ticks drain the commands).
        let mut due = monotonic_ns() < deadline;
        if !due {
            drain_controls(&self.shell.ctrl_down, &mut self.peers)?;
        }
        while due {
            let w = self.shell.wait(&mut self.waiter, Some(deadline), k)?;
            if w.terminate {
                self.peers.stopped = true;
            }
            drain_controls(&self.shell.ctrl_down, &mut self.peers)?;
            due = !(w.deadline_reached || self.peers.stopped);
            if due {
                let commands = &self.ports.commands;
                self.ledger
                    .drain(commands, k, &mut self.plant, &self.peers.lost)?;
            }
        }
        let lateness = monotonic_ns().saturating_sub(deadline);
        self.ledger.misses.woke(k, lateness);
        if k == 0 {
            self.lateness.record_ns(lateness);
        }
        Ok(())
    }

    /// Peers lost since the last step: records the fault; the fail-safe applies from now on.
    fn account_lost_peers(&mut self, k: u64) {
        let settings = &self.shell.settings;
        let timing = self.shell.scn.timing;
        for p in std::mem::take(&mut self.peers.newly_lost) {
            let (process, action) = if p == PROCESS_GATE {
                ("gate".to_string(), "links stale".to_string())
            } else {
                let action = match settings.on_vehicle_loss {
                    VehicleLoss::Hold => "hold",
                    VehicleLoss::Brake => "brake",
                    VehicleLoss::Abort => "abort",
                };
                (Role::Vehicle(p as usize).name(), action.to_string())
            };
            eprintln!(
                "plant: {process} lost at step {k} (t = {:.3} s): {action}",
                timing.time_of(k)
            );
            self.report.faults.push(Fault {
                process,
                step: k,
                time: timing.time_of(k),
                action,
            });
            if p != PROCESS_GATE && settings.on_vehicle_loss == VehicleLoss::Abort {
                self.peers.stopped = true;
            }
        }
    }

    /// Samples the plant at t_k and keeps the row of step k.
    fn sample(&mut self) {
        self.plant.read_sensors(&mut self.readings);
        self.row_leader = self.plant.leader;
        self.row_states.copy_from_slice(&self.plant.followers);
        self.ledger.got.iter_mut().for_each(|g| *g = false);
    }

    /// Lost vehicles get their fail-safe input instead of a command.
    fn apply_fail_safe(&mut self) {
        let settings = &self.shell.settings;
        let control_dt = self.shell.scn.timing.control_dt;
        for (i, lost) in self.peers.lost.iter().enumerate() {
            if *lost {
                let u = fail_safe(
                    settings.on_vehicle_loss,
                    settings.brake_decel,
                    &self.plant.followers[i],
                    self.plant.inputs[i],
                    control_dt,
                );
                self.plant.apply(i + 1, u);
                self.ledger.degraded[i] = true;
            }
        }
    }

    /// Publishes the samples of step k and the leader's beacon.
    fn publish(&mut self, k: u64) -> Result<(), EmulatorError> {
        let scn = &self.shell.scn;
        let timing = scn.timing;
        let ports = self.ports;
        let t = timing.time_of(k);
        // The beacon first: it marks the step at the gate before any follower's packet of the
        // step can reach it.
        if k < timing.steps && timing.is_beacon(k) {
            let beacon = wire::to_packet(&self.plant.leader_message(k), monotonic_ns());
            ports.leader_up.send(beacon)?;
            // In real time the gate keeps the plant's clock, read off the beacons (it looks
            // for the first from the start signal on); in lockstep it must pass every step
            // even when no follower is left.
            if self.notify && self.args.lockstep {
                ports.wake_gate.notify()?;
            }
        }
        for (i, (s, r)) in ports.sensors.iter().zip(&self.readings).enumerate() {
            if self.peers.lost[i] {
                continue;
            }
            let sent_ns = monotonic_ns();
            s.send(wire::to_sample(r, i + 1, k, t, scn.c_rows, sent_ns))?;
            if self.notify {
                ports.wake_vehicles[i].notify()?;
            }
            if !self.args.lockstep {
                // Per follower: the plant may be held between two samples.
                let lateness = sent_ns.saturating_sub(self.clock.deadline(k, 0));
                self.ledger.misses.published(i, lateness);
            }
        }
        Ok(())
    }

    /// Lockstep: receives every command of step k and (at beacon steps) waits for the gate
    /// to be through step k.
    fn receive_lockstep(&mut self, k: u64) -> Result<(), EmulatorError> {
        let timing = self.shell.scn.timing;
        let silence_ns = (self.shell.settings.peer_timeout * 1e9) as u64;
        let started = monotonic_ns();
        let mut note_at = started + 2_000_000_000;
        let mut give_up = started + silence_ns;
        loop {
            let need_gate = k < timing.steps && timing.is_beacon(k) && !self.peers.gate_lost;
            let commands = &self.ports.commands;
            self.ledger
                .drain(commands, k, &mut self.plant, &self.peers.lost)?;
            while let Some(s) = self.ports.gate_status.receive()? {
                self.gate_done = Some(s.step);
            }
            drain_controls(&self.shell.ctrl_down, &mut self.peers)?;
            let gate_ok = !need_gate || self.gate_done.is_some_and(|s| s >= k);
            if (self.peers.settled(&self.ledger.got) && gate_ok) || self.peers.stopped {
                return Ok(());
            }
            // Bounded: a silent seat is declared lost by the launcher; a live one that does
            // not answer this step within `peer_timeout` is reported to it here, so lockstep
            // never waits for ever.
            let now = monotonic_ns();
            if now >= give_up {
                self.report_unanswered(k, need_gate && !gate_ok)?;
                give_up = now + silence_ns;
            } else if now >= note_at {
                eprintln!(
                    "plant: step {k} still waiting after {:.0} s: commands {:?}, gate through step {:?}",
                    (now - started) as f64 / 1e9,
                    self.ledger.got,
                    self.gate_done
                );
                note_at = now + 2_000_000_000;
            }
            let w = self
                .shell
                .wait(&mut self.waiter, Some(note_at.min(give_up)), k)?;
            if w.terminate {
                self.peers.stopped = true;
            }
        }
    }

    /// Lockstep: the seats that have not answered step k within `peer_timeout` (live
    /// followers without a command; the gate, if `gate` and it is not through) are reported
    /// lost to the launcher, which tells every process.
    fn report_unanswered(&mut self, k: u64, gate: bool) -> Result<(), EmulatorError> {
        let timeout = self.shell.settings.peer_timeout;
        for i in 0..self.ledger.got.len() {
            if !self.ledger.got[i] && !self.peers.lost[i] {
                eprintln!(
                    "plant: vehicle-{} did not answer step {k} within {timeout} s",
                    i + 1
                );
                self.shell.report_lost(i as u32 + 1, k)?;
            }
        }
        if gate {
            eprintln!("plant: the gate did not pass step {k} within {timeout} s");
            self.shell.report_lost(PROCESS_GATE, k)?;
        }
        Ok(())
    }

    /// Real time: integrates this control period tick by tick; a command that arrives before
    /// the first tick is applied from t_k, as in the simulator. The last step only waits for
    /// its commands.
    fn integrate_period(&mut self, k: u64) -> Result<(), EmulatorError> {
        for j in 1..=self.clock.substeps {
            self.receive_until_tick(k, j)?;
            if self.peers.stopped {
                break;
            }
            if k < self.shell.scn.timing.steps {
                self.plant.advance_substep();
            }
        }
        Ok(())
    }

    /// Real time: applies the commands of step k that arrive until tick j; those after the
    /// first tick count as late.
    fn receive_until_tick(&mut self, k: u64, j: u64) -> Result<(), EmulatorError> {
        let deadline = self.clock.deadline(k, j);
        loop {
            let w = self.shell.wait(&mut self.waiter, Some(deadline), k)?;
            if w.terminate {
                self.peers.stopped = true;
            }
            let before = self.ledger.answered();
            let commands = &self.ports.commands;
            self.ledger
                .drain(commands, k, &mut self.plant, &self.peers.lost)?;
            if j > 1 {
                self.late += (self.ledger.answered() - before) as u64;
            }
            drain_controls(&self.shell.ctrl_down, &mut self.peers)?;
            if w.deadline_reached || self.peers.stopped {
                break;
            }
        }
        let lateness = monotonic_ns().saturating_sub(deadline);
        self.lateness.record_ns(lateness);
        self.ledger.misses.woke(k, lateness);
        Ok(())
    }

    /// Real time: live followers that did not answer step k missed its deadline (their
    /// causes go to the miss ledger).
    fn account_misses(&mut self, k: u64) {
        let CommandLedger {
            got,
            misses,
            timeline,
            control_loop_unstalled,
            answer,
            ..
        } = &mut self.ledger;
        for (i, a) in answer.iter_mut().enumerate() {
            if let Some((ns, woke_late)) = a.take() {
                if !woke_late && !misses.held(i) {
                    control_loop_unstalled.record_ns(ns);
                }
            }
        }
        let missed = got.iter().zip(&self.peers.lost).map(|(&g, &l)| !g && !l);
        let count = missed.clone().filter(|&m| m).count() as u64;
        misses.end_step(k, missed, timeline);
        if count > 0 && self.miss_steps_len < self.miss_steps.len() {
            self.miss_steps[self.miss_steps_len] = k;
            self.miss_steps_len += 1;
        }
        self.misses += count;
    }

    /// Streams the row of step k.
    fn record(&mut self, k: u64) -> Result<(), EmulatorError> {
        let run_dir = &self.args.run_dir;
        let stream_err = |e| EmulatorError::io("writing", &run_dir.join(STREAM_FILE), e);
        self.exposure
            .mark(k, &mut self.row_attacked, &mut self.row_kinds);
        self.stream
            .write_step(
                k,
                self.shell.scn.timing.time_of(k),
                &self.row_leader,
                &self.row_states,
                &self.plant.inputs,
                &self.ledger.degraded,
                &self.row_attacked,
                &self.row_kinds,
            )
            .map_err(stream_err)?;
        // Flushed often, so that a crash keeps the trajectory up to the fault.
        if k.is_multiple_of(self.flush_steps) {
            self.stream.flush().map_err(stream_err)?;
        }
        Ok(())
    }

    /// After step k: whether a state became non-finite, or a follower answered step k with a
    /// non-finite input (noted in the report for the launcher).
    fn diverged(&mut self, k: u64) -> Result<bool, EmulatorError> {
        let states = self.plant.first_non_finite();
        let Some(vehicle) = [states, self.ledger.non_finite].into_iter().flatten().min() else {
            return Ok(false);
        };
        self.flush_stream()?;
        let divergence = Divergence {
            vehicle,
            step: k + 1,
            time: self.shell.scn.timing.time_of(k + 1),
        };
        self.report.notes.push(divergence.to_string());
        let counters = &mut self.report.counters;
        counters.insert("diverged_vehicle".into(), vehicle as u64);
        counters.insert("diverged_step".into(), k + 1);
        Ok(true)
    }

    fn flush_stream(&mut self) -> Result<(), EmulatorError> {
        let path = self.args.run_dir.join(STREAM_FILE);
        self.stream
            .flush()
            .map_err(|e| EmulatorError::io("writing", &path, e))
    }

    /// The report of the run and the plant steps integrated.
    fn finish(mut self) -> Result<(ProcessReport, u64), EmulatorError> {
        self.report.add_allocations(self.alloc_baseline);
        self.flush_stream()?;
        let r = &mut self.report;
        r.add_histogram(LatencyPath::ControlLoop, &self.ledger.control_loop);
        r.add_histogram(LatencyPath::PlantTickLateness, &self.lateness);
        if !self.args.lockstep {
            r.add_histogram(
                LatencyPath::ControlLoopUnstalled,
                &self.ledger.control_loop_unstalled,
            );
            let CommandLedger {
                misses, timeline, ..
            } = &mut self.ledger;
            misses.finish(timeline);
            misses.write(&mut r.counters);
        }
        r.timeline = self.ledger.timeline.seconds();
        r.counters.insert("deadline_misses".into(), self.misses);
        if self.miss_steps_len > 0 {
            r.notes.push(format!(
                "first steps with a deadline miss: {:?}",
                &self.miss_steps[..self.miss_steps_len]
            ));
        }
        r.counters.insert("late_commands".into(), self.late);
        r.counters
            .insert("stale_commands".into(), self.ledger.stale);
        let invalid: u64 = self.ledger.invalid.iter().sum();
        r.counters.insert("invalid_packets".into(), invalid);
        r.counters
            .insert("stopped_early".into(), u64::from(self.peers.stopped));
        let timing = self.shell.scn.timing;
        for (i, &n) in self.ledger.invalid.iter().enumerate() {
            if n >= INVALID_PACKETS_FAULT {
                r.faults.push(invalid_packets_fault(
                    &Role::Vehicle(i + 1).name(),
                    n,
                    "commands",
                    self.reached,
                    timing.time_of(self.reached),
                ));
            }
        }
        Ok((self.report, self.plant.plant_steps()))
    }
}

/// Steps between flushes of the trajectory stream: 100 ms of run time, at least 10 steps
/// (10 at the default 100 Hz, 100 at 1 kHz: one write per 100 ms instead of per 10 ms).
fn flush_steps(control_dt: f64) -> u64 {
    ((0.1 / control_dt).round() as u64).max(10)
}

/// What the launcher has told the plant about its peers.
struct Peers {
    stopped: bool,
    lost: Vec<bool>,
    gate_lost: bool,
    newly_lost: Vec<u32>,
}

impl Peers {
    fn new(n: usize) -> Self {
        Self {
            stopped: false,
            lost: vec![false; n],
            gate_lost: false,
            newly_lost: Vec::new(),
        }
    }

    /// Whether follower `i` (0-based) has either answered or is known to be gone.
    fn settled(&self, got: &[bool]) -> bool {
        got.iter().zip(&self.lost).all(|(&g, &l)| g || l)
    }
}

fn drain_controls(ctrl: &Receiver<Control>, peers: &mut Peers) -> Result<(), IpcError> {
    while let Some(c) = ctrl.receive()? {
        match c.kind() {
            Some(ControlKind::Stop) => peers.stopped = true,
            Some(ControlKind::Lost) => {
                let i = c.process as usize;
                if c.process == PROCESS_GATE && !peers.gate_lost {
                    peers.gate_lost = true;
                    peers.newly_lost.push(c.process);
                } else if (1..=peers.lost.len()).contains(&i) && !peers.lost[i - 1] {
                    peers.lost[i - 1] = true;
                    peers.newly_lost.push(c.process);
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// Input of a follower whose controller is gone.
fn fail_safe(loss: VehicleLoss, decel: f64, x: &Vector3<f64>, held: f64, t: f64) -> f64 {
    match loss {
        VehicleLoss::Hold | VehicleLoss::Abort => held,
        // A bounded deceleration that fades out as the vehicle comes to rest.
        VehicleLoss::Brake if x[1] > 0.0 => -decel.min(x[1] / t),
        VehicleLoss::Brake => 0.0,
    }
}

/// The commands of the current step as the plant has received them, and their accounting.
struct CommandLedger {
    /// Follower i (0-based) has answered the current step.
    got: Vec<bool>,
    /// Its last command came with some link stale (the `mode` column).
    degraded: Vec<bool>,
    /// Sample published -> command published.
    control_loop: LatencyRecorder,
    /// The same for the answers the machine did not hold (real time), known at the step's
    /// end: until then each follower's answer to the current step waits in `answer`.
    control_loop_unstalled: LatencyRecorder,
    /// Follower i's answer to the current step: its control-loop ns and its bit 1.
    answer: Vec<Option<(u64, bool)>>,
    /// The same per second of the run, with the deadline misses (real time).
    timeline: LatencyTimeline,
    /// The deadline misses and their causes (real time).
    misses: MissLedger,
    /// Commands for an older step (they missed their period).
    stale: u64,
    /// Commands that failed validation, per follower (0-based).
    invalid: Vec<u64>,
    /// Lowest follower id whose answer to the current step was not finite: its controller
    /// diverged (in the simulator that input makes its state non-finite at the next step).
    non_finite: Option<usize>,
}

impl CommandLedger {
    fn new(n: usize, timeline: LatencyTimeline, misses: MissLedger) -> Self {
        Self {
            got: vec![false; n],
            degraded: vec![false; n],
            control_loop: LatencyRecorder::new(),
            control_loop_unstalled: LatencyRecorder::new(),
            answer: vec![None; n],
            timeline,
            misses,
            stale: 0,
            invalid: vec![0; n],
            non_finite: None,
        }
    }

    /// Followers that have answered so far.
    fn answered(&self) -> usize {
        self.got.iter().filter(|&&g| g).count()
    }

    /// Takes every queued command: those answering step `k` are applied (and timed), older
    /// ones missed their period and are dropped, and lost vehicles are ignored.
    fn drain(
        &mut self,
        commands: &[Receiver<Command>],
        k: u64,
        plant: &mut Plant,
        lost: &[bool],
    ) -> Result<(), IpcError> {
        for (i, rx) in commands.iter().enumerate() {
            while let Some(c) = rx.receive()? {
                if lost[i] {
                    continue;
                }
                if c.vehicle as usize == i + 1 && c.step == k && !c.u.is_finite() {
                    // An answer, but the closed loop diverged: the run ends as in the
                    // simulator, instead of holding the last input and carrying on.
                    self.non_finite = Some(self.non_finite.map_or(i + 1, |v| v.min(i + 1)));
                    self.got[i] = true;
                    continue;
                }
                if c.vehicle as usize != i + 1 || !c.u.is_finite() {
                    self.invalid[i] += 1;
                    continue;
                }
                // Any answer, late or not, tells why this follower's earlier misses happened.
                let woke_late = c.degraded & Command::WOKE_LATE != 0;
                self.misses
                    .answered(i, c.step, woke_late, &mut self.timeline);
                if c.step != k {
                    self.stale += 1;
                    continue;
                }
                // Sample published -> command published: from then on it sits in the plant's
                // shared-memory channel, whether or not the plant is awake.
                let ns = c.sent_ns.saturating_sub(c.sample_sent_ns);
                self.control_loop.record_ns(ns);
                if let Some(a) = self.answer.get_mut(i) {
                    *a = Some((ns, woke_late));
                }
                self.timeline.record(k, ns);
                plant.apply(i + 1, c.u);
                self.got[i] = true;
                self.degraded[i] = c.degraded & Command::DEGRADED != 0;
            }
        }
        Ok(())
    }
}
