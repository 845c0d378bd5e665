//! The attack-gate process: forwards V2V packets from the senders' channels to the receivers'
//! channels through the core's attack gate (`core::Network::fan_out` through
//! `core::AttackGate`): what it passes goes out at once, what it holds goes out when it is
//! due (in lockstep at the step boundary, when every packet of the step is through; in real
//! time when the leader's beacon of the step before arrives).
//!
//! In real time the gate keeps the plant's clock (read off the leader's beacons) and drains
//! every uplink once per beacon period, half a period after the step's tick: the vehicles
//! send their packets early in the period without waking it (a late one wakes it).

use super::error::EmulatorError;
use super::report::invalid_packets_fault;
use super::report::{GateLateness, LatencyRecorder, ProcessReport};
use super::shell::{HandshakePort, ProcessShell, Role};
use super::{wire, ProcessArgs, INVALID_PACKETS_FAULT, START_DELAY_NS};
use crate::core::{AttackGate, Gate, Network, Scenario};
use crate::ipc::{
    monotonic_ns, new_waitset, Control, ControlKind, IpcError, Pollable, Receiver, RunNode, Sender,
    TimerFd, V2vPacket, WakeNotifier, WakeTarget, PROCESS_GATE,
};
use crate::output::LatencyPath;

/// Runs the gate until the launcher says stop.
pub fn run(args: &ProcessArgs) -> Result<(), EmulatorError> {
    let shell = ProcessShell::open(args, Role::Gate)?;
    let n = shell.scn.followers();
    let ports = GatePorts::open(&shell.node, n)?;
    let mut report = shell.connect(args, &ports.counterparts())?;
    let mut gate = Forwarder::new(&shell.scn, args);
    let notify = args.wait_mode().notifies();
    let timer = TimerFd::new()?;
    let waitset = new_waitset()?;
    let pollables: Vec<&dyn Pollable> = ports.uplinks.iter().map(|u| u as &dyn Pollable).collect();
    let mut waiter = shell.waiter(args, &pollables, &waitset, &timer)?;
    shell.ready(args, &mut report)?;
    loop {
        let deadline = if args.lockstep {
            Some(monotonic_ns() + 2_000_000_000)
        } else {
            gate.pacer
                .as_ref()
                .and_then(|p| p.next_wake(monotonic_ns(), gate.expected))
        };
        let wake = shell.wait(&mut waiter, deadline, gate.seen_step)?;
        if wake.terminate {
            break;
        }
        if args.lockstep && wake.deadline_reached && !wake.notified {
            eprintln!(
                "gate: no packet for 2 s; step {} has {} of {}",
                gate.seen_step, gate.seen_count, gate.expected
            );
        }
        let Some(lost_now) = gate.take_controls(&shell.ctrl_down)? else {
            break;
        };
        for (j, up) in ports.uplinks.iter().enumerate() {
            while let Some(p) = up.receive()? {
                gate.pass(j, p, &ports.downlinks)?;
            }
        }
        if gate.step_through(lost_now) {
            gate.release(gate.seen_step + 1, &ports.downlinks)?;
            ports.status.send(Control::new(
                ControlKind::Heartbeat,
                PROCESS_GATE,
                gate.seen_step,
                monotonic_ns(),
            ))?;
            gate.status_sent = Some(gate.seen_step);
            if notify {
                ports.wake_plant.notify()?;
            }
        }
    }
    gate.account(&mut report);
    shell.finish(args, report, 0)
}

/// The gate's ports besides the shell's.
struct GatePorts {
    uplinks: Vec<Receiver<V2vPacket>>,
    downlinks: Vec<Sender<V2vPacket>>,
    status: Sender<Control>,
    wake_plant: WakeNotifier,
}

