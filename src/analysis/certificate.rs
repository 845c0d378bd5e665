//! Switched-system DoS-tolerance certificate (DESIGN section 5, the thesis's Theorem II.1 stated
//! soundly) on the reduced mode matrices of [`super::modes`].
//!
//! A certificate is `P_s, P_a > 0`, rates `gs`, `ga` (1/s, rates of the quadratic forms) and
//! `mu >= 1` with, for T = control_dt,
//! `Ms' Ps Ms <= exp(-gs T) Ps`, `Ma' Pa Ma <= exp(ga T) Pa`, `Ps <= mu Pa`, `Pa <= mu Ps`.
//! The first two are linear in P for fixed rates, so they are posed directly (no Schur
//! complement), each as one PSD cone, with per-vehicle block-diagonal P (valid, cheaper, more
//! conservative than a full P). Every solve is normalised (`P >= I`, `trace P <= max_condition`)
//! and minimises trace; it is posed with the rates tightened by `rate_slack`, and the posed
//! rates are then checked on the numbers (Cholesky factors of P and of each gap, generalised
//! eigenvalues with a round-off allowance): only certificates that pass are kept.
//!
//! **Single full P.** [`single_p_full`] tries mu = 1 with given (gs, ga) targets on the pair
//! balanced by an exact power-of-two diagonal similarity `D^-1 M D` (a certificate of the
//! balanced pair is one of the reduced pair, `P = D^-1 Pb D^-1`): first per-vehicle
//! block-diagonal, then one dense n x n P (three PSD cones; slow: n = 54 does not finish in a
//! minute on two cores), each verified as above on the balanced pair.
//!
//! **Admissible DoS.** Let a DoS pattern (all V2V links) have long-run attack fraction f and
//! onset frequency F (onsets/s). Map k is attacked iff the DoS is active at t_{k-1}; a window of
//! length D covers between D/T - 1 and D/T + 1 grid points, so the attacked time differs from
//! the DoS time by at most Delta* = T per window, in either direction, and each window costs at
//! most two switches (factor mu each). Over [0, t):
//! `ln V(t) - ln V(0) <= -gs t + (gs + ga) |attacked| + 2 ln(mu) n_windows` and
//! `(gs + ga) |attacked| <= (gs + ga) f t + |gs + ga| Delta* n_windows`. Hence exponential
//! convergence whenever `-gs (1 - f) + ga f + (2 ln mu + |gs + ga| Delta*) F < 0`.
//! DESIGN writes `(gs + ga) Delta*`; with `gs + ga < 0` that term would reward misalignment,
//! which is not a valid bound (windows can also be shorter on the grid), hence `|gs + ga|`.
//! The condition is affine in f, so `f_max(F)` (every fraction in [0, f_max) admissible) is
//! `(gs - cF) / (gs + ga)` clipped to [0, 1] when `gs + ga > 0`, and 1 (if `gs > cF`) or 0
//! otherwise, with `c = 2 ln mu + |gs + ga| Delta*`.
//!
//! **Thesis form** ((3.13)-(3.14) with the slips fixed): with `1/tau_a = f` and
//! `xi* = (2 ln mu + |gs + ga| Delta*) F` the frequency bound (3.13) reads
//! `F <= xi* / (2 ln mu + |gs + ga| Delta*)` (two switches per window, not one), and (3.14)
//! must read `tau_a > (gs + ga) / (gs - xi*)` (the thesis prints `gs + xi*`), needing
//! `xi* < gs`.

use std::ops::Range;
use std::time::Instant;

use nalgebra::{Cholesky, DMatrix, SymmetricEigen};
use serde::Serialize;
use thiserror::Error;

use super::cascade::Cascade;
use super::lmi::{LinExpr, LmiError, MatExpr, Problem, SolveOptions, Status, SymVar};
use super::lyapunov::LyapunovCertificates;
use super::modes::{Mode, ModesError, Reduced};
use super::synthesis::eigenvalues;
use crate::core::Strategy;

/// Errors of the certificate search.
#[derive(Debug, Error)]
pub enum CertificateError {
    /// The scenario is outside what the two-mode model covers.
    #[error(transparent)]
    Modes(#[from] ModesError),
    /// An LMI solve failed (infeasible, or clarabel's status when it did not finish).
    #[error(transparent)]
    Lmi(#[from] LmiError),
    /// The normal mode itself is not stable: no DoS tolerance to certify.
    #[error("the normal mode of strategy {strategy} is not stable (spectral radius {rho:.6} >= 1): fix the gains before certifying DoS tolerance")]
    NormalUnstable {
        /// Strategy.
        strategy: &'static str,
        /// Spectral radius of the normal step map.
        rho: f64,
    },
    /// No (gs, ga, mu) of the search passed the LMIs and the numerical checks.
    #[error("strategy {strategy}: no certificate found ({solves} LMI solves; last status {last_status}): {reason}")]
    Uncertifiable {
        /// Strategy.
        strategy: &'static str,
        /// Solves run.
        solves: usize,
        /// Status of the last failed solve.
        last_status: String,
        /// Why.
        reason: String,
    },
    /// A solved LMI whose numbers fail the checks.
    #[error("certificate check failed: {0}")]
    NotVerified(String),
    /// Bad search settings.
    #[error("invalid certificate search setting: {0}")]
    InvalidConfig(String),
}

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
    /// Stop starting new solves after this many seconds (the search is then coarser).
    pub time_budget_s: f64,
    /// Interior-point iteration cap per solve.
    pub max_iter: u32,
    /// Per-vehicle LMIs of the cascade ([`super::cascade`]) are posed this much (1/s) tighter
    /// than the certificate's rates; the difference absorbs the couplings between vehicles.
    pub cascade_margin: f64,
    /// Use the cascade when the modes are block lower triangular (else the joint LMI).
    pub cascade: bool,
}

impl Default for CertificateConfig {
    fn default() -> Self {
        Self {
            // Single P first (no switching cost: the best at F >= 0.2 when it exists), then
            // small and large mu; the cascade takes milliseconds per point, the joint LMI
            // (non-triangular topologies) seconds, and the time budget cuts it short.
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
            time_budget_s: 25.0,
            max_iter: 100,
            cascade_margin: 0.01,
            cascade: true,
        }
    }
}

/// F = 0.01, 0.02, ..., 1.00 onsets/s.
pub fn default_frequencies() -> Vec<f64> {
    (1..=100).map(|i| i as f64 / 100.0).collect()
}

impl CertificateConfig {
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
        if self.time_budget_s.is_nan() || self.time_budget_s <= 0.0 {
            return bad("time_budget_s must be > 0".into());
        }
        Ok(())
    }
}

