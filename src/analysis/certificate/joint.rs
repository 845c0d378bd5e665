//! The joint solver: the block-diagonal LMIs of one mode pair (a whole reduced system, or one
//! vehicle's diagonal blocks in the cascade), posed directly (no Schur complement) with
//! `P >= I`, `trace P <= max_condition`, and verified on the numbers.
//!
//! **Whitened retry.** Near the normal mode's rate supremum the set of `Ps` shrinks to a thin
//! sliver in the pair's own coordinates and interior-point solves end `NumericalError` (hold
//! on the thesis platoon: every solve above gs = 0.94 gs_sup at mu = 10). A single-block pair
//! therefore keeps a second formulation in the coordinates `w = L' z` of `P_L = L L'`, the
//! Lyapunov solution of `Ms' P Ms = c (P - I)` at [`WHITEN_FRACTION`] of that supremum, where
//! `Ms` is nearly a contraction and `P` near the identity. A solve that fails in the own
//! coordinates is retried there; the solution is mapped back, `P = L P_w L'`, and verified on
//! the pair itself like every other (nothing about the mapping is trusted). If that fails too,
//! once more in coordinates balanced between both modes (`Whitened::balanced`): at large mu
//! and small ga (hold at F = 0.05: mu ~ 200, ga ~ 0.29) the sought `Pa` is the ill-conditioned
//! one, which neither of the first two coordinate systems accounts for.

use nalgebra::{DMatrix, SymmetricEigen};

use super::config::{CertificateConfig, Objective};
use super::error::CertificateError;
use super::solver::CertificateSolver;
use super::types::Certificate;
use super::verify::spectral_radius;
use crate::analysis::modes::Reduced;
use crate::core::Strategy;
use crate::linalg::{discrete_lyapunov, sym};
use crate::lmi::{LinExpr, LmiError, MatExpr, Problem, SolveOptions, SymVar};

/// Rate of the whitening Lyapunov solution, as a fraction of the normal mode's supremum:
/// close enough to it that `Ms` is nearly a contraction in the whitened coordinates, far enough
/// that `P_L` stays well conditioned (at 0.94 and above, the mapped-back P needs a round-off
/// allowance larger than the rate slack; at 0.83 large-mu solves still succeed).
pub const WHITEN_FRACTION: f64 = 0.83;

/// The whitened coordinates of a single-block pair: `L` (`P_L = L L'`) and both modes in them.
struct Whitened {
    l: DMatrix<f64>,
    normal: DMatrix<f64>,
    attacked: DMatrix<f64>,
}

impl Whitened {
    /// `P_L` of the normal mode: the Lyapunov solution of `Ms' P Ms = c (P - I)` at
    /// [`WHITEN_FRACTION`] of its rate supremum; None when `Ms` is not Schur stable.
    fn normal_lyapunov(normal: &DMatrix<f64>) -> Option<DMatrix<f64>> {
        let n = normal.nrows();
        // One block: the whole state.
        let rho = spectral_radius(normal, std::slice::from_ref(&(0..n))).ok()?;
        if !(rho > 0.0 && rho < 1.0) {
            return None;
        }
        // c = rho^(2 WHITEN_FRACTION): the rate WHITEN_FRACTION * (-2 ln rho / T).
        discrete_lyapunov(normal, rho.powf(2.0 * WHITEN_FRACTION))
    }

    /// The pair in the coordinates `w = L' z` of `P_L = L L'`, `M_w = L' M L^-T`; None when
    /// the factorisation fails (no retry then).
    fn with(pl: &DMatrix<f64>, normal: &DMatrix<f64>, attacked: &DMatrix<f64>) -> Option<Self> {
        let n = normal.nrows();
        let l = nalgebra::Cholesky::new(sym(pl))?.l();
        let l_inv_t = l
            .transpose()
            .solve_upper_triangular(&DMatrix::identity(n, n))?;
        Some(Self {
            normal: l.transpose() * normal * &l_inv_t,
            attacked: l.transpose() * attacked * &l_inv_t,
            l,
        })
    }

    /// Coordinates balanced between both modes: `P_L` the sum of the normal mode's
    /// [`Self::normal_lyapunov`] and the attacked mode's Lyapunov solution at the posed rate
    /// `ca = exp(ga T)`, each scaled to unit trace. Near the attacked mode's rate infimum (a
    /// Jordan block at 1 for `hold`) the sought `Pa` is itself ill-conditioned in the pair's
    /// own coordinates and in the normal mode's whitened ones; here neither P is far from I.
    fn balanced(
        normal_pl: &DMatrix<f64>,
        normal: &DMatrix<f64>,
        attacked: &DMatrix<f64>,
        ca: f64,
    ) -> Option<Self> {
        let pa_l = discrete_lyapunov(attacked, ca)?;
        let unit = |p: &DMatrix<f64>| p / p.trace();
        Self::with(&(unit(normal_pl) + unit(&pa_l)), normal, attacked)
    }

