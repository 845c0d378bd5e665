//! The vehicle-controller process: one follower's controller (the built-in `core::Follower`,
//! or any [`Controller`] a user brings) behind iceoryx2 ports.

use super::error::EmulatorError;
use super::report::{LatencyRecorder, ProcessReport};
use super::shell::{HandshakePort, ProcessShell, Role};
use super::{wire, ProcessArgs};
use crate::core::{Controller, Follower, Scenario, V2vMessage};
use crate::ipc::clock::own_cpu_ns;
use crate::ipc::{
    monotonic_ns, new_waitset, Command, Control, ControlKind, IpcError, Pollable, Receiver,
    RunNode, Sender, SensorSample, TimerFd, V2vPacket, WakeNotifier, WakeTarget,
};
use crate::output::LatencyPath;

/// Runs follower `id` with the built-in controller until the launcher says stop.
pub fn run(args: &ProcessArgs, id: usize) -> Result<(), EmulatorError> {
    run_seat(args, id, |scn| Follower::new(scn, id))
}

/// Runs follower `id` with the controller `law(scenario)` (built from the run's own
/// scenario) until the launcher says stop: the same ports, handshake, timing, liveness and
/// report as the built-in vehicle process. This is the seat API for a controller in Rust.
pub fn run_seat<C: Controller>(
    args: &ProcessArgs,
    id: usize,
    law: impl FnOnce(&Scenario) -> C,
) -> Result<(), EmulatorError> {
    // First, before any signal can come: a stop (SIGCONT) must be told from a late wake-up.
    let sees_stops = crate::ipc::note_continues();
    let shell = ProcessShell::open(args, Role::Vehicle(id))?;
    let ports = VehiclePorts::open(&shell.node, id as u32)?;
    let report = shell.connect(args, &ports.counterparts())?;
    let law = law(&shell.scn);
    let mut vehicle = Seat::new(&shell, args, id, law, report);
    vehicle.sees_stops = sees_stops;
    let timer = TimerFd::new()?;
    let waitset = new_waitset()?;
    // Only the plant's sample wakes a vehicle: the packets in its downlink wait for it.
    let pollables: [&dyn Pollable; 1] = [&ports.sensor];
    let mut waiter = shell.waiter(args, &pollables, &waitset, &timer)?;
    // Built before `ready` touches the memory, so step 0 finds the seat warm.
    shell.ready(args, &mut vehicle.report)?;
    shell.wait_for_start(&mut waiter)?;
    // The plant may be silent for long in lockstep (waiting for another seat): judging it
    // is the launcher's part, which says `Stop` when the plant is lost.
    loop {
        let wake = shell.wait(&mut waiter, None, vehicle.steps)?;
        if wake.terminate || vehicle.told_to_stop(&shell.ctrl_down)? {
            break;
        }
        vehicle.answer(&ports)?;
    }
    let steps = vehicle.steps;
    shell.finish(args, vehicle.into_report(), steps)
}

/// The vehicle's ports besides the shell's.
struct VehiclePorts {
    sensor: Receiver<SensorSample>,
    v2v_in: Receiver<V2vPacket>,
    command: Sender<Command>,
    v2v_out: Sender<V2vPacket>,
    wake_plant: WakeNotifier,
    wake_gate: WakeNotifier,
}

impl VehiclePorts {
    fn open(node: &RunNode, id: u32) -> Result<Self, IpcError> {
        Ok(Self {
            sensor: node.sensor_receiver(id)?,
            v2v_in: node.v2v_down_receiver(id)?,
            command: node.command_sender(id)?,
            v2v_out: node.v2v_up_sender(id)?,
            wake_plant: node.wake_notifier(WakeTarget::Plant)?,
            wake_gate: node.wake_notifier(WakeTarget::Gate)?,
        })
    }

    /// The ports whose other side the handshake waits for, in the order it waits.
    fn counterparts(&self) -> [&dyn HandshakePort; 6] {
        [
            &self.sensor,
            &self.v2v_in,
            &self.command,
            &self.v2v_out,
            &self.wake_plant,
            &self.wake_gate,
        ]
    }
}

