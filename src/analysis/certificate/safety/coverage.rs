//! Which runs a written safety bound speaks of, and its band `|e_i(t)| <= r_i(t)` on them: the
//! one reading of certificate.json's `safety` that `platoon sim --certificate` and campaigns
//! share (docs/certificates.md).

use super::{SafetyBound, SafetyClass};
use crate::analysis::leader_input::{
    dynamics_fingerprint, extract_leader_input, in_formation, initial_cut,
};
use crate::analysis::modes::check_supported;
use crate::core::Scenario;

/// How a covered run's bound reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoveredStart {
    /// The run starts in formation: the forced bound alone.
    Formation,
    /// The run starts where the certified scenario does: forced plus the free envelope.
    Certified,
}

/// The largest |leader acceleration| of a scenario's profile (m/s^2).
pub fn largest_accel(scn: &Scenario) -> f64 {
    let p = &scn.leader_profile;
    p.breakpoints
        .iter()
        .map(|b| b.accel.abs())
        .fold(p.initial_accel.abs(), f64::max)
}

/// Whether `scn` starts in formation by its parameters: every follower at its reference (to
/// 1e-12 relative) at the leader's speed, with no initial estimation error (the cheap test;
/// [`crate::analysis::leader_input::InitialCut::in_formation`] decides the other starts).
fn starts_in_formation(scn: &Scenario) -> bool {
    let formation = in_formation(scn);
    let near = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()));
    scn.initial_positions
        .iter()
        .zip(&formation.initial_positions)
        .all(|(a, b)| near(*a, *b))
        && scn
            .initial_speeds
            .iter()
            .all(|v| near(*v, scn.leader_speed))
        && scn.initial_estimation_error.iter().all(|e| *e == 0.0)
}

impl SafetyBound {
    /// Whether this bound covers a run of `scn` (its own strategy, platoon, leader profile,
    /// DoS pattern and start), and how; otherwise why not, in one sentence.
    pub fn covers(&self, scn: &Scenario) -> Result<CoveredStart, String> {
        check_supported(scn).map_err(|e| format!("outside the two-mode model: {e}"))?;
        if scn.attack.loss.is_some() {
            return Err("its Bernoulli packet loss is not a DoS pattern of the model".into());
        }
        if scn.noise.sensor_std > 0.0 || scn.noise.radar_std > 0.0 {
            return Err(
                "it has measurement noise; the bound is for the noise-free dynamics".into(),
            );
        }
        let a = largest_accel(scn);
        if a > self.accel_bound {
            return Err(format!(
                "its leader accelerates up to {a} m/s², above the bound's accel_bound = {} m/s²",
                self.accel_bound
            ));
        }
        if let SafetyClass::Point(p) = self.class {
            if !p.holds(&scn.attack, scn.timing.duration) {
                return Err(format!(
                    "its DoS windows lie outside the bound's class (F {}, f {}, eta {}, T0 {} s)",
                    p.frequency, p.fraction, p.eta, p.t0
                ));
            }
        }
        let dt = scn.timing.control_dt;
        if let Some(b) = scn
            .leader_profile
            .breakpoints
            .iter()
            .find(|b| ((b.t / dt) - (b.t / dt).round()).abs() > 1e-9 * (1.0 + b.t / dt))
        {
            return Err(format!(
                "its leader profile changes at t = {} s, between control instants (the bound takes the acceleration constant over each control period)",
                b.t
            ));
        }
        if dynamics_fingerprint(scn) != self.dynamics_fingerprint {
            return Err("its error dynamics differ from the certified ones (engine lags, C, gains, strategy, topology, radar or periods)".into());
        }
        if scn.followers() != self.forced_max_spacing_error.len() {
            return Err(format!(
                "it has {} followers, the bound {}",
                scn.followers(),
                self.forced_max_spacing_error.len()
            ));
        }
        if starts_in_formation(scn) {
            return Ok(CoveredStart::Formation);
        }
        let model = extract_leader_input(scn).map_err(|e| e.to_string())?;
        let cut = initial_cut(scn, &model).map_err(|e| e.to_string())?;
        if cut.in_formation() {
            Ok(CoveredStart::Formation)
        } else if cut.fingerprint() == self.start_fingerprint {
            Ok(CoveredStart::Certified)
        } else {
            Err("it starts neither in formation nor where the certified scenario starts".into())
        }
    }

    /// The bound on follower i's |spacing error| (0-based) at time t of a covered run.
    pub fn radius(&self, i: usize, t: f64, start: CoveredStart) -> f64 {
        let forced = self.forced_max_spacing_error[i];
        let free = &self.free_envelope;
        match start {
            CoveredStart::Formation => forced,
            CoveredStart::Certified if t < free.start => forced + free.before_start[i],
            CoveredStart::Certified => {
                forced + free.amplitude[i] * (-free.rate[i] * (t - free.start)).exp()
            }
        }
    }
}
