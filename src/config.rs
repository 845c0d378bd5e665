//! Scenario files (TOML, DESIGN section 7): the one schema, its defaults and its validation.
//! Every error names the file, the key and what is wrong.

use crate::core::attack::{
    DosSchedule, DosTargets, DosWindow, PacketLoss, PeriodicSpec, RandomSpec,
};
use crate::core::model::{LeaderProfile, ProfileBreakpoint, TIME_TOLERANCE};
use crate::core::scenario::{NoiseSpec, Scenario, Strategy, Timing, THESIS_G, THESIS_K};
use crate::core::topology::{Topology, TopologyKind};
use nalgebra::{Matrix3, RowVector3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

/// Largest platoon accepted: beyond it runs get slow and iceoryx2 port limits are exceeded.
pub const MAX_FOLLOWERS: usize = 1000;

/// Most trajectory rows ((steps + 1) x followers) a run may record: the simulator keeps them
/// all in memory (72 bytes each, about 1.5 GB here), so longer runs are rejected, not crashed.
pub const MAX_RECORDED_ROWS: u64 = 20_000_000;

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
}

/// `[scenario]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSection {
    /// Name for reports.
    #[serde(default = "default_name")]
    pub name: String,
    /// Run length (s).
    pub duration: f64,
    /// Plant step (s), default 0.001.
    #[serde(default = "default_plant_dt")]
    pub plant_dt: f64,
    /// Control period (s), default 0.01.
    #[serde(default = "default_control_dt")]
    pub control_dt: f64,
    /// Beacon period (s), default = control_dt.
    #[serde(default)]
    pub v2v_dt: Option<f64>,
    /// Freshness limit in beacon periods, default 1.
    #[serde(default = "default_stale_after")]
    pub stale_after: i64,
}

/// `[vehicle]`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSection {
    /// Engine lag of every follower.
    #[serde(default)]
    pub tau: Option<f64>,
    /// Engine lag per follower.
    #[serde(default)]
    pub taus: Option<Vec<f64>>,
    /// Measurement matrix rows, default `[[1, 1, 0]]`.
    #[serde(default, rename = "C")]
    pub c: Option<Vec<Vec<f64>>>,
    /// Lower input bound (m/s^2).
    #[serde(default)]
    pub u_min: Option<f64>,
    /// Upper input bound (m/s^2).
    #[serde(default)]
    pub u_max: Option<f64>,
    /// Vehicle length (m), default 0.
    #[serde(default)]
    pub length: Option<f64>,
}

/// `[platoon]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlatoonSection {
    /// Number of followers N.
    pub followers: i64,
    /// Desired gap d (m).
    pub gap: f64,
    /// Initial positions, default `-i * gap`.
    #[serde(default)]
    pub initial_positions: Option<Vec<f64>>,
    /// Initial speed of every follower.
    #[serde(default)]
    pub initial_speed: Option<f64>,
    /// Initial speed per follower.
    #[serde(default)]
    pub initial_speeds: Option<Vec<f64>>,
    /// Preset or `custom`, default `plf`.
    #[serde(default = "default_topology")]
    pub topology: TopologyKind,
    /// Custom adjacency `a_ij` (N x N).
    #[serde(default)]
    pub adjacency: Option<Vec<Vec<f64>>>,
    /// Custom pinning `a_i0` (N).
    #[serde(default)]
    pub pinning: Option<Vec<f64>>,
}

/// One `{t, accel}` breakpoint.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BreakpointEntry {
    /// Time (s).
    pub t: f64,
    /// Acceleration from t on (m/s^2).
    pub accel: f64,
}

/// `[leader]`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaderSection {
    /// Initial position, default 0.
    #[serde(default)]
    pub initial_position: Option<f64>,
    /// Initial speed, default the followers' first speed.
    #[serde(default)]
    pub initial_speed: Option<f64>,
    /// Acceleration before the first breakpoint, default 0.
    #[serde(default)]
    pub initial_accel: Option<f64>,
    /// Piecewise-constant acceleration profile.
    #[serde(default)]
    pub profile: Vec<BreakpointEntry>,
}

