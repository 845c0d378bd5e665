//! The scenario file schema (TOML): sections, their keys and their defaults.

use crate::core::scenario::{OnCollision, Strategy};
use crate::core::topology::TopologyKind;
use serde::{Deserialize, Serialize};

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
    /// At the first collision: `continue` (default, the linear model's choice) or `stop`.
    #[serde(default)]
    pub on_collision: OnCollision,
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
    /// `[[attack.rule]]`: further rules, applied in file order after this section's DoS.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rule: Vec<RuleSection>,
}

/// One `[[attack.rule]]` (docs/attacks.md): its `kind`, the kind's keys, and the window keys
/// of `[attack]` (`windows` or a `generator` with its keys, `targets`, `seed`). In `delay` and
/// `latency` rules `jitter` is the kind's jitter in seconds (a `random` generator then keeps
/// its default spread).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RuleSection {
    /// `dos`, `delay`, `queue`, `replay`, `fdi`, `burst_loss` or `latency`.
    #[serde(default)]
    pub kind: Option<String>,
    /// Delay: fixed delay (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay: Option<f64>,
    /// Replay: age of the replayed packets (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lag: Option<f64>,
    /// Fdi: state offset `[dp, dv, da]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bias: Option<Vec<f64>>,
    /// Fdi: input offset (m/s^2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_bias: Option<f64>,
    /// Fdi: state offset growth per second since the window's start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ramp: Option<Vec<f64>>,
    /// Burst loss: good to bad probability per send step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_good_bad: Option<f64>,
    /// Burst loss: bad to good probability per send step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_bad_good: Option<f64>,
    /// Burst loss: loss probability in the good state, default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss_good: Option<f64>,
    /// Burst loss: loss probability in the bad state, default 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss_bad: Option<f64>,
    /// Latency: fixed delay (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<f64>,
    /// The window keys, as in `[attack]`.
    #[serde(flatten)]
    pub window: AttackSection,
    /// Keys neither the kinds nor the windows know (refused by validation, naming the key).
    #[serde(flatten, skip_serializing)]
    pub unknown: toml::Table,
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

/// `[certificate]`: settings of `platoon analyze` only (the other commands ignore them).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CertificateSection {
    /// Whether the search adds clock-dependent certificates, default true.
    #[serde(default)]
    pub clock: Option<bool>,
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
    /// `[certificate]`.
    #[serde(default)]
    pub certificate: CertificateSection,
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