/// Numbers behind a verified certificate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Verification {
    /// `lambda_max(Ps^-1/2 Ms' Ps Ms Ps^-1/2)`: must be <= exp(-gs T).
    pub normal_ratio: f64,
    /// `lambda_max(Pa^-1/2 Ma' Pa Ma Pa^-1/2)`: must be <= exp(ga T).
    pub attacked_ratio: f64,
    /// `max(lambda_max(Pa^-1 Ps), lambda_max(Ps^-1 Pa))`: must be <= mu.
    pub mu_needed: f64,
    /// Round-off allowance the ratios were checked with.
    pub allowance: f64,
    /// Condition number of Ps.
    pub cond_ps: f64,
    /// Condition number of Pa.
    pub cond_pa: f64,
    /// Smallest eigenvalue of `exp(-gs T) Ps - Ms' Ps Ms` (>= 0 by Cholesky).
    pub normal_gap_min_eig: f64,
    /// Smallest eigenvalue of `exp(ga T) Pa - Ma' Pa Ma`.
    pub attacked_gap_min_eig: f64,
}

/// A verified certificate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Certificate {
    /// Strategy.
    pub strategy: Strategy,
    /// T (s).
    pub control_dt: f64,
    /// Normal-mode decay rate of V (1/s).
    pub gamma_s: f64,
    /// Attacked-mode growth rate of V (1/s; negative: it decays too).
    pub gamma_a: f64,
    /// Switching factor.
    pub mu: f64,
    /// Extra attacked time per window (s).
    pub delta_star: f64,
    /// One P for both modes.
    pub single_p: bool,
    /// `P_s` (in the coordinates of `coordinate_scale_log2`).
    #[serde(skip)]
    pub ps: DMatrix<f64>,
    /// `P_a`.
    #[serde(skip)]
    pub pa: DMatrix<f64>,
    /// Checks it passed.
    pub verification: Verification,
    /// Wall time of its solve (ms).
    pub solve_ms: f64,
    /// Coordinates of `ps`, `pa` and of the matrices they were verified with: the reduced
    /// state scaled by `D = diag(2^e)`, i.e. `w = D^-1 z`, `M_w = D^-1 M D` (exact in floating
    /// point). Empty: the reduced coordinates themselves.
    pub coordinate_scale_log2: Vec<i32>,
}

impl Certificate {
    /// Verifies `(ps, pa)` on the mode pair `modes` (given in the coordinates
    /// `coordinate_scale_log2` names) at `rates` = (gs, ga, mu) and wraps the result; `start` is
    /// when the solve began (for `solve_ms`).
    pub fn verified(
        strategy: Strategy,
        control_dt: f64,
        modes: (&DMatrix<f64>, &DMatrix<f64>),
        (ps, pa): (DMatrix<f64>, DMatrix<f64>),
        (gamma_s, gamma_a, mu): (f64, f64, f64),
        start: Instant,
        coordinate_scale_log2: Vec<i32>,
    ) -> Result<Self, CertificateError> {
        let verification = verify(modes.0, modes.1, &ps, &pa, gamma_s, gamma_a, mu, control_dt)?;
        Ok(Certificate {
            strategy,
            control_dt,
            gamma_s,
            gamma_a,
            mu,
            delta_star: control_dt,
            single_p: mu == 1.0,
            ps,
            pa,
            verification,
            solve_ms: start.elapsed().as_secs_f64() * 1e3,
            coordinate_scale_log2,
        })
    }

    /// A reduced-coordinate mode matrix in this certificate's coordinates.
    pub fn in_coordinates(&self, m: &DMatrix<f64>) -> DMatrix<f64> {
        if self.coordinate_scale_log2.is_empty() {
            m.clone()
        } else {
            similarity(m, &self.coordinate_scale_log2)
        }
    }

    /// `2 ln mu + |gs + ga| Delta*`: the cost of one onset.
    pub fn onset_cost(&self) -> f64 {
        2.0 * self.mu.ln() + (self.gamma_s + self.gamma_a).abs() * self.delta_star
    }

    /// Whether a DoS with fraction f and frequency F satisfies the sound condition.
    pub fn admissible(&self, frequency: f64, fraction: f64) -> bool {
        -self.gamma_s * (1.0 - fraction) + self.gamma_a * fraction + self.onset_cost() * frequency
            < 0.0
    }

    /// Largest f such that every fraction in [0, f) is admissible at frequency F.
    pub fn f_max(&self, frequency: f64) -> f64 {
        let margin = self.gamma_s - self.onset_cost() * frequency;
        if margin <= 0.0 {
            return 0.0;
        }
        let slope = self.gamma_s + self.gamma_a;
        if slope <= 0.0 {
            1.0
        } else {
            (margin / slope).clamp(0.0, 1.0)
        }
    }

    /// f_max as F -> 0 (the attack fraction tolerated at vanishing onset frequency).
    pub fn max_fraction(&self) -> f64 {
        let slope = self.gamma_s + self.gamma_a;
        if slope <= 0.0 {
            1.0
        } else {
            (self.gamma_s / slope).min(1.0)
        }
    }

    /// Largest onset frequency tolerated at f -> 0.
    pub fn max_frequency(&self) -> f64 {
        let c = self.onset_cost();
        if c > 0.0 {
            self.gamma_s / c
        } else {
            f64::INFINITY
        }
    }

    /// The thesis's (3.13)-(3.14), slips fixed, at frequency F.
    pub fn thesis_form(&self, frequency: f64) -> ThesisForm {
        let c = self.onset_cost();
        let xi = c * frequency;
        let slope = self.gamma_s + self.gamma_a;
        let tau_a_min = if xi >= self.gamma_s {
            None
        } else if slope <= 0.0 {
            Some(1.0)
        } else {
            Some((slope / (self.gamma_s - xi)).max(1.0))
        };
        ThesisForm {
            frequency,
            xi_star: xi,
            frequency_bound_denominator: c,
            tau_a_min,
            f_max: self.f_max(frequency),
        }
    }
}

