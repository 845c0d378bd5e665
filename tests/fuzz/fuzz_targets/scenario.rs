//! Fuzz target: the scenario parser must reject any text with an error, never panic; a small
//! scenario it accepts must also simulate without panicking (diverging is a valid outcome).
#![no_main]

use libfuzzer_sys::fuzz_target;

/// Largest accepted scenario that is also simulated, so each input stays fast.
const MAX_SIM_FOLLOWERS: usize = 3;
const MAX_SIM_STEPS: u64 = 200;
const MAX_SIM_SUBSTEPS: usize = 100;

fuzz_target!(|data: &[u8]| {
    // Scenario files are read as UTF-8; other bytes never reach the parser.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(scn) = platoon_emu::config::parse_scenario(text, "fuzz") else {
        return;
    };
    if scn.followers() <= MAX_SIM_FOLLOWERS
        && scn.timing.steps <= MAX_SIM_STEPS
        && scn.timing.substeps <= MAX_SIM_SUBSTEPS
    {
        let _ = platoon_emu::sim::simulate(&scn);
    }
});