/// One follower's controller and its accounts.
struct Seat<'a, C> {
    args: &'a ProcessArgs,
    shell: &'a ProcessShell,
    id: usize,
    law: C,
    report: ProcessReport,
    notify: bool,
    v2v_pickup: LatencyRecorder,
    wake_latency: LatencyRecorder,
    compute: LatencyRecorder,
    steps: u64,
    skipped: u64,
    invalid: u64,
    /// Packets refused for a step beyond one period past the current one.
    future: u64,
    unknown: u64,
    last_step: Option<u64>,
    alloc_baseline: Option<crate::ipc::alloc::AllocationCount>,
    /// One control period in wall time (ns).
    period_ns: u64,
    /// SIGCONTs are noted, so a late wake-up can be told from a stop.
    sees_stops: bool,
    /// Answers sent more than a period after their sample, and those of them flagged as held
    /// by the machine (woken late or off the CPU): what the plant's miss causes rest on.
    late_answers: [u64; 2],
    /// When the previous answer was done (CLOCK_MONOTONIC ns), 0 if the machine held it: from
    /// then on the vehicle was waiting.
    idle_since: u64,
}

impl<'a, C: Controller> Seat<'a, C> {
    fn new(
        shell: &'a ProcessShell,
        args: &'a ProcessArgs,
        id: usize,
        law: C,
        report: ProcessReport,
    ) -> Self {
        Self {
            args,
            shell,
            id,
            law,
            report,
            notify: args.wait_mode().notifies(),
            v2v_pickup: LatencyRecorder::new(),
            wake_latency: LatencyRecorder::new(),
            compute: LatencyRecorder::new(),
            steps: 0,
            skipped: 0,
            invalid: 0,
            future: 0,
            unknown: 0,
            last_step: None,
            alloc_baseline: None,
            period_ns: (shell.scn.timing.control_dt * 1e9 / args.speed.max(1e-6)) as u64,
            sees_stops: false,
            late_answers: [0; 2],
            idle_since: 0,
        }
    }

    /// Reads the launcher's messages: whether to stop (`Stop`, or this follower declared
    /// lost: its commands are ignored from then on).
    fn told_to_stop(&mut self, ctrl_down: &Receiver<Control>) -> Result<bool, IpcError> {
        while let Some(c) = ctrl_down.receive()? {
            match c.kind() {
                Some(ControlKind::Stop) => return Ok(true),
                Some(ControlKind::Lost) if c.process as usize == self.id => {
                    self.report.notes.push(format!(
                        "declared lost by the launcher at step {}: stopping",
                        c.step
                    ));
                    eprintln!("{}: declared lost, stopping", self.shell.role.name());
                    return Ok(true);
                }
                _ => {}
            }
        }
        Ok(false)
    }