/// The thesis-form numbers at one frequency.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ThesisForm {
    /// F (onsets/s).
    pub frequency: f64,
    /// `xi* = (2 ln mu + |gs + ga| Delta*) F`, so that (3.13) holds with equality.
    pub xi_star: f64,
    /// Denominator of (3.13): `2 ln mu + |gs + ga| Delta*`.
    pub frequency_bound_denominator: f64,
    /// (3.14) fixed: `tau_a > (gs + ga) / (gs - xi*)` (None: no duration works, xi* >= gs).
    pub tau_a_min: Option<f64>,
    /// `1 / tau_a_min` clipped: the admissible fraction.
    pub f_max: f64,
}

/// One (gs, mu, ga) the search tried.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Attempt {
    /// Posed gs.
    pub gamma_s: f64,
    /// Posed mu (1: single P).
    pub mu: f64,
    /// Posed ga.
    pub gamma_a: f64,
    /// Outcome: "verified", a solver status, or the failed check.
    pub outcome: String,
    /// Wall time (ms).
    pub solve_ms: f64,
}

/// Result of the search for one strategy.
#[derive(Debug, Clone, Serialize)]
pub struct SearchReport {
    /// How the LMIs were solved: "cascade" (per vehicle) or "joint".
    pub method: &'static str,
    /// Strategy.
    pub strategy: Strategy,
    /// T (s).
    pub control_dt: f64,
    /// Reduced state dimension.
    pub reduced_dim: usize,
    /// Block sizes of P.
    pub blocks: Vec<usize>,
    /// Spectral radius of the normal mode (from the diagonal blocks).
    pub rho_normal: f64,
    /// Spectral radius of the attacked mode.
    pub rho_attacked: f64,
    /// Supremum of gs: `-2 ln(rho_s) / T`.
    pub gamma_s_sup: f64,
    /// Infimum of ga: `2 ln(rho_a) / T`.
    pub gamma_a_inf: f64,
    /// Every verified certificate.
    pub certificates: Vec<Certificate>,
    /// Index of the one with the widest region (largest mean f_max over the frequencies).
    pub best: usize,
    /// Whether a single P (mu = 1) was verified.
    pub single_p_found: bool,
    /// Everything tried.
    pub attempts: Vec<Attempt>,
    /// LMI solves run.
    pub solves: usize,
    /// Whole search wall time (ms).
    pub search_ms: f64,
    /// Whether the time budget cut the search short.
    pub budget_exhausted: bool,
}

impl SearchReport {
    /// The certificate with the widest region.
    pub fn best(&self) -> &Certificate {
        &self.certificates[self.best]
    }

    /// `[F, f_max(F)]` of the best certificate.
    pub fn boundary(&self, frequencies: &[f64]) -> Vec<[f64; 2]> {
        let c = self.best();
        frequencies.iter().map(|&f| [f, c.f_max(f)]).collect()
    }

    /// `[F, max over certificates of f_max(F)]`: the union of the verified regions (each
    /// certificate is valid on its own).
    pub fn envelope(&self, frequencies: &[f64]) -> Vec<[f64; 2]> {
        frequencies
            .iter()
            .map(|&f| {
                let best = self
                    .certificates
                    .iter()
                    .map(|c| c.f_max(f))
                    .fold(0.0, f64::max);
                [f, best]
            })
            .collect()
    }
}

/// Eigenvalue modulus maximum over the diagonal blocks (exact for block-triangular maps,
/// whose dense spectra scatter). Falls back to the whole matrix when not block triangular.
pub fn spectral_radius(m: &DMatrix<f64>, blocks: &[Range<usize>]) -> Result<f64, CertificateError> {
    let triangular = super::modes::upper_block_residual(m, blocks) == 0.0;
    let parts: Vec<Range<usize>> = if triangular {
        blocks.to_vec()
    } else {
        std::iter::once(0..m.nrows()).collect()
    };
    let mut rho: f64 = 0.0;
    for r in parts {
        let b = m.view((r.start, r.start), (r.len(), r.len())).into_owned();
        let e = eigenvalues(&b).map_err(|e| CertificateError::NotVerified(e.to_string()))?;
        rho = e.iter().map(|z| z.norm()).fold(rho, f64::max);
    }
    Ok(rho)
}

/// Symmetric part.
fn sym(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}

/// Cholesky factor of a symmetric matrix, or an error naming it.
fn chol(m: &DMatrix<f64>, what: &str) -> Result<Cholesky<f64, nalgebra::Dyn>, CertificateError> {
    Cholesky::new(sym(m))
        .ok_or_else(|| CertificateError::NotVerified(format!("{what} is not positive definite")))
}

/// Largest eigenvalue of `L^-1 Q L^-T` for `P = L L'`.
fn generalized_max(
    l: &Cholesky<f64, nalgebra::Dyn>,
    q: &DMatrix<f64>,
) -> Result<f64, CertificateError> {
    let lm = l.l();
    let x = lm
        .solve_lower_triangular(&sym(q))
        .ok_or_else(|| CertificateError::NotVerified("singular Cholesky factor".into()))?;
    let y = lm
        .solve_lower_triangular(&x.transpose())
        .ok_or_else(|| CertificateError::NotVerified("singular Cholesky factor".into()))?;
    let e = SymmetricEigen::new(sym(&y)).eigenvalues;
    Ok(e.max())
}

fn eig_range(m: &DMatrix<f64>) -> (f64, f64) {
    let e = SymmetricEigen::new(sym(m)).eigenvalues;
    (e.min(), e.max())
}