/// `G` as a flat 3-vector (one output) or 3 rows of m entries.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ObserverGainEntry {
    /// One measured output.
    Column(Vec<f64>),
    /// `3 x m`.
    Matrix(Vec<Vec<f64>>),
}

/// `[gains]`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainsSection {
    /// State-feedback gain, default the thesis's.
    #[serde(default, rename = "K")]
    pub k: Option<Vec<f64>>,
    /// Observer gain, default the thesis's with its sign fixed.
    #[serde(default, rename = "G")]
    pub g: Option<ObserverGainEntry>,
}

/// `[controller]`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSection {
    /// DoS strategy, default `observer`.
    #[serde(default)]
    pub strategy: Option<Strategy>,
    /// Move dropped weights to the predecessor link, default true.
    #[serde(default)]
    pub reweight: Option<bool>,
    /// Radar range (m), default unlimited.
    #[serde(default)]
    pub radar_range: Option<f64>,
    /// Predecessor observer poles (rad/s), default `[4, 5, 6]`.
    #[serde(default)]
    pub radar_poles: Option<Vec<f64>>,
    /// Initial own-state estimation error `[p, v, a]`, default 0.
    #[serde(default)]
    pub initial_estimation_error: Option<Vec<f64>>,
}

/// `[noise]`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseSection {
    /// Seed, default 0.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Own-measurement noise std, default 0.
    #[serde(default)]
    pub sensor_std: Option<f64>,
    /// Radar noise std, default 0.
    #[serde(default)]
    pub radar_std: Option<f64>,
}

/// `targets = "all" | "leader" | [[from, to], ...]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(untagged)]
pub enum TargetsEntry {
    /// `all` or `leader`.
    Name(String),
    /// Explicit links.
    Links(Vec<Vec<i64>>),
}

/// `[attack]`: explicit windows, or a generator (`periodic`, `random`) that produces them,
/// plus optional Bernoulli packet loss on top of either.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttackSection {
    /// Half-open windows `[start, end)`.
    #[serde(default)]
    pub windows: Vec<Vec<f64>>,
    /// Targets, default `all`.
    #[serde(default)]
    pub targets: Option<TargetsEntry>,
    /// `periodic` or `random`; none = the explicit windows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<String>,
    /// Periodic: time between onsets (s); or give `frequency`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub period: Option<f64>,
    /// Onsets per second: periodic 1/period, random the target F = 1/tau_D.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frequency: Option<f64>,
    /// Periodic: attacked share of each period, in (0, 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duty: Option<f64>,
    /// Attacked-time fraction: periodic the duty, random the target f = 1/tau_a.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fraction: Option<f64>,
    /// Periodic: length of each window (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration: Option<f64>,
    /// Periodic: first onset after `start` (s), default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phase: Option<f64>,
    /// Generators: no attack before this time (s), default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<f64>,
    /// Generators: no attack from this time on (s), default the run's duration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop: Option<f64>,
    /// Random: onset offset eta of Assumption 1 (>= 1), default 2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eta: Option<f64>,
    /// Random: duration offset T0 of Assumption 2 (s), default twice the mean window f/F.
    #[serde(default, rename = "T0", skip_serializing_if = "Option::is_none")]
    pub t0: Option<f64>,
    /// Random: relative spread of the off and on times in [0, 1], default 0.5.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jitter: Option<f64>,
    /// Seed of the random generator and of the Bernoulli loss, default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Bernoulli loss probability on the targeted links, in [0, 1].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bernoulli: Option<f64>,
}

/// What the plant does with a follower whose controller process is gone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VehicleLoss {
    /// Keep its last input.
    Hold,
    /// Brake at `brake_decel` until it stands still.
    Brake,
    /// Stop the whole run.
    Abort,
}

/// `[emulator]`: settings of `platoon run` only (the offline simulator ignores them).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmulatorSection {
    /// Fail-safe of a lost vehicle, default `brake`.
    #[serde(default)]
    pub on_vehicle_loss: Option<VehicleLoss>,
    /// Deceleration of the `brake` fail-safe (m/s^2), default 3.
    #[serde(default)]
    pub brake_decel: Option<f64>,
    /// Seconds without a sample after which a vehicle process gives up on the plant, default 5.
    #[serde(default)]
    pub peer_timeout: Option<f64>,
}

