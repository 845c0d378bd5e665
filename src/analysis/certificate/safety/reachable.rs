//! The subspaces the peak problems are solved on (docs/certificates.md). From formation, the
//! augmented state stays in the smallest subspace that holds both modes' input columns and the
//! starts at cut 2 and that both modes map into itself; outside it P is free to grow without
//! changing the bound, so the optimum is not attained there and every solve is as large as the
//! whole window. The forced problem is solved on that subspace, the free part (leader
//! cruising, the scenario's initial error) on the invariant subspace of its own starts. Each
//! basis is found by an orthonormal Krylov closure at a relative rank tolerance in the
//! window's own (unbalanced) coordinates; the directions it drops are reached from the inputs
//! only through entries of the size of the reduction's round-off.
//!
//! **Soundness does not rest on the subspace.** The solution `P_r` on the subspace `U` is
//! lifted to the whole window, `P = U P_r U' + t W Q W'` (`W` the orthonormal complement, `Q`
//! a common Lyapunov matrix of both modes' dropped block `W' A_m W`, t large enough to absorb
//! the coupling into the dropped directions), and the lifted P is checked on the whole
//! window by the same Cholesky and eigenvalue checks as any solution; the bound is recomputed
//! from it. A lift that fails its check is not used.

use nalgebra::{DMatrix, DVector};

use super::{PeakSolution, PeakSystem, SafetyConfig, SolveTally};
use crate::analysis::certificate::error::CertificateError;
use crate::linalg::{closure_residual, invariant_closure, null_space, range_space, sym};
use crate::lmi::{MatExpr, Problem, SolveOptions};

/// Relative rank tolerances of the closure, loosest first: the first whose basis maps into
/// itself to [`CLOSURE_RESIDUAL`] serves (a smaller subspace, a faster solve).
const CLOSURE_TOLS: [f64; 3] = [1e-8, 1e-9, 1e-10];
/// Largest relative residual `(I - U U') [seeds, A_m U]` of a closure that serves (the lift's
/// check decides soundness; this only keeps the dropped coupling small enough to lift).
const CLOSURE_RESIDUAL: f64 = 1e-8;
/// Weights t of the lift tried, relative to the largest entry of `P_r` (a decade apart).
const LIFT_WEIGHTS: std::ops::Range<i32> = 0..21;

/// One follower's problem split onto its subspaces.
pub(super) struct Split {
    /// The forced problem on the reachable subspace (no free starts) and its basis.
    pub(super) forced: (PeakSystem, DMatrix<f64>),
    /// The free problem on the invariant subspace of the free starts (input column zero,
    /// starts scaled to norm at most 1), its basis, the same problem on the whole window, and
    /// the scale taken out of the starts; None when the starts vanish (in formation).
    pub(super) free: Option<FreePart>,
}

/// The free problem of one follower (leader cruising).
pub(super) struct FreePart {
    /// On the subspace.
    pub(super) reduced: PeakSystem,
    /// Its basis.
    pub(super) basis: DMatrix<f64>,
    /// On the whole window (the lift is checked there).
    pub(super) whole: PeakSystem,
    /// Norm of the largest start (the problems' starts have norm at most 1).
    pub(super) scale: f64,
}

/// The closure of `seeds` under both `modes` (balanced coordinates, `x = D w`, `D =
/// diag(2^scale)`), computed in the unbalanced coordinates and returned orthonormal in the
/// balanced ones; None when no tolerance gives a closure that maps into itself.
fn closure(
    modes: [&DMatrix<f64>; 2],
    seeds: &[DVector<f64>],
    scale: &[i32],
) -> Result<Option<DMatrix<f64>>, CertificateError> {
    let n = modes[0].nrows();
    let d = |i: usize| 2f64.powi(scale[i]);
    // x = D w: A_x = D A_w D^-1, seeds D s.
    let unbalance = |m: &DMatrix<f64>| DMatrix::from_fn(n, n, |i, j| m[(i, j)] * d(i) / d(j));
    let a = [unbalance(modes[0]), unbalance(modes[1])];
    let b = DMatrix::from_fn(n, seeds.len(), |i, j| seeds[j][i] * d(i));
    let err = |e: crate::linalg::LinalgError| {
        CertificateError::NotVerified(format!("safety: closure: {e}"))
    };
    for tol in CLOSURE_TOLS {
        let u = invariant_closure(&b, &[&a[0], &a[1]], tol).map_err(err)?;
        if closure_residual(&b, &[&a[0], &a[1]], &u) > CLOSURE_RESIDUAL {
            continue;
        }
        // Back to the balanced coordinates: w = D^-1 x, re-orthonormalised.
        let w = DMatrix::from_fn(n, u.ncols(), |i, j| u[(i, j)] / d(i));
        let v = range_space(&w, 1e-12).map_err(err)?;
        if v.ncols() == u.ncols() {
            return Ok(Some(v));
        }
    }
    Ok(None)
}

