//! Knobs of the certificate search: the (gs, mu) grid, slacks, normalisation, objective and the
//! budget (in solves and interior-point iterations, never seconds, so that the same input gives
//! the same certificate on any machine).

use serde::Serialize;

use super::error::CertificateError;
use crate::config::{ScenarioFile, CERTIFICATE_CLOCK_DEFAULT};
use crate::lmi::SolveOptions;

/// Solve budget of the refinement per frequency (see [`CertificateConfig::refine_solves`]).
pub const DEFAULT_REFINE_SOLVES: usize = 100;
/// Solve budget of one search (see [`CertificateConfig::max_solves`]): the grid's and the
/// refinement's.
pub const DEFAULT_MAX_SOLVES: usize = 200 + 3 * DEFAULT_REFINE_SOLVES;

/// What the LMI solves minimise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Pure feasibility (clarabel ends near the analytic centre: larger margins, fewer
    /// iterations than minimum trace on these problems).
    Feasibility,
    /// Feasibility, retried with minimum trace when the solver fails (slower).
    FeasibilityThenTrace,
    /// Minimum trace of the P's only.
    MinTrace,
}

/// Knobs of the certificate search.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CertificateConfig {
    /// (gs as a fraction of its supremum `-2 ln(rho_s) / T`, mu) pairs, tried in this order;
    /// mu = 1 is the single-P attempt. Each gets a bisection on ga.
    pub grid: Vec<(f64, f64)>,
    /// Bisection steps on ga per grid point.
    pub bisection_steps: usize,
    /// Rates are posed this much (1/s) tighter than reported, so the check has a margin.
    pub rate_slack: f64,
    /// Couplings are posed with mu reduced by this relative amount, for the same reason.
    pub mu_slack: f64,
    /// `trace P <= max_condition` (with `P >= I`): bounds the condition number of P.
    pub max_condition: f64,
    /// What the solves minimise.
    pub objective: Objective,
    /// Onset frequencies of the reported boundary (1/s).
    pub frequencies: Vec<f64>,
    /// Stop after this many solves (the search is then coarser). A count, not seconds: the
    /// same input gives the same certificate on a fast and on a slow machine.
    pub max_solves: usize,
    /// Interior-point iteration cap per LMI solve (the only bound on one solve's cost).
    pub max_iter: u32,
    /// Per-vehicle LMIs of the cascade ([`super::cascade`]) are posed this much (1/s) tighter
    /// than the certificate's rates; the difference absorbs the couplings between vehicles.
    pub cascade_margin: f64,
    /// Use the cascade when the modes are block lower triangular (else the joint LMI).
    pub cascade: bool,
    /// Onset frequencies the refinement after the grid widens the union at, each by a pattern
    /// search over (gs, mu) from the certificate widest there (empty: no refinement).
    pub refine_frequencies: Vec<f64>,
    /// Solves the refinement may spend per frequency (also bounded by `max_solves`).
    pub refine_solves: usize,
    /// Add clock-dependent certificates after the search (`[certificate] clock`; they cost
    /// most of the time of a `bd` search).
    pub clock: bool,
}

impl Default for CertificateConfig {
    fn default() -> Self {
        Self {
            // Single P first (no switching cost: the best at F >= 0.2 when it exists), then
            // small and large mu; the cascade takes milliseconds per point, the joint LMI
            // (non-triangular topologies) seconds, and the solve budget cuts it short.
            grid: vec![
                (0.8, 1.0),
                (0.5, 1.0),
                (0.65, 1.0),
                (0.9, 1.0),
                (0.35, 1.0),
                (0.2, 1.0),
                (0.8, 1.1),
                (0.65, 1.1),
                (0.5, 1.1),
                (0.8, 1.3),
                (0.65, 1.3),
                (0.8, 2.0),
                (0.65, 2.0),
                (0.5, 2.0),
                (0.8, 10.0),
                (0.5, 10.0),
                (0.5, 1e3),
            ],
            bisection_steps: 5,
            rate_slack: 1e-3,
            mu_slack: 1e-3,
            max_condition: 1e8,
            objective: Objective::Feasibility,
            frequencies: default_frequencies(),
            // Above the largest full grid search of the thesis presets (hold: 141 solves; the
            // bidirectional observer: 167) and three refinements, so that they are never cut.
            max_solves: DEFAULT_MAX_SOLVES,
            max_iter: 100,
            cascade_margin: 0.01,
            cascade: true,
            refine_frequencies: vec![0.05, 0.2, 0.5],
            refine_solves: DEFAULT_REFINE_SOLVES,
            clock: CERTIFICATE_CLOCK_DEFAULT,
        }
    }
}

/// F = 0.01, 0.02, ..., 1.00 onsets/s.
pub fn default_frequencies() -> Vec<f64> {
    (1..=100).map(|i| i as f64 / 100.0).collect()
}

impl CertificateConfig {
    /// The defaults with what the scenario file's `[certificate]` section sets.
    pub fn of_file(raw: &ScenarioFile) -> Self {
        Self {
            clock: raw.certificate.clock.unwrap_or(CERTIFICATE_CLOCK_DEFAULT),
            ..Self::default()
        }
    }

    /// clarabel's options for one LMI of the search: `max_iter` bounds it (blocks larger than
    /// the search poses as LMIs go to the Lyapunov candidates: see
    /// `solver::MAX_DENSE_LMI_BLOCK`), `AlmostSolved` is accepted (every answer is verified).
    pub fn lmi_options(&self) -> SolveOptions {
        SolveOptions {
            max_iter: self.max_iter,
            accept_almost_solved: true,
            ..SolveOptions::default()
        }
    }

    /// Check ranges so that bad settings give a message, not a strange search.
    pub fn validate(&self) -> Result<(), CertificateError> {
        let bad = |m: String| Err(CertificateError::InvalidConfig(m));
        if self.grid.is_empty()
            || self
                .grid
                .iter()
                .any(|&(f, mu)| !(f > 0.0 && f < 1.0 && mu.is_finite() && mu >= 1.0))
        {
            return bad(
                "grid must be non-empty, gs fractions in (0, 1), mu >= 1 and finite".into(),
            );
        }
        if !(self.mu_slack >= 0.0 && self.mu_slack < 0.5) {
            return bad(format!("mu_slack = {} must be in [0, 0.5)", self.mu_slack));
        }
        if !(self.cascade_margin.is_finite() && self.cascade_margin > 0.0) {
            return bad(format!(
                "cascade_margin = {} must be > 0",
                self.cascade_margin
            ));
        }
        if !(self.rate_slack.is_finite() && self.rate_slack > 0.0) {
            return bad(format!("rate_slack = {} must be > 0", self.rate_slack));
        }
        if !(self.max_condition.is_finite() && self.max_condition > 1.0) {
            return bad(format!(
                "max_condition = {} must be > 1",
                self.max_condition
            ));
        }
        if self
            .frequencies
            .iter()
            .any(|&f| !(f.is_finite() && f > 0.0))
        {
            return bad("frequencies must be positive".into());
        }
        if self
            .refine_frequencies
            .iter()
            .any(|&f| !(f.is_finite() && f > 0.0))
        {
            return bad("refine_frequencies must be positive".into());
        }
        if self.max_solves == 0 || self.max_iter == 0 {
            return bad("max_solves and max_iter must be > 0".into());
        }
        Ok(())
    }
}