/// Validated `[emulator]` settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmulatorSettings {
    /// Fail-safe of a lost vehicle.
    pub on_vehicle_loss: VehicleLoss,
    /// Deceleration of the brake fail-safe (m/s^2, > 0).
    pub brake_decel: f64,
    /// Plant-silence timeout of vehicle processes (s).
    pub peer_timeout: f64,
}

/// Checks `[emulator]`.
pub fn emulator_settings(raw: &ScenarioFile, file: &str) -> Result<EmulatorSettings, ConfigError> {
    let ck = Checker { file };
    let e = &raw.emulator;
    Ok(EmulatorSettings {
        on_vehicle_loss: e.on_vehicle_loss.unwrap_or(VehicleLoss::Brake),
        brake_decel: e
            .brake_decel
            .map_or(Ok(3.0), |x| ck.positive("emulator.brake_decel", x))?,
        peer_timeout: e
            .peer_timeout
            .map_or(Ok(5.0), |x| ck.positive("emulator.peer_timeout", x))?,
    })
}

/// A whole scenario file.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// `[scenario]`.
    pub scenario: ScenarioSection,
    /// `[vehicle]`.
    #[serde(default)]
    pub vehicle: VehicleSection,
    /// `[platoon]`.
    pub platoon: PlatoonSection,
    /// `[leader]`.
    #[serde(default)]
    pub leader: LeaderSection,
    /// `[gains]`.
    #[serde(default)]
    pub gains: GainsSection,
    /// `[controller]`.
    #[serde(default)]
    pub controller: ControllerSection,
    /// `[noise]`.
    #[serde(default)]
    pub noise: NoiseSection,
    /// `[attack]`.
    #[serde(default)]
    pub attack: AttackSection,
    /// `[emulator]`.
    #[serde(default)]
    pub emulator: EmulatorSection,
}

fn default_name() -> String {
    "scenario".into()
}
fn default_plant_dt() -> f64 {
    0.001
}
fn default_control_dt() -> f64 {
    0.01
}
fn default_stale_after() -> i64 {
    1
}
fn default_topology() -> TopologyKind {
    TopologyKind::Plf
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

struct Checker<'a> {
    file: &'a str,
}

impl Checker<'_> {
    fn err(&self, key: &str, reason: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.into(),
            key: key.into(),
            reason: reason.into(),
        }
    }

    fn finite(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(key, format!("must be a finite number, got {v}")))
        }
    }

    fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if self.finite(key, v)? > 0.0 {
            Ok(v)
        } else {
            Err(self.err(key, format!("must be > 0, got {v}")))
        }
    }

    fn non_negative(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if self.finite(key, v)? >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(key, format!("must be >= 0, got {v}")))
        }
    }

    fn fraction_open(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if self.finite(key, v)? > 0.0 && v < 1.0 {
            Ok(v)
        } else {
            Err(self.err(key, format!("must lie in (0, 1), got {v}")))
        }
    }

    fn vector(&self, key: &str, v: &[f64], len: usize) -> Result<Vec<f64>, ConfigError> {
        if v.len() != len {
            return Err(self.err(key, format!("needs {len} entries, got {}", v.len())));
        }
        for (n, x) in v.iter().enumerate() {
            self.finite(&format!("{key}[{n}]"), *x)?;
        }
        Ok(v.to_vec())
    }

    /// `num / den` as an integer ratio, or an error naming `key`.
    fn ratio(&self, key: &str, num: f64, den: f64, what: &str) -> Result<u64, ConfigError> {
        let r = num / den;
        let n = r.round();
        if n < 1.0 || (r - n).abs() > 1e-6 * n.max(1.0) {
            return Err(self.err(
                key,
                format!("{num} is not a whole multiple of {what} ({den})"),
            ));
        }
        Ok(n as u64)
    }
}

