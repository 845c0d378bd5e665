//! Window-gain certificates: the growth of one quadratic `V = z' Ps z` over a whole attacked
//! interval, computed exactly instead of step by step.
//!
//! A classical certificate bounds an attacked interval of k maps by `mu^2 exp(ga T k)`: linear
//! in k in the log. When the attacked mode grows polynomially (`hold`: a Jordan block at 1),
//! the true gain in the `Ps` norm, `g(k) = lambda_max(Ps^-1 (Ma^k)' Ps Ma^k)`, grows like a
//! power of k, i.e. like `ln k` in the log, and any line `a + b k` tangent to `ln g` near the
//! window lengths of a frequency bounds it far better there. With `W = L' Ma L^-T` (`Ps = L L'`)
//! `g(k) = |W^k|_2^2`; it is computed for k <= `steps` (`G(k) = ln g(k)` plus a round-off
//! allowance). A line `(a, b)` with `a + b k >= G(k)` for `0 <= k <= steps` and
//! `b steps >= G(steps)` bounds `G` for every k (`k = q steps + r`: `G(k) <= q G(steps) + G(r)`,
//! since the spectral norm is submultiplicative).
//!
//! With `V = z' Ps z` in both modes, every map of the normal mode still decays V by
//! `exp(-gs T)` (the base certificate's inequality) and an attacked interval of k maps so far
//! multiplies it by at most `exp(a + b k)`, so the classical bound holds with `Pa = Ps`,
//! `2 ln mu = a` and `ga = b / T`: the window certificate is an ordinary member of the union
//! (same `f_max`, same horizon-free V bound, evaluated with `Ps` in both modes) whose attacked
//! inequality is the window-gain line instead of `Ma' Pa Ma <= exp(ga T) Pa`.

use nalgebra::{Cholesky, DMatrix};

use super::error::CertificateError;
use super::types::{Certificate, Rates, WindowBound};
use super::verify::{verify, Verification};
use crate::linalg::sym;

/// Attacked intervals up to this many maps are computed exactly (20 s at T = 10 ms: windows of
/// every frequency above 0.05/s at the fractions certified there are shorter).
pub const WINDOW_STEPS: usize = 2000;

/// Window lengths (maps) the lines are drawn tangent to: about the window lengths `f / (F T)`
/// of the frequencies and fractions where `hold` is certified, and the shortest intervals
/// (1, 3 maps: where the gain of a slowly decaying normal mode's `Ps` rises fastest).
pub const TANGENTS: [usize; 11] = [1, 3, 6, 12, 25, 50, 100, 200, 400, 800, 1600];

/// Relative rooms above the normal mode's verified ratio `lambda_max(Ps^-1 Ms' Ps Ms)` tried for
/// the window certificates' gs, tightest first ([`tight_normal_rate`]).
pub(super) const NORMAL_ROOMS: [f64; 3] = [1e-9, 1e-7, 1e-5];

/// Largest relative round-off of the computed powers accepted (beyond it the gains are cut at
/// the last step below it).
const MAX_RELATIVE_ROUNDOFF: f64 = 1e-6;

/// Relative rounding up of the rates read off a line.
const ROUND_UP: f64 = 1e-12;

