//! A V2V packet from the future: an outside seat (this test process, seat 2 of a lockstep
//! run) sends, at one beacon step, a packet stamped with step 2^62 before its genuine one.
//! The gate refuses it (one beacon period past the leader's step at most) without moving the
//! seat's last step, so every later genuine packet is still forwarded: the run completes and
//! its trajectory equals the offline simulator's.

mod common;

use common::{
    assert_same_lines, json, launch_external_lockstep, ok, platoon, seat_args, short_scenario,
    RunGuard,
};
use platoon_emu::core::Follower;
use platoon_emu::emulator::shell::ProcessShell;
use platoon_emu::emulator::{wire, Role};
use platoon_emu::ipc::{
    monotonic_ns, new_waitset, Command, ControlKind, Counterpart, Pollable, TimerFd, WakeTarget,
};
use std::path::Path;

/// The beacon step at which the seat forges its packet.
const FORGED_AT: u64 = 100;

/// Seat 2 of the run: the scenario's own control law, plus one forged packet.
fn seat(run_dir: &Path, run_id: &str) -> Result<u64, Box<dyn std::error::Error>> {
    let args = seat_args(run_dir.to_path_buf(), run_id, None);
    let id = 2;
    let shell = ProcessShell::open(&args, Role::Vehicle(id))?;
    let node = &shell.node;
    let sensor = node.sensor_receiver(id as u32)?;
    let v2v_in = node.v2v_down_receiver(id as u32)?;
    let command = node.command_sender(id as u32)?;
    let v2v_out = node.v2v_up_sender(id as u32)?;
    let wake_plant = node.wake_notifier(WakeTarget::Plant)?;
    let wake_gate = node.wake_notifier(WakeTarget::Gate)?;
    let ports: [&dyn Counterpart; 6] = [
        &sensor,
        &v2v_in,
        &command,
        &v2v_out,
        &wake_plant,
        &wake_gate,
    ];
    let report = shell.handshake(&args, &ports)?;
    let timer = TimerFd::new()?;
    let waitset = new_waitset()?;
    let pollables: [&dyn Pollable; 2] = [&sensor, &v2v_in];
    let mut waiter = shell.waiter(&args, &pollables, &waitset, &timer)?;
    shell.wait_for_start(&mut waiter)?;
    let mut follower = Follower::new(&shell.scn, id);
    let mut forged = 0;
    let mut steps = 0;
    'run: loop {
        let wake = shell.wait(&mut waiter, None, steps)?;
        while let Some(c) = shell.ctrl_down.receive()? {
            if c.kind() == Some(ControlKind::Stop) {
                break 'run;
            }
        }
        if wake.terminate {
            break;
        }
        let newest = sensor.latest()?;
        while let Some(p) = v2v_in.receive()? {
            if let Some(msg) = wire::from_packet(&p, shell.scn.followers()) {
                follower.receive(msg);
            }
        }
        let Some(sample) = newest else { continue };
        let out = follower.step(sample.step, &wire::from_sample(&sample));
        let sent = monotonic_ns();
        command.send(Command {
            vehicle: id as u32,
            degraded: u32::from(out.degraded),
            step: sample.step,
            u: out.u,
            sample_sent_ns: sample.sent_ns,
            sent_ns: sent,
        })?;
        wake_plant.notify()?;
        if shell.scn.timing.is_beacon(sample.step) {
            if sample.step == FORGED_AT {
                let mut future = wire::to_packet(&out.packet, sent);
                future.step = 1 << 62;
                v2v_out.send(future)?;
                forged += 1;
            }
            v2v_out.send(wire::to_packet(&out.packet, sent))?;
            wake_gate.notify()?;
        }
        steps += 1;
    }
    shell.finish(&args, report, steps)?;
    Ok(forged)
}

#[test]
fn a_packet_from_the_future_is_refused_and_later_genuine_ones_are_used() {
    let g = RunGuard::new("future");
    let scn = short_scenario(&g.out, "case1", 3.0);
    let out = g.out.join("run");
    let (launcher, run_dir) = launch_external_lockstep(&g, &scn, &out, 2);
    let forged = seat(&run_dir, &g.run_id);
    let launched = launcher
        .wait_with_output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(forged.map_err(|e| e.to_string()), Ok(1), "the seat ran");
    ok(&launched);
    let summary = json(&out.join("summary.json"));
    let gate = summary["emulator"]["processes"]
        .as_array()
        .and_then(|ps| ps.iter().find(|p| p["process"] == "gate"))
        .cloned()
        .unwrap_or_default();
    assert_eq!(gate["counters"]["future_packets"], 1, "{gate}");
    assert_eq!(summary["emulator"]["complete"], true);
    // Vehicle 2's later packets were all forwarded: vehicle 3 (its predecessor link) sees
    // exactly what the simulator's vehicle 3 sees.
    let sim = g.out.join("sim");
    ok(&platoon(&[
        "sim",
        &scn.to_string_lossy(),
        "--out",
        &sim.to_string_lossy(),
    ]));
    assert_same_lines(&out.join("trajectory.csv"), &sim.join("trajectory.csv"));
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}
