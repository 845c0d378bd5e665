//! The controller gain K (thesis 3.38): `A X + X A' + lambda (B Y + Y' B') + 2 alpha X <= 0`
//! per constrained eigenvalue of H, `K = Y X^-1` (module docs of [`super`]).

use nalgebra::{Complex, DMatrix};

use super::error::SynthesisError;
use super::gain::{synthesise_gain, Check, DesignedGain, GainDesign};
use super::model::{models, Model, NORM_TOL};
use super::spectrum::topology_spectrum;
use super::spectrum::{closed_loop_eigenvalues, constrained_lambdas, max_re, pairs, pbh_defect};
use super::types::{ControllerGain, SynthesisConfig};
use crate::lmi::{LmiError, MatExpr, Problem, SolveStats, Status};

/// The controller LMIs of one platoon: models, the spectrum of H and the knobs.
struct ControllerDesign {
    models: Vec<Model>,
    spec: Vec<Complex<f64>>,
    lambdas: Vec<Complex<f64>>,
    kappa: f64,
    margin: f64,
    tol: f64,
}

impl GainDesign for ControllerDesign {
    const WHAT: &'static str = "controller";

    fn gain_bound(&self) -> f64 {
        self.kappa
    }

    fn check_modes(&self, alpha: f64) -> Result<(), SynthesisError> {
        for m in &self.models {
            if let Some(mu) = pbh_defect(&m.a, &m.b, false, alpha)? {
                return Err(SynthesisError::NotStabilisable {
                    tau: m.tau,
                    re: mu.re,
                    im: mu.im,
                });
            }
        }
        Ok(())
    }

    fn solve_at(&self, alpha: f64) -> Result<(DMatrix<f64>, SolveStats), LmiError> {
        controller_at(&self.models, &self.lambdas, alpha, self.kappa, self.margin)
    }

    fn check(&self, k: &DMatrix<f64>, alpha: f64) -> Result<Check, SynthesisError> {
        check_controller(&self.models, &self.spec, k, alpha, self.kappa, self.tol)
    }
}

/// Solve the controller LMI at one decay rate; returns K = Y X^-1.
fn controller_at(
    models: &[Model],
    lambdas: &[Complex<f64>],
    alpha: f64,
    kappa: f64,
    margin: f64,
) -> Result<(DMatrix<f64>, SolveStats), LmiError> {
    let mut p = Problem::new();
    let xv = p.symmetric(3);
    let yv = p.matrix(1, 3);
    let (x, y) = (xv.expr(), yv.expr());
    // X >= I fixes the scale of the homogeneous decay LMI and makes |K| <= kappa follow.
    // The variable is Y / kappa (so the bound block is [[1, Y/kappa], [., X]]): with
    // kappa^2 in the block, small bounds left clarabel unable to certify infeasibility.
    p.psd(&x, 1.0)?;
    let one = MatExpr::identity(1);
    p.psd(&MatExpr::block2(&one, &y, &y.transpose(), &x)?, 0.0)?;
    for m in models {
        let base = MatExpr::lyapunov(&m.a, &x)?.add(&x.scale(2.0 * alpha))?;
        let by = y.premul(&(&m.b * kappa))?;
        let sym = by.plus_transpose()?;
        let skew = by.minus_transpose()?;
        for l in lambdas {
            let mr = base.add(&sym.scale(l.re))?;
            if l.im == 0.0 {
                p.nsd(&mr, margin)?;
            } else {
                // Real embedding of Mr + i Mi, Mi = b (BY - Y'B').
                let mi = skew.scale(l.im);
                p.nsd(&MatExpr::block2(&mr, &mi.scale(-1.0), &mi, &mr)?, margin)?;
            }
        }
    }
    let sol = p.solve()?;
    let xs = sol.sym(&xv)?;
    let ys = sol.mat(&yv)?;
    // X >= I, so the Cholesky factor exists unless the solve is garbage.
    let chol = xs.cholesky().ok_or(LmiError::SolverFailed {
        status: Status::NumericalError,
        stats: sol.stats,
    })?;
    Ok((ys * chol.inverse() * kappa, sol.stats))
}

/// Closed-loop eigenvalues of K over every (tau, lambda), and a reason to reject K if any
/// block decays slower than alpha (within tol) or |K| exceeds kappa.
fn check_controller(
    models: &[Model],
    spec: &[Complex<f64>],
    k: &DMatrix<f64>,
    alpha: f64,
    kappa: f64,
    tol: f64,
) -> Result<Check, SynthesisError> {
    if k.shape() != (1, 3) || !k.iter().all(|v| v.is_finite()) {
        return Ok(Check::reject(
            f64::NAN,
            format!("K = {k} is not a finite 1x3 gain"),
        ));
    }
    let norm = k.norm();
    if norm > kappa * (1.0 + NORM_TOL) {
        let why = format!("|K| = {norm} exceeds the bound {kappa}");
        return Ok(Check::reject(norm, why));
    }
    let kk = [k[(0, 0)], k[(0, 1)], k[(0, 2)]];
    let blocks = models
        .iter()
        .flat_map(|m| spec.iter().map(move |&l| (m.tau, l)));
    Check::decay(
        norm,
        alpha,
        tol,
        blocks,
        |&(tau, l)| closed_loop_eigenvalues(tau, &kk, l, 1.0),
        |&(tau, l), worst| {
            format!(
                "A + lambda B K has an eigenvalue with real part {worst} > -alpha = {} \
                 (tau = {tau}, lambda = {l})",
                -alpha
            )
        },
    )
}

/// Synthesise K for topology H and vehicle time constants `taus` (one LMI per pair).
pub fn synthesise_controller(
    h: &DMatrix<f64>,
    taus: &[f64],
    cfg: &SynthesisConfig,
) -> Result<ControllerGain, SynthesisError> {
    cfg.validate()?;
    let models = models(taus)?;
    let spec = topology_spectrum(h)?;
    let design = ControllerDesign {
        lambdas: constrained_lambdas(&spec),
        models,
        spec,
        kappa: cfg.gain_bound,
        margin: cfg.lmi_margin,
        tol: cfg.verify_tol,
    };
    let DesignedGain { bisection, check } = synthesise_gain(&design, cfg.alpha, cfg)?;
    let k = &bisection.value;
    Ok(ControllerGain {
        k: [k[(0, 0)], k[(0, 1)], k[(0, 2)]],
        alpha: bisection.alpha,
        alpha_capped: bisection.capped,
        gain_bound: design.kappa,
        k_norm: check.norm,
        taus: design.models.iter().map(|m| m.tau).collect(),
        lambdas: pairs(&design.spec),
        max_real_part: max_re(&check.eigs),
        closed_loop_eigenvalues: pairs(&check.eigs),
        solves: bisection.solves,
        rejected_solves: bisection.rejected,
        iterations: bisection.iterations,
        solve_ms: bisection.solve_ms,
    })
}