/// Checks every key of a parsed file and builds the core's scenario.
pub fn validate(raw: &ScenarioFile, file: &str) -> Result<Scenario, ConfigError> {
    emulator_settings(raw, file)?;
    let ck = Checker { file };
    let s = &raw.scenario;
    let duration = ck.positive("scenario.duration", s.duration)?;
    let plant_dt = ck.positive("scenario.plant_dt", s.plant_dt)?;
    let control_dt = ck.positive("scenario.control_dt", s.control_dt)?;
    let substeps = ck.ratio("scenario.control_dt", control_dt, plant_dt, "plant_dt")? as usize;
    let v2v_dt = ck.positive("scenario.v2v_dt", s.v2v_dt.unwrap_or(control_dt))?;
    let beacon_steps = ck.ratio("scenario.v2v_dt", v2v_dt, control_dt, "control_dt")?;
    let steps = ck.ratio("scenario.duration", duration, control_dt, "control_dt")?;
    if s.stale_after < 1 {
        return Err(ck.err(
            "scenario.stale_after",
            format!("must be >= 1 beacon period, got {}", s.stale_after),
        ));
    }
    let timing = Timing {
        duration,
        plant_dt,
        control_dt,
        substeps,
        beacon_steps,
        stale_after: s.stale_after as u64,
        steps,
    };

    let p = &raw.platoon;
    if p.followers < 1 || p.followers as usize > MAX_FOLLOWERS {
        return Err(ck.err(
            "platoon.followers",
            format!("must be 1..={MAX_FOLLOWERS}, got {}", p.followers),
        ));
    }
    let n = p.followers as usize;
    let rows = steps.saturating_add(1).saturating_mul(n as u64);
    if rows > MAX_RECORDED_ROWS {
        return Err(ck.err(
            "scenario.duration",
            format!(
                "{duration} s is {steps} control steps; with {n} followers that records {rows} \
                 trajectory rows, more than the limit of {MAX_RECORDED_ROWS}"
            ),
        ));
    }
    let gap = ck.non_negative("platoon.gap", p.gap)?;

    let v = &raw.vehicle;
    let taus = match (v.tau, &v.taus) {
        (Some(_), Some(_)) => {
            return Err(ck.err("vehicle.taus", "give either `tau` or `taus`, not both"))
        }
        (Some(t), None) => vec![ck.positive("vehicle.tau", t)?; n],
        (None, Some(ts)) => {
            let ts = ck.vector("vehicle.taus", ts, n)?;
            for (i, t) in ts.iter().enumerate() {
                ck.positive(&format!("vehicle.taus[{i}]"), *t)?;
            }
            ts
        }
        (None, None) => vec![0.54; n],
    };
    let c_rows_raw = v.c.clone().unwrap_or_else(|| vec![vec![1.0, 1.0, 0.0]]);
    if c_rows_raw.is_empty() || c_rows_raw.len() > 3 {
        return Err(ck.err(
            "vehicle.C",
            format!("needs 1 to 3 rows, got {}", c_rows_raw.len()),
        ));
    }
    let mut c = Matrix3::zeros();
    for (r, row) in c_rows_raw.iter().enumerate() {
        let row = ck.vector(&format!("vehicle.C[{r}]"), row, 3)?;
        for (col, x) in row.iter().enumerate() {
            c[(r, col)] = *x;
        }
    }
    let c_rows = c_rows_raw.len();
    let u_min = v
        .u_min
        .map_or(Ok(f64::NEG_INFINITY), |x| ck.finite("vehicle.u_min", x))?;
    let u_max = v
        .u_max
        .map_or(Ok(f64::INFINITY), |x| ck.finite("vehicle.u_max", x))?;
    if u_min >= u_max {
        return Err(ck.err(
            "vehicle.u_max",
            format!("must exceed u_min ({u_min}), got {u_max}"),
        ));
    }
    let vehicle_length = v
        .length
        .map_or(Ok(0.0), |x| ck.non_negative("vehicle.length", x))?;

    let initial_positions = match &p.initial_positions {
        Some(ps) => ck.vector("platoon.initial_positions", ps, n)?,
        None => (1..=n).map(|i| -(i as f64) * gap).collect(),
    };
    let initial_speeds = match (p.initial_speed, &p.initial_speeds) {
        (Some(_), Some(_)) => {
            return Err(ck.err(
                "platoon.initial_speeds",
                "give either `initial_speed` or `initial_speeds`, not both",
            ))
        }
        (Some(sp), None) => vec![ck.finite("platoon.initial_speed", sp)?; n],
        (None, Some(sps)) => ck.vector("platoon.initial_speeds", sps, n)?,
        (None, None) => vec![0.0; n],
    };
    let topology = build_topology(&ck, p, n)?;

    let l = &raw.leader;
    let leader_position = l
        .initial_position
        .map_or(Ok(0.0), |x| ck.finite("leader.initial_position", x))?;
    let leader_speed = l.initial_speed.map_or(Ok(initial_speeds[0]), |x| {
        ck.finite("leader.initial_speed", x)
    })?;
    let initial_accel = l
        .initial_accel
        .map_or(Ok(0.0), |x| ck.finite("leader.initial_accel", x))?;
    let mut breakpoints = Vec::with_capacity(l.profile.len());
    for (i, bp) in l.profile.iter().enumerate() {
        let key = format!("leader.profile[{i}]");
        let t = ck.non_negative(&format!("{key}.t"), bp.t)?;
        let accel = ck.finite(&format!("{key}.accel"), bp.accel)?;
        if let Some(prev) = breakpoints.last().map(|b: &ProfileBreakpoint| b.t) {
            if t <= prev {
                return Err(ck.err(
                    &format!("{key}.t"),
                    format!("breakpoints must be in increasing time: {t} follows {prev}"),
                ));
            }
        }
        breakpoints.push(ProfileBreakpoint { t, accel });
    }

    let g_raw = &raw.gains;
    let kv = match &g_raw.k {
        Some(k) => ck.vector("gains.K", k, 3)?,
        None => THESIS_K.to_vec(),
    };
    let k = RowVector3::new(kv[0], kv[1], kv[2]);
    let mut g = Matrix3::zeros();
    match &g_raw.g {
        None => {
            if c_rows != 1 {
                return Err(ck.err(
                    "gains.G",
                    format!("must be given when C has {c_rows} rows (the default is for one)"),
                ));
            }
            for (r, x) in THESIS_G.iter().enumerate() {
                g[(r, 0)] = *x;
            }
        }
        Some(ObserverGainEntry::Column(col)) => {
            if c_rows != 1 {
                return Err(ck.err(
                    "gains.G",
                    format!("C has {c_rows} rows: give G as 3 rows of {c_rows} entries"),
                ));
            }
            let col = ck.vector("gains.G", col, 3)?;
            for (r, x) in col.iter().enumerate() {
                g[(r, 0)] = *x;
            }
        }
        Some(ObserverGainEntry::Matrix(rows)) => {
            if rows.len() != 3 {
                return Err(ck.err("gains.G", format!("needs 3 rows, got {}", rows.len())));
            }
            for (r, row) in rows.iter().enumerate() {
                let row = ck.vector(&format!("gains.G[{r}]"), row, c_rows)?;
                for (col, x) in row.iter().enumerate() {
                    g[(r, col)] = *x;
                }
            }
        }
    }

    let cs = &raw.controller;
    let radar_range = cs.radar_range.map_or(Ok(f64::INFINITY), |x| {
        ck.positive("controller.radar_range", x)
    })?;
    let poles = match &cs.radar_poles {
        Some(ps) => ck.vector("controller.radar_poles", ps, 3)?,
        None => vec![4.0, 5.0, 6.0],
    };
    for (i, s) in poles.iter().enumerate() {
        ck.positive(&format!("controller.radar_poles[{i}]"), *s)?;
    }
    let err0 = match &cs.initial_estimation_error {
        Some(e) => ck.vector("controller.initial_estimation_error", e, 3)?,
        None => vec![0.0; 3],
    };

    let ns = &raw.noise;
    let noise = NoiseSpec {
        seed: ns.seed.unwrap_or(0),
        sensor_std: ns
            .sensor_std
            .map_or(Ok(0.0), |x| ck.non_negative("noise.sensor_std", x))?,
        radar_std: ns
            .radar_std
            .map_or(Ok(0.0), |x| ck.non_negative("noise.radar_std", x))?,
    };

    let attack = build_attack(&ck, &raw.attack, &topology, &timing)?;

    Ok(Scenario {
        name: s.name.clone(),
        timing,
        taus,
        c,
        c_rows,
        u_min,
        u_max,
        vehicle_length,
        gap,
        topology_kind: p.topology,
        topology,
        initial_positions,
        initial_speeds,
        leader_position,
        leader_speed,
        leader_profile: LeaderProfile {
            initial_accel,
            breakpoints,
        },
        k,
        g,
        strategy: cs.strategy.unwrap_or(Strategy::Observer),
        reweight: cs.reweight.unwrap_or(true),
        radar_range,
        radar_poles: [poles[0], poles[1], poles[2]],
        initial_estimation_error: Vector3::new(err0[0], err0[1], err0[2]),
        noise,
        attack,
    })
}

