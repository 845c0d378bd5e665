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
    /// ([`crate::core::AttackExposure`]).
    pub attacked: u8,
    /// The attack kinds acting on its incoming links at this step (bits
    /// [`crate::core::RuleKind::bit`]).
    pub kinds: u8,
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
    /// their commands and modes, `attacked` whether the attack cut one of their links and
    /// `kinds` which attack kinds acted on them.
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
        kinds: &[u8],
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
                kinds: kinds.get(i).copied().unwrap_or(0),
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
    /// max|e_i| / max|e_{i-1}| over the response after the initial transient, from
    /// `string_amplification_from` on ([`StringAmplification`]); null for follower 1, when
    /// the transient never ends, or when follower i-1's error stays 0.
    pub string_amplification: Option<f64>,
    /// The same ratio over the whole run, initial conditions included (null for follower 1).
    pub string_amplification_total: Option<f64>,
    /// Where the post-transient window starts (s): the first step at which every |e_j| is
    /// within the settling band; null when it never is.
    pub string_amplification_from: Option<f64>,
}

/// The settling band of the initial transient, as a share of the largest initial |e_i|.
pub const SETTLING_FRACTION: f64 = 0.01;
/// The settling band's floor (m), so that a platoon starting at (or within centimetres of)
/// its equilibrium counts as settled from the start.
pub const SETTLING_FLOOR: f64 = 0.01;

/// String amplification measured after the initial transient, streamed one step at a time.
///
/// String stability is about how a disturbance entering at the leader grows down the
/// string; the errors of the initial positions are not such a disturbance, and a follower
/// starting 10 m off next to one starting 2 m off shows a ratio of 5 that says nothing about
/// the controller. So the ratio is taken over the window that begins at the first control
/// step at which every follower's |e_i| is within `max(SETTLING_FRACTION * max_j |e_j(0)|,
/// SETTLING_FLOOR)`, the end of the initial transient (a 1 % band: a wider one leaves the
/// residue of the initial errors, up to the band, in the window's maxima); the whole-run
/// ratio is kept as the `_total` figure.
#[derive(Debug, Clone, Default)]
pub struct StringAmplification {
    band: Option<f64>,
    from: Option<f64>,
    total: Vec<f64>,
    after: Vec<f64>,
}

impl StringAmplification {
    /// An accumulator for `followers` followers.
    pub fn new(followers: usize) -> Self {
        Self {
            band: None,
            from: None,
            total: vec![0.0; followers],
            after: vec![0.0; followers],
        }
    }

    /// One control step at time `t`: the followers' spacing errors in order.
    pub fn observe(&mut self, t: f64, errors: &[f64]) {
        let worst = errors.iter().fold(0.0f64, |m, e| m.max(e.abs()));
        let band = *self
            .band
            .get_or_insert((SETTLING_FRACTION * worst).max(SETTLING_FLOOR));
        // NaN never compares within the band: a diverged run never settles.
        if self.from.is_none() && worst <= band {
            self.from = Some(t);
        }
        let settled = self.from.is_some();
        for ((tot, after), e) in self.total.iter_mut().zip(&mut self.after).zip(errors) {
            *tot = tot.max(e.abs());
            if settled {
                *after = after.max(e.abs());
            }
        }
    }

    /// Where the post-transient window starts, if it does.
    pub fn from(&self) -> Option<f64> {
        self.from
    }

    /// Follower i's (0-based) post-transient and whole-run ratios.
    pub fn ratios(&self, i: usize) -> (Option<f64>, Option<f64>) {
        let ratio = |m: &[f64]| (i > 0 && i < m.len() && m[i - 1] > 0.0).then(|| m[i] / m[i - 1]);
        let after = self.from.and(ratio(&self.after));
        (after, ratio(&self.total))
    }

    /// The largest ratio over the followers i >= 2: (post-transient, whole run).
    pub fn worst(&self) -> (Option<f64>, Option<f64>) {
        let max = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(x), Some(y)) => Some(x.max(y)),
            (x, None) => x,
            (None, y) => y,
        };
        (1..self.total.len()).fold((None, None), |(a, t), i| {
            let (ai, ti) = self.ratios(i);
            (max(a, ai), max(t, ti))
        })
    }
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
        let mut amplification = StringAmplification::new(n);
        let mut errors = vec![0.0; n];
        for s in 0..steps {
            let rows = traj.step_rows(s);
            errors
                .iter_mut()
                .zip(rows)
                .for_each(|(e, r)| *e = r.spacing_error);
            amplification.observe(rows[0].t, &errors);
            for r in rows {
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
                    string_amplification: amplification.ratios(i).0,
                    string_amplification_total: amplification.ratios(i).1,
                    string_amplification_from: amplification.from(),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Errors of three followers: follower 3 starts 10 m off, follower 2 at 2 m (the
    /// transient), then a leader disturbance that follower 3 attenuates.
    fn observe_transient_then_disturbance() -> StringAmplification {
        let mut a = StringAmplification::new(3);
        let decay = |t: f64| (-t).exp();
        for k in 0..=200 {
            let t = k as f64 * 0.1;
            let bump = if (10.0..12.0).contains(&t) { 1.0 } else { 0.0 };
            a.observe(
                t,
                &[
                    0.5 * decay(t) + bump,
                    2.0 * decay(t) + 0.8 * bump,
                    10.0 * decay(t) + 0.4 * bump,
                ],
            );
        }
        a
    }

    #[test]
    fn amplification_after_the_transient_ignores_initial_conditions() {
        let a = observe_transient_then_disturbance();
        // Settled when 10 e^-t <= 0.1 (band 1 % of 10 m): t = ln 100 ~ 4.6 s.
        let from = a.from().unwrap_or(f64::NAN);
        assert!((from - 4.7).abs() < 1e-9, "{from}");
        let (after, total) = a.ratios(2);
        assert!((total.unwrap_or(0.0) - 5.0).abs() < 1e-9, "{total:?}");
        assert!((after.unwrap_or(0.0) - 0.5).abs() < 0.05, "{after:?}");
        assert_eq!(a.ratios(0), (None, None));
        let (worst_after, worst_total) = a.worst();
        assert!(worst_after.unwrap_or(9.0) < 1.0 && worst_total == Some(5.0));
    }

    #[test]
    fn equilibrium_start_settles_at_once_and_divergence_never() {
        let mut a = StringAmplification::new(2);
        a.observe(0.0, &[0.0, 0.0]);
        a.observe(0.1, &[0.4, 0.2]);
        assert_eq!(a.from(), Some(0.0));
        assert!((a.ratios(1).0.unwrap_or(0.0) - 0.5).abs() < 1e-12);
        let mut d = StringAmplification::new(2);
        d.observe(0.0, &[5.0, 1.0]);
        d.observe(0.1, &[f64::NAN, 1.0]);
        assert_eq!((d.from(), d.ratios(1).0), (None, None));
    }
}
