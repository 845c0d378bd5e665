//! The single full-P attempt (mu = 1, one P for both modes) on the pair balanced by an exact
//! power-of-two diagonal similarity `D^-1 M D`: every target with per-vehicle block-diagonal P
//! first (cheap), then one dense n x n P (three PSD cones; slow: at n = 54 one interior-point
//! iteration takes about 20 s on two cores), each verified on the balanced pair. A certificate
//! of the balanced pair is one of the reduced pair, `P = D^-1 Pb D^-1`.

use std::time::Instant;

use nalgebra::DMatrix;
use serde::Serialize;

use super::config::{CertificateConfig, Objective};
use super::error::CertificateError;
use super::joint::{decay, trace, BlockLmi};
use super::search::{outcome, widest};
use super::types::{Certificate, SearchAttempt, SearchReport};
use super::verify::{spectral_radius, verify, Verification};
use crate::analysis::modes::Reduced;
use crate::linalg::{balance_pair, similarity};
use crate::lmi::{Problem, SolveOptions};

/// Knobs of the single full-P attempt (mu = 1, one dense P for both modes).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FullPConfig {
    /// (gs, ga) targets in 1/s, tried in order until one verifies.
    pub targets: Vec<(f64, f64)>,
    /// Bisection steps on ga (towards its infimum) after a verified target.
    pub bisection_steps: usize,
    /// Solves of the whole attempt (a count, not seconds: the result is a function of the
    /// input alone).
    pub max_solves: usize,
    /// Largest n posed as one dense P: above it a solve cannot end within any sensible
    /// iteration cap (n = 54: about 20 s per iteration), so the dense stage is not started.
    pub max_dense_dim: usize,
    /// Balance Ms, Ma by an exact power-of-two diagonal similarity before posing.
    pub balance: bool,
    /// Interior-point iteration cap per dense solve.
    pub max_iter: u32,
    /// Try every target with per-vehicle block-diagonal P (cheap) before the dense P.
    pub block_diagonal_first: bool,
}

