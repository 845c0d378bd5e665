//! The joint solver: the block-diagonal LMIs of one mode pair (a whole reduced system, or one
//! vehicle's diagonal blocks in the cascade), posed directly (no Schur complement) with
//! `P >= I`, `trace P <= max_condition`, and verified on the numbers.

use nalgebra::DMatrix;

use super::config::{CertificateConfig, Objective};
use super::error::CertificateError;
use super::solver::CertificateSolver;
use super::types::Certificate;
use crate::analysis::modes::Reduced;
use crate::core::Strategy;
use crate::lmi::{LinExpr, LmiError, MatExpr, Problem, SolveOptions, SymVar};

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

/// Trace of a square matrix expression.
pub(super) fn trace(e: &MatExpr) -> LinExpr {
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
                // Iterations bound one solve (blocks larger than the search poses as LMIs go
                // to the Lyapunov candidates: see `solver::MAX_DENSE_LMI_BLOCK`).
                max_iter: cfg.max_iter,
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

    /// One solve with or without the trace objective, verified.
    fn solve_with(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
        min_trace: bool,
    ) -> Result<Certificate, CertificateError> {
        let posed = self.pose(gamma_s, gamma_a, mu, min_trace)?;
        let sol = posed.problem.solve()?;
        if std::env::var_os("PLATOON_CERT_DEBUG").is_some() {
            eprintln!(
                "solve gs {gamma_s} ga {gamma_a} mu {mu}: {:?} {:?}",
                sol.status, sol.stats
            );
        }
        Certificate::verified(
            self.strategy,
            self.control_dt,
            (&self.normal, &self.attacked),
            (sol.eval(&posed.ps)?, sol.eval(&posed.pa)?),
            (gamma_s, gamma_a, mu),
            Vec::new(),
        )
    }

    /// The LMI problem at (gs, ga, mu): normalised P's, couplings, both decay inequalities.
    fn pose(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
        min_trace: bool,
    ) -> Result<PosedLmi, LmiError> {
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
            let posed = mu * (1.0 - self.mu_slack);
            for (s, a) in ps_vars.iter().zip(&pa_vars) {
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
        // Posed tighter than reported by rate_slack, so the check has a margin.
        let cs = (-(gamma_s + self.rate_slack) * t).exp();
        let ca = ((gamma_a - self.rate_slack) * t).exp();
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
        Ok(PosedLmi { problem: p, ps, pa })
    }
}

impl CertificateSolver for BlockLmi {
    fn name(&self) -> &'static str {
        "joint"
    }

    fn ga_headroom(&self) -> f64 {
        // Seconds per solve: the search does not look far above what Pa = I needs.
        1.0
    }

    fn solve(&self, gamma_s: f64, gamma_a: f64, mu: f64) -> Result<Certificate, CertificateError> {
        BlockLmi::solve(self, gamma_s, gamma_a, mu)
    }
}

/// A posed block-diagonal LMI and the block-diagonal expressions of its P's.
struct PosedLmi {
    problem: Problem,
    ps: MatExpr,
    pa: MatExpr,
}

/// `M' P M - c P` (<= 0 is the decay inequality `M' P M <= c P`).
pub(super) fn decay(m: &DMatrix<f64>, pe: &MatExpr, c: f64) -> Result<MatExpr, LmiError> {
    pe.premul(&m.transpose())?.postmul(m)?.sub(&pe.scale(c))
}