    /// Answers the newest sample, if any: takes the packets, steps the follower, sends the
    /// command and (at beacon steps) the V2V packet.
    fn answer(&mut self, ports: &VehiclePorts) -> Result<(), IpcError> {
        // Take only the newest sample: a controller that fell behind answers the present.
        let mut newest = None;
        let mut first_sent = None;
        while let Some(s) = ports.sensor.receive()? {
            if newest.is_some() {
                self.skipped += 1;
            }
            first_sent.get_or_insert(s.sent_ns);
            newest = Some(s);
        }
        // Packets that became visible before the sample are usable at its step (lockstep
        // relies on this order: the gate finishes before the plant publishes).
        let current = newest.map(|s| s.step).or(self.last_step).unwrap_or(0);
        self.take_packets(&ports.v2v_in, current)?;
        let Some(sample) = newest else {
            return Ok(());
        };
        let woke = monotonic_ns();
        let cpu_at_wake = own_cpu_ns();
        let stopped = crate::ipc::continued();
        let ready = ready_since(
            Unanswered {
                first_sent: first_sent.unwrap_or(sample.sent_ns),
                newest_sent: sample.sent_ns,
                newest_step: sample.step,
                last_answered: self.last_step,
            },
            self.idle_since,
            self.period_ns,
        );
        self.wake_latency
            .record_ns(woke.saturating_sub(sample.sent_ns));
        if sample.vehicle as usize != self.id || self.last_step.is_some_and(|l| sample.step <= l) {
            self.invalid += 1;
            return Ok(());
        }
        let reading = wire::from_sample(&sample);
        self.last_step = Some(sample.step);
        let out = self.law.step(sample.step, &reading);
        let sent = monotonic_ns();
        // Judged only for answers that may miss (one clock read more).
        let since_ready = sent.saturating_sub(ready);
        let held = self.sees_stops
            && !stopped
            && held_by_machine(
                since_ready,
                || own_cpu_ns().saturating_sub(cpu_at_wake),
                self.period_ns,
            )
            && !crate::ipc::continued();
        let command = Command {
            vehicle: self.id as u32,
            degraded: if out.degraded { Command::DEGRADED } else { 0 }
                | if held { Command::WOKE_LATE } else { 0 },
            step: sample.step,
            u: out.u,
            sample_sent_ns: sample.sent_ns,
            sent_ns: sent,
        };
        if sent.saturating_sub(sample.sent_ns) > self.period_ns {
            self.late_answers[0] += 1;
            self.late_answers[1] += u64::from(held);
        }
        let beacon = self.shell.scn.timing.is_beacon(sample.step);
        if self.args.lockstep {
            // The packet goes first: a vehicle stopped between the two sends then holds back
            // its own command, so the plant names this vehicle lost, not the gate.
            if beacon {
                self.send_packet(ports, &out.packet, sent, sample.sent_ns)?;
            }
            ports.command.send(command)?;
            // The plant waits for every command in lockstep.
            if self.notify {
                ports.wake_plant.notify()?;
            }
        } else {
            // In real time the command is on the control loop's latency, and the plant reads
            // commands at its own ticks, so waking it is wasted work.
            ports.command.send(command)?;
            if beacon {
                self.send_packet(ports, &out.packet, sent, sample.sent_ns)?;
            }
        }
        let done = monotonic_ns();
        // Busy with an answer the machine held is the machine's delay, not the vehicle's.
        self.idle_since = if held { 0 } else { done };
        self.compute.record_ns(done.saturating_sub(woke));
        self.steps += 1;
        if self.steps == 10 {
            self.alloc_baseline = Some(crate::ipc::alloc::allocations());
        }
        Ok(())
    }

    /// Publishes this beacon step's V2V packet and wakes the gate when it needs waking.
    fn send_packet(
        &self,
        ports: &VehiclePorts,
        packet: &V2vMessage,
        sent: u64,
        sample_sent_ns: u64,
    ) -> Result<(), IpcError> {
        ports.v2v_out.send(wire::to_packet(packet, sent))?;
        // In real time the gate drains its uplinks half a period after each beacon step's
        // tick on its own: only a packet sent later than a quarter period after the sample
        // wakes it (it may come after that drain).
        let late = sent.saturating_sub(sample_sent_ns) > self.period_ns / 4;
        if self.notify && (self.args.lockstep || late) {
            ports.wake_gate.notify()?;
        }
        Ok(())
    }

    /// Hands every forwarded packet to the follower, except those from beyond one beacon
    /// period past the `current` step (they would shadow the genuine ones that follow).
    fn take_packets(&mut self, v2v_in: &Receiver<V2vPacket>, current: u64) -> Result<(), IpcError> {
        let n = self.shell.scn.followers();
        let period = self.shell.scn.timing.beacon_steps;
        while let Some(p) = v2v_in.receive()? {
            let now = monotonic_ns();
            if wire::judge_step(p.step, None, current, period) == wire::StepVerdict::Future {
                self.invalid += 1;
                self.future += 1;
                continue;
            }
            match wire::from_packet(&p, n) {
                Some(msg) => {
                    self.v2v_pickup.record_ns(now.saturating_sub(p.sent_ns));
                    if !self.law.receive(msg) {
                        self.unknown += 1;
                    }
                }
                None => self.invalid += 1,
            }
        }
        Ok(())
    }

    /// The report with histograms and counters.
    fn into_report(mut self) -> ProcessReport {
        let r = &mut self.report;
        r.add_allocations(self.alloc_baseline);
        r.add_histogram(LatencyPath::V2vPickup, &self.v2v_pickup);
        r.add_histogram(LatencyPath::VehicleWakeup, &self.wake_latency);
        r.add_histogram(LatencyPath::VehicleCompute, &self.compute);
        r.counters.insert("steps".into(), self.steps);
        r.counters.insert("skipped_samples".into(), self.skipped);
        r.counters.insert("invalid_packets".into(), self.invalid);
        r.counters.insert("unknown_senders".into(), self.unknown);
        r.counters.insert("future_packets".into(), self.future);
        r.counters
            .insert("late_answers".into(), self.late_answers[0]);
        r.counters
            .insert("late_answers_held".into(), self.late_answers[1]);
        self.report
    }
}