impl PeakSystem {
    /// The forced and free problems on their subspaces; None when the forced problem's
    /// closure fails (then the whole window serves). Only for a window without coupling inputs.
    pub(super) fn split_reachable(&self) -> Result<Option<Split>, CertificateError> {
        if self.coupling.is_some() || self.whole.is_some() {
            return Ok(None);
        }
        let n = self.dim();
        let a: Vec<DMatrix<f64>> = self
            .steps
            .iter()
            .map(|s| s.columns(0, n).into_owned())
            .collect();
        let modes = [&a[0], &a[1]];
        let mut seeds: Vec<DVector<f64>> = self
            .steps
            .iter()
            .map(|s| s.column(n).into_owned())
            .collect();
        seeds.extend(self.forced_start.iter().cloned());
        let Some(u) = closure(modes, &seeds, &self.scale)? else {
            return Ok(None);
        };
        let forced = (self.on_subspace(&u, true), u);
        let scale = self.free_start.iter().map(|x| x.norm()).fold(0.0, f64::max);
        let free = if scale > 0.0 {
            let starts: Vec<DVector<f64>> = self.free_start.iter().map(|x| x / scale).collect();
            let v =
                closure(modes, &starts, &self.scale)?.unwrap_or_else(|| DMatrix::identity(n, n));
            let mut whole = self.on_subspace(&DMatrix::identity(n, n), false);
            whole.free_start.clone_from(&starts);
            whole.whole = None;
            let mut reduced = self.on_subspace(&v, false);
            reduced.free_start = starts.iter().map(|x| v.transpose() * x).collect();
            Some(FreePart {
                reduced,
                basis: v,
                whole,
                scale,
            })
        } else {
            None
        };
        Ok(Some(Split { forced, free }))
    }

    /// Lifts `sol` (solved on this problem's subspace `u`) to the whole window `full` and checks
    /// it there: `P = U P_r U' + t W Q W'`, trying the weights t and keeping the smallest
    /// bound that passes; the error of the last failure otherwise.
    pub(super) fn lift(
        &self,
        full: &PeakSystem,
        u: &DMatrix<f64>,
        sol: &PeakSolution,
        cfg: &SafetyConfig,
    ) -> (Result<PeakSolution, CertificateError>, SolveTally) {
        let n = full.dim();
        let lambda = sol.lambda;
        let pr = &sol.p[0];
        let mut tally = SolveTally::default();
        let not = |w: &str| CertificateError::NotVerified(format!("safety: lift: {w}"));
        let mu = [[1.0 - lambda, 0.0]; 2];
        let r = u.ncols();
        let w = if r == n {
            DMatrix::zeros(n, 0)
        } else {
            match null_space(&u.transpose(), 1e-9) {
                Ok(w) if w.ncols() + r == n => w,
                _ => return (Err(not("no complement")), tally),
            }
        };
        let q = if r == n {
            DMatrix::zeros(0, 0)
        } else {
            let k: Vec<DMatrix<f64>> = full
                .steps
                .iter()
                .map(|s| w.transpose() * s.columns(0, n) * &w)
                .collect();
            match common_lyapunov(&k, lambda, cfg.margin) {
                Ok((q, t)) => {
                    tally.add(t);
                    q
                }
                Err(e) => {
                    tally.solves += 1;
                    return (Err(e), tally);
                }
            }
        };
        let mut p = DMatrix::zeros(n, n);
        p.view_mut((0, 0), (r, r)).copy_from(pr);
        p.view_mut((r, r), (n - r, n - r)).copy_from(&q);
        let p = [p.clone(), p];
        // The forced problem ranks by its forced gain, the free one (no input) by its envelope.
        let free_only = full.forced_start.is_empty();
        let cost = |s: &PeakSolution| s.cost(free_only);
        let unit = pr.amax() / q.amax().max(f64::MIN_POSITIVE);
        let mut best: Option<PeakSolution> = None;
        let mut last = not("no weight tried");
        for e in LIFT_WEIGHTS {
            let t = unit * 10f64.powi(e);
            match full.coordinates(u, &w, t).check(&p, &mu, lambda) {
                Ok(s) => {
                    if best.as_ref().is_none_or(|b| cost(&s) < cost(b)) {
                        best = Some(s);
                    }
                }
                Err(e) => last = e,
            }
            if r == n {
                break;
            }
        }
        (best.ok_or(last), tally)
    }