impl GatePorts {
    fn open(node: &RunNode, n: usize) -> Result<Self, IpcError> {
        Ok(Self {
            uplinks: (0..=n)
                .map(|j| node.v2v_up_receiver(j as u32))
                .collect::<Result<_, _>>()?,
            downlinks: (1..=n)
                .map(|i| node.v2v_down_sender(i as u32))
                .collect::<Result<_, _>>()?,
            status: node.gate_status_sender()?,
            wake_plant: node.wake_notifier(WakeTarget::Plant)?,
        })
    }

    /// The ports whose other side the handshake waits for, in the order it waits.
    fn counterparts(&self) -> Vec<&dyn HandshakePort> {
        let mut all: Vec<&dyn HandshakePort> = Vec::new();
        all.extend(self.uplinks.iter().map(|u| u as &dyn HandshakePort));
        all.extend(self.downlinks.iter().map(|d| d as &dyn HandshakePort));
        all.push(&self.status);
        all
    }
}

/// Real time: when the gate drains its uplinks. The plant's clock is read off the leader's
/// beacons (the plant sends each at or after its step's tick, so the earliest `sent_ns -
/// step * period` is its start, to within the plant's best publishing delay); the gate then
/// wakes half a period after each beacon step's tick, when the vehicles have sent their
/// packets, and forwards them all in one wake-up, half a period before their receivers
/// read them. A vehicle that sends later than a quarter period after its sample wakes the
/// gate itself; a step not complete at its mark is looked at again every eighth of a period
/// until the next mark.
#[derive(Debug, Clone)]
struct Pacer {
    /// One control period (ns), as the plant's clock counts it.
    period: u64,
    /// Control steps per beacon period.
    beacon_steps: u64,
    /// The plant's step 0 on CLOCK_MONOTONIC, once a beacon came.
    grid: Option<u64>,
    /// When the launcher sent the start signal: the plant's step 0 is START_DELAY_NS after
    /// the plant received it.
    started: Option<u64>,
    /// The newest beacon step and the packets of it seen so far (the beacon included).
    step: Option<u64>,
    count: u64,
}

impl Pacer {
    fn new(period: u64, beacon_steps: u64) -> Self {
        Self {
            period,
            beacon_steps: beacon_steps.max(1),
            grid: None,
            started: None,
            step: None,
            count: 0,
        }
    }

    /// A valid packet of `step` from sender `j` (0: the leader's beacon, sent at `sent_ns`).
    fn packet(&mut self, j: usize, step: u64, sent_ns: u64) {
        if j == 0 {
            let start = sent_ns.saturating_sub(step.saturating_mul(self.period));
            self.grid = Some(self.grid.map_or(start, |g| g.min(start)));
            self.step = Some(step);
            self.count = 1;
        } else if self.step == Some(step) {
            self.count += 1;
        }
    }

    /// When to drain next after `now`, with `expected` packets per beacon step (None: the
    /// run has not started; the start signal wakes the gate, which then sleeps until half
    /// a period after the earliest step 0 and looks every eighth of a period from then on
    /// until the first beacon has come).
    fn next_wake(&self, now: u64, expected: u64) -> Option<u64> {
        let Some(grid) = self.grid else {
            let first = self.started? + START_DELAY_NS + self.period / 2;
            return Some(first.max(now + self.period / 8));
        };
        let first = grid + self.period / 2;
        let every = self.period * self.beacon_steps;
        if now < first {
            return Some(first);
        }
        let passed = (now - first) / every;
        let next = first + (passed + 1) * every;
        // The step of the last mark passed: through once all its packets came, or once a
        // newer beacon did.
        let due = passed * self.beacon_steps;
        let through = match self.step {
            Some(s) if s == due => self.count >= expected,
            Some(s) => s > due,
            None => false,
        };
        if through {
            Some(next)
        } else {
            Some((now + self.period / 8).min(next))
        }
    }
}