/// Checks a candidate on the numbers: P > 0, both decay inequalities and both couplings, with a
/// round-off allowance that grows with the condition numbers.
#[allow(clippy::too_many_arguments)]
pub fn verify(
    ms: &DMatrix<f64>,
    ma: &DMatrix<f64>,
    ps: &DMatrix<f64>,
    pa: &DMatrix<f64>,
    gamma_s: f64,
    gamma_a: f64,
    mu: f64,
    t: f64,
) -> Result<Verification, CertificateError> {
    let n = ms.nrows() as f64;
    let (ps_lo, ps_hi) = eig_range(ps);
    let (pa_lo, pa_hi) = eig_range(pa);
    if !(ps_lo > 0.0 && pa_lo > 0.0) {
        return Err(CertificateError::NotVerified(format!(
            "P not positive definite (smallest eigenvalues {ps_lo:e}, {pa_lo:e})"
        )));
    }
    let cond_ps = ps_hi / ps_lo;
    let cond_pa = pa_hi / pa_lo;
    let ls = chol(ps, "Ps")?;
    let la = chol(pa, "Pa")?;
    let qs = ms.transpose() * ps * ms;
    let qa = ma.transpose() * pa * ma;
    let norm2 = |m: &DMatrix<f64>| SymmetricEigen::new(m.transpose() * m).eigenvalues.max();
    // Relative round-off of the generalised eigenvalues: ~ n eps cond(P) |M|^2, with room.
    let allowance =
        8.0 * n * f64::EPSILON * cond_ps.max(cond_pa) * (1.0 + norm2(ms).max(norm2(ma)));
    let normal_ratio = generalized_max(&ls, &qs)?;
    let attacked_ratio = generalized_max(&la, &qa)?;
    let mu_needed = generalized_max(&la, ps)?.max(generalized_max(&ls, pa)?);
    let cs = (-gamma_s * t).exp();
    let ca = (gamma_a * t).exp();
    if normal_ratio + allowance > cs {
        return Err(CertificateError::NotVerified(format!(
            "normal mode: ratio {normal_ratio:.9} + allowance {allowance:e} > exp(-gs T) = {cs:.9}"
        )));
    }
    if attacked_ratio + allowance > ca {
        return Err(CertificateError::NotVerified(format!(
            "attacked mode: ratio {attacked_ratio:.9} + allowance {allowance:e} > exp(ga T) = {ca:.9}"
        )));
    }
    // One P for both modes couples with mu = 1 exactly; two must leave room for round-off.
    if ps != pa {
        if mu_needed * (1.0 + allowance) > mu {
            return Err(CertificateError::NotVerified(format!(
                "coupling: needs mu {mu_needed:.9} (+ allowance {allowance:e}), posed {mu}"
            )));
        }
        chol(&(pa * mu - ps), "mu Pa - Ps")?;
        chol(&(ps * mu - pa), "mu Ps - Pa")?;
    }
    // Direct forms by Cholesky, too.
    let gap_s = ps * cs - &qs;
    let gap_a = pa * ca - &qa;
    chol(&gap_s, "exp(-gs T) Ps - Ms' Ps Ms")?;
    chol(&gap_a, "exp(ga T) Pa - Ma' Pa Ma")?;
    Ok(Verification {
        normal_ratio,
        attacked_ratio,
        mu_needed,
        allowance,
        cond_ps,
        cond_pa,
        normal_gap_min_eig: eig_range(&gap_s).0,
        attacked_gap_min_eig: eig_range(&gap_a).0,
    })
}

/// Block-diagonal matrix expression of per-block symmetric variables.
fn block_diag(vars: &[SymVar]) -> Result<MatExpr, LmiError> {
    let sizes: Vec<usize> = vars.iter().map(|v| v.dim()).collect();
    let exprs: Vec<MatExpr> = vars.iter().map(|v| v.expr()).collect();
    let zeros: Vec<Vec<MatExpr>> = sizes
        .iter()
        .map(|&r| sizes.iter().map(|&c| MatExpr::zeros(r, c)).collect())
        .collect();
    let rows: Vec<Vec<&MatExpr>> = (0..vars.len())
        .map(|i| {
            (0..vars.len())
                .map(|j| if i == j { &exprs[i] } else { &zeros[i][j] })
                .collect()
        })
        .collect();
    let refs: Vec<&[&MatExpr]> = rows.iter().map(|r| r.as_slice()).collect();
    MatExpr::block(&refs)
}

fn trace(e: &MatExpr) -> LinExpr {
    (0..e.rows()).fold(LinExpr::default(), |acc, i| {
        acc.plus(e.entry(i, i).unwrap_or(&LinExpr::default()))
    })
}

/// The block-diagonal LMIs of one mode pair (a reduced system, or part of one).
pub struct BlockLmi {
    strategy: Strategy,
    control_dt: f64,
    normal: DMatrix<f64>,
    attacked: DMatrix<f64>,
    blocks: Vec<usize>,
    options: SolveOptions,
    max_condition: f64,
    rate_slack: f64,
    mu_slack: f64,
    objective: Objective,
}

impl BlockLmi {
    /// LMIs for `reduced` with the search's normalisation.
    pub fn new(reduced: &Reduced, cfg: &CertificateConfig) -> Self {
        Self::for_pair(
            reduced.strategy,
            reduced.control_dt,
            reduced.normal.clone(),
            reduced.attacked.clone(),
            reduced.blocks.clone(),
            cfg,
        )
    }

    /// LMIs for the pair (`normal`, `attacked`) with one P block per entry of `blocks`.
    pub fn for_pair(
        strategy: Strategy,
        control_dt: f64,
        normal: DMatrix<f64>,
        attacked: DMatrix<f64>,
        blocks: Vec<usize>,
        cfg: &CertificateConfig,
    ) -> Self {
        Self {
            strategy,
            control_dt,
            normal,
            attacked,
            blocks,
            options: SolveOptions {
                max_iter: cfg.max_iter,
                // One solve never outlasts the search's whole budget (a single dense block,
                // as for bidirectional topologies, can take minutes).
                time_limit_s: cfg.time_budget_s,
                accept_almost_solved: true,
                ..SolveOptions::default()
            },
            max_condition: cfg.max_condition,
            rate_slack: cfg.rate_slack,
            mu_slack: cfg.mu_slack,
            objective: cfg.objective,
        }
    }

    /// One solve at (gs, ga, mu) (mu = 1: one P for both modes) and its verification.
    pub fn solve(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
    ) -> Result<Certificate, CertificateError> {
        let first = self.solve_with(gamma_s, gamma_a, mu, self.objective == Objective::MinTrace);
        match first {
            Err(CertificateError::Lmi(LmiError::Infeasible { .. })) | Ok(_) => first,
            Err(_) if self.objective == Objective::FeasibilityThenTrace => {
                self.solve_with(gamma_s, gamma_a, mu, true)
            }
            Err(_) => first,
        }
    }

