//! The validated scenario every part of the tool runs: parameters only, no I/O.

use super::attack::DosSchedule;
use super::model::{Discrete, LeaderProfile, VehicleModel};
use super::rules::AttackRule;
use super::topology::{Topology, TopologyKind};
use nalgebra::{Matrix3, RowVector3, Vector3};
use serde::{Deserialize, Serialize};

/// What a follower does while any of its V2V links is stale (docs/model.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Hash)]
#[serde(rename_all = "lowercase")]
pub enum Strategy {
    /// u = 0, the thesis's baseline.
    Zero,
    /// u = last computed u.
    Hold,
    /// Keep all weights, dead-reckon stale neighbours.
    Predict,
    /// Radar-fed predecessor observer, stale uncovered links dropped (thesis proposal).
    Observer,
}

impl Strategy {
    /// Every strategy, in the order the docs list them.
    pub const ALL: [Strategy; 4] = [
        Strategy::Zero,
        Strategy::Hold,
        Strategy::Predict,
        Strategy::Observer,
    ];

    /// Name as written in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Zero => "zero",
            Strategy::Hold => "hold",
            Strategy::Predict => "predict",
            Strategy::Observer => "observer",
        }
    }

    /// Parses a scenario-file name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|x| x.name() == s)
    }
}

/// What a run does at its first collision (a gap at or below 0 at a control step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Hash)]
#[serde(rename_all = "lowercase")]
pub enum OnCollision {
    /// Run on: the model is linear and has no contact, so vehicles pass through each other
    /// and the figures show how far the errors go.
    #[default]
    Continue,
    /// End the run at the first collision (recorded), with the metrics up to it.
    Stop,
}

impl OnCollision {
    /// Name as written in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            OnCollision::Continue => "continue",
            OnCollision::Stop => "stop",
        }
    }
}

/// Time grid of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Run length (s).
    pub duration: f64,
    /// Plant integration step (s).
    pub plant_dt: f64,
    /// Control period T (s).
    pub control_dt: f64,
    /// Plant steps per control step.
    pub substeps: usize,
    /// Control steps per V2V beacon.
    pub beacon_steps: u64,
    /// Freshness limit in beacon periods.
    pub stale_after: u64,
    /// Last control step K = duration / control_dt.
    pub steps: u64,
}

impl Timing {
    /// Time of control step k.
    pub fn time_of(&self, k: u64) -> f64 {
        k as f64 * self.control_dt
    }

    /// Largest packet age (control steps) that still counts as fresh.
    pub fn fresh_age(&self) -> u64 {
        // Saturates: a limit beyond any representable age means "never stale", not overflow.
        self.stale_after.saturating_mul(self.beacon_steps)
    }

    /// Whether control step k sends V2V beacons.
    pub fn is_beacon(&self, k: u64) -> bool {
        // The common case (v2v_dt = control_dt) without the division.
        self.beacon_steps == 1 || k.is_multiple_of(self.beacon_steps)
    }

    /// The last beacon step at or before `k`.
    pub fn beacon_at_or_before(&self, k: u64) -> u64 {
        match self.beacon_steps {
            0 | 1 => k,
            b => k - k % b,
        }
    }

    /// The first beacon step at or after `k` (saturating at the largest one).
    pub fn beacon_at_or_after(&self, k: u64) -> u64 {
        match self.beacon_steps {
            0 | 1 => k,
            b => match k % b {
                0 => k,
                r => k.saturating_add(b - r),
            },
        }
    }
}

/// Radar-fed predecessor observer gain `L = [[l1,0],[0,l4],[0,l6]]` (docs/model.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadarGain {
    /// Position correction from the range.
    pub l1: f64,
    /// Speed correction from the range rate.
    pub l4: f64,
    /// Acceleration correction from the range rate.
    pub l6: f64,
}

impl RadarGain {
    /// Gain placing the discrete error poles at `exp(-s_k T)` for `poles = [s1, s2, s3]`.
    pub fn from_poles(poles: [f64; 3], t: f64) -> Self {
        let z = poles.map(|s| (-s * t).exp());
        Self {
            l1: 1.0 - z[0],
            l4: 1.0 - z[1] * z[2],
            l6: (1.0 - z[1]) * (1.0 - z[2]) / t,
        }
    }
}

/// Sensor and radar noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseSpec {
    /// Seed of the one noise stream the plant draws from.
    pub seed: u64,
    /// Standard deviation of each own-measurement entry.
    pub sensor_std: f64,
    /// Standard deviation of the radar range and range rate.
    pub radar_std: f64,
}

