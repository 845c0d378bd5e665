//! The vehicle-controller process: one follower's `core::Follower` behind iceoryx2 ports.

use super::report::{process_cpu_us, LatencyRecorder, ProcessReport};
use super::{apply_realtime, die_with_parent, wire, ProcessArgs, HANDSHAKE_TIMEOUT};
use crate::core::Follower;
use crate::ipc::{
    monotonic_ns, new_waitset, Command, Control, ControlKind, Pollable, RunNode, TimerFd, Waiter,
    WakeTarget,
};
use anyhow::{bail, Context, Result};

/// Runs follower `id` until the launcher says stop.
pub fn run(args: &ProcessArgs, id: usize) -> Result<()> {
    die_with_parent();
    let (scn, settings) = args.load().context("reading the run's scenario")?;
    let n = scn.followers();
    if id == 0 || id > n {
        bail!("vehicle id {id} is not a follower of this scenario (1..={n})");
    }
    let name = format!("vehicle-{id}");
    let node = RunNode::new(args.names(n)?, &name)?;
    let sensor = node.sensor_receiver(id as u32)?;
    let v2v_in = node.v2v_down_receiver(id as u32)?;
    let command = node.command_sender(id as u32)?;
    let v2v_out = node.v2v_up_sender(id as u32)?;
    let ctrl_down = node.control_down_receiver()?;
    let ctrl_up = node.control_up_sender()?;
    let wake_plant = node.wake_notifier(WakeTarget::Plant)?;
    let wake_gate = node.wake_notifier(WakeTarget::Gate)?;
    let wake_launcher = node.wake_notifier(WakeTarget::Launcher)?;
    let my_wake = node.wake_listener(WakeTarget::Vehicle(id as u32))?;

    let mut report = ProcessReport::new(&name);
    report.notes = apply_realtime(args.pin, args.fifo);
    // Handshake: every counterpart connected before step 0.
    sensor.wait_for_publishers(1, HANDSHAKE_TIMEOUT)?;
    v2v_in.wait_for_publishers(1, HANDSHAKE_TIMEOUT)?;
    command.wait_for_subscribers(1, HANDSHAKE_TIMEOUT)?;
    v2v_out.wait_for_subscribers(1, HANDSHAKE_TIMEOUT)?;
    wake_plant.wait_for_listeners(1, HANDSHAKE_TIMEOUT)?;
    wake_gate.wait_for_listeners(1, HANDSHAKE_TIMEOUT)?;
    ctrl_up.send(Control::new(
        ControlKind::Ready,
        id as u32,
        0,
        monotonic_ns(),
    ))?;
    wake_launcher.notify()?;

    let mut follower = Follower::new(&scn, id);
    let notify = args.wait_mode().notifies();
    let timer = TimerFd::new()?;
    let waitset = new_waitset()?;
    let pollables: [&dyn Pollable; 3] = [&sensor, &v2v_in, &ctrl_down];
    let mut waiter = if args.busy_poll {
        Waiter::busy(&pollables)
    } else {
        Waiter::blocking(&waitset, &[&my_wake], Some(&timer))?
    };
    let mut v2v_pickup = LatencyRecorder::new();
    let mut wake_latency = LatencyRecorder::new();
    let mut compute = LatencyRecorder::new();
    let (mut steps, mut skipped, mut invalid, mut unknown) = (0u64, 0u64, 0u64, 0u64);
    let mut last_step: Option<u64> = None;
    let mut started = false;
    let timeout_ns = (settings.peer_timeout * 1e9) as u64;
    let mut alloc_baseline = None;
    let mut last_sample_ns = monotonic_ns();
    'run: loop {
        // Bounded wait: a plant that has gone silent (crashed) stops this process too.
        if started && !args.busy_poll {
            waiter.set_deadline(last_sample_ns + timeout_ns)?;
        }
        let wake = waiter.wait()?;
        if wake.terminate {
            break;
        }
        if started && monotonic_ns() >= last_sample_ns + timeout_ns {
            report.notes.push(format!(
                "no sample from the plant for {:.1} s after step {:?}: stopping",
                settings.peer_timeout, last_step
            ));
            eprintln!(
                "{name}: plant silent for {:.1} s, stopping",
                settings.peer_timeout
            );
            break;
        }
        while let Some(c) = ctrl_down.receive()? {
            match c.kind() {
                Some(ControlKind::Start) => {
                    started = true;
                    last_sample_ns = monotonic_ns();
                }
                Some(ControlKind::Stop) => break 'run,
                _ => {}
            }
        }
        if !started {
            continue;
        }
        // Take only the newest sample: a controller that fell behind answers the present.
        let mut newest = None;
        while let Some(s) = sensor.receive()? {
            if newest.is_some() {
                skipped += 1;
            }
            newest = Some(s);
        }
        // Packets that became visible before the sample are usable at its step (lockstep
        // relies on this order: the gate finishes before the plant publishes).
        let mut take_packets = |f: &mut Follower| -> Result<()> {
            while let Some(p) = v2v_in.receive()? {
                let now = monotonic_ns();
                match wire::from_packet(&p, n) {
                    Some(msg) => {
                        v2v_pickup.record_ns(now.saturating_sub(p.sent_ns));
                        if !f.receive(msg) {
                            unknown += 1;
                        }
                    }
                    None => invalid += 1,
                }
            }
            Ok(())
        };
        take_packets(&mut follower)?;
        let Some(sample) = newest else {
            continue;
        };
        let woke = monotonic_ns();
        last_sample_ns = woke;
        wake_latency.record_ns(woke.saturating_sub(sample.sent_ns));
        let reading = match wire::from_sample(&sample) {
            Some(r)
                if sample.vehicle as usize == id && last_step.is_none_or(|l| sample.step > l) =>
            {
                r
            }
            _ => {
                invalid += 1;
                continue;
            }
        };
        last_step = Some(sample.step);
        let out = follower.step(sample.step, &reading);
        let sent = monotonic_ns();
        command.send(Command {
            vehicle: id as u32,
            degraded: u32::from(out.degraded),
            step: sample.step,
            u: out.u,
            sample_sent_ns: sample.sent_ns,
            sent_ns: sent,
        })?;
        // In real time the plant reads commands at its own ticks, so waking it is wasted
        // work; in lockstep it waits for them.
        if notify && args.lockstep {
            wake_plant.notify()?;
        }
        if scn.timing.is_beacon(sample.step) {
            v2v_out.send(wire::to_packet(&out.packet, sent))?;
            if notify {
                wake_gate.notify()?;
            }
        }
        compute.record_ns(monotonic_ns().saturating_sub(woke));
        steps += 1;
        if steps == 10 {
            alloc_baseline = Some(crate::ipc::alloc::allocations());
        }
    }
    report.add_allocations(alloc_baseline);
    report.add_histogram("v2v_pickup", &v2v_pickup);
    report.add_histogram("vehicle_wakeup", &wake_latency);
    report.add_histogram("vehicle_compute", &compute);
    report.counters.insert("steps".into(), steps);
    report.counters.insert("skipped_samples".into(), skipped);
    report.counters.insert("invalid_packets".into(), invalid);
    report.counters.insert("unknown_senders".into(), unknown);
    report.cpu_us = process_cpu_us();
    report.write(&args.run_dir)?;
    ctrl_up.send(Control::new(
        ControlKind::Done,
        id as u32,
        steps,
        monotonic_ns(),
    ))?;
    wake_launcher.notify()?;
    Ok(())
}