impl Default for FullPConfig {
    fn default() -> Self {
        Self {
            // The first is the point measured with cvxpy (docs/benchmarks.md, "Cross-check with cvxpy and Clarabel"); the others ask less.
            targets: vec![(0.45, -1.51), (0.45, -1.0), (0.3, 0.0)],
            bisection_steps: 2,
            // Every target in both structures and the bisection: never cut by default.
            max_solves: 12,
            max_dense_dim: 24,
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
    pub attempts: Vec<SearchAttempt>,
    /// The best verified certificate (lowest ga), if any.
    #[serde(skip)]
    pub certificate: Option<Certificate>,
    /// Powers of two of the balancing similarity (empty: not balanced).
    pub balancing_log2: Vec<i32>,
    /// Whole attempt wall time (ms).
    pub search_ms: f64,
    /// Whether the budget (solves, or the dense size cap) cut it short.
    pub budget_exhausted: bool,
}

/// One dense-P solve of `P >= I`, `Ms' P Ms <= e^{-gs T} P`, `Ma' P Ma <= e^{ga T} P`
/// (rates tightened by `rate_slack`), minimum trace, then [`verify`] on the pair it was posed on.
fn full_p_solve(
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    t: f64,
    (gamma_s, gamma_a): (f64, f64),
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
    p.nsd(&decay(ms, &pe, cs)?, 0.0)?;
    p.nsd(&decay(ma, &pe, ca)?, 0.0)?;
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

/// The balanced pair, its two solvers and the record of one full-P attempt.
struct FullPAttempt<'a> {
    reduced: &'a Reduced,
    rate_slack: f64,
    fcfg: &'a FullPConfig,
    exponents: Vec<i32>,
    ms: DMatrix<f64>,
    ma: DMatrix<f64>,
    block: BlockLmi,
    report: FullPReport,
}

impl<'a> FullPAttempt<'a> {
    /// The balanced pair of `reduced` and the block-diagonal LMI on it.
    fn new(reduced: &'a Reduced, cfg: &CertificateConfig, fcfg: &'a FullPConfig) -> Self {
        let exponents = if fcfg.balance {
            balance_pair(&reduced.normal, &reduced.attacked)
        } else {
            vec![0; reduced.dim()]
        };
        let ms = similarity(&reduced.normal, &exponents);
        let ma = similarity(&reduced.attacked, &exponents);
        // The same pair, balanced, for the cheap per-vehicle block-diagonal single P (a
        // diagonal similarity keeps the block structure).
        let mut balanced = reduced.clone();
        balanced.normal = ms.clone();
        balanced.attacked = ma.clone();
        // Min trace on failure and a wider condition cap: these points sit near the boundary.
        let block_cfg = CertificateConfig {
            objective: Objective::FeasibilityThenTrace,
            max_condition: cfg.max_condition.max(1e10),
            ..cfg.clone()
        };
        let report = FullPReport {
            attempts: Vec::new(),
            certificate: None,
            balancing_log2: if fcfg.balance {
                exponents.clone()
            } else {
                Vec::new()
            },
            search_ms: 0.0,
            budget_exhausted: false,
        };
        Self {
            reduced,
            rate_slack: cfg.rate_slack,
            fcfg,
            block: BlockLmi::new(&balanced, &block_cfg),
            exponents,
            ms,
            ma,
            report,
        }
    }

    /// One solve at (gs, ga), recorded; None when the budget stops the attempt.
    fn try_at(&mut self, gs: f64, ga: f64, dense: bool) -> Option<Option<Certificate>> {
        let structure = if dense { "dense" } else { "block-diagonal" };
        if self.report.attempts.len() >= self.fcfg.max_solves {
            self.report.budget_exhausted = true;
            return None;
        }
        let n = self.ms.nrows();
        if dense && n > self.fcfg.max_dense_dim {
            self.report.budget_exhausted = true;
            self.record(
                gs,
                ga,
                format!(
                    "{structure}: not started (n = {n} > max_dense_dim = {})",
                    self.fcfg.max_dense_dim
                ),
                0.0,
            );
            return None;
        }
        let t0 = Instant::now();
        let res = if dense {
            let options = SolveOptions {
                max_iter: self.fcfg.max_iter,
                accept_almost_solved: true,
                // clarabel's per-iteration log: these solves take tens of seconds.
                verbose: std::env::var_os("PLATOON_CERT_DEBUG").is_some(),
                ..SolveOptions::default()
            };
            let t = self.reduced.control_dt;
            full_p_solve((&self.ms, &self.ma), t, (gs, ga), self.rate_slack, options)
        } else {
            self.block
                .solve(gs, ga, 1.0)
                .map(|c| (c.ps, c.verification))
        };
        let solve_ms = t0.elapsed().as_secs_f64() * 1e3;
        let (out, cert) = match res {
            Ok((pb, verification)) => (
                "verified".to_string(),
                Some(self.certificate(gs, ga, pb, verification, solve_ms)),
            ),
            Err(err) => (outcome(&err), None),
        };
        self.record(gs, ga, format!("{structure}: {out}"), solve_ms);
        Some(cert)
    }

    /// Appends one attempt to the report.
    fn record(&mut self, gamma_s: f64, gamma_a: f64, outcome: String, solve_ms: f64) {
        self.report.attempts.push(SearchAttempt {
            gamma_s,
            mu: 1.0,
            gamma_a,
            outcome,
            solve_ms,
        });
    }

    /// A verified single P, stated in the balanced coordinates it was verified in (like the
    /// cascade's): the reduced-coordinate `P = D^-1 Pb D^-1` is just as valid but far worse
    /// conditioned for anyone re-checking it.
    fn certificate(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        pb: DMatrix<f64>,
        verification: Verification,
        solve_ms: f64,
    ) -> Certificate {
        let t = self.reduced.control_dt;
        Certificate {
            strategy: self.reduced.strategy,
            control_dt: t,
            gamma_s,
            gamma_a,
            mu: 1.0,
            delta_star: t,
            single_p: true,
            ps: pb.clone(),
            pa: pb,
            verification,
            solve_ms,
            coordinate_scale_log2: self.exponents.clone(),
            window: None,
            clock: None,
        }
    }

    /// Bisection on ga from the verified `best` down towards `lo`.
    fn lower_ga(&mut self, gs: f64, lo: f64, best: Certificate, dense: bool) -> Certificate {
        let (mut lo, mut best) = (lo, best);
        for _ in 0..self.fcfg.bisection_steps {
            let mid = 0.5 * (lo + best.gamma_a);
            match self.try_at(gs, mid, dense) {
                None => break,
                Some(Some(c)) => best = c,
                Some(None) => lo = mid,
            }
        }
        best
    }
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
    if fcfg.max_solves == 0 || fcfg.targets.is_empty() {
        return Err(CertificateError::InvalidConfig(
            "full-P attempt needs targets and a positive solve budget".into(),
        ));
    }
    let start = Instant::now();
    let t = reduced.control_dt;
    let ga_inf = 2.0 * spectral_radius(&reduced.attacked, &reduced.block_ranges())?.ln() / t;
    let mut attempt = FullPAttempt::new(reduced, cfg, fcfg);
    // Every target block-diagonal first (cheap), then dense.
    let structures: &[bool] = if fcfg.block_diagonal_first {
        &[false, true]
    } else {
        &[true]
    };
    'targets: for &dense in structures {
        for &(gs, ga) in &fcfg.targets {
            match attempt.try_at(gs, ga, dense) {
                None => break 'targets,
                Some(None) => continue,
                Some(Some(c)) => {
                    let best = attempt.lower_ga(gs, ga_inf + cfg.rate_slack, c, dense);
                    attempt.report.certificate = Some(best);
                    break 'targets;
                }
            }
        }
    }
    let mut report = attempt.report;
    report.search_ms = start.elapsed().as_secs_f64() * 1e3;
    Ok(report)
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
