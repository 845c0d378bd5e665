//! Deadline misses explained (docs/benchmarks.md): a paused plant is a `stall`, a paused
//! vehicle is `vehicle_late`, a paused gate makes packets `gate_late`; a normal 100 Hz run
//! has none, and the start-up of a 1 kHz run misses no more than the rest of it.

mod common;

use common::{json, partials, short_scenario, RunGuard};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// These tests measure timing: one at a time, so that no test's processes load another's run
/// (or start up together with it).
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn launch(g: &RunGuard, scenario: &Path, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args(["run", &scenario.to_string_lossy(), "--run-id", &g.run_id])
        .args(["--out", &g.out.join("run").to_string_lossy()])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"))
}

/// Waits until the running launcher's plant has streamed `steps` steps; returns the pid of
/// `process` (from the run's `pids.json`).
fn pid_at_step(g: &RunGuard, steps: usize, process: &str) -> i32 {
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let dir = partials(&g.out.join("run"))
            .pop()
            .unwrap_or_default()
            .join("processes");
        let lines = std::fs::read_to_string(dir.join("plant_trajectory.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if lines >= steps && dir.join("pids.json").exists() {
            let pid = json(&dir.join("pids.json"))[process].as_i64();
            return pid.unwrap_or_else(|| panic!("no pid of {process}")) as i32;
        }
        assert!(Instant::now() < until, "run did not reach step {steps}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// SIGSTOP, `pause`, SIGCONT: a machine stall as the process sees it.
fn pause(pid: i32, pause: Duration) {
    // SAFETY: plain kill(2) on a process this test started (through the launcher).
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(pause);
    // SAFETY: as above.
    unsafe { libc::kill(pid, libc::SIGCONT) };
}

fn finish(child: Child) -> (Option<i32>, String) {
    let out = child
        .wait_with_output()
        .unwrap_or_else(|e| panic!("waiting for platoon: {e}"));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn count(v: &serde_json::Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// Sum of a per-second field of the plant's timeline over seconds `[from, to)`.
fn timeline_sum(plant: &serde_json::Value, field: &str, from: u64, to: u64) -> u64 {
    plant["timeline"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|s| (from..to).contains(&s["second"].as_u64().unwrap_or(u64::MAX)))
        .map(|s| s[field].as_u64().unwrap_or(0))
        .sum()
}

#[test]
fn paused_plant_vehicle_and_gate_are_told_apart() {
    let _one = one_at_a_time();
    let g = RunGuard::new("misscause");
    let scn = short_scenario(&g.out, "no_attack", 8.0);
    let child = launch(&g, &scn, &[]);
    // 100 Hz: the plant at t = 1.5 s, vehicle-3 at 3.5 s, the gate at 5.5 s, 300 ms each.
    for (process, step) in [("plant", 150), ("vehicle-3", 350), ("gate", 550)] {
        let pid = pid_at_step(&g, step, process);
        pause(pid, Duration::from_millis(300));
    }
    let (code, stderr) = finish(child);
    assert_eq!(code, Some(0), "{stderr}");
    let s = json(&g.out.join("run/summary.json"));
    let m = &s["emulator"]["misses"];
    let total = count(&s["deadline_misses"]);
    assert_eq!(
        count(&m["stall"]) + count(&m["vehicle_late"]) + count(&m["other"]),
        total,
        "{m}"
    );
    // The plant woke 300 ms late: every follower missed that step, as a stall.
    assert!(count(&m["stall"]) >= 6, "{m}");
    let longest = m["longest_stall_ms"].as_f64().unwrap_or(0.0);
    assert!((250.0..2000.0).contains(&longest), "{m}");
    let at = count(&m["longest_stall_step"]);
    assert!((150..350).contains(&at), "{m}");
    // Vehicle-3 alone answered late for about 30 steps, the plant on time.
    assert!(count(&m["vehicle_late"]) >= 20, "{m}");
    let plant = json(&g.out.join("run/processes/plant.json"));
    assert!(
        timeline_sum(&plant, "misses_vehicle_late", 3, 5) >= 20,
        "{m}"
    );
    assert!(timeline_sum(&plant, "misses_stall", 1, 3) >= 6, "{m}");
    // The paused gate held the packets of about 30 steps; no command waits for it (were
    // they to, 30 steps of 6 followers would miss).
    assert!(count(&m["gate_late"]) >= 20, "{m}");
    assert!(timeline_sum(&plant, "deadline_misses", 5, 8) < 20, "{m}");
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn a_normal_100hz_run_misses_nothing() {
    let _one = one_at_a_time();
    let g = RunGuard::new("miss100");
    let scn = short_scenario(&g.out, "case2", 3.0);
    let (code, stderr) = finish(launch(&g, &scn, &[]));
    assert_eq!(code, Some(0), "{stderr}");
    let s = json(&g.out.join("run/summary.json"));
    assert_eq!(s["deadline_misses"], 0);
    let m = &s["emulator"]["misses"];
    for cause in [
        "stall",
        "vehicle_late",
        "gate_late",
        "other",
        "first_100_steps",
    ] {
        assert_eq!(m[cause], 0, "{cause}: {m}");
    }
    assert_eq!(m["first_miss_step"], serde_json::Value::Null, "{m}");
    assert_eq!(m["longest_stall_step"], serde_json::Value::Null, "{m}");
    // Without stalls nearly every answer is the emulator's own: control_loop_unstalled holds
    // them (an answer the machine held by more than a quarter period may still be in time).
    let samples = |path: &str| s["latency"][path]["samples"].as_f64().unwrap_or(-1.0);
    let (all, unstalled) = (samples("control_loop"), samples("control_loop_unstalled"));
    assert!(
        all > 0.0 && unstalled >= 0.9 * all && unstalled <= all,
        "control_loop {all} samples, control_loop_unstalled {unstalled}"
    );
}

/// How many times the rest's miss rate the first 100 steps may show before they count as
/// a start-up cost: a loaded 2-core machine misses in bursts, so one unlucky burst in the
/// first 100 steps must not fail the test, while a cold start (followers missing step 0 and
/// the few after, in every run) must whenever the rest of the run is clean.
const START_UP_FACTOR: f64 = 3.0;

/// The steps a cold start misses: none of them may miss.
const COLD_STEPS: u64 = 5;

/// One 3 s run at 1 kHz: `Err` with the figures when its first 100 steps missed more (not
/// counting stalls, which are the machine's) than `START_UP_FACTOR` times the rest's rate.
fn start_up_run(attempt: u32) -> Result<(), String> {
    let g = RunGuard::new(&format!("missstart{attempt}"));
    let scn = short_scenario(&g.out, "case2", 3.0);
    let (code, stderr) = finish(launch(&g, &scn, &["--control-rate", "1000"]));
    assert_eq!(code, Some(0), "{stderr}");
    let s = json(&g.out.join("run/summary.json"));
    let locked = s["emulator"]["processes"]
        .as_array()
        .into_iter()
        .flatten()
        .all(|p| p["counters"]["memory_locked"].is_u64());
    assert!(locked, "every process says whether it locked its pages");
    let m = &s["emulator"]["misses"];
    let steps = count(&s["steps"]);
    assert_eq!(steps, 3001);
    // A cold start misses step 0 or 1 (every run without the warm-up did, 4 of 4 on the
    // loaded machine; with it none of 4 missed before step 25).
    if let Some(k) = m["first_miss_step"].as_u64().filter(|&k| k < COLD_STEPS) {
        return Err(format!("a miss at step {k}, at the very start; {m}"));
    }
    let first = count(&m["first_100_steps"]) - count(&m["first_100_steps_stall"]);
    let all = count(&s["deadline_misses"]) - count(&m["stall"]);
    let rest = all - first;
    let allowed = (START_UP_FACTOR * rest as f64 * 100.0 / (steps - 100) as f64).max(1.0);
    if first as f64 <= allowed {
        return Ok(());
    }
    Err(format!(
        "{first} misses (stalls aside) in the first 100 steps, {rest} in the other {}: \
         allowed {allowed:.1}; {m}",
        steps - 100
    ))
}

#[test]
fn the_first_100_steps_at_1khz_miss_no_more_than_the_rest() {
    let _one = one_at_a_time();
    // Timing on a shared machine: a second run may clear a first one that a load burst
    // spoiled; a cold start spoils both.
    if let Err(first) = start_up_run(1) {
        eprintln!("first attempt: {first}; trying again");
        if let Err(second) = start_up_run(2) {
            panic!("{second} (first attempt: {first})");
        }
    }
}