/// The gate's forwarding state and its accounts.
struct Forwarder<'a> {
    scn: &'a Scenario,
    lockstep: bool,
    network: Network,
    gate: AttackGate,
    /// Per-link counters indexed [from][to]: no allocation while forwarding.
    forwarded: Vec<Vec<u64>>,
    withheld: Vec<Vec<u64>>,
    last_step: Vec<Option<u64>>,
    /// Packets that failed validation, per sender.
    invalid: Vec<u64>,
    /// Packets refused for a step beyond one period past the leader's (counted in `invalid`).
    future: u64,
    /// Lockstep: packets per beacon step, every live follower plus the leader.
    expected: u64,
    alive: Vec<bool>,
    /// Lockstep: the last step reported through to the plant.
    status_sent: Option<u64>,
    /// Lockstep: packets seen of the current beacon step.
    seen_step: u64,
    seen_count: u64,
    forward_time: LatencyRecorder,
    v2v_latency: LatencyRecorder,
    handled: u64,
    /// Real time: the packets late at the gate.
    lateness: GateLateness,
    alloc_baseline: Option<crate::ipc::alloc::AllocationCount>,
    /// Real time with blocking waits: when to drain (None: lockstep, or busy polling).
    pacer: Option<Pacer>,
}

impl<'a> Forwarder<'a> {
    fn new(scn: &'a Scenario, args: &ProcessArgs) -> Self {
        let n = scn.followers();
        let t = scn.timing;
        let lockstep = args.lockstep;
        let period_ns = (!lockstep).then(|| (t.control_dt * 1e9 / args.speed.max(1e-6)) as u64);
        let paced = !lockstep && args.wait_mode().notifies();
        let tick = args.plant_tick_ns(&t);
        Self {
            scn,
            lockstep,
            network: Network::new(scn),
            gate: AttackGate::new(scn),
            forwarded: vec![vec![0u64; n + 1]; n + 1],
            withheld: vec![vec![0u64; n + 1]; n + 1],
            last_step: vec![None; n + 1],
            invalid: vec![0; n + 1],
            future: 0,
            expected: n as u64 + 1,
            alive: vec![true; n + 1],
            status_sent: None,
            seen_step: 0,
            seen_count: 0,
            forward_time: LatencyRecorder::new(),
            v2v_latency: LatencyRecorder::new(),
            handled: 0,
            lateness: GateLateness::new(period_ns, t.duration, t.control_dt),
            alloc_baseline: None,
            pacer: paced.then(|| Pacer::new(tick * t.substeps as u64, t.beacon_steps)),
        }
    }

    /// Reads the launcher's messages: `None` on stop, else whether a follower was lost now
    /// (it is expected no more).
    fn take_controls(&mut self, ctrl_down: &Receiver<Control>) -> Result<Option<bool>, IpcError> {
        let n = self.scn.followers();
        let mut lost_now = false;
        while let Some(c) = ctrl_down.receive()? {
            match c.kind() {
                Some(ControlKind::Start) => {
                    if let Some(p) = &mut self.pacer {
                        p.started = Some(c.sent_ns);
                    }
                }
                // Stop, or this gate declared lost (the plant treats every link as stale
                // from then on, so forwarding more would be out of step with it).
                Some(ControlKind::Stop) => return Ok(None),
                Some(ControlKind::Lost) if c.process == PROCESS_GATE => {
                    eprintln!("gate: declared lost, stopping");
                    return Ok(None);
                }
                Some(ControlKind::Lost)
                    if (1..=n).contains(&(c.process as usize))
                        && self.alive[c.process as usize] =>
                {
                    self.alive[c.process as usize] = false;
                    self.expected -= 1;
                    lost_now = true;
                }
                _ => {}
            }
        }
        Ok(Some(lost_now))
    }

