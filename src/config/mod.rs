//! Scenario files (TOML, docs/formats.md): the one schema, its defaults and its validation.
//! Every error names the file, the key and what is wrong.
//!
//! `schema` is the file as written; `sections`, `topology`, `attack` and `emulator` check it
//! section by section (with the primitives of `checks`); `overrides` changes it before
//! validation.

mod attack;
mod checks;
mod effective;
mod emulator;
mod keys;
pub mod overrides;
mod schema;
mod sections;
mod topology;

pub use effective::{effective_text, with_defaults};
pub use emulator::{emulator_settings, EmulatorSettings};
pub use keys::known_keys;
pub use overrides::{effective_scenario, parse_assignment, Overrides, RunOverrides};
pub use schema::{
    AttackSection, BreakpointEntry, CertificateSection, ControllerSection, EmulatorSection,
    GainsSection, LeaderSection, NoiseSection, ObserverGainEntry, PlatoonSection, RuleSection,
    ScenarioFile, ScenarioSection, TargetsEntry, VehicleLoss, VehicleSection,
};

use crate::core::scenario::{Scenario, Strategy};
use checks::Checker;
use std::path::Path;
use thiserror::Error;

/// Largest platoon accepted: beyond it runs get slow and iceoryx2 port limits are exceeded.
pub const MAX_FOLLOWERS: usize = 1000;

/// Most trajectory rows ((steps + 1) x followers) a run may record: the simulator keeps them
/// all in memory (72 bytes each, about 1.5 GB here), so longer runs are rejected, not crashed.
pub const MAX_RECORDED_ROWS: u64 = 20_000_000;

/// Most plant steps (plant steps per control period x control steps x followers) a run may
/// take: with the recorded-rows limit this bounds a run's time as that limit bounds its memory.
pub const MAX_PLANT_STEPS: u64 = 2_000_000_000;

/// Shortest and longest engine lag tau (s): outside them the plant's matrix exponential is
/// ill-conditioned (and for tiny taus does not finish).
pub const TAU_RANGE: (f64, f64) = (1e-3, 1e3);

/// Default of `[certificate] clock`: the search adds clock-dependent certificates.
pub const CERTIFICATE_CLOCK_DEFAULT: bool = true;

/// Longest `[emulator] peer_timeout` (s): one hour; longer ones overflow the nanosecond clock.
pub const MAX_PEER_TIMEOUT: f64 = 3600.0;

/// Fastest plant rate `platoon run` accepts (Hz): beyond it the clock cannot serve the ticks.
pub const MAX_PLANT_RATE: f64 = 100_000.0;

/// Fastest control rate `platoon run` accepts (Hz).
pub const MAX_CONTROL_RATE: f64 = 10_000.0;

/// A scenario file that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// File path.
        file: String,
        /// OS error.
        source: std::io::Error,
    },
    /// TOML syntax, unknown key or wrong type (toml's message names line, column and key).
    #[error("{file}: {message}")]
    Parse {
        /// File path.
        file: String,
        /// Parser message.
        message: String,
    },
    /// A value that parses but makes no sense.
    #[error("{file}: key `{key}`: {reason}")]
    Invalid {
        /// File path.
        file: String,
        /// Dotted key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// The schema cannot be written back as TOML.
    #[error("{file}: cannot write as TOML: {message}")]
    Encode {
        /// File path.
        file: String,
        /// Serialiser message.
        message: String,
    },
}

/// Reads and validates a scenario file.
pub fn load_scenario(path: &Path) -> Result<Scenario, ConfigError> {
    let file = path.display().to_string();
    validate(&load_scenario_file(path)?, &file)
}

/// Reads a scenario file without validating it (for overrides before validation).
pub fn load_scenario_file(path: &Path) -> Result<ScenarioFile, ConfigError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        file: file.clone(),
        source,
    })?;
    parse_scenario_file(&text, &file)
}

/// Parses scenario text into the file schema; `file` is used in messages.
pub fn parse_scenario_file(text: &str, file: &str) -> Result<ScenarioFile, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Parse {
        file: file.into(),
        message: e.to_string().trim_end().to_string(),
    })
}

/// Parses and validates scenario text; `file` is used in messages.
pub fn parse_scenario(text: &str, file: &str) -> Result<Scenario, ConfigError> {
    validate(&parse_scenario_file(text, file)?, file)
}

/// Checks every key of a parsed file and builds the core's scenario (the checks run in file
/// order, so the first error reported is the first wrong key).
pub fn validate(raw: &ScenarioFile, file: &str) -> Result<Scenario, ConfigError> {
    emulator_settings(raw, file)?;
    let ck = Checker { file };
    let timing = sections::timing(&ck, &raw.scenario)?;
    let p = &raw.platoon;
    let n = sections::followers(&ck, p, &timing)?;
    let gap = ck.non_negative("platoon.gap", p.gap)?;
    let vehicles = sections::vehicles(&ck, &raw.vehicle, n)?;
    let (initial_positions, initial_speeds) = sections::initial_state(&ck, p, n, gap)?;
    let topology = topology::build_topology(&ck, p, n)?;
    let leader = sections::leader(&ck, &raw.leader, initial_speeds[0])?;
    let (k, g) = sections::gains(&ck, &raw.gains, vehicles.c_rows)?;
    let radar = sections::radar(&ck, &raw.controller)?;
    let noise = sections::noise(&ck, &raw.noise)?;
    let attack = attack::build_attack(&ck, &raw.attack, &topology, &timing)?;
    let rules = attack::build_rules(&ck, &raw.attack, &topology, &timing)?;
    let cs = &raw.controller;
    Ok(Scenario {
        name: raw.scenario.name.clone(),
        timing,
        taus: vehicles.taus,
        c: vehicles.c,
        c_rows: vehicles.c_rows,
        u_min: vehicles.u_min,
        u_max: vehicles.u_max,
        vehicle_length: vehicles.length,
        gap,
        topology_kind: p.topology,
        topology,
        initial_positions,
        initial_speeds,
        leader_position: leader.position,
        leader_speed: leader.speed,
        leader_profile: leader.profile,
        k,
        g,
        strategy: cs.strategy.unwrap_or(Strategy::Observer),
        reweight: cs.reweight.unwrap_or(true),
        radar_range: radar.range,
        radar_poles: radar.poles,
        initial_estimation_error: radar.initial_estimation_error,
        noise,
        attack,
        rules,
        on_collision: raw.scenario.on_collision,
    })
}
