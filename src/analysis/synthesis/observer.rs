//! The observer gain G (dual LMI on (A, C)): `A' P + P A - C' W' - W C + 2 alpha_o P <= 0`,
//! `G = P^-1 W` (module docs of [`super`]).

use nalgebra::DMatrix;

use super::error::SynthesisError;
use super::gain::{synthesise_gain, Check, DesignedGain, GainDesign};
use super::model::{check_c, models, Model, NORM_TOL};
use super::spectrum::{max_re, observer_eigenvalues, pairs, pbh_defect};
use super::types::{ObserverGain, SynthesisConfig};
use crate::linalg::spectral_norm;
use crate::lmi::{LmiError, MatExpr, Problem, SolveStats, Status};

/// The observer LMIs of one platoon: models, the output matrix and the knobs.
struct ObserverDesign<'a> {
    models: Vec<Model>,
    c: &'a DMatrix<f64>,
    kappa: f64,
    margin: f64,
    tol: f64,
}

impl GainDesign for ObserverDesign<'_> {
    const WHAT: &'static str = "observer";

    fn gain_bound(&self) -> f64 {
        self.kappa
    }

    fn check_modes(&self, alpha: f64) -> Result<(), SynthesisError> {
        for m in &self.models {
            if let Some(mu) = pbh_defect(&m.a, self.c, true, alpha)? {
                return Err(SynthesisError::NotObservable {
                    tau: m.tau,
                    re: mu.re,
                    im: mu.im,
                });
            }
        }
        Ok(())
    }

    fn solve_at(&self, alpha: f64) -> Result<(DMatrix<f64>, SolveStats), LmiError> {
        observer_at(&self.models, self.c, alpha, self.kappa, self.margin)
    }

    fn check(&self, g: &DMatrix<f64>, alpha: f64) -> Result<Check, SynthesisError> {
        check_observer(&self.models, self.c, g, alpha, self.kappa, self.tol)
    }
}

/// Solve the observer LMI at one decay rate; returns G = P^-1 W.
fn observer_at(
    models: &[Model],
    c: &DMatrix<f64>,
    alpha: f64,
    kappa: f64,
    margin: f64,
) -> Result<(DMatrix<f64>, SolveStats), LmiError> {
    let m_out = c.nrows();
    let mut p = Problem::new();
    let pv = p.symmetric(3);
    let wv = p.matrix(3, m_out);
    let (pm, w) = (pv.expr(), wv.expr());
    // P >= I fixes the scale and, with the Schur block, gives |G| <= kappa; the variable is
    // W / kappa for the same scaling reason as in the controller LMI.
    p.psd(&pm, 1.0)?;
    let eye = MatExpr::identity(m_out);
    p.psd(&MatExpr::block2(&eye, &w.transpose(), &w, &pm)?, 0.0)?;
    let wc = w.postmul(&(c * kappa))?.plus_transpose()?;
    for m in models {
        let lmi = MatExpr::lyapunov(&m.a.transpose(), &pm)?
            .sub(&wc)?
            .add(&pm.scale(2.0 * alpha))?;
        p.nsd(&lmi, margin)?;
    }
    let sol = p.solve()?;
    let ps = sol.sym(&pv)?;
    let ws = sol.mat(&wv)?;
    let chol = ps.cholesky().ok_or(LmiError::SolverFailed {
        status: Status::NumericalError,
        stats: sol.stats,
    })?;
    Ok((chol.solve(&ws) * kappa, sol.stats))
}

/// Observer eigenvalues of G over every tau, |G|, and a reason to reject G if any A - G C
/// decays slower than alpha (within tol) or |G| exceeds kappa.
fn check_observer(
    models: &[Model],
    c: &DMatrix<f64>,
    g: &DMatrix<f64>,
    alpha: f64,
    kappa: f64,
    tol: f64,
) -> Result<Check, SynthesisError> {
    if !g.iter().all(|v| v.is_finite()) {
        return Ok(Check::reject(f64::NAN, format!("non-finite G {g}")));
    }
    let norm = spectral_norm(g)?;
    if norm > kappa * (1.0 + NORM_TOL) {
        let why = format!("|G| = {norm} exceeds the bound {kappa}");
        return Ok(Check::reject(norm, why));
    }
    Check::decay(
        norm,
        alpha,
        tol,
        models.iter().map(|m| m.tau),
        |&tau| observer_eigenvalues(tau, g, c),
        |&tau, worst| {
            format!(
                "A - G C has an eigenvalue with real part {worst} > -alpha_o = {} (tau = {tau})",
                -alpha
            )
        },
    )
}

/// Synthesise the observer gain G for output matrix C (m x 3) and time constants `taus`.
pub fn synthesise_observer(
    taus: &[f64],
    c: &DMatrix<f64>,
    cfg: &SynthesisConfig,
) -> Result<ObserverGain, SynthesisError> {
    cfg.validate()?;
    check_c(c)?;
    let design = ObserverDesign {
        models: models(taus)?,
        c,
        kappa: cfg.observer_gain_bound,
        margin: cfg.lmi_margin,
        tol: cfg.verify_tol,
    };
    let DesignedGain { bisection, check } = synthesise_gain(&design, cfg.observer_alpha, cfg)?;
    let g = &bisection.value;
    Ok(ObserverGain {
        g: (0..g.ncols())
            .map(|j| [g[(0, j)], g[(1, j)], g[(2, j)]])
            .collect(),
        observer_alpha: bisection.alpha,
        alpha_capped: bisection.capped,
        observer_gain_bound: design.kappa,
        g_norm: check.norm,
        taus: design.models.iter().map(|m| m.tau).collect(),
        max_real_part: max_re(&check.eigs),
        observer_eigenvalues: pairs(&check.eigs),
        solves: bisection.solves,
        rejected_solves: bisection.rejected,
        iterations: bisection.iterations,
        solve_ms: bisection.solve_ms,
    })
}