    fn solve_with(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
        min_trace: bool,
    ) -> Result<Certificate, CertificateError> {
        let start = Instant::now();
        let t = self.control_dt;
        let single = mu == 1.0;
        let mut p = Problem::with_options(self.options);
        let ps_vars: Vec<SymVar> = self.blocks.iter().map(|&b| p.symmetric(b)).collect();
        let pa_vars: Vec<SymVar> = if single {
            ps_vars.clone()
        } else {
            self.blocks.iter().map(|&b| p.symmetric(b)).collect()
        };
        for v in ps_vars
            .iter()
            .chain(if single { [].iter() } else { pa_vars.iter() })
        {
            let e = v.expr();
            p.psd(&e, 1.0)?;
            // trace(P) <= max_condition implies P <= max_condition I at the cost of one row
            // instead of a second PSD cone (which doubled the KKT work).
            p.scalar_leq(trace(&e), self.max_condition)?;
        }
        if !single {
            for (s, a) in ps_vars.iter().zip(&pa_vars) {
                let posed = mu * (1.0 - self.mu_slack);
                p.psd(&a.expr().scale(posed).sub(&s.expr())?, 0.0)?;
                p.psd(&s.expr().scale(posed).sub(&a.expr())?, 0.0)?;
            }
        }
        let ps = block_diag(&ps_vars)?;
        let pa = if single {
            ps.clone()
        } else {
            block_diag(&pa_vars)?
        };
        // Posed tighter than reported by rate_slack, so the check below has a margin.
        let cs = (-(gamma_s + self.rate_slack) * t).exp();
        let ca = ((gamma_a - self.rate_slack) * t).exp();
        let decay = |m: &DMatrix<f64>, pe: &MatExpr, c: f64| -> Result<MatExpr, LmiError> {
            pe.premul(&m.transpose())?.postmul(m)?.sub(&pe.scale(c))
        };
        p.nsd(&decay(&self.normal, &ps, cs)?, 0.0)?;
        p.nsd(&decay(&self.attacked, &pa, ca)?, 0.0)?;
        let obj = if !min_trace {
            LinExpr::default()
        } else if single {
            trace(&ps)
        } else {
            trace(&ps).plus(&trace(&pa))
        };
        p.minimize(obj)?;
        let sol = p.solve()?;
        if std::env::var_os("PLATOON_CERT_DEBUG").is_some() {
            eprintln!(
                "solve gs {gamma_s} ga {gamma_a} mu {mu}: {:?} {:?}",
                sol.status, sol.stats
            );
        }
        Certificate::verified(
            self.strategy,
            t,
            (&self.normal, &self.attacked),
            (sol.eval(&ps)?, sol.eval(&pa)?),
            (gamma_s, gamma_a, mu),
            start,
            Vec::new(),
        )
    }
}

/// How a search solves its block-diagonal LMIs.
pub enum BlockSolver {
    /// One LMI over the whole reduced system.
    Joint(BlockLmi),
    /// Per-vehicle LMIs and exact weights (block lower-triangular modes only).
    Cascade(Cascade),
    /// Lyapunov-equation candidates (one dense block: the LMI would take minutes).
    Lyapunov(LyapunovCertificates),
}

/// A single P block larger than this is not posed as an LMI in the search (one interior-point
/// iteration at n = 36 takes tens of seconds): the Lyapunov candidates are used instead.
const MAX_DENSE_LMI_BLOCK: usize = 16;

impl BlockSolver {
    /// The cascade when `cfg.cascade` is set and the modes are block lower triangular.
    pub fn new(reduced: &Reduced, cfg: &CertificateConfig) -> Self {
        match cfg.cascade.then(|| Cascade::new(reduced, cfg)).flatten() {
            Some(c) => BlockSolver::Cascade(c),
            None if reduced.blocks.iter().any(|&b| b > MAX_DENSE_LMI_BLOCK) => {
                BlockSolver::Lyapunov(LyapunovCertificates::new(reduced, cfg))
            }
            None => BlockSolver::Joint(BlockLmi::new(reduced, cfg)),
        }
    }

    /// One verified solve at (gs, ga, mu).
    pub fn solve(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
    ) -> Result<Certificate, CertificateError> {
        match self {
            BlockSolver::Joint(l) => l.solve(gamma_s, gamma_a, mu),
            BlockSolver::Cascade(c) => c.solve(gamma_s, gamma_a, mu),
            BlockSolver::Lyapunov(l) => l.solve(gamma_s, gamma_a, mu),
        }
    }

    /// Name for reports.
    pub fn name(&self) -> &'static str {
        match self {
            BlockSolver::Joint(_) => "joint",
            BlockSolver::Cascade(_) => "cascade",
            BlockSolver::Lyapunov(_) => "lyapunov",
        }
    }
}

/// Status text of a failed attempt.
fn outcome(e: &CertificateError) -> String {
    match e {
        CertificateError::Lmi(LmiError::Infeasible { status, .. })
        | CertificateError::Lmi(LmiError::SolverFailed { status, .. })
        | CertificateError::Lmi(LmiError::Unbounded { status, .. }) => status.to_string(),
        other => other.to_string(),
    }
}