    /// Checks packet `p` from sender `j` and forwards it on every link the DoS schedule
    /// leaves open.
    fn pass(
        &mut self,
        j: usize,
        p: V2vPacket,
        downlinks: &[Sender<V2vPacket>],
    ) -> Result<(), IpcError> {
        let got = monotonic_ns();
        let scn = self.scn;
        let Some(msg) = wire::from_packet(&p, scn.followers()).filter(|_| p.sender as usize == j)
        else {
            self.invalid[j] += 1;
            return Ok(());
        };
        // The leader's beacons come from the plant, the clock of the run: they set the
        // gate's current step, and the vehicles' packets may not run ahead of it.
        let current = if j == 0 {
            p.step
        } else {
            self.last_step[0].unwrap_or(0)
        };
        match wire::judge_step(p.step, self.last_step[j], current, scn.timing.beacon_steps) {
            wire::StepVerdict::Fresh => {}
            wire::StepVerdict::Stale => {
                self.invalid[j] += 1;
                return Ok(());
            }
            wire::StepVerdict::Future => {
                self.invalid[j] += 1;
                self.future += 1;
                return Ok(());
            }
        }
        self.last_step[j] = Some(p.step);
        if let Some(pacer) = &mut self.pacer {
            pacer.packet(j, p.step, p.sent_ns);
        }
        let Self {
            network,
            gate,
            forwarded,
            withheld,
            ..
        } = self;
        let mut passed = false;
        network.fan_out(gate, &msg, |link, out| {
            let Some(m) = out else {
                withheld[j][link.to] += 1;
                return Ok(());
            };
            downlinks[link.to - 1].send(wire::to_packet(&m, p.sent_ns))?;
            forwarded[j][link.to] += 1;
            passed = true;
            Ok::<(), IpcError>(())
        })?;
        let done = monotonic_ns();
        self.forward_time.record_ns(done.saturating_sub(got));
        if passed {
            // Sent -> in every receiver's channel; the receiver reads it with its next
            // sample (no wake-up needed: packets are only used from the next step).
            self.v2v_latency.record_ns(done.saturating_sub(p.sent_ns));
            self.lateness.forwarded(j, p.step, p.sent_ns, done);
        }
        if j == 0 && !self.lockstep {
            // Real time: the leader's beacon marks the step; what is due next goes out now
            // (after the packet's own forwarding time is taken).
            self.release(p.step + 1, downlinks)?;
        }
        self.handled += 1;
        if self.handled == 100 {
            self.alloc_baseline = Some(crate::ipc::alloc::allocations());
        }
        if self.lockstep {
            if p.step != self.seen_step {
                self.seen_step = p.step;
                self.seen_count = 0;
            }
            self.seen_count += 1;
        }
        Ok(())
    }

    /// Sends every held packet due by control step `step` (counted as forwarded late).
    fn release(&mut self, step: u64, downlinks: &[Sender<V2vPacket>]) -> Result<(), IpcError> {
        let Self {
            gate, forwarded, ..
        } = self;
        gate.release(step, |link, m| {
            downlinks[link.to - 1].send(wire::to_packet(&m, monotonic_ns()))?;
            forwarded[link.from][link.to] += 1;
            Ok::<(), IpcError>(())
        })
    }

    /// Lockstep: whether to tell the plant that every packet of the step is through
    /// (vehicles are woken first, so that they see the packets before the next sample).
    fn step_through(&self, lost_now: bool) -> bool {
        let complete = self.seen_count >= self.expected;
        let through = complete && self.status_sent != Some(self.seen_step);
        self.lockstep && (through || (lost_now && complete))
    }

