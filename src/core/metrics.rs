//! What a run records (one row per control step and follower) and the figures computed from it.

use nalgebra::Vector3;
use serde::Serialize;

/// One follower at one control step: true state, command, spacing error and mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FollowerRow {
    /// Control step k.
    pub k: u64,
    /// Time t_k (s).
    pub t: f64,
    /// Follower id 1..N.
    pub vehicle: usize,
    /// Position (m).
    pub p: f64,
    /// Speed (m/s).
    pub v: f64,
    /// Acceleration (m/s^2).
    pub a: f64,
    /// Command u_i(k).
    pub u: f64,
    /// `e_i = (p_{i-1} - p_i) - d`.
    pub spacing_error: f64,
    /// 0 normal, 1 degraded (some link stale).
    pub mode: u8,
    /// 1 when the attack withheld one of its incoming links at this step, else 0
    /// ([`crate::core::step::AttackExposure`]).
    pub attacked: u8,
}

/// A whole run: leader states and follower rows, step-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    /// Number of followers.
    pub followers: usize,
    /// Leader state per recorded step.
    pub leader: Vec<Vector3<f64>>,
    /// `followers` rows per recorded step.
    pub rows: Vec<FollowerRow>,
}

impl Trajectory {
    /// Empty trajectory for `followers` vehicles.
    pub fn new(followers: usize) -> Self {
        Self {
            followers,
            leader: Vec::new(),
            rows: Vec::new(),
        }
    }

    /// Number of recorded control steps.
    pub fn steps(&self) -> usize {
        self.leader.len()
    }

    /// Rows of step index `s`.
    pub fn step_rows(&self, s: usize) -> &[FollowerRow] {
        &self.rows[s * self.followers..(s + 1) * self.followers]
    }

    /// Appends one control step. `states` are the followers' true states, `u` and `degraded`
    /// their commands and modes, `attacked` whether the attack cut one of their links.
    #[allow(clippy::too_many_arguments)]
    pub fn record(
        &mut self,
        k: u64,
        t: f64,
        leader: Vector3<f64>,
        states: &[Vector3<f64>],
        u: &[f64],
        degraded: &[bool],
        attacked: &[bool],
        gap: f64,
    ) {
        self.leader.push(leader);
        for (i, x) in states.iter().enumerate() {
            let ahead = if i == 0 { leader[0] } else { states[i - 1][0] };
            self.rows.push(FollowerRow {
                k,
                t,
                vehicle: i + 1,
                p: x[0],
                v: x[1],
                a: x[2],
                u: u[i],
                spacing_error: ahead - x[0] - gap,
                mode: u8::from(degraded[i]),
                attacked: u8::from(attacked[i]),
            });
        }
    }
}

/// Per-follower figures over all recorded rows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VehicleMetrics {
    /// Follower id.
    pub id: usize,
    /// max_k |e_i(k)|.
    pub max_abs_spacing_error: f64,
    /// sqrt(mean_k e_i(k)^2).
    pub rms_spacing_error: f64,
    /// min_k of the gap to the predecessor minus the vehicle length.
    pub min_gap: f64,
    /// e_i at the last step.
    pub final_spacing_error: f64,
    /// v_i - v_0 at the last step.
    pub final_speed_error: f64,
    /// max|e_i| / max|e_{i-1}| (null for follower 1).
    pub string_amplification: Option<f64>,
}

/// First collision: time and the pair `(i-1, i)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Collision {
    /// Time of the first row with gap <= 0.
    pub t: f64,
    /// Vehicle ahead.
    pub ahead: usize,
    /// Vehicle behind.
    pub behind: usize,
}

/// Figures of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunMetrics {
    /// Whether any gap reached 0.
    pub collision: bool,
    /// The first collision.
    pub first_collision: Option<Collision>,
    /// Smallest gap of any pair.
    pub min_gap: f64,
    /// Per follower.
    pub vehicles: Vec<VehicleMetrics>,
}

impl RunMetrics {
    /// Computes every figure over exactly the recorded rows.
    pub fn from_trajectory(traj: &Trajectory, gap: f64, vehicle_length: f64) -> Self {
        let n = traj.followers;
        let steps = traj.steps();
        let mut max_abs = vec![0.0f64; n];
        let mut sq = vec![0.0f64; n];
        let mut min_gap = vec![f64::INFINITY; n];
        let mut first: Option<Collision> = None;
        for s in 0..steps {
            for r in traj.step_rows(s) {
                let i = r.vehicle - 1;
                let e = r.spacing_error;
                max_abs[i] = max_abs[i].max(e.abs());
                sq[i] += e * e;
                let g = e + gap - vehicle_length;
                min_gap[i] = min_gap[i].min(g);
                if g <= 0.0 && first.is_none() {
                    first = Some(Collision {
                        t: r.t,
                        ahead: r.vehicle - 1,
                        behind: r.vehicle,
                    });
                }
            }
        }
        let last = steps.checked_sub(1);
        let vehicles = (0..n)
            .map(|i| {
                let (fe, fv) = last.map_or((f64::NAN, f64::NAN), |s| {
                    let r = traj.step_rows(s)[i];
                    (r.spacing_error, r.v - traj.leader[s][1])
                });
                VehicleMetrics {
                    id: i + 1,
                    max_abs_spacing_error: max_abs[i],
                    rms_spacing_error: (sq[i] / steps.max(1) as f64).sqrt(),
                    min_gap: min_gap[i],
                    final_spacing_error: fe,
                    final_speed_error: fv,
                    string_amplification: (i > 0 && max_abs[i - 1] > 0.0)
                        .then(|| max_abs[i] / max_abs[i - 1]),
                }
            })
            .collect();
        Self {
            collision: first.is_some(),
            first_collision: first,
            min_gap: min_gap.iter().copied().fold(f64::INFINITY, f64::min),
            vehicles,
        }
    }
}