/// Searches (gs, mu) with bisection on ga for the widest verified region (module docs).
pub fn search(
    reduced: &Reduced,
    cfg: &CertificateConfig,
) -> Result<SearchReport, CertificateError> {
    cfg.validate()?;
    let start = Instant::now();
    let t = reduced.control_dt;
    let name = reduced.strategy.name();
    let blocks = reduced.block_ranges();
    let rho_s = spectral_radius(&reduced.normal, &blocks)?;
    let rho_a = spectral_radius(&reduced.attacked, &blocks)?;
    if rho_s.is_nan() || rho_s >= 1.0 {
        return Err(CertificateError::NormalUnstable {
            strategy: name,
            rho: rho_s,
        });
    }
    let gs_sup = -2.0 * rho_s.ln() / t;
    let ga_inf = 2.0 * rho_a.ln() / t;
    // A growth rate that any Pa with Ma' Pa Ma <= e^{ga T} Pa for Pa = I satisfies.
    let ma_norm = SymmetricEigen::new(reduced.attacked.transpose() * &reduced.attacked)
        .eigenvalues
        .max()
        .sqrt();
    let lmi = BlockSolver::new(reduced, cfg);
    // Pa = I needs at most ga = 2 ln |Ma| / T; a P shared with the normal mode (mu near 1) may
    // need more, which only the cheap cascade can afford to look for.
    let ga_cap = (2.0 * ma_norm.ln() / t).max(ga_inf + 1.0)
        + match lmi {
            BlockSolver::Cascade(_) | BlockSolver::Lyapunov(_) => 32.0,
            BlockSolver::Joint(_) => 1.0,
        };
    let mut report = SearchReport {
        method: lmi.name(),
        strategy: reduced.strategy,
        control_dt: t,
        reduced_dim: reduced.dim(),
        blocks: reduced.blocks.clone(),
        rho_normal: rho_s,
        rho_attacked: rho_a,
        gamma_s_sup: gs_sup,
        gamma_a_inf: ga_inf,
        certificates: Vec::new(),
        best: 0,
        single_p_found: false,
        attempts: Vec::new(),
        solves: 0,
        search_ms: 0.0,
        budget_exhausted: false,
    };
    let mut last_status = String::from("none");
    let lo0 = ga_inf + cfg.rate_slack;
    'grid: for &(frac, mu) in &cfg.grid {
        let gs = frac * gs_sup;
        let mut try_one = |ga: f64, report: &mut SearchReport| -> Option<Option<Certificate>> {
            if start.elapsed().as_secs_f64() > cfg.time_budget_s {
                report.budget_exhausted = true;
                return None;
            }
            let t0 = Instant::now();
            report.solves += 1;
            let (out, cert) = match lmi.solve(gs, ga, mu) {
                Ok(c) => ("verified".to_string(), Some(c)),
                Err(e) => (outcome(&e), None),
            };
            if cert.is_none() {
                last_status = out.clone();
            }
            report.attempts.push(Attempt {
                gamma_s: gs,
                mu,
                gamma_a: ga,
                outcome: out,
                solve_ms: t0.elapsed().as_secs_f64() * 1e3,
            });
            Some(cert)
        };
        // A feasible upper end: lo0 + 2, + 4, + 8, ... up to the cap.
        let mut lo = lo0;
        let mut step = 2.0;
        let mut best = None;
        while best.is_none() {
            let hi = (lo0 + step).min(ga_cap);
            match try_one(hi, &mut report) {
                None => break 'grid,
                Some(Some(c)) => best = Some(c),
                Some(None) => {
                    lo = hi;
                    if hi >= ga_cap {
                        break;
                    }
                    step *= 2.0;
                }
            }
        }
        let Some(mut best) = best else { continue };
        // Bisection on ga between the infeasible lo and the verified best.
        for _ in 0..cfg.bisection_steps {
            let ga = 0.5 * (lo + best.gamma_a);
            match try_one(ga, &mut report) {
                None => {
                    report.certificates.push(best);
                    break 'grid;
                }
                Some(Some(c)) => best = c,
                Some(None) => lo = ga,
            }
        }
        if mu == 1.0 {
            report.single_p_found = true;
        }
        let everything = cfg.frequencies.iter().all(|&f| best.f_max(f) >= 1.0);
        report.certificates.push(best);
        if everything {
            // Every fraction at every frequency: nothing wider to find.
            break;
        }
    }
    report.search_ms = start.elapsed().as_secs_f64() * 1e3;
    if report.certificates.is_empty() {
        return Err(CertificateError::Uncertifiable {
            strategy: name,
            solves: report.solves,
            last_status,
            reason: if report.budget_exhausted {
                "the time budget ran out before any certificate was verified".into()
            } else {
                format!(
                    "no verified (gs, ga, mu) with gs up to {:.3}/s, mu up to {:.0}, ga up to {ga_cap:.2}/s",
                    cfg.grid.iter().map(|g| g.0).fold(0.0, f64::max) * gs_sup,
                    cfg.grid.iter().map(|g| g.1).fold(1.0, f64::max)
                )
            },
        });
    }
    report.best = widest(&report.certificates, &cfg.frequencies);
    Ok(report)
}

/// Knobs of the single full-P attempt (mu = 1, one dense P for both modes).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FullPConfig {
    /// (gs, ga) targets in 1/s, tried in order until one verifies.
    pub targets: Vec<(f64, f64)>,
    /// Bisection steps on ga (towards its infimum) after a verified target.
    pub bisection_steps: usize,
    /// Wall-time budget of the whole attempt (s); each solve gets what is left.
    pub time_budget_s: f64,
    /// Balance Ms, Ma by an exact power-of-two diagonal similarity before posing.
    pub balance: bool,
    /// Interior-point iteration cap per solve.
    pub max_iter: u32,
    /// Try every target with per-vehicle block-diagonal P (cheap) before the dense P.
    pub block_diagonal_first: bool,
}

impl Default for FullPConfig {
    fn default() -> Self {
        Self {
            // The first is the point measured with cvxpy (NOTES-clarabel.md); the others ask less.
            targets: vec![(0.45, -1.51), (0.45, -1.0), (0.3, 0.0)],
            bisection_steps: 2,
            time_budget_s: 60.0,
            balance: true,
            max_iter: 100,
            block_diagonal_first: true,
        }
    }
}

/// Result of the single full-P attempt.
#[derive(Debug, Clone, Serialize)]
pub struct FullPReport {
    /// Every solve: posed rates, outcome, wall time.
    pub attempts: Vec<Attempt>,
    /// The best verified certificate (lowest ga), if any.
    #[serde(skip)]
    pub certificate: Option<Certificate>,
    /// Powers of two of the balancing similarity (empty: not balanced).
    pub balancing_log2: Vec<i32>,
    /// Whole attempt wall time (ms).
    pub search_ms: f64,
    /// Whether the time budget cut it short.
    pub budget_exhausted: bool,
}