    /// `L P_w L'` for both P's: whitened-coordinate P's in the pair's own coordinates.
    fn back(&self, ps_w: &DMatrix<f64>, pa_w: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
        let ps = sym(&(&self.l * ps_w * self.l.transpose()));
        let pa = sym(&(&self.l * pa_w * self.l.transpose()));
        (ps, pa)
    }
}

/// Both P's scaled together so that the smaller of their smallest eigenvalues is 1 (a
/// certificate stays one under a common positive factor). A feasibility solve's scale is
/// arbitrary (`P >= I` only bounds it from below, and a whitened solve's bound is about other
/// coordinates), and a cascade stacks the blocks of several vehicles into one P whose condition
/// number, hence the verification's round-off allowance, spans all of them.
fn normalised((ps, pa): (DMatrix<f64>, DMatrix<f64>)) -> (DMatrix<f64>, DMatrix<f64>) {
    let low = |p: &DMatrix<f64>| SymmetricEigen::new(p.clone()).eigenvalues.min();
    let scale = low(&ps).min(low(&pa));
    if scale.is_finite() && scale > 0.0 {
        (ps / scale, pa / scale)
    } else {
        (ps, pa)
    }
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
    /// The whitened retry of a single-block pair (none for several blocks: a dense `L` would
    /// couple them).
    whitened: Option<Whitened>,
    /// The normal mode's `P_L` of that retry, for the second, balanced retry.
    normal_pl: Option<DMatrix<f64>>,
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
        let normal_pl = if blocks.len() == 1 {
            Whitened::normal_lyapunov(&normal)
        } else {
            None
        };
        let whitened = normal_pl
            .as_ref()
            .and_then(|pl| Whitened::with(pl, &normal, &attacked));
        Self {
            strategy,
            control_dt,
            normal,
            attacked,
            blocks,
            whitened,
            normal_pl,
            options: cfg.lmi_options(),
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

    /// One solve with or without the trace objective, verified; on failure retried in the
    /// whitened coordinates (module docs), and the first error returned if that fails too.
    fn solve_with(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
        min_trace: bool,
    ) -> Result<Certificate, CertificateError> {
        let own = (&self.normal, &self.attacked);
        let first = self.solve_in(own, gamma_s, gamma_a, mu, min_trace, |ps, pa| {
            (ps.clone(), pa.clone())
        });
        let Err(_) = first else { return first };
        let retry = |w: &Whitened| {
            self.solve_in(
                (&w.normal, &w.attacked),
                gamma_s,
                gamma_a,
                mu,
                min_trace,
                |ps, pa| w.back(ps, pa),
            )
        };
        let Some(w) = &self.whitened else {
            return first;
        };
        let second = retry(w);
        let Err(_) = second else { return second };
        // The balanced coordinates depend on the posed ga: built per solve (a small block).
        let ca = ((gamma_a - self.rate_slack) * self.control_dt).exp();
        let balanced = self
            .normal_pl
            .as_ref()
            .and_then(|pl| Whitened::balanced(pl, &self.normal, &self.attacked, ca));
        match balanced {
            Some(b) => retry(&b).or(first),
            None => first,
        }
    }

    /// One solve posed on `modes` (the pair itself or its whitened form), its P's mapped to the
    /// pair's own coordinates by `back` (Ps, Pa -> Ps, Pa), verified there.
    fn solve_in(
        &self,
        modes: (&DMatrix<f64>, &DMatrix<f64>),
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
        min_trace: bool,
        back: impl Fn(&DMatrix<f64>, &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>),
    ) -> Result<Certificate, CertificateError> {
        let posed = self.pose(modes, gamma_s, gamma_a, mu, min_trace)?;
        let sol = posed.problem.solve()?;
        if std::env::var_os("PLATOON_CERT_DEBUG").is_some() {
            eprintln!(
                "solve gs {gamma_s} ga {gamma_a} mu {mu}: {:?} {:?}",
                sol.status, sol.stats
            );
        }
        let (ps, pa) = normalised(back(&sol.eval(&posed.ps)?, &sol.eval(&posed.pa)?));
        Certificate::verified(
            self.strategy,
            self.control_dt,
            (&self.normal, &self.attacked),
            (ps, pa),
            (gamma_s, gamma_a, mu),
            Vec::new(),
        )
    }

    /// The LMI problem at (gs, ga, mu): normalised P's, couplings, both decay inequalities.
    fn pose(
        &self,
        (normal, attacked): (&DMatrix<f64>, &DMatrix<f64>),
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
        p.nsd(&decay(normal, &ps, cs)?, 0.0)?;
        p.nsd(&decay(attacked, &pa, ca)?, 0.0)?;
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