fn build_topology(ck: &Checker, p: &PlatoonSection, n: usize) -> Result<Topology, ConfigError> {
    if p.topology != TopologyKind::Custom {
        if p.adjacency.is_some() || p.pinning.is_some() {
            return Err(ck.err(
                "platoon.adjacency",
                "adjacency/pinning are only read with topology = \"custom\"",
            ));
        }
        return Topology::preset(p.topology, n)
            .ok_or_else(|| ck.err("platoon.topology", "not a preset"));
    }
    let adj = p
        .adjacency
        .as_ref()
        .ok_or_else(|| ck.err("platoon.adjacency", "required with topology = \"custom\""))?;
    let pin = p
        .pinning
        .as_ref()
        .ok_or_else(|| ck.err("platoon.pinning", "required with topology = \"custom\""))?;
    if adj.len() != n {
        return Err(ck.err(
            "platoon.adjacency",
            format!("needs {n} rows (one per follower), got {}", adj.len()),
        ));
    }
    let mut adjacency = Vec::with_capacity(n);
    for (i, row) in adj.iter().enumerate() {
        let row = ck.vector(&format!("platoon.adjacency[{i}]"), row, n)?;
        for (j, w) in row.iter().enumerate() {
            ck.non_negative(&format!("platoon.adjacency[{i}][{j}]"), *w)?;
        }
        if row[i] != 0.0 {
            return Err(ck.err(
                &format!("platoon.adjacency[{i}][{i}]"),
                "a follower cannot listen to itself",
            ));
        }
        adjacency.push(row);
    }
    let pinning = ck.vector("platoon.pinning", pin, n)?;
    for (i, w) in pinning.iter().enumerate() {
        ck.non_negative(&format!("platoon.pinning[{i}]"), *w)?;
    }
    if pinning.iter().all(|&w| w == 0.0) {
        return Err(ck.err(
            "platoon.pinning",
            "no follower hears the leader: H = L + diag(pinning) is singular",
        ));
    }
    Ok(Topology { adjacency, pinning })
}