/// Exact diagonal balancing (Osborne, powers of two) of the pair: D with `D^-1 M D` of
/// comparable row and column norms for `|Ms| + |Ma|`. Powers of two keep the similarity exact
/// in floating point, so a certificate of the balanced pair is one of the original pair.
pub fn balance_pair(ms: &DMatrix<f64>, ma: &DMatrix<f64>) -> Vec<i32> {
    let n = ms.nrows();
    let mut e = vec![0i32; n];
    let s = ms.abs() + ma.abs();
    for _ in 0..50 {
        let mut changed = false;
        for i in 0..n {
            let scale = |k: usize| 2f64.powi(e[k]);
            // Entry (i, j) of D^-1 S D is s_ij d_j / d_i.
            let (mut r, mut c) = (0.0, 0.0);
            for j in 0..n {
                if j != i {
                    r += s[(i, j)] * scale(j);
                    c += s[(j, i)] / scale(j);
                }
            }
            r /= scale(i);
            c *= scale(i);
            if r == 0.0 || c == 0.0 {
                continue;
            }
            // d_i -> 2 d_i halves the row sum and doubles the column sum.
            let mut f = 0i32;
            let (mut rr, mut cc) = (r, c);
            while rr > 2.0 * cc && f < 30 {
                rr /= 2.0;
                cc *= 2.0;
                f += 1;
            }
            while cc > 2.0 * rr && f > -30 {
                rr *= 2.0;
                cc /= 2.0;
                f -= 1;
            }
            if f != 0 && rr + cc < 0.95 * (r + c) {
                e[i] += f;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    e
}

/// `D^-1 M D` for `D = diag(2^e)` (exact).
pub fn similarity(m: &DMatrix<f64>, e: &[i32]) -> DMatrix<f64> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| {
        m[(i, j)] * 2f64.powi(e[j] - e[i])
    })
}

/// One dense-P solve of `P >= I`, `Ms' P Ms <= e^{-gs T} P`, `Ma' P Ma <= e^{ga T} P`
/// (rates tightened by `rate_slack`), minimum trace, then [`verify`] on the pair it was posed on.
fn full_p_solve(
    ms: &DMatrix<f64>,
    ma: &DMatrix<f64>,
    t: f64,
    gamma_s: f64,
    gamma_a: f64,
    rate_slack: f64,
    options: SolveOptions,
) -> Result<(DMatrix<f64>, Verification), CertificateError> {
    let n = ms.nrows();
    let mut p = Problem::with_options(options);
    let v = p.symmetric(n);
    let pe = v.expr();
    p.psd(&pe, 1.0)?;
    let cs = (-(gamma_s + rate_slack) * t).exp();
    let ca = ((gamma_a - rate_slack) * t).exp();
    let decay = |m: &DMatrix<f64>, c: f64| -> Result<MatExpr, LmiError> {
        pe.premul(&m.transpose())?.postmul(m)?.sub(&pe.scale(c))
    };
    p.nsd(&decay(ms, cs)?, 0.0)?;
    p.nsd(&decay(ma, ca)?, 0.0)?;
    p.minimize(trace(&pe))?;
    let sol = p.solve()?;
    if std::env::var_os("PLATOON_CERT_DEBUG").is_some() {
        eprintln!(
            "full P gs {gamma_s} ga {gamma_a}: {:?} {:?}",
            sol.status, sol.stats
        );
    }
    let pv = sol.sym(&v)?;
    let ver = verify(ms, ma, &pv, &pv, gamma_s, gamma_a, 1.0, t)?;
    Ok((pv, ver))
}

/// Single full-P attempt (mu = 1): the targets of `fcfg` in order, then bisection on ga below the
/// first verified one. Certificates are verified on the (exactly) balanced pair; the P reported
/// is stated in the balanced coordinates (`coordinate_scale_log2` = the balancing exponents).
pub fn single_p_full(
    reduced: &Reduced,
    cfg: &CertificateConfig,
    fcfg: &FullPConfig,
) -> Result<FullPReport, CertificateError> {
    cfg.validate()?;
    if fcfg.time_budget_s.is_nan() || fcfg.time_budget_s <= 0.0 || fcfg.targets.is_empty() {
        return Err(CertificateError::InvalidConfig(
            "full-P attempt needs targets and a positive time budget".into(),
        ));
    }
    let start = Instant::now();
    let t = reduced.control_dt;
    let e = if fcfg.balance {
        balance_pair(&reduced.normal, &reduced.attacked)
    } else {
        vec![0; reduced.dim()]
    };
    let ms = similarity(&reduced.normal, &e);
    let ma = similarity(&reduced.attacked, &e);
    let blocks = reduced.block_ranges();
    let ga_inf = 2.0 * spectral_radius(&reduced.attacked, &blocks)?.ln() / t;
    let mut report = FullPReport {
        attempts: Vec::new(),
        certificate: None,
        balancing_log2: if fcfg.balance { e.clone() } else { Vec::new() },
        search_ms: 0.0,
        budget_exhausted: false,
    };
    // The same pair, balanced, for the cheap per-vehicle block-diagonal single P (a diagonal
    // similarity keeps the block structure).
    let mut balanced = reduced.clone();
    balanced.normal = ms.clone();
    balanced.attacked = ma.clone();
    // Min trace on failure and a wider condition cap: these points sit near the boundary.
    let block_cfg = CertificateConfig {
        objective: Objective::FeasibilityThenTrace,
        max_condition: cfg.max_condition.max(1e10),
        ..cfg.clone()
    };
    let block = BlockLmi::new(&balanced, &block_cfg);
    let attempt =
        |gs: f64, ga: f64, dense: bool, report: &mut FullPReport| -> Option<Option<Certificate>> {
            let left = fcfg.time_budget_s - start.elapsed().as_secs_f64();
            if left <= 1.0 {
                report.budget_exhausted = true;
                return None;
            }
            let t0 = Instant::now();
            let res = if dense {
                let options = SolveOptions {
                    max_iter: fcfg.max_iter,
                    time_limit_s: left,
                    accept_almost_solved: true,
                    // clarabel's per-iteration log: these solves take tens of seconds.
                    verbose: std::env::var_os("PLATOON_CERT_DEBUG").is_some(),
                    ..SolveOptions::default()
                };
                full_p_solve(&ms, &ma, t, gs, ga, cfg.rate_slack, options)
            } else {
                block.solve(gs, ga, 1.0).map(|c| (c.ps, c.verification))
            };
            let solve_ms = t0.elapsed().as_secs_f64() * 1e3;
            let (out, cert) = match res {
                Ok((pb, verification)) => {
                    // Stated in the balanced coordinates it was verified in (like the
                    // cascade's): the reduced-coordinate P = D^-1 Pb D^-1 is just as valid but
                    // far worse conditioned for anyone re-checking it.
                    let c = Certificate {
                        strategy: reduced.strategy,
                        control_dt: t,
                        gamma_s: gs,
                        gamma_a: ga,
                        mu: 1.0,
                        delta_star: t,
                        single_p: true,
                        ps: pb.clone(),
                        pa: pb,
                        verification,
                        solve_ms,
                        coordinate_scale_log2: e.clone(),
                    };
                    ("verified".to_string(), Some(c))
                }
                Err(err) => (outcome(&err), None),
            };
            report.attempts.push(Attempt {
                gamma_s: gs,
                mu: 1.0,
                gamma_a: ga,
                outcome: format!("{}: {out}", if dense { "dense" } else { "block-diagonal" }),
                solve_ms,
            });
            Some(cert)
        };
    // Every target block-diagonal first (cheap), then dense.
    let structures: &[bool] = if fcfg.block_diagonal_first {
        &[false, true]
    } else {
        &[true]
    };
    'targets: for &dense in structures {
        for &(gs, ga) in &fcfg.targets {
            match attempt(gs, ga, dense, &mut report) {
                None => break 'targets,
                Some(None) => continue,
                Some(Some(c)) => {
                    let mut lo = ga_inf + cfg.rate_slack;
                    let mut best = c;
                    for _ in 0..fcfg.bisection_steps {
                        let mid = 0.5 * (lo + best.gamma_a);
                        match attempt(gs, mid, dense, &mut report) {
                            None => break,
                            Some(Some(c)) => best = c,
                            Some(None) => lo = mid,
                        }
                    }
                    report.certificate = Some(best);
                    break 'targets;
                }
            }
        }
    }
    report.search_ms = start.elapsed().as_secs_f64() * 1e3;
    Ok(report)
}

