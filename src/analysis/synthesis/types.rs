//! The synthesis's knobs and what it returns.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::error::SynthesisError;

/// Default bound on |K| and |G|: the order of the thesis's gains (|K| ~ 6.6, |G| ~ 3.2).
pub const DEFAULT_GAIN_BOUND: f64 = 6.0;

/// Knobs of the synthesis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthesisConfig {
    /// Bound on the controller gain, |K| <= gain_bound (2-norm).
    pub gain_bound: f64,
    /// Bound on the observer gain, |G| <= observer_gain_bound (spectral norm).
    pub observer_gain_bound: f64,
    /// Controller decay target (1/s); None: maximise by bisection.
    pub alpha: Option<f64>,
    /// Observer decay target (1/s); None: maximise by bisection.
    pub observer_alpha: Option<f64>,
    /// Lower end of the bisection: the least decay accepted (1/s).
    pub alpha_min: f64,
    /// Upper end of the bisection (1/s); reaching it is reported as capped.
    pub alpha_max: f64,
    /// Bisection tolerance on alpha (1/s).
    pub alpha_tol: f64,
    /// Strictness margin of the decay LMIs (they are `<= -margin I`, with X >= I).
    pub lmi_margin: f64,
    /// Slack allowed in the eigenvalue check, max Re <= -alpha + verify_tol.
    pub verify_tol: f64,
}

impl Default for SynthesisConfig {
    fn default() -> Self {
        SynthesisConfig {
            gain_bound: DEFAULT_GAIN_BOUND,
            observer_gain_bound: DEFAULT_GAIN_BOUND,
            alpha: None,
            observer_alpha: None,
            alpha_min: 1e-2,
            alpha_max: 10.0,
            alpha_tol: 1e-3,
            lmi_margin: 1e-6,
            verify_tol: 1e-6,
        }
    }
}

impl SynthesisConfig {
    /// Check ranges, so that bad input gives a message instead of a strange solve.
    pub fn validate(&self) -> Result<(), SynthesisError> {
        let bad = |m: String| Err(SynthesisError::InvalidConfig(m));
        for (name, v) in [
            ("gain_bound", self.gain_bound),
            ("observer_gain_bound", self.observer_gain_bound),
            ("alpha_tol", self.alpha_tol),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} = {v} must be positive and finite"));
            }
        }
        for (name, v) in [
            ("lmi_margin", self.lmi_margin),
            ("verify_tol", self.verify_tol),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} = {v} must be non-negative and finite"));
            }
        }
        if !(self.alpha_min.is_finite() && self.alpha_max.is_finite())
            || self.alpha_min < 0.0
            || self.alpha_min >= self.alpha_max
        {
            return bad(format!(
                "need 0 <= alpha_min < alpha_max, got {} and {}",
                self.alpha_min, self.alpha_max
            ));
        }
        for (name, v) in [
            ("alpha", self.alpha),
            ("observer_alpha", self.observer_alpha),
        ] {
            if let Some(a) = v {
                if !(a.is_finite() && a >= 0.0) {
                    return bad(format!("{name} = {a} must be non-negative and finite"));
                }
            }
        }
        Ok(())
    }
}

/// A synthesised controller gain with its certificate data.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerGain {
    /// K (1 x 3), u = K * sum_j w_ij (x_i - x_j - D_ij).
    pub k: [f64; 3],
    /// Decay rate reached (1/s): every block has max Re <= -alpha.
    pub alpha: f64,
    /// True when alpha hit `alpha_max` (the bound, not the LMI, stopped the search).
    pub alpha_capped: bool,
    /// The gain bound in force.
    pub gain_bound: f64,
    /// |K| (2-norm).
    pub k_norm: f64,
    /// Time constants designed for.
    pub taus: Vec<f64>,
    /// Distinct eigenvalues of H, [re, im].
    pub lambdas: Vec<[f64; 2]>,
    /// Eigenvalues of A(tau) + lambda B(tau) K over all taus and distinct lambdas, [re, im].
    pub closed_loop_eigenvalues: Vec<[f64; 2]>,
    /// Largest real part among them.
    pub max_real_part: f64,
    /// Number of SDP solves.
    pub solves: usize,
    /// Solved candidates rejected by the eigenvalue/norm check (inaccurate near the boundary).
    pub rejected_solves: usize,
    /// Interior-point iterations over all solves.
    pub iterations: u32,
    /// Wall time of all solves (ms).
    pub solve_ms: f64,
}

/// A synthesised observer gain with its certificate data.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObserverGain {
    /// G (3 x m), stored one column per measured output.
    pub g: Vec<[f64; 3]>,
    /// Decay rate reached (1/s): A - G C has max Re <= -observer_alpha.
    pub observer_alpha: f64,
    /// True when the decay hit `alpha_max`.
    pub alpha_capped: bool,
    /// The gain bound in force.
    pub observer_gain_bound: f64,
    /// |G| (spectral norm).
    pub g_norm: f64,
    /// Time constants designed for.
    pub taus: Vec<f64>,
    /// Eigenvalues of A(tau) - G C over all taus, [re, im].
    pub observer_eigenvalues: Vec<[f64; 2]>,
    /// Largest real part among them.
    pub max_real_part: f64,
    /// Number of SDP solves.
    pub solves: usize,
    /// Solved candidates rejected by the eigenvalue/norm check (inaccurate near the boundary).
    pub rejected_solves: usize,
    /// Interior-point iterations over all solves.
    pub iterations: u32,
    /// Wall time of all solves (ms).
    pub solve_ms: f64,
}

/// Controller and observer gains together (the report's record).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Gains {
    /// Controller gain K.
    pub k: [f64; 3],
    /// Observer gain G, one column per measured output.
    pub g: Vec<[f64; 3]>,
    /// Controller decay rate reached (1/s).
    pub alpha: f64,
    /// Observer decay rate reached (1/s).
    pub observer_alpha: f64,
    /// Bound on |K|.
    pub gain_bound: f64,
    /// Bound on |G|.
    pub observer_gain_bound: f64,
    /// |K|.
    pub k_norm: f64,
    /// |G|.
    pub g_norm: f64,
    /// Eigenvalues of every A + lambda B K, [re, im].
    pub closed_loop_eigenvalues: Vec<[f64; 2]>,
    /// Eigenvalues of every A - G C, [re, im].
    pub observer_eigenvalues: Vec<[f64; 2]>,
    /// Total wall time of all solves (ms).
    pub solve_ms: f64,
    /// Total interior-point iterations.
    pub iterations: u32,
    /// Total number of SDP solves.
    pub solves: usize,
    /// Solved candidates rejected by the checks.
    pub rejected_solves: usize,
}

impl Gains {
    /// K as a 1 x 3 matrix.
    pub fn k_matrix(&self) -> DMatrix<f64> {
        DMatrix::from_row_slice(1, 3, &self.k)
    }

    /// G as a 3 x m matrix.
    pub fn g_matrix(&self) -> DMatrix<f64> {
        g_to_matrix(&self.g)
    }
}

/// G columns back to a 3 x m matrix.
pub(super) fn g_to_matrix(g: &[[f64; 3]]) -> DMatrix<f64> {
    DMatrix::from_fn(3, g.len(), |i, j| g[j][i])
}
