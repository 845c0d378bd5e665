//! The outcome of one campaign run, computed on the fly from the control steps (no trajectory
//! kept in memory), and the convergence criterion.
//!
//! Converged: no collision, no divergence, and over the final window `[T - W, T]` the largest
//! |e_i| of any follower is below `threshold` and not larger than over the window before it,
//! `[T - 2W, T - W)` (or already below threshold / 10, where noise and round-off dominate).
//! `quiet_end` says whether that final window lies after the last DoS window and after the
//! leader's last acceleration change (the leader cruising, no attack): the decay is then the
//! closed loop's own.

use crate::core::metrics::StringAmplification;
use crate::core::{AttackStats, Scenario, Trajectory};
use crate::sim::{simulate_with, SimError};
use serde::Serialize;

/// Knobs of the convergence criterion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Criteria {
    /// Largest |e_i| in the final window for convergence (m).
    pub threshold: f64,
    /// Final window length (s).
    pub window: f64,
}

/// What one run produced.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Outcome {
    /// The criterion above held.
    pub converged: bool,
    /// The tracking error decayed (the criterion without the collision clause): what the
    /// certificate, a statement about the linear error dynamics, speaks about.
    pub error_converged: bool,
    /// Some gap reached 0.
    pub collision: bool,
    /// Time of the first collision.
    pub collision_time: Option<f64>,
    /// max over followers and steps of |e_i| (m).
    pub max_abs_spacing_error: f64,
    /// Per follower, max over steps of |e_i| (m): what the certified peak bound is held to.
    pub max_abs_spacing_errors: Vec<f64>,
    /// RMS of e_i over followers and steps (m).
    pub rms_spacing_error: f64,
    /// Smallest gap minus vehicle length (m).
    pub min_gap: f64,
    /// max |e_i| over the final window (m).
    pub final_max_error: f64,
    /// Time from the end of the last DoS window until every |e_i| stays below the threshold
    /// (s); none without an attack or when the errors never settle.
    pub recovery_time: Option<f64>,
    /// max over i >= 2 of max|e_i| / max|e_{i-1}| after the initial transient
    /// ([`crate::core::metrics::StringAmplification`]).
    pub string_amplification: Option<f64>,
    /// The same over the whole run, initial conditions included.
    pub string_amplification_total: Option<f64>,
    /// The final window is after the last DoS window and the leader's last change.
    pub quiet_end: bool,
    /// Realised attack statistics over the run.
    pub attack: AttackStats,
}

/// Streaming accumulator of the figures of [`Outcome`].
#[derive(Debug, Clone)]
pub struct Tracker {
    criteria: Criteria,
    final_from: f64,
    prev_from: f64,
    attack_end: Option<f64>,
    quiet_end: bool,
    gap_offset: f64,
    max_abs: Vec<f64>,
    sq: f64,
    samples: u64,
    min_gap: f64,
    collision_time: Option<f64>,
    final_max: f64,
    prev_max: f64,
    settled_since: Option<f64>,
    attack: AttackStats,
    amplification: StringAmplification,
    /// This step's errors (one buffer for the run).
    errors: Vec<f64>,
}

impl Tracker {
    /// Tracker for a run of `scn`.
    pub fn new(scn: &Scenario, criteria: Criteria) -> Self {
        let horizon = scn.timing.duration;
        let w = criteria.window.min(horizon / 2.0);
        let final_from = horizon - w;
        let attack_end = scn
            .attack
            .windows
            .iter()
            .map(|x| x.end.min(horizon))
            .filter(|&e| e > 0.0)
            .fold(None, |m: Option<f64>, e| Some(m.map_or(e, |m| m.max(e))));
        let calm_from = attack_end
            .unwrap_or(0.0)
            .max(scn.leader_profile.last_change());
        Self {
            criteria,
            final_from,
            prev_from: horizon - 2.0 * w,
            attack_end,
            quiet_end: final_from + 1e-9 >= calm_from,
            gap_offset: scn.gap - scn.vehicle_length,
            max_abs: vec![0.0; scn.followers()],
            sq: 0.0,
            samples: 0,
            min_gap: f64::INFINITY,
            collision_time: None,
            final_max: 0.0,
            prev_max: 0.0,
            settled_since: None,
            attack: scn.attack.stats(horizon),
            amplification: StringAmplification::new(scn.followers()),
            errors: vec![0.0; scn.followers()],
        }
    }