/// `G(k) = ln |W^k|_2^2` with `W = L' Ma L^-T`, `Ps = L L'`, for `k = 0..=steps`, each raised by
/// its round-off allowance; shorter when the allowance passes `MAX_RELATIVE_ROUNDOFF`.
pub fn window_gains(
    ps: &DMatrix<f64>,
    ma: &DMatrix<f64>,
    steps: usize,
) -> Result<Vec<f64>, CertificateError> {
    let n = ps.nrows();
    let l = Cholesky::new(sym(ps))
        .ok_or_else(|| CertificateError::NotVerified("Ps is not positive definite".into()))?
        .l();
    let l_inv_t = l
        .transpose()
        .solve_upper_triangular(&DMatrix::identity(n, n))
        .ok_or_else(|| CertificateError::NotVerified("singular Cholesky factor of Ps".into()))?;
    let w = l.transpose() * ma * &l_inv_t;
    let log_norm2 = |x: &DMatrix<f64>| -> f64 {
        (x.transpose() * x)
            .symmetric_eigenvalues()
            .iter()
            .fold(0.0f64, |m, &e| m.max(e))
            .ln()
    };
    let w_log = log_norm2(&w).max(0.0);
    let mut out = Vec::with_capacity(steps + 1);
    out.push(0.0);
    let mut x = w.clone();
    let mut peak = 0.0f64;
    for k in 1..=steps {
        if k > 1 {
            x = &w * &x;
        }
        let g = log_norm2(&x);
        if !g.is_finite() {
            return Err(CertificateError::NotVerified(format!(
                "window gain not finite at {k} maps"
            )));
        }
        // First order: fl(W^k) - W^k = sum_j W^(k-j) E_j, |E_j| <= n eps |W| |W^(j-1)|, and
        // |W^(k-j)| |W^(j-1)| <= exp(peak) (peak: the largest log norm^2 so far), relative to
        // |W^k| = exp(g / 2). Doubled for the square, with room.
        peak = peak.max(g);
        let rel =
            4.0 * k as f64 * n as f64 * f64::EPSILON * (w_log / 2.0).exp() * (peak - g / 2.0).exp();
        if rel > MAX_RELATIVE_ROUNDOFF {
            break;
        }
        out.push(g + (1.0 + 2.0 * rel).ln() + 2.0 * rel);
    }
    Ok(out)
}

/// The line through the gains tangent near `k0`: slope the secant over `[k0 / 2, 2 k0]`, at
/// least `G(K) / K` (the tail); intercept the smallest valid one (at least 0: `G(0) = 0`).
fn line(gains: &[f64], k0: usize) -> (f64, f64) {
    let last = gains.len() - 1;
    let (lo, hi) = ((k0 / 2).min(last), (2 * k0).min(last));
    let secant = if hi > lo {
        (gains[hi] - gains[lo]) / (hi - lo) as f64
    } else {
        0.0
    };
    let tail = gains[last] / last as f64;
    let slope = secant.max(tail);
    let intercept = gains
        .iter()
        .enumerate()
        .map(|(k, g)| g - slope * k as f64)
        .fold(0.0f64, f64::max);
    (intercept, slope)
}

/// Checks a window line on the gains: `a + b k >= G(k)` for every computed k and
/// `b K >= G(K)`; returns the smallest margin.
pub fn check_line(gains: &[f64], intercept: f64, slope: f64) -> Result<f64, CertificateError> {
    let last = gains.len().saturating_sub(1);
    if last == 0 {
        return Err(CertificateError::NotVerified("no window gains".into()));
    }
    let tail = slope * last as f64 - gains[last];
    let margin = gains
        .iter()
        .enumerate()
        .map(|(k, g)| intercept + slope * k as f64 - g)
        .fold(tail, f64::min);
    if margin < 0.0 || !margin.is_finite() {
        return Err(CertificateError::NotVerified(format!(
            "window line a = {intercept}, b = {slope} is below the gains by {margin:e}"
        )));
    }
    Ok(margin)
}