/// A validated scenario: the core's whole input.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Name for reports.
    pub name: String,
    /// Time grid.
    pub timing: Timing,
    /// Engine lag per follower (index i-1).
    pub taus: Vec<f64>,
    /// Measurement matrix, `c_rows` used rows, the rest zero.
    pub c: Matrix3<f64>,
    /// Rows of C in use (1..=3).
    pub c_rows: usize,
    /// Input saturation.
    pub u_min: f64,
    /// Input saturation.
    pub u_max: f64,
    /// Vehicle length: collision when the gap is at most 0 after subtracting it.
    pub vehicle_length: f64,
    /// Desired constant gap d (m).
    pub gap: f64,
    /// Preset the topology came from.
    pub topology_kind: TopologyKind,
    /// V2V graph.
    pub topology: Topology,
    /// Initial follower positions (index i-1).
    pub initial_positions: Vec<f64>,
    /// Initial follower speeds (index i-1).
    pub initial_speeds: Vec<f64>,
    /// Leader's initial position.
    pub leader_position: f64,
    /// Leader's initial speed.
    pub leader_speed: f64,
    /// Leader acceleration profile.
    pub leader_profile: LeaderProfile,
    /// State-feedback gain, u = K * sum_j w_ij (...).
    pub k: RowVector3<f64>,
    /// Observer gain, `c_rows` used columns.
    pub g: Matrix3<f64>,
    /// DoS strategy.
    pub strategy: Strategy,
    /// Move dropped weights to the predecessor link (observer strategy).
    pub reweight: bool,
    /// Radar range limit (m); infinite by default.
    pub radar_range: f64,
    /// Radar observer poles (rad/s).
    pub radar_poles: [f64; 3],
    /// Initial own-state estimation error added to every follower's observer.
    pub initial_estimation_error: Vector3<f64>,
    /// Noise.
    pub noise: NoiseSpec,
    /// DoS schedule of the `[attack]` section.
    pub attack: DosSchedule,
    /// The `[[attack.rule]]` rules, in file order (applied after `attack`).
    pub rules: Vec<AttackRule>,
    /// What the run does at its first collision.
    pub on_collision: OnCollision,
}

/// The thesis's state-feedback gain (valid with B = +1/tau).
pub const THESIS_K: [f64; 3] = [-2.7386, -5.3068, -2.7725];
/// The thesis's observer gain with its printed sign corrected.
pub const THESIS_G: [f64; 3] = [1.2247, 2.6814, 1.3229];

impl Scenario {
    /// Number of followers N.
    pub fn followers(&self) -> usize {
        self.taus.len()
    }

    /// Model of vehicle `j` (0 = leader has none, followers 1..N).
    pub fn model(&self, j: usize) -> VehicleModel {
        VehicleModel::new(self.taus[j - 1])
    }

    /// Exact discretisation of follower `j` over the control period.
    pub fn control_discrete(&self, j: usize) -> Discrete {
        self.model(j).discretise(self.timing.control_dt)
    }

    /// Radar observer gain for this scenario's control period.
    pub fn radar_gain(&self) -> RadarGain {
        RadarGain::from_poles(self.radar_poles, self.timing.control_dt)
    }

    /// True initial state of vehicle `j` (leader: its profile acceleration at t = 0).
    pub fn initial_state(&self, j: usize) -> Vector3<f64> {
        if j == 0 {
            Vector3::new(
                self.leader_position,
                self.leader_speed,
                self.leader_profile.accel_at(0.0),
            )
        } else {
            Vector3::new(
                self.initial_positions[j - 1],
                self.initial_speeds[j - 1],
                0.0,
            )
        }
    }

    /// Same scenario with another strategy.
    pub fn with_strategy(&self, s: Strategy) -> Self {
        let mut c = self.clone();
        c.strategy = s;
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 100 steps of 10 ms with a beacon every 3 steps, stale after 2 beacons.
    fn three_step_beacons() -> Timing {
        Timing {
            duration: 1.0,
            plant_dt: 0.001,
            control_dt: 0.01,
            substeps: 10,
            beacon_steps: 3,
            stale_after: 2,
            steps: 100,
        }
    }

    #[test]
    fn fresh_age_saturates_instead_of_overflowing() {
        let mut t = three_step_beacons();
        assert_eq!(t.fresh_age(), 6);
        // Found by the `scenario` fuzz target: stale_after = i64::MAX with v2v_dt = 3 control_dt.
        t.stale_after = i64::MAX as u64;
        assert_eq!(t.fresh_age(), u64::MAX);
    }

    #[test]
    fn beacon_neighbours_round_to_the_beacon_grid() {
        let mut t = three_step_beacons();
        let before: Vec<u64> = (0..7).map(|k| t.beacon_at_or_before(k)).collect();
        let after: Vec<u64> = (0..7).map(|k| t.beacon_at_or_after(k)).collect();
        assert_eq!(before, [0, 0, 0, 3, 3, 3, 6]);
        assert_eq!(after, [0, 3, 3, 3, 6, 6, 6]);
        assert_eq!(t.beacon_at_or_after(u64::MAX - 1), u64::MAX);
        t.beacon_steps = 1;
        assert_eq!((t.beacon_at_or_before(5), t.beacon_at_or_after(5)), (5, 5));
        assert!((0..5).all(|k| t.is_beacon(k)));
    }
}
