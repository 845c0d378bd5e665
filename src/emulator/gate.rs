//! The attack-gate process: forwards V2V packets from the senders' channels to the receivers'
//! channels, withholding those whose link is under DoS at their send time (`core::Network::fan_out`
//! through `core::DosGate`).

use super::report::{process_cpu_us, LatencyRecorder, ProcessReport};
use super::{apply_realtime, die_with_parent, wire, ProcessArgs, HANDSHAKE_TIMEOUT};
use crate::core::{DosGate, Network};
use crate::ipc::{
    monotonic_ns, new_waitset, Control, ControlKind, Pollable, RunNode, TimerFd, Waiter,
    WakeTarget, PROCESS_GATE,
};
use anyhow::{Context, Result};

/// Runs the gate until the launcher says stop.
pub fn run(args: &ProcessArgs) -> Result<()> {
    die_with_parent();
    let (scn, _settings) = args.load().context("reading the run's scenario")?;
    let n = scn.followers();
    let node = RunNode::new(args.names(n)?, "gate")?;
    let uplinks = (0..=n)
        .map(|j| node.v2v_up_receiver(j as u32))
        .collect::<Result<Vec<_>, _>>()?;
    let downlinks = (1..=n)
        .map(|i| node.v2v_down_sender(i as u32))
        .collect::<Result<Vec<_>, _>>()?;
    let status = node.gate_status_sender()?;
    let wake_plant = node.wake_notifier(WakeTarget::Plant)?;
    let ctrl_down = node.control_down_receiver()?;
    let ctrl_up = node.control_up_sender()?;
    let wake_launcher = node.wake_notifier(WakeTarget::Launcher)?;
    let my_wake = node.wake_listener(WakeTarget::Gate)?;

    let mut report = ProcessReport::new("gate");
    report.notes = apply_realtime(args.pin, args.fifo);
    for u in &uplinks {
        u.wait_for_publishers(1, HANDSHAKE_TIMEOUT)?;
    }
    for d in &downlinks {
        d.wait_for_subscribers(1, HANDSHAKE_TIMEOUT)?;
    }
    status.wait_for_subscribers(1, HANDSHAKE_TIMEOUT)?;
    ctrl_up.send(Control::new(
        ControlKind::Ready,
        PROCESS_GATE,
        0,
        monotonic_ns(),
    ))?;
    wake_launcher.notify()?;

    let network = Network::new(&scn);
    let mut gate = DosGate::new(&scn);
    // Per-link counters indexed [from][to]: no allocation while forwarding.
    let mut forwarded = vec![vec![0u64; n + 1]; n + 1];
    let mut withheld = vec![vec![0u64; n + 1]; n + 1];
    let mut last_step: Vec<Option<u64>> = vec![None; n + 1];
    let mut invalid = 0u64;
    // Lockstep: packets seen per beacon step, to tell the plant when a step is through.
    // Packets per beacon step: every live follower plus the leader.
    let mut expected = n as u64 + 1;
    let mut alive = vec![true; n + 1];
    let mut status_sent: Option<u64> = None;
    let mut seen_step: u64 = 0;
    let mut seen_count: u64 = 0;
    let mut forward_time = LatencyRecorder::new();
    let mut v2v_latency = LatencyRecorder::new();
    let mut handled = 0u64;
    let mut alloc_baseline = None;
    let notify = args.wait_mode().notifies();
    let timer = TimerFd::new()?;
    let waitset = new_waitset()?;
    let mut pollables: Vec<&dyn Pollable> = uplinks.iter().map(|u| u as &dyn Pollable).collect();
    pollables.push(&ctrl_down);
    let mut waiter = if args.busy_poll {
        Waiter::busy(&pollables)
    } else {
        Waiter::blocking(&waitset, &[&my_wake], Some(&timer))?
    };
    'run: loop {
        if args.lockstep && !args.busy_poll {
            waiter.set_deadline(monotonic_ns() + 2_000_000_000)?;
        }
        let wake = waiter.wait()?;
        if wake.terminate {
            break;
        }
        if wake.deadline_reached && !wake.notified {
            eprintln!("gate: no packet for 2 s; step {seen_step} has {seen_count} of {expected}");
        }
        let mut lost_now = false;
        while let Some(c) = ctrl_down.receive()? {
            match c.kind() {
                Some(ControlKind::Stop) => break 'run,
                Some(ControlKind::Lost)
                    if (1..=n).contains(&(c.process as usize)) && alive[c.process as usize] =>
                {
                    alive[c.process as usize] = false;
                    expected -= 1;
                    lost_now = true;
                }
                _ => {}
            }
        }
        for (j, up) in uplinks.iter().enumerate() {
            while let Some(p) = up.receive()? {
                let got = monotonic_ns();
                let valid = wire::from_packet(&p, n).is_some()
                    && p.sender as usize == j
                    && last_step[j].is_none_or(|l| p.step > l);
                if !valid {
                    invalid += 1;
                    continue;
                }
                last_step[j] = Some(p.step);
                let mut passed = false;
                network.fan_out(&mut gate, j, p.step, |link, passes| {
                    if !passes {
                        withheld[j][link.to] += 1;
                        return Ok(());
                    }
                    forwarded[j][link.to] += 1;
                    passed = true;
                    downlinks[link.to - 1].send(p).map(drop)
                })?;
                let done = monotonic_ns();
                forward_time.record_ns(done.saturating_sub(got));
                if passed {
                    // Sent -> in every receiver's channel; the receiver reads it with its next
                    // sample (no wake-up needed: packets are only used from the next step).
                    v2v_latency.record_ns(done.saturating_sub(p.sent_ns));
                }
                handled += 1;
                if handled == 100 {
                    alloc_baseline = Some(crate::ipc::alloc::allocations());
                }
                if args.lockstep {
                    if p.step != seen_step {
                        seen_step = p.step;
                        seen_count = 0;
                    }
                    seen_count += 1;
                }
            }
        }
        // Lockstep: tell the plant when every packet of the step is through (vehicles are
        // woken first, so that they see the packets before the next sample).
        let through = seen_count >= expected && status_sent != Some(seen_step);
        if args.lockstep && (through || (lost_now && seen_count >= expected)) {
            status.send(Control::new(
                ControlKind::Heartbeat,
                PROCESS_GATE,
                seen_step,
                monotonic_ns(),
            ))?;
            status_sent = Some(seen_step);
            if notify {
                wake_plant.notify()?;
            }
        }
    }
    report.add_allocations(alloc_baseline);
    report.add_histogram("gate_forwarding", &forward_time);
    report.add_histogram("v2v", &v2v_latency);
    for j in 0..=n {
        for i in 1..=n {
            if forwarded[j][i] + withheld[j][i] > 0 {
                report
                    .counters
                    .insert(format!("forwarded {j}->{i}"), forwarded[j][i]);
                report
                    .counters
                    .insert(format!("withheld {j}->{i}"), withheld[j][i]);
            }
        }
    }
    report.counters.insert("invalid_packets".into(), invalid);
    report.cpu_us = process_cpu_us();
    report.write(&args.run_dir)?;
    ctrl_up.send(Control::new(
        ControlKind::Done,
        PROCESS_GATE,
        0,
        monotonic_ns(),
    ))?;
    wake_launcher.notify()?;
    Ok(())
}
