//! The plant process: integrates every vehicle at the plant rate on absolute CLOCK_MONOTONIC
//! deadlines (or in lockstep), publishes sensor samples at the control rate, applies commands
//! and sends the leader's beacon. It streams the trajectory as it goes.

use super::report::Fault;
use super::report::{process_cpu_us, LatencyRecorder, ProcessReport};
use super::stream::{TrajectoryStream, STREAM_FILE};
use super::{apply_realtime, die_with_parent, wire, ProcessArgs, HANDSHAKE_TIMEOUT};
use crate::config::VehicleLoss;
use crate::core::{Plant, SensorReading};
use crate::ipc::{
    monotonic_ns, new_waitset, Control, ControlKind, Pollable, RunNode, TimerFd, Waiter,
    WakeTarget, PROCESS_GATE, PROCESS_PLANT,
};
use anyhow::{bail, Context, Result};
use nalgebra::Vector3;

/// Delay between the start signal and step 0, so every process is waiting when it comes.
const START_DELAY_NS: u64 = 20_000_000;

/// Runs the plant for the whole scenario.
pub fn run(args: &ProcessArgs) -> Result<()> {
    die_with_parent();
    let (scn, settings) = args.load().context("reading the run's scenario")?;
    let n = scn.followers();
    let timing = scn.timing;
    let node = RunNode::new(args.names(n)?, "plant")?;
    let sensors = (1..=n)
        .map(|i| node.sensor_sender(i as u32))
        .collect::<Result<Vec<_>, _>>()?;
    let commands = (1..=n)
        .map(|i| node.command_receiver(i as u32))
        .collect::<Result<Vec<_>, _>>()?;
    let wake_vehicles = (1..=n)
        .map(|i| node.wake_notifier(WakeTarget::Vehicle(i as u32)))
        .collect::<Result<Vec<_>, _>>()?;
    let leader_up = node.v2v_up_sender(0)?;
    let wake_gate = node.wake_notifier(WakeTarget::Gate)?;
    let gate_status = node.gate_status_receiver()?;
    let ctrl_down = node.control_down_receiver()?;
    let ctrl_up = node.control_up_sender()?;
    let wake_launcher = node.wake_notifier(WakeTarget::Launcher)?;
    let my_wake = node.wake_listener(WakeTarget::Plant)?;

    let mut report = ProcessReport::new("plant");
    report.notes = apply_realtime(args.pin, args.fifo);
    for (s, w) in sensors.iter().zip(&wake_vehicles) {
        s.wait_for_subscribers(1, HANDSHAKE_TIMEOUT)?;
        w.wait_for_listeners(1, HANDSHAKE_TIMEOUT)?;
    }
    for c in &commands {
        c.wait_for_publishers(1, HANDSHAKE_TIMEOUT)?;
    }
    leader_up.wait_for_subscribers(1, HANDSHAKE_TIMEOUT)?;
    wake_gate.wait_for_listeners(1, HANDSHAKE_TIMEOUT)?;
    gate_status.wait_for_publishers(1, HANDSHAKE_TIMEOUT)?;
    ctrl_up.send(Control::new(
        ControlKind::Ready,
        PROCESS_PLANT,
        0,
        monotonic_ns(),
    ))?;
    wake_launcher.notify()?;

    let stream_path = args.run_dir.join(STREAM_FILE);
    let file = std::fs::File::create(&stream_path)
        .with_context(|| format!("creating {}", stream_path.display()))?;
    let mut stream = TrajectoryStream::new(std::io::BufWriter::new(file));

    let notify = args.wait_mode().notifies();
    let timer = TimerFd::new()?;
    let waitset = new_waitset()?;
    let mut pollables: Vec<&dyn Pollable> = commands.iter().map(|c| c as &dyn Pollable).collect();
    pollables.push(&gate_status);
    pollables.push(&ctrl_down);
    let mut waiter = if args.busy_poll {
        Waiter::busy(&pollables)
    } else {
        Waiter::blocking(&waitset, &[&my_wake], Some(&timer))?
    };

    // Wait for the launcher's start signal.
    loop {
        let wake = waiter.wait()?;
        if wake.terminate {
            bail!("stopped before the start signal");
        }
        let mut start = false;
        while let Some(c) = ctrl_down.receive()? {
            match c.kind() {
                Some(ControlKind::Start) => start = true,
                Some(ControlKind::Stop) => bail!("stopped before the start signal"),
                _ => {}
            }
        }
        if start {
            break;
        }
    }

    let mut plant = Plant::new(&scn);
    let mut readings = vec![
        SensorReading {
            y: Vector3::zeros(),
            radar: None
        };
        n
    ];
    let mut ledger = CommandLedger::new(n);
    let mut row_states = vec![Vector3::zeros(); n];
    let mut row_leader;
    let mut lateness = LatencyRecorder::new();
    let (mut misses, mut late) = (0u64, 0u64);
    let mut peers = Peers::new(n);
    let period_ns = (timing.plant_dt * 1e9 / args.speed.max(1e-6)) as u64;
    let t0 = monotonic_ns() + START_DELAY_NS;
    let substeps = timing.substeps as u64;
    let mut gate_done: Option<u64> = None;
    let heartbeat_every = (1.0 / timing.control_dt).round().max(1.0) as u64;

    // Steady state starts once every buffer has been touched a few times.
    let mut alloc_baseline = None;
    // The first steps with a miss, kept without allocating.
    let mut miss_steps = [0u64; 16];
    let mut miss_steps_len = 0;
    for k in 0..=timing.steps {
        if k == 10 {
            alloc_baseline = Some(crate::ipc::alloc::allocations());
        }
        // Step k: sample the plant at t_k and publish.
        if !args.lockstep {
            waiter.set_deadline(t0 + k * substeps * period_ns)?;
            loop {
                let w = waiter.wait()?;
                if w.terminate {
                    peers.stopped = true;
                }
                drain_controls(&ctrl_down, &mut peers)?;
                if w.deadline_reached || peers.stopped {
                    break;
                }
                // Commands of the previous step arriving now are too late for their period.
                ledger.drain(&commands, k, &mut plant, &peers.lost)?;
            }
            if k == 0 {
                lateness.record_ns(monotonic_ns().saturating_sub(t0));
            }
        }
        // Peers lost since the last step: record the fault and apply the fail-safe from now on.
        for p in std::mem::take(&mut peers.newly_lost) {
            let (process, action) = if p == PROCESS_GATE {
                ("gate".to_string(), "links stale".to_string())
            } else {
                let action = match settings.on_vehicle_loss {
                    VehicleLoss::Hold => "hold",
                    VehicleLoss::Brake => "brake",
                    VehicleLoss::Abort => "abort",
                };
                (format!("vehicle-{p}"), action.to_string())
            };
            eprintln!(
                "plant: {process} lost at step {k} (t = {:.3} s): {action}",
                timing.time_of(k)
            );
            report.faults.push(Fault {
                process,
                step: k,
                time: timing.time_of(k),
                action,
            });
            if p != PROCESS_GATE && settings.on_vehicle_loss == VehicleLoss::Abort {
                peers.stopped = true;
            }
        }
        if peers.stopped {
            break;
        }
        plant.read_sensors(&mut readings);
        row_leader = plant.leader;
        row_states.copy_from_slice(&plant.followers);
        let t = timing.time_of(k);
        ledger.got.iter_mut().for_each(|g| *g = false);
        for (i, lost) in peers.lost.iter().enumerate() {
            if *lost {
                let u = fail_safe(
                    settings.on_vehicle_loss,
                    settings.brake_decel,
                    &plant.followers[i],
                    plant.inputs[i],
                    timing.control_dt,
                );
                plant.apply(i + 1, u);
                ledger.degraded[i] = true;
            }
        }
        for (i, (s, r)) in sensors.iter().zip(&readings).enumerate() {
            if peers.lost[i] {
                continue;
            }
            s.send(wire::to_sample(r, i + 1, k, t, scn.c_rows, monotonic_ns()))?;
            if notify {
                wake_vehicles[i].notify()?;
            }
        }
        if k < timing.steps && timing.is_beacon(k) {
            leader_up.send(wire::to_packet(&plant.leader_message(k), monotonic_ns()))?;
            if notify {
                wake_gate.notify()?;
            }
        }
        if k % heartbeat_every == 0 {
            ctrl_up.send(Control::new(
                ControlKind::Heartbeat,
                PROCESS_PLANT,
                k,
                monotonic_ns(),
            ))?;
            if notify {
                wake_launcher.notify()?;
            }
        }
        if args.lockstep {
            // Every command of step k, and (at beacon steps) the gate through step k.
            loop {
                let need_gate = k < timing.steps && timing.is_beacon(k) && !peers.gate_lost;
                ledger.drain(&commands, k, &mut plant, &peers.lost)?;
                while let Some(s) = gate_status.receive()? {
                    gate_done = Some(s.step);
                }
                drain_controls(&ctrl_down, &mut peers)?;
                let gate_ok = !need_gate || gate_done.is_some_and(|s| s >= k);
                if (peers.settled(&ledger.got) && gate_ok) || peers.stopped {
                    break;
                }
                // A bounded wait, so that a silent peer is reported instead of hanging.
                waiter.set_deadline(monotonic_ns() + 2_000_000_000)?;
                let w = waiter.wait()?;
                if w.terminate {
                    peers.stopped = true;
                }
                if w.deadline_reached && !w.notified {
                    eprintln!(
                        "plant: step {k} still waiting after 2 s: commands {:?}, gate through step {:?}",
                        ledger.got, gate_done
                    );
                }
            }
            if peers.stopped {
                break;
            }
        } else {
            // Real time: integrate this control period tick by tick; a command that arrives
            // before the first tick is applied from t_k, as in the simulator. The last step
            // only waits for its commands.
            {
                for j in 1..=substeps {
                    let deadline = t0 + (k * substeps + j) * period_ns;
                    waiter.set_deadline(deadline)?;
                    loop {
                        let w = waiter.wait()?;
                        if w.terminate {
                            peers.stopped = true;
                        }
                        let before = ledger.answered();
                        ledger.drain(&commands, k, &mut plant, &peers.lost)?;
                        if j > 1 {
                            late += (ledger.answered() - before) as u64;
                        }
                        drain_controls(&ctrl_down, &mut peers)?;
                        if w.deadline_reached || peers.stopped {
                            break;
                        }
                    }
                    lateness.record_ns(monotonic_ns().saturating_sub(deadline));
                    if peers.stopped {
                        break;
                    }
                    if k < timing.steps {
                        plant.advance_substep();
                    }
                }
            }
            let missed = ledger
                .got
                .iter()
                .zip(&peers.lost)
                .filter(|(&g, &l)| !g && !l)
                .count() as u64;
            if missed > 0 && miss_steps_len < miss_steps.len() {
                miss_steps[miss_steps_len] = k;
                miss_steps_len += 1;
            }
            misses += missed;
        }
        stream.write_step(
            k,
            timing.time_of(k),
            &row_leader,
            &row_states,
            &plant.inputs,
            &ledger.degraded,
        )?;
        // Flushed often, so that a crash keeps the trajectory up to the fault.
        if k % 10 == 0 {
            stream.flush()?;
        }
        if peers.stopped {
            break;
        }
        if args.lockstep && k < timing.steps {
            plant.advance();
        }
        if let Some(vehicle) = plant.first_non_finite() {
            stream.flush()?;
            report.notes.push(format!(
                "state of vehicle {vehicle} is not finite at step {} (t = {:.3} s): the closed loop diverged",
                k + 1,
                timing.time_of(k + 1)
            ));
            report
                .counters
                .insert("diverged_vehicle".into(), vehicle as u64);
            report.counters.insert("diverged_step".into(), k + 1);
            break;
        }
    }
    report.add_allocations(alloc_baseline);
    stream.flush()?;
    report.add_histogram("control_loop", &ledger.control_loop);
    report.add_histogram("plant_tick_lateness", &lateness);
    report.counters.insert("deadline_misses".into(), misses);
    if miss_steps_len > 0 {
        report.notes.push(format!(
            "first steps with a deadline miss: {:?}",
            &miss_steps[..miss_steps_len]
        ));
    }
    report.counters.insert("late_commands".into(), late);
    report
        .counters
        .insert("stale_commands".into(), ledger.stale);
    report
        .counters
        .insert("invalid_packets".into(), ledger.invalid);
    report
        .counters
        .insert("stopped_early".into(), u64::from(peers.stopped));
    report.cpu_us = process_cpu_us();
    report.write(&args.run_dir)?;
    ctrl_up.send(Control::new(
        ControlKind::Done,
        PROCESS_PLANT,
        plant.plant_steps(),
        monotonic_ns(),
    ))?;
    wake_launcher.notify()?;
    Ok(())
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

fn drain_controls(ctrl: &crate::ipc::Receiver<Control>, peers: &mut Peers) -> Result<()> {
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
    /// Commands for an older step (they missed their period).
    stale: u64,
    /// Commands that failed validation.
    invalid: u64,
}

impl CommandLedger {
    fn new(n: usize) -> Self {
        Self {
            got: vec![false; n],
            degraded: vec![false; n],
            control_loop: LatencyRecorder::new(),
            stale: 0,
            invalid: 0,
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
        commands: &[crate::ipc::Receiver<crate::ipc::Command>],
        k: u64,
        plant: &mut Plant,
        lost: &[bool],
    ) -> Result<()> {
        for (i, rx) in commands.iter().enumerate() {
            while let Some(c) = rx.receive()? {
                if lost[i] {
                    continue;
                }
                if c.vehicle as usize != i + 1 || !c.u.is_finite() {
                    self.invalid += 1;
                    continue;
                }
                if c.step != k {
                    self.stale += 1;
                    continue;
                }
                // Sample published -> command published: from then on it sits in the plant's
                // shared-memory channel, whether or not the plant is awake.
                self.control_loop
                    .record_ns(c.sent_ns.saturating_sub(c.sample_sent_ns));
                plant.apply(i + 1, c.u);
                self.got[i] = true;
                self.degraded[i] = c.degraded != 0;
            }
        }
        Ok(())
    }
}