/// Keys of `[attack]` that only one generator reads, for the "not read here" errors.
const PERIODIC_KEYS: [&str; 8] = [
    "period",
    "frequency",
    "duty",
    "fraction",
    "duration",
    "phase",
    "start",
    "stop",
];
const RANDOM_KEYS: [&str; 7] = [
    "frequency",
    "fraction",
    "eta",
    "T0",
    "jitter",
    "start",
    "stop",
];

fn given_attack_keys(a: &AttackSection) -> Vec<(&'static str, bool)> {
    vec![
        ("period", a.period.is_some()),
        ("frequency", a.frequency.is_some()),
        ("duty", a.duty.is_some()),
        ("fraction", a.fraction.is_some()),
        ("duration", a.duration.is_some()),
        ("phase", a.phase.is_some()),
        ("start", a.start.is_some()),
        ("stop", a.stop.is_some()),
        ("eta", a.eta.is_some()),
        ("T0", a.t0.is_some()),
        ("jitter", a.jitter.is_some()),
    ]
}

/// The generator's windows, validated; `None` without a generator.
fn generated_windows(
    ck: &Checker,
    a: &AttackSection,
    timing: &Timing,
) -> Result<Option<Vec<DosWindow>>, ConfigError> {
    let given = given_attack_keys(a);
    let Some(gen) = a.generator.as_deref() else {
        if let Some((k, _)) = given.iter().find(|(_, g)| *g) {
            return Err(ck.err(
                &format!("attack.{k}"),
                "only read with a generator: set `generator = \"periodic\"` or \"random\"",
            ));
        }
        return Ok(None);
    };
    let allowed: &[&str] = match gen {
        "periodic" => &PERIODIC_KEYS,
        "random" => &RANDOM_KEYS,
        other => {
            return Err(ck.err(
                "attack.generator",
                format!("unknown generator `{other}`: use \"periodic\" or \"random\""),
            ))
        }
    };
    for (k, g) in &given {
        if *g && !allowed.contains(k) {
            return Err(ck.err(
                &format!("attack.{k}"),
                format!("not read by generator = \"{gen}\""),
            ));
        }
    }
    if !a.windows.is_empty() {
        return Err(ck.err(
            "attack.windows",
            format!("give either explicit windows or generator = \"{gen}\", not both"),
        ));
    }
    let horizon = timing.duration;
    let start = a
        .start
        .map_or(Ok(0.0), |x| ck.non_negative("attack.start", x))?;
    let stop = a
        .stop
        .map_or(Ok(horizon), |x| ck.non_negative("attack.stop", x))?;
    if stop < start {
        return Err(ck.err(
            "attack.stop",
            format!("must not precede attack.start ({start}), got {stop}"),
        ));
    }
    if gen == "periodic" {
        let period = match (a.period, a.frequency) {
            (Some(_), Some(_)) => {
                return Err(ck.err(
                    "attack.frequency",
                    "give either `period` or `frequency`, not both",
                ))
            }
            (Some(p), None) => ck.positive("attack.period", p)?,
            (None, Some(f)) => 1.0 / ck.positive("attack.frequency", f)?,
            (None, None) => {
                return Err(ck.err(
                    "attack.period",
                    "generator = \"periodic\" needs `period` or `frequency`",
                ))
            }
        };
        let duration = match (a.duty, a.fraction, a.duration) {
            (Some(d), None, None) => period * ck.fraction_open("attack.duty", d)?,
            (None, Some(d), None) => period * ck.fraction_open("attack.fraction", d)?,
            (None, None, Some(d)) => {
                let d = ck.positive("attack.duration", d)?;
                if d >= period - TIME_TOLERANCE {
                    return Err(ck.err(
                        "attack.duration",
                        format!("must be shorter than the period ({period} s), got {d}"),
                    ));
                }
                d
            }
            (None, None, None) => {
                return Err(ck.err(
                    "attack.duty",
                    "generator = \"periodic\" needs one of `duty`, `fraction` or `duration`",
                ))
            }
            _ => {
                return Err(ck.err(
                    "attack.duty",
                    "give only one of `duty`, `fraction` or `duration`",
                ))
            }
        };
        let phase = a
            .phase
            .map_or(Ok(0.0), |x| ck.non_negative("attack.phase", x))?;
        if phase >= period - TIME_TOLERANCE {
            return Err(ck.err(
                "attack.phase",
                format!("must be below the period ({period} s), got {phase}"),
            ));
        }
        return Ok(Some(
            PeriodicSpec {
                period,
                duration,
                phase,
                start,
                stop,
            }
            .windows(),
        ));
    }
    let frequency = a
        .frequency
        .ok_or_else(|| ck.err("attack.frequency", "generator = \"random\" needs it"))?;
    let frequency = ck.non_negative("attack.frequency", frequency)?;
    let fraction = a
        .fraction
        .ok_or_else(|| ck.err("attack.fraction", "generator = \"random\" needs it"))?;
    let fraction = ck.non_negative("attack.fraction", fraction)?;
    if fraction >= 1.0 {
        return Err(ck.err(
            "attack.fraction",
            format!("must be below 1 (1 = attacked all the time), got {fraction}"),
        ));
    }
    let eta = a.eta.map_or(Ok(2.0), |x| ck.finite("attack.eta", x))?;
    if eta < 1.0 {
        return Err(ck.err(
            "attack.eta",
            format!("must be >= 1 (every onset uses one), got {eta}"),
        ));
    }
    let mean_window = if frequency > 0.0 {
        fraction / frequency
    } else {
        0.0
    };
    let t0 = match a.t0 {
        Some(x) => {
            let x = ck.finite("attack.T0", x)?;
            if x < timing.control_dt {
                return Err(ck.err(
                    "attack.T0",
                    format!(
                        "must be at least one control period ({} s) for any window to fit, got {x}",
                        timing.control_dt
                    ),
                ));
            }
            x
        }
        None => (2.0 * mean_window).max(timing.control_dt),
    };
    let jitter = a
        .jitter
        .map_or(Ok(0.5), |x| ck.non_negative("attack.jitter", x))?;
    if jitter > 1.0 {
        return Err(ck.err(
            "attack.jitter",
            format!("is a relative spread in [0, 1], got {jitter}"),
        ));
    }
    Ok(Some(
        RandomSpec {
            frequency,
            fraction,
            eta,
            t0,
            jitter,
            seed: a.seed.unwrap_or(0),
            start,
            stop,
            grid: timing.control_dt,
        }
        .windows(),
    ))
}

