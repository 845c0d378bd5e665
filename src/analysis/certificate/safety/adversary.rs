//! A realisable worst case beside the certified bound: a periodic DoS pattern and a bang-bang
//! leader (`|a0| = accel_bound`, each period's sign chosen against the pattern's impulse
//! response), so that `|e_i(K)|` equals the pattern's l1 gain times the bound. Any such run is
//! inside the certified class, so the certified bound lies above it; how far above says how
//! conservative the bound is against runs that exist, not against random runs (which rarely
//! line the leader up with the attack). [`worst_case_run`] builds the run for the simulator.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::{augmented_step, triangular};
use crate::analysis::leader_input::{in_formation, LeaderInputModel};
use crate::analysis::modes::Mode;
use crate::core::attack::{DosSchedule, DosWindow};
use crate::core::model::{LeaderProfile, ProfileBreakpoint};
use crate::core::Scenario;

/// Control steps looked back from the final step (20 s at 10 ms: the gains decay well before).
pub const HORIZON: usize = 2000;

/// One follower's worst case found over the periodic patterns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorstCase {
    /// Follower (1-based).
    pub follower: usize,
    /// |spacing error| the run reaches at its final step (m).
    pub spacing_error: f64,
    /// Pattern period (control steps).
    pub period: usize,
    /// Attacked steps at the start of each period (counted back from the final step).
    pub attacked: usize,
}

/// Leading subsystem size of follower i: vehicles 1..=i when the modes are block lower
/// triangular, the whole reduced state otherwise.
fn lead_size(model: &LeaderInputModel, follower: usize) -> usize {
    let r = &model.reduced;
    if triangular(model) {
        r.block_ranges()[follower].end
    } else {
        r.dim()
    }
}

/// The coefficients of `a(K - t)` in `e_i(K)` for t = 1..=steps, the mode of step `K - t` given
/// by `attacked(t - 1)` (leader accelerations before step 4 left at 0, as the run has them).
fn coefficients(
    steps: [&DMatrix<f64>; 2],
    c: &DVector<f64>,
    attacked: impl Fn(usize) -> bool,
    count: usize,
) -> Vec<f64> {
    let n = c.len();
    let mut r = c.transpose();
    (0..count)
        .map(|t| {
            let s = steps[usize::from(attacked(t))];
            let coef = (&r * s.columns(n, 1))[(0, 0)];
            r = &r * s.columns(0, n);
            coef
        })
        .collect()
}

/// The periodic patterns tried: every period up to 40 steps with 1, a quarter, half, three
/// quarters or all but one step attacked, and the two constant modes.
fn patterns() -> Vec<(usize, usize)> {
    let mut p = vec![(1, 0), (1, 1)];
    for period in 2..=40 {
        for on in [1, period / 4, period / 2, 3 * period / 4, period - 1] {
            if on == 0 {
                continue;
            }
            if !p.contains(&(period, on)) {
                p.push((period, on));
            }
        }
    }
    p
}

/// The worst periodic case of followers 1..=count for `|a0| <= accel_bound`.
pub fn worst_cases(model: &LeaderInputModel, accel_bound: f64, count: usize) -> Vec<WorstCase> {
    (0..count.min(model.modes.layout.followers))
        .map(|i| {
            let lead = lead_size(model, i);
            let ss = augmented_step(model, Mode::Normal, lead);
            let sa = augmented_step(model, Mode::Attacked, lead);
            let mut c = DVector::zeros(lead + 2);
            c.rows_mut(0, lead)
                .copy_from(&model.spacing_output.row(i).transpose().rows(0, lead));
            let mut best = WorstCase {
                follower: i + 1,
                spacing_error: 0.0,
                period: 1,
                attacked: 0,
            };
            for (period, on) in patterns() {
                let gain: f64 = coefficients([&ss, &sa], &c, |t| t % period < on, HORIZON)
                    .iter()
                    .map(|v| v.abs())
                    .sum();
                if gain * accel_bound > best.spacing_error {
                    best.spacing_error = gain * accel_bound;
                    best.period = period;
                    best.attacked = on;
                }
            }
            best
        })
        .collect()
}

/// The run of a worst case: `scn` in formation at its leader's speed, the pattern's DoS
/// windows and the bang-bang leader, ending at step `HORIZON + 3` where follower
/// `wc.follower` reaches `wc.spacing_error`. Returns the run and its final step.
pub fn worst_case_run(
    scn: &Scenario,
    model: &LeaderInputModel,
    wc: &WorstCase,
    accel_bound: f64,
) -> (Scenario, u64) {
    let i = wc.follower - 1;
    let lead = lead_size(model, i);
    let ss = augmented_step(model, Mode::Normal, lead);
    let sa = augmented_step(model, Mode::Attacked, lead);
    let mut c = DVector::zeros(lead + 2);
    c.rows_mut(0, lead)
        .copy_from(&model.spacing_output.row(i).transpose().rows(0, lead));
    let last = HORIZON + 3;
    let attacked = |t: usize| t % wc.period < wc.attacked;
    let coef = coefficients([&ss, &sa], &c, attacked, HORIZON);
    // Backward step t is step j = last - 1 - t; its input a(j + 1) takes the coefficient's sign.
    let mut accel = vec![0.0; last + 2];
    for (t, v) in coef.iter().enumerate() {
        accel[last - t] = accel_bound * v.signum();
    }
    let mut run = in_formation(scn);
    let dt = run.timing.control_dt;
    run.timing.duration = (last as f64 + 0.5) * dt;
    run.leader_profile = LeaderProfile {
        initial_accel: 0.0,
        breakpoints: (1..=last)
            .map(|k| ProfileBreakpoint {
                t: k as f64 * dt,
                accel: accel[k],
            })
            .collect(),
    };
    // Step j is attacked when the packets of step j - 1 are sent inside a window.
    let mut dos = DosSchedule::none();
    dos.windows = (0..HORIZON)
        .filter(|&t| attacked(t))
        .map(|t| {
            let sent = (last - 2 - t) as f64 * dt;
            DosWindow {
                start: sent - 0.25 * dt,
                end: sent + 0.25 * dt,
            }
        })
        .rev()
        .collect();
    run.attack = dos;
    // Fast enough that hard braking never stops the leader within the run.
    let speed = run
        .leader_speed
        .max(accel_bound * run.timing.duration + 1.0);
    run.leader_speed = speed;
    run.initial_speeds = vec![speed; run.followers()];
    (run, last as u64)
}
