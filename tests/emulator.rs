//! The multi-process emulator as a user runs it: separate processes, lockstep equal to the
//! offline simulator, real time, isolation of concurrent runs, an external controller, and
//! nothing left in shared memory afterwards.

mod common;

use common::{
    assert_same_lines, json, launch_external_lockstep, ok, platoon, repo, short_scenario, RunGuard,
};
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn lockstep_equals_offline_simulator_and_runs_separate_processes() {
    let g = RunGuard::new("lockstep");
    for strategy in ["observer", "zero"] {
        let emu = g.out.join(format!("emu-{strategy}"));
        let sim = g.out.join(format!("sim-{strategy}"));
        let scn = repo("config/thesis_case2.toml");
        let scn = scn.to_string_lossy();
        let run_id = format!("{}{strategy}", g.run_id);
        let _guard = platoon_emu::ipc::CleanupGuard::new(
            platoon_emu::ipc::RunPrefix::new(&run_id).unwrap_or_else(|e| panic!("{e}")),
        );
        ok(&platoon(&[
            "run",
            &scn,
            "--lockstep",
            "--strategy",
            strategy,
            "--run-id",
            &run_id,
            "--out",
            &emu.to_string_lossy(),
        ]));
        ok(&platoon(&[
            "sim",
            &scn,
            "--strategy",
            strategy,
            "--out",
            &sim.to_string_lossy(),
        ]));
        // The same files as `sim`: the rows byte for byte (leader and `attacked` included),
        // the effective scenario (the one the processes read) and the attack's windows.
        for f in ["trajectory.csv", "scenario.toml", "attacks.csv"] {
            assert_same_lines(&emu.join(f), &sim.join(f));
            let same = std::fs::read(emu.join(f)).ok() == std::fs::read(sim.join(f)).ok();
            assert!(same, "{f} ({strategy}): not the same bytes");
        }
        assert_same_lines(
            &emu.join("scenario.toml"),
            &emu.join("processes/scenario.toml"),
        );
        let summary = json(&emu.join("summary.json"));
        assert_eq!(summary["engine"], "emulator-lockstep");
        assert_eq!(summary["scenario_file"], scn.as_ref());
        assert_eq!(
            summary["scenario_sha256"],
            json(&sim.join("summary.json"))["scenario_sha256"]
        );
        assert!(summary["command"].as_array().is_some_and(|c| c.len() > 3));
        assert!(summary["tool"]["version"].is_string() && summary["created"].is_string());
        assert_eq!(summary["deadline_misses"], 0);
        // plant, gate and 6 vehicles, each its own process.
        let pids: Vec<u64> = summary["emulator"]["processes"]
            .as_array()
            .map(|a| a.iter().filter_map(|p| p["pid"].as_u64()).collect())
            .unwrap_or_default();
        let mut unique = pids.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), 8, "{pids:?}");
        assert!(!pids.contains(&(std::process::id() as u64)));
        // The counting allocator in each process: our steady-state loops allocate nothing,
        // and nothing, iceoryx2's calls included, reaches the system allocator (iceoryx2's
        // one block per loan is a recycled one).
        for p in summary["emulator"]["processes"]
            .as_array()
            .into_iter()
            .flatten()
        {
            let c = &p["counters"];
            assert_eq!(c["steady_state_allocations"], 0, "{}", p["process"]);
            assert_eq!(c["steady_state_system_allocations"], 0, "{}", p["process"]);
            assert!(c["steady_state_iceoryx2_allocations"].is_u64(), "{p}");
        }
        for path in ["control_loop", "v2v", "gate_forwarding", "vehicle_wakeup"] {
            assert!(
                summary["latency"][path]["samples"].as_u64().unwrap_or(0) > 0,
                "{path}"
            );
        }
        for f in ["spacing.svg", "velocity.svg", "latency.csv", "latency.svg"] {
            assert!(emu.join(f).exists(), "{f}");
        }
    }
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn real_time_run_tracks_the_simulator_and_reports_latency() {
    let g = RunGuard::new("realtime");
    let scn = short_scenario(&g.out, "case2", 3.0);
    let out = g.out.join("rt");
    ok(&platoon(&[
        "run",
        &scn.to_string_lossy(),
        "--run-id",
        &g.run_id,
        "--out",
        &out.to_string_lossy(),
    ]));
    let s = json(&out.join("summary.json"));
    assert_eq!(s["engine"], "emulator-realtime");
    assert_eq!(s["steps"], 301);
    let lat = &s["latency"];
    for path in ["control_loop", "plant_tick_lateness", "vehicle_wakeup"] {
        let p = &lat[path];
        assert!(p["samples"].as_u64().unwrap_or(0) > 100, "{path}: {p}");
        assert!(p["p50"].as_f64().unwrap_or(0.0) <= p["p99"].as_f64().unwrap_or(0.0));
    }
    let wall = s["emulator"]["wall_time_s"].as_f64().unwrap_or(0.0);
    // Paced by the wall clock, not as fast as possible.
    assert!(wall >= 2.9, "wall {wall}");
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn concurrent_runs_with_different_prefixes_do_not_see_each_other() {
    let a = RunGuard::new("concA");
    let b = RunGuard::new("concB");
    let scn = repo("config/thesis_case1.toml");
    let spawn = |g: &RunGuard| {
        Command::new(env!("CARGO_BIN_EXE_platoon"))
            .args([
                "run",
                &scn.to_string_lossy(),
                "--lockstep",
                "--run-id",
                &g.run_id,
                "--out",
                &g.out.to_string_lossy(),
            ])
            .output()
    };
    let (ra, rb) = std::thread::scope(|s| {
        let ha = s.spawn(|| spawn(&a));
        let hb = s.spawn(|| spawn(&b));
        (ha.join(), hb.join())
    });
    let ra = ra
        .unwrap_or_else(|_| panic!("thread"))
        .unwrap_or_else(|e| panic!("{e}"));
    let rb = rb
        .unwrap_or_else(|_| panic!("thread"))
        .unwrap_or_else(|e| panic!("{e}"));
    ok(&ra);
    ok(&rb);
    assert_same_lines(&a.out.join("trajectory.csv"), &b.out.join("trajectory.csv"));
    assert!(a.leftovers().is_empty() && b.leftovers().is_empty());
}

#[test]
fn external_controller_takes_a_seat() {
    let g = RunGuard::new("external");
    let scn = short_scenario(&g.out, "case2", 5.0);
    let out = g.out.join("ext");
    // The launcher writes the run's scenario (in its staging folder) before it waits for the
    // outside seat.
    let (launcher, run_dir) = launch_external_lockstep(&g, &scn, &out, 2);
    let vehicle_bin = std::path::Path::new(env!("CARGO_BIN_EXE_platoon")).with_file_name("vehicle");
    let vehicle = Command::new(vehicle_bin)
        .args([
            "--run-dir",
            &run_dir.to_string_lossy(),
            "--run-id",
            &g.run_id,
            "--lockstep",
            "--id",
            "2",
        ])
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let launched = launcher
        .wait_with_output()
        .unwrap_or_else(|e| panic!("{e}"));
    ok(&vehicle);
    ok(&launched);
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

/// An outside seat that never comes: the start ends after `--seat-wait` with exit 3 and one
/// line naming the seat, and nothing of the run is left in shared memory.
#[test]
fn a_seat_that_never_comes_ends_the_start_with_exit_3() {
    let g = RunGuard::new("noseat");
    let scn = short_scenario(&g.out, "no_attack", 3.0);
    let out = g.out.join("run");
    let started = Instant::now();
    let o = platoon(&[
        "run",
        &scn.to_string_lossy(),
        "--external",
        "2",
        "--seat-wait",
        "2",
        "--run-id",
        &g.run_id,
        "--out",
        &out.to_string_lossy(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{stderr}");
    assert!(
        started.elapsed() < Duration::from_secs(20),
        "{:?}",
        started.elapsed()
    );
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains("could not start the run") && errors[0].contains("vehicle-2 (external)"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("panicked") && !stderr.contains("stack backtrace"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing committed");
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}