    /// Histograms and per-link counters into the report.
    fn account(&self, report: &mut ProcessReport) {
        let n = self.scn.followers();
        report.add_allocations(self.alloc_baseline);
        self.lateness.write(report);
        report.add_histogram(LatencyPath::GateForwarding, &self.forward_time);
        report.add_histogram(LatencyPath::V2v, &self.v2v_latency);
        let (released, late) = self.gate.releases();
        report.counters.insert("released".into(), released);
        report.counters.insert("released_late".into(), late);
        for j in 0..=n {
            for i in 1..=n {
                if self.forwarded[j][i] + self.withheld[j][i] > 0 {
                    report
                        .counters
                        .insert(format!("forwarded {j}->{i}"), self.forwarded[j][i]);
                    report
                        .counters
                        .insert(format!("withheld {j}->{i}"), self.withheld[j][i]);
                }
            }
        }
        report
            .counters
            .insert("invalid_packets".into(), self.invalid.iter().sum());
        report.counters.insert("future_packets".into(), self.future);
        // The leader's packets come from the plant; the vehicles' from their seats.
        let step = self.last_step[0].unwrap_or(0);
        for (j, &count) in self.invalid.iter().enumerate().skip(1) {
            if count >= INVALID_PACKETS_FAULT {
                report.faults.push(invalid_packets_fault(
                    &Role::Vehicle(j).name(),
                    count,
                    "V2V packets",
                    step,
                    self.scn.timing.time_of(step),
                ));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Pacer, START_DELAY_NS};

    const P: u64 = 1_000_000;

    /// The gate drains half a period after each beacon step's tick of the plant's clock, read
    /// off the earliest beacon; a step still incomplete at its mark is looked at again every
    /// eighth of a period until the next mark.
    #[test]
    fn the_gate_drains_once_per_beacon_period_on_the_plants_clock() {
        let t0 = 5_000_000_000;
        let mut pacer = Pacer::new(P, 1);
        assert_eq!(pacer.next_wake(t0, 3), None, "no clock before the start");
        let start = t0 - START_DELAY_NS;
        pacer.started = Some(start);
        assert_eq!(
            pacer.next_wake(start + 1, 3),
            Some(t0 + P / 2),
            "asleep until step 0"
        );
        assert_eq!(
            pacer.next_wake(t0 + P, 3),
            Some(t0 + P + P / 8),
            "looking for the first beacon"
        );
        pacer.packet(0, 0, t0 + 40_000);
        assert_eq!(pacer.next_wake(t0 + 60_000, 3), Some(t0 + 40_000 + P / 2));
        // A beacon published later in its period does not move the clock.
        pacer.packet(0, 1, t0 + P + 90_000);
        pacer.packet(1, 1, t0 + P + 120_000);
        pacer.packet(2, 1, t0 + P + 130_000);
        let mark = t0 + 40_000 + P + P / 2;
        assert_eq!(pacer.next_wake(mark + 5_000, 3), Some(mark + P));
        // One more beacon, whose followers' packets are not all in at its mark.
        pacer.packet(0, 2, t0 + 2 * P + 30_000);
        pacer.packet(2, 2, t0 + 2 * P + 100_000);
        let mark = t0 + 30_000 + 2 * P + P / 2;
        assert_eq!(pacer.next_wake(mark + 1, 3), Some(mark + 1 + P / 8));
        assert_eq!(pacer.next_wake(mark + P - 100, 3), Some(mark + P));
        // A packet of an older step does not count for this one.
        pacer.packet(1, 1, t0 + 2 * P + 200_000);
        assert_eq!(pacer.next_wake(mark + 1, 3), Some(mark + 1 + P / 8));
        pacer.packet(1, 2, t0 + 2 * P + 300_000);
        assert_eq!(pacer.next_wake(mark + 1, 3), Some(mark + P));
        // The beacon of the mark's step has not come (the plant is late): look again soon.
        assert_eq!(pacer.next_wake(mark + P + 1, 3), Some(mark + P + 1 + P / 8));
    }

    /// With a beacon every other step, the marks are two periods apart.
    #[test]
    fn marks_follow_the_beacon_period() {
        let mut pacer = Pacer::new(P, 2);
        pacer.packet(0, 4, 4 * P + 10);
        pacer.packet(1, 4, 4 * P + 20);
        let first = 10 + P / 2;
        // Step 4's beacon came before its mark: the earlier marks are through.
        assert_eq!(pacer.next_wake(4 * P + 100, 3), Some(first + 4 * P));
        assert_eq!(
            pacer.next_wake(first + 4 * P, 3),
            Some(first + 4 * P + P / 8)
        );
        pacer.packet(2, 4, 4 * P + 30);
        assert_eq!(pacer.next_wake(first + 4 * P, 3), Some(first + 6 * P));
    }
}
