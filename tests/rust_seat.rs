//! The seat API for controllers in Rust: `examples/predecessor_follower.rs` (a law of its
//! own, through `core::Controller`) runs offline and as seat 2 of a lockstep run, and both
//! give the same trajectory. Its law differs from the built-in one, so the test also fails
//! if either side silently falls back on the built-in controller.

mod common;

use common::{
    assert_same_lines, launch_external_lockstep, ok, platoon, seat_args, short_scenario, RunGuard,
};
use platoon_emu::core::{Controller, Follower, FollowerOutput, SensorReading, V2vMessage};
use platoon_emu::emulator::shell::ProcessShell;
use platoon_emu::emulator::{vehicle, Role};
use std::path::PathBuf;
use std::process::Command;

/// The example's binary, built by `cargo test` beside the test binaries.
fn example() -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_else(|e| panic!("{e}"));
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .unwrap_or_else(|| panic!("no target folder above {}", exe.display()));
    dir.join("examples").join("predecessor_follower")
}

#[test]
fn the_rust_example_controller_agrees_offline_and_as_a_seat() {
    let g = RunGuard::new("rustseat");
    let scn = short_scenario(&g.out, "case1", 8.0);
    let own_sim = g.out.join("own-sim");
    ok(&Command::new(example())
        .args(["sim", &scn.to_string_lossy(), "--id", "2"])
        .args(["--out", &own_sim.to_string_lossy()])
        .output()
        .unwrap_or_else(|e| panic!("{} (cargo test builds it): {e}", example().display())));

    let out = g.out.join("run");
    let (launcher, run_dir) = launch_external_lockstep(&g, &scn, &out, 2);
    let seat = Command::new(example())
        .args(["seat", "--id", "2", "--lockstep"])
        .args([
            "--run-dir",
            &run_dir.to_string_lossy(),
            "--run-id",
            &g.run_id,
        ])
        .output()
        .unwrap_or_else(|e| panic!("{} (cargo test builds it): {e}", example().display()));
    let launched = launcher
        .wait_with_output()
        .unwrap_or_else(|e| panic!("{e}"));
    ok(&seat);
    ok(&launched);
    assert_same_lines(&out.join("trajectory.csv"), &own_sim.join("trajectory.csv"));

    // The law is really its own: the built-in controller gives another trajectory.
    let builtin = g.out.join("builtin");
    ok(&platoon(&[
        "sim",
        &scn.to_string_lossy(),
        "--out",
        &builtin.to_string_lossy(),
    ]));
    let read = |p: PathBuf| std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{e}"));
    assert_ne!(
        read(builtin.join("trajectory.csv")),
        read(own_sim.join("trajectory.csv"))
    );
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

/// The built-in law, except that it answers step `at` with a NaN command.
struct NanAt {
    law: Follower,
    at: u64,
}

impl Controller for NanAt {
    fn receive(&mut self, msg: V2vMessage) -> bool {
        self.law.receive(msg)
    }

    fn step(&mut self, k: u64, reading: &SensorReading) -> FollowerOutput {
        let mut out = self.law.step(k, reading);
        if k == self.at {
            out.u = f64::NAN;
        }
        out
    }
}

/// A seat that answers a step with a NaN command: the plant does not apply it, and the run
/// ends as the simulator's would (the closed loop diverged), naming the vehicle and step.
#[test]
fn a_nan_command_is_rejected_and_ends_the_run_naming_vehicle_and_step() {
    let g = RunGuard::new("nanseat");
    let scn = short_scenario(&g.out, "case1", 4.0);
    let out = g.out.join("run");
    let (launcher, run_dir) = launch_external_lockstep(&g, &scn, &out, 2);
    let args = seat_args(run_dir, &g.run_id, Some(launcher.id()));
    let seat = std::thread::spawn(move || {
        vehicle::run_seat(&args, 2, |scn| NanAt {
            law: Follower::new(scn, 2),
            at: 150,
        })
        .map_err(|e| e.to_string())
    });
    let launched = launcher
        .wait_with_output()
        .unwrap_or_else(|e| panic!("{e}"));
    let seat = seat.join().unwrap_or_else(|_| panic!("the seat panicked"));
    let stderr = String::from_utf8_lossy(&launched.stderr);
    assert_eq!(launched.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("vehicle 2 is not finite at step 151"),
        "{stderr}"
    );
    assert_eq!(seat, Ok(()), "the seat is told to stop");
    assert!(!out.exists(), "a diverged run is not committed");
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

/// An outside seat that attaches (its node and ports open) and leaves before `Ready`: the
/// launcher ends the start with exit 3 and one line naming it, long before `--seat-wait`.
#[test]
fn a_seat_that_leaves_before_ready_ends_the_start_with_exit_3() {
    let g = RunGuard::new("leftseat");
    let scn = short_scenario(&g.out, "case1", 4.0);
    let out = g.out.join("run");
    let (mut launcher, run_dir) = launch_external_lockstep(&g, &scn, &out, 2);
    let args = seat_args(run_dir, &g.run_id, Some(launcher.id()));
    let attached = std::thread::spawn(move || {
        let shell = ProcessShell::open(&args, Role::Vehicle(2)).map_err(|e| e.to_string())?;
        // Long enough for the launcher to see it attached, then gone without a word.
        std::thread::sleep(std::time::Duration::from_millis(1500));
        drop(shell);
        Ok::<(), String>(())
    });
    assert_eq!(attached.join().ok(), Some(Ok(())), "the seat attached");
    let left = std::time::Instant::now();
    let until = left + std::time::Duration::from_secs(20);
    while launcher.try_wait().ok().flatten().is_none() && std::time::Instant::now() < until {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    if launcher.try_wait().ok().flatten().is_none() {
        let _ = launcher.kill();
    }
    let launched = launcher
        .wait_with_output()
        .unwrap_or_else(|e| panic!("{e}"));
    let stderr = String::from_utf8_lossy(&launched.stderr);
    assert_eq!(launched.status.code(), Some(3), "{stderr}");
    assert!(
        stderr.contains("vehicle-2 (external) left before it was ready"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "{stderr}"
    );
    eprintln!(
        "start ended {:.1} s after the seat left",
        left.elapsed().as_secs_f64()
    );
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}
