//! Fuzz target: the scenario parser must reject any text with an error, never panic; an
//! accepted scenario whose planned work is small is also simulated, which must finish without
//! panicking (diverging is a valid outcome) and well within a time limit: the bounds of
//! src/config are what make every accepted run finish.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::time::{Duration, Instant};

/// Most followers x control steps x plant steps per control step that are simulated, so each
/// input stays fast (about 10 ms without instrumentation).
const MAX_SIM_PLANT_WORK: u64 = 1_000_000;
/// Most followers^2 x control steps (the per-step cost of the links and observers).
const MAX_SIM_LINK_WORK: u64 = 1_000_000;
/// A simulation of the work above that takes longer than this is a finding: far below
/// libFuzzer's -timeout (run.sh: 10 s), so the message says what ran.
const SIM_TIME_LIMIT: Duration = Duration::from_secs(5);

fuzz_target!(|data: &[u8]| {
    // Scenario files are read as UTF-8; other bytes never reach the parser.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(scn) = platoon_emu::config::parse_scenario(text, "fuzz") else {
        return;
    };
    let n = scn.followers() as u64;
    let steps = scn.timing.steps.saturating_add(1);
    let plant = n
        .saturating_mul(steps)
        .saturating_mul(scn.timing.substeps as u64);
    let links = n.saturating_mul(n).saturating_mul(steps);
    if plant > MAX_SIM_PLANT_WORK || links > MAX_SIM_LINK_WORK {
        return;
    }
    let started = Instant::now();
    let _ = platoon_emu::sim::simulate(&scn);
    let took = started.elapsed();
    assert!(
        took < SIM_TIME_LIMIT,
        "simulating {n} followers x {steps} steps x {} substeps took {took:?}",
        scn.timing.substeps
    );
});