/// The samples a vehicle takes at one wake-up.
#[derive(Debug, Clone, Copy)]
struct Unanswered {
    /// Publication of the first sample drained (CLOCK_MONOTONIC ns).
    first_sent: u64,
    /// Publication of the newest sample (the one answered).
    newest_sent: u64,
    /// Step of the newest sample.
    newest_step: u64,
    /// Last step answered before.
    last_answered: Option<u64>,
}

/// The moment the vehicle could have started this answer: the later of the first sample it
/// had not answered (one the subscriber no longer holds is placed one period per step before
/// the newest) and `idle_since`, the end of its previous answer (being busy is its own delay)
/// or 0 when the machine held that answer.
fn ready_since(samples: Unanswered, idle_since: u64, period_ns: u64) -> u64 {
    let unanswered = match samples.last_answered {
        Some(l) if samples.newest_step > l + 1 => samples
            .newest_sent
            .saturating_sub((samples.newest_step - l - 1).saturating_mul(period_ns)),
        _ => samples.newest_sent,
    };
    samples.first_sent.min(unanswered).max(idle_since)
}

/// Whether the machine held an answer sent `since_ready` ns after [`ready_since`]: off the CPU
/// (not yet woken, or descheduled) for more than a quarter period, by wall time minus the CPU
/// time `cpu_used` (a slow step uses CPU, a waiting vehicle does not). Only answers more than
/// half a period after `ready` are judged (earlier ones meet their deadline unless the plant
/// stalled), so `cpu_used` is read only for them.
fn held_by_machine(since_ready: u64, cpu_used: impl FnOnce() -> u64, period_ns: u64) -> bool {
    since_ready > period_ns / 2 && since_ready.saturating_sub(cpu_used()) > period_ns / 4
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD: u64 = 1_000_000;

    fn samples(first_sent: u64, newest_sent: u64, newest_step: u64, last: u64) -> Unanswered {
        Unanswered {
            first_sent,
            newest_sent,
            newest_step,
            last_answered: Some(last),
        }
    }

    #[test]
    fn a_skipped_sample_counts_from_its_own_publication() {
        // Step 10 answered; steps 11 and 12 published at 11 ms and 12 ms, the subscriber only
        // holds 12: the vehicle could have run from 11 ms.
        let s = samples(12 * PERIOD, 12 * PERIOD, 12, 10);
        assert_eq!(ready_since(s, 0, PERIOD), 11 * PERIOD);
        // Both held: the first drained one.
        let s = samples(11 * PERIOD, 12 * PERIOD, 12, 10);
        assert_eq!(ready_since(s, 0, PERIOD), 11 * PERIOD);
        // Nothing skipped: the sample itself.
        let s = samples(12 * PERIOD, 12 * PERIOD, 12, 11);
        assert_eq!(ready_since(s, 0, PERIOD), 12 * PERIOD);
    }

    #[test]
    fn a_vehicle_busy_with_its_previous_answer_is_ready_only_when_done() {
        let s = samples(12 * PERIOD, 12 * PERIOD, 12, 11);
        assert_eq!(ready_since(s, 12 * PERIOD + 700_000, PERIOD), 12_700_000);
        // Unless the machine held that answer (idle_since 0): then from the sample on.
        assert_eq!(ready_since(s, 0, PERIOD), 12 * PERIOD);
    }

    #[test]
    fn only_time_off_the_cpu_is_the_machines() {
        let never = || -> u64 { panic!("CPU time read for an answer that cannot miss") };
        // Sent 0.4 periods after ready: on time whatever the CPU did, the clock is not read.
        assert!(!held_by_machine(400_000, never, PERIOD));
        // 0.9 periods, 0.8 of them computing: a slow step, the vehicle's own.
        assert!(!held_by_machine(900_000, || 800_000, PERIOD));
        // 0.9 periods, 5 us computing: waiting for a CPU or descheduled.
        assert!(held_by_machine(900_000, || 5_000, PERIOD));
        // Exactly a quarter off the CPU is not enough.
        assert!(!held_by_machine(600_000, || 350_000, PERIOD));
        assert!(held_by_machine(600_000, || 349_999, PERIOD));
    }
}