    /// This problem in the coordinates `x = U xi + W y / sqrt(t)` (`[U W]` orthonormal): the
    /// lifted `P = U P_r U' + t W Q W'` is `diag(P_r, Q)` there, so it is checked without the
    /// round-off allowance growing with t.
    fn coordinates(&self, u: &DMatrix<f64>, w: &DMatrix<f64>, t: f64) -> PeakSystem {
        let n = self.dim();
        let r = u.ncols();
        let h = t.sqrt();
        // S = [U, W / h], S^-1 = [U'; h W'].
        let mut s = DMatrix::zeros(n, n);
        s.columns_mut(0, r).copy_from(u);
        s.columns_mut(r, n - r).copy_from(&(w / h));
        let mut s_inv = DMatrix::zeros(n, n);
        s_inv.rows_mut(0, r).copy_from(&u.transpose());
        s_inv.rows_mut(r, n - r).copy_from(&(w.transpose() * h));
        let steps = [0, 1].map(|m| {
            let st = &self.steps[m];
            let mut out = DMatrix::zeros(n, st.ncols());
            out.columns_mut(0, n)
                .copy_from(&(&s_inv * st.columns(0, n) * &s));
            let rest = st.ncols() - n;
            out.columns_mut(n, rest)
                .copy_from(&(&s_inv * st.columns(n, rest)));
            out
        });
        PeakSystem {
            steps,
            output: s.transpose() * &self.output,
            forced_start: self.forced_start.iter().map(|x| &s_inv * x).collect(),
            free_start: self.free_start.iter().map(|x| &s_inv * x).collect(),
            coupling: None,
            scale: self.scale.clone(),
            rows: self.rows.clone(),
            whole: Some(n),
            warm: std::cell::RefCell::new(Vec::new()),
        }
    }

    /// This problem on the subspace `u` (orthonormal columns, checked invariant): `x = u xi`.
    /// `forced`: keeps the input column and the forced starts (the free starts go); otherwise
    /// the input column is zero and the starts are the free ones.
    pub(super) fn on_subspace(&self, u: &DMatrix<f64>, forced: bool) -> PeakSystem {
        let n = self.dim();
        let r = u.ncols();
        let ut = u.transpose();
        let steps = [0, 1].map(|m| {
            let s = &self.steps[m];
            let mut t = DMatrix::zeros(r, r + 1);
            t.columns_mut(0, r).copy_from(&(&ut * s.columns(0, n) * u));
            if forced {
                t.set_column(r, &(&ut * s.column(n)));
            }
            t
        });
        let project = |xs: &[DVector<f64>]| xs.iter().map(|x| &ut * x).collect();
        PeakSystem {
            steps,
            output: &ut * &self.output,
            forced_start: if forced {
                project(&self.forced_start)
            } else {
                Vec::new()
            },
            free_start: if forced {
                Vec::new()
            } else {
                project(&self.free_start)
            },
            coupling: None,
            scale: self.scale.clone(),
            rows: self.rows.clone(),
            whole: Some(n),
            warm: std::cell::RefCell::new(Vec::new()),
        }
    }
}

/// A common Lyapunov matrix of the dropped blocks: `Q >= I`, `K_m' Q K_m <= lambda Q - I` for
/// both modes, smallest `max eig Q` (one small solve).
fn common_lyapunov(
    k: &[DMatrix<f64>],
    lambda: f64,
    margin: f64,
) -> Result<(DMatrix<f64>, SolveTally), CertificateError> {
    let q = k[0].nrows();
    let mut p = Problem::with_options(SolveOptions {
        accept_almost_solved: true,
        ..SolveOptions::default()
    });
    let var = p.symmetric(q);
    let qe = var.expr();
    let s = p.scalar();
    let eye = DMatrix::identity(q, q);
    p.psd(&qe.add_constant(&(-&eye))?, 0.0)?;
    p.psd(&MatExpr::constant_times(&eye, &s.expr()).sub(&qe)?, 0.0)?;
    for km in k {
        let grown = qe.premul(&km.transpose())?.postmul(km)?;
        p.nsd(&grown.sub(&qe.scale(lambda))?.add_constant(&eye)?, margin)?;
    }
    p.minimize(s)?;
    let sol = p.solve()?;
    let tally = SolveTally {
        solves: 1,
        iterations: sol.stats.iterations as usize,
        almost: usize::from(sol.status == crate::lmi::Status::AlmostSolved),
        barrier: 0,
    };
    Ok((sym(&sol.sym(&var)?), tally))
}