    /// One control step: time and the followers' spacing errors.
    pub fn observe(&mut self, t: f64, errors: impl Iterator<Item = f64>) {
        let mut worst = 0.0f64;
        for (i, e) in errors.enumerate() {
            self.errors[i] = e;
            let a = e.abs();
            worst = worst.max(a);
            self.max_abs[i] = self.max_abs[i].max(a);
            self.sq += e * e;
            self.samples += 1;
            let g = e + self.gap_offset;
            self.min_gap = self.min_gap.min(g);
            if g <= 0.0 && self.collision_time.is_none() {
                self.collision_time = Some(t);
            }
        }
        self.amplification.observe(t, &self.errors);
        // NaN never compares below the threshold, so a diverging run never settles.
        if worst.is_nan() || worst > self.criteria.threshold {
            self.settled_since = None;
        } else if self.settled_since.is_none() {
            self.settled_since = Some(t);
        }
        if t >= self.final_from - 1e-9 {
            self.final_max = self.final_max.max(worst);
        } else if t >= self.prev_from - 1e-9 {
            self.prev_max = self.prev_max.max(worst);
        }
    }

    /// The figures; `diverged` marks a run that stopped on a non-finite state.
    pub fn finish(self, diverged: bool) -> Outcome {
        let collision = self.collision_time.is_some();
        let th = self.criteria.threshold;
        let decreasing = self.final_max <= self.prev_max || self.final_max <= th / 10.0;
        let error_converged = !diverged && self.final_max <= th && decreasing;
        let converged = error_converged && !collision;
        let (string_amplification, string_amplification_total) = self.amplification.worst();
        let recovery_time = match (self.attack_end, self.settled_since) {
            (Some(end), Some(s)) if !diverged => Some((s - end).max(0.0)),
            _ => None,
        };
        Outcome {
            converged,
            error_converged,
            collision,
            collision_time: self.collision_time,
            max_abs_spacing_error: self.max_abs.iter().copied().fold(0.0, f64::max),
            max_abs_spacing_errors: self.max_abs,
            rms_spacing_error: (self.sq / self.samples.max(1) as f64).sqrt(),
            min_gap: self.min_gap,
            final_max_error: self.final_max,
            recovery_time,
            string_amplification,
            string_amplification_total,
            quiet_end: self.quiet_end,
            attack: self.attack,
        }
    }
}

/// Runs `scn` in the offline simulator and returns its outcome (a diverged run is an outcome
/// too: not converged).
pub fn simulate_outcome(scn: &Scenario, criteria: Criteria) -> (Outcome, Option<SimError>) {
    let mut tr = Tracker::new(scn, criteria);
    let gap = scn.gap;
    let res = simulate_with(scn, |v| {
        let leader_p = v.leader[0];
        let f = v.followers;
        tr.observe(
            v.t,
            (0..f.len()).map(|i| {
                let ahead = if i == 0 { leader_p } else { f[i - 1][0] };
                ahead - f[i][0] - gap
            }),
        );
    });
    let err = res.err();
    (tr.finish(err.is_some()), err)
}

/// The outcome of a recorded trajectory (emulator runs); `complete` is false when the run
/// stopped before its last step.
pub fn trajectory_outcome(
    scn: &Scenario,
    traj: &Trajectory,
    criteria: Criteria,
    complete: bool,
) -> Outcome {
    let mut tr = Tracker::new(scn, criteria);
    for s in 0..traj.steps() {
        let rows = traj.step_rows(s);
        tr.observe(rows[0].t, rows.iter().map(|r| r.spacing_error));
    }
    tr.finish(!complete)
}