/// Re-checks a window certificate from its own numbers: both modes and `Ps` in its
/// coordinates, its rates and its line: the normal-mode decay at gs (as every certificate),
/// the gains under the line, and the rates no better than the line (`ga T >= b`,
/// `2 ln mu >= a`). Returns the line's smallest margin.
pub fn verify_window(
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    ps: &DMatrix<f64>,
    bound: &WindowBound,
    rates: &Rates,
    t: f64,
) -> Result<f64, CertificateError> {
    // The normal mode as in every certificate; the attacked one is the line's (a zero map
    // passes the attacked inequality, and one P needs no coupling).
    let n = ps.nrows();
    verify(
        ms,
        &DMatrix::zeros(n, n),
        ps,
        ps,
        rates.gamma_s,
        0.0,
        1.0,
        t,
    )?;
    let (gamma_a, mu) = (rates.gamma_a, rates.mu);
    let gains = window_gains(ps, ma, bound.steps)?;
    if gains.len() != bound.steps + 1 {
        return Err(CertificateError::NotVerified(format!(
            "window gains computed to {} maps only, the line claims {}",
            gains.len() - 1,
            bound.steps
        )));
    }
    // The rates must be no better than the line.
    if gamma_a * t < bound.slope || 2.0 * mu.ln() < bound.intercept {
        return Err(CertificateError::NotVerified(format!(
            "rates ga T = {}, 2 ln mu = {} below the line's slope {}, intercept {}",
            gamma_a * t,
            2.0 * mu.ln(),
            bound.slope,
            bound.intercept
        )));
    }
    check_line(&gains, bound.intercept, bound.slope)
}

/// The largest normal rate `Ps` verifies for `ms`, with its checks: the base's gs was posed
/// (the solver's, with its slack), while the window certificate only needs the normal decay of
/// this `Ps`, so it takes `-ln((1 + room) r) / T` with `r` the verified ratio plus round-off
/// allowance, for the smallest room in [`NORMAL_ROOMS`] that verifies; the base's gs (and
/// checks) when none does better.
fn tight_normal_rate(
    ms: &DMatrix<f64>,
    ps: &DMatrix<f64>,
    base: &Certificate,
) -> Result<(f64, Verification), CertificateError> {
    let (t, n) = (base.control_dt, ps.nrows());
    let zero = DMatrix::zeros(n, n);
    let at = |gs: f64| verify(ms, &zero, ps, ps, gs, 0.0, 1.0, t);
    let v = at(base.gamma_s)?;
    let ratio = v.normal_ratio + v.allowance;
    for room in NORMAL_ROOMS {
        let gs = -(ratio * (1.0 + room)).ln() / t;
        if gs <= base.gamma_s {
            break;
        }
        if let Ok(w) = at(gs) {
            return Ok((gs, w));
        }
    }
    Ok((base.gamma_s, v))
}

/// The window certificates of classical certificate `base` (index `base_index`): one per
/// tangent in [`TANGENTS`], each a certificate with `Pa = Ps`, the largest gs its `Ps`
/// verifies for the normal mode (at least the base's) and the line's (ga, mu). `ms`, `ma` are
/// the modes in the base's coordinates.
pub fn window_certificates(
    base_index: usize,
    base: &Certificate,
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
) -> Result<Vec<Certificate>, CertificateError> {
    let t = base.control_dt;
    let gains = window_gains(&base.ps, ma, WINDOW_STEPS)?;
    if gains.len() < 2 {
        return Ok(Vec::new());
    }
    let (gamma_s, verification) = tight_normal_rate(ms, &base.ps, base)?;
    let mut out: Vec<Certificate> = Vec::new();
    for k0 in TANGENTS {
        let (a, b) = line(&gains, k0);
        let margin = check_line(&gains, a, b)?;
        // Rounded up so that `ga T >= b` and `2 ln mu >= a` hold in floating point too.
        let (gamma_a, mu) = (b / t * (1.0 + ROUND_UP), (a / 2.0).exp() * (1.0 + ROUND_UP));
        if out.iter().any(|c| c.gamma_a == gamma_a && c.mu == mu) {
            continue;
        }
        out.push(Certificate {
            gamma_s,
            gamma_a,
            mu,
            single_p: false,
            verification,
            pa: base.ps.clone(),
            solve_ms: 0.0,
            window: Some(WindowBound {
                base: base_index,
                steps: gains.len() - 1,
                intercept: a,
                slope: b,
                tangent: k0,
                margin,
            }),
            ..base.clone()
        });
    }
    Ok(out)
}