/// Index of the certificate with the largest summed f_max over `frequencies`; on ties the
/// earlier one (the cheaper structure, tried first).
fn widest(certificates: &[Certificate], frequencies: &[f64]) -> usize {
    let score = |c: &Certificate| -> f64 { frequencies.iter().map(|&f| c.f_max(f)).sum() };
    let mut best = 0;
    for (i, c) in certificates.iter().enumerate() {
        if score(c) > score(&certificates[best]) {
            best = i;
        }
    }
    best
}

/// Adds a verified full-P certificate to a block-diagonal search report (and re-picks the
/// best), so that `single_p_found` says whether any mu = 1 certificate was verified.
pub fn merge_full_p(report: &mut SearchReport, full: &FullPReport, frequencies: &[f64]) {
    if let Some(c) = &full.certificate {
        report.certificates.push(c.clone());
        report.single_p_found = true;
        report.best = widest(&report.certificates, frequencies);
    }
}

/// The reduced system's matrix of a mode (re-exported for reports).
pub fn mode_matrix(reduced: &Reduced, mode: Mode) -> &DMatrix<f64> {
    reduced.matrix(mode)
}

/// Status of an LMI error, if it came from a solve.
pub fn solver_status(e: &CertificateError) -> Option<Status> {
    match e {
        CertificateError::Lmi(LmiError::Infeasible { status, .. })
        | CertificateError::Lmi(LmiError::SolverFailed { status, .. })
        | CertificateError::Lmi(LmiError::Unbounded { status, .. }) => Some(*status),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cert(gs: f64, ga: f64, mu: f64) -> Certificate {
        Certificate {
            strategy: Strategy::Zero,
            control_dt: 0.01,
            gamma_s: gs,
            gamma_a: ga,
            mu,
            delta_star: 0.01,
            single_p: mu == 1.0,
            ps: DMatrix::identity(1, 1),
            pa: DMatrix::identity(1, 1),
            verification: Verification {
                normal_ratio: 0.0,
                attacked_ratio: 0.0,
                mu_needed: 1.0,
                allowance: 0.0,
                cond_ps: 1.0,
                cond_pa: 1.0,
                normal_gap_min_eig: 0.0,
                attacked_gap_min_eig: 0.0,
            },
            solve_ms: 0.0,
            coordinate_scale_log2: Vec::new(),
        }
    }

    #[test]
    fn f_max_is_the_edge_of_the_condition() {
        for c in [
            cert(1.0, 2.0, 10.0),
            cert(0.9, 1.2, 1.0),
            cert(0.5, -1.5, 3.0),
        ] {
            for f in [0.01, 0.05, 0.2, 0.5, 1.0] {
                let m = c.f_max(f);
                if m > 0.0 {
                    assert!(
                        c.admissible(f, 0.0) && c.admissible(f, 0.999 * m),
                        "{f} {m}"
                    );
                }
                if m < 1.0 {
                    assert!(!c.admissible(f, m + 1e-9), "{f} {m}");
                }
            }
        }
        // gs + ga < 0: every fraction or none, and |gs + ga| Delta* still costs per onset.
        let c = cert(0.5, -1.5, 1.0);
        assert_eq!(c.f_max(0.5), 1.0);
        assert!((c.onset_cost() - 0.01).abs() < 1e-15);
        let t = cert(1.0, 2.0, 10.0).thesis_form(0.05);
        assert!(t
            .tau_a_min
            .is_some_and(|tau| (1.0 / tau - t.f_max).abs() < 1e-12));
    }

    #[test]
    fn balancing_is_exact_and_evens_out_scales() {
        let ms = DMatrix::from_row_slice(3, 3, &[0.9, 1e6, 0.0, 1e-6, 0.9, 1e3, 0.0, 1e-3, 0.9]);
        let ma = ms.clone() * 1.01;
        let e = balance_pair(&ms, &ma);
        let b = similarity(&ms, &e);
        // Diagonal unchanged, off-diagonal pairs within a factor 4 of each other.
        for i in 0..3 {
            assert_eq!(b[(i, i)], ms[(i, i)]);
        }
        for (i, j) in [(0, 1), (1, 2)] {
            let r = b[(i, j)] / b[(j, i)];
            assert!(
                (0.25..=4.0).contains(&r),
                "({i},{j}) ratio {r}, exponents {e:?}"
            );
        }
        // Powers of two: mapping back is exact.
        let back = DMatrix::from_fn(3, 3, |i, j| b[(i, j)] * 2f64.powi(e[i] - e[j]));
        assert_eq!(back, ms);
    }

    #[test]
    fn verify_rejects_what_does_not_hold() {
        let ms = DMatrix::from_row_slice(2, 2, &[0.99, 0.01, 0.0, 0.98]);
        let ma = DMatrix::from_row_slice(2, 2, &[1.0, 0.01, 0.0, 1.0]);
        let p = DMatrix::identity(2, 2);
        let t = 0.01;
        // |Ms|^2 is about 0.9802 + coupling: a decay of 0.5/s (e^-0.005) does not hold with P = I
        // for Ma, and ga = 0 cannot hold for a Jordan block at 1.
        assert!(verify(&ms, &ma, &p, &p, 0.5, 0.0, 1.0, t).is_err());
        assert!(verify(&ms, &ma, &p, &p, 0.5, 3.0, 1.0, t).is_ok());
        let pa = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1.0, 4.0]));
        assert!(
            verify(&ms, &ma, &p, &pa, 0.5, 5.0, 2.0, t).is_err(),
            "mu 2 < 4"
        );
        assert!(verify(&ms, &ma, &p, &pa, 0.5, 5.0, 4.01, t).is_ok());
    }
}