fn build_attack(
    ck: &Checker,
    a: &AttackSection,
    topology: &Topology,
    timing: &Timing,
) -> Result<DosSchedule, ConfigError> {
    let generated = generated_windows(ck, a, timing)?;
    let loss = match a.bernoulli {
        None => None,
        Some(p) => {
            let p = ck.non_negative("attack.bernoulli", p)?;
            if p > 1.0 {
                return Err(ck.err(
                    "attack.bernoulli",
                    format!("is a probability in [0, 1], got {p}"),
                ));
            }
            Some(PacketLoss {
                probability: p,
                seed: a.seed.unwrap_or(0),
            })
        }
    };
    let mut windows = Vec::with_capacity(a.windows.len());
    for (i, w) in a.windows.iter().enumerate() {
        let key = format!("attack.windows[{i}]");
        let w = ck.vector(&key, w, 2)?;
        if w[0] < 0.0 {
            return Err(ck.err(&key, format!("starts before t = 0 ({})", w[0])));
        }
        if w[1] <= w[0] + TIME_TOLERANCE {
            return Err(ck.err(&key, format!("is empty or reversed: [{}, {})", w[0], w[1])));
        }
        windows.push((
            i,
            DosWindow {
                start: w[0],
                end: w[1],
            },
        ));
    }
    windows.sort_by(|x, y| x.1.start.total_cmp(&y.1.start));
    for pair in windows.windows(2) {
        if pair[1].1.start < pair[0].1.end - TIME_TOLERANCE {
            return Err(ck.err(
                &format!("attack.windows[{}]", pair[1].0),
                format!(
                    "[{}, {}) overlaps [{}, {})",
                    pair[1].1.start, pair[1].1.end, pair[0].1.start, pair[0].1.end
                ),
            ));
        }
    }
    let n = topology.followers();
    let targets = match &a.targets {
        None => DosTargets::All,
        Some(TargetsEntry::Name(s)) if s == "all" => DosTargets::All,
        Some(TargetsEntry::Name(s)) if s == "leader" => DosTargets::Leader,
        Some(TargetsEntry::Name(s)) => {
            return Err(ck.err(
                "attack.targets",
                format!(
                    "unknown target `{s}`: use \"all\", \"leader\" or a list of [from, to] links"
                ),
            ))
        }
        Some(TargetsEntry::Links(links)) => {
            let mut out = Vec::with_capacity(links.len());
            for (i, l) in links.iter().enumerate() {
                let key = format!("attack.targets[{i}]");
                if l.len() != 2 {
                    return Err(ck.err(
                        &key,
                        format!("a link is [from, to], got {} entries", l.len()),
                    ));
                }
                let (f, t) = (l[0], l[1]);
                if f < 0 || f as usize > n || t < 1 || t as usize > n || f == t {
                    return Err(ck.err(
                        &key,
                        format!(
                            "[{f}, {t}] is not a link: from is 0..={n} (0 = leader), to is 1..={n}"
                        ),
                    ));
                }
                if topology.weight(t as usize, f as usize) == 0.0 {
                    return Err(ck.err(
                        &key,
                        format!("vehicle {t} does not listen to {f} in this topology"),
                    ));
                }
                out.push((f as usize, t as usize));
            }
            DosTargets::Links(out)
        }
    };
    Ok(DosSchedule {
        windows: generated.unwrap_or_else(|| windows.into_iter().map(|(_, w)| w).collect()),
        targets,
        loss,
    })
}
