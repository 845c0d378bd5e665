//! Spectra the synthesis reads: the topology's eigenvalues, which of them need an LMI, the PBH
//! rank test, and the closed-loop and observer eigenvalues of given gains.

use nalgebra::{Complex, DMatrix};

use super::error::SynthesisError;
use super::model::{check_c, vehicle_a, vehicle_b, EIG_TOL};
use crate::linalg::{complex_eigenvalues, complex_rank, eigenvalues, stack_cols, stack_rows};

/// Merge eigenvalues closer than the relative tolerance (repeated ones, conjugate dust).
fn distinct(values: &[Complex<f64>]) -> Vec<Complex<f64>> {
    let mut out: Vec<Complex<f64>> = Vec::new();
    for &v in values {
        let v = if v.im.abs() <= EIG_TOL * (1.0 + v.norm()) {
            Complex::new(v.re, 0.0)
        } else {
            v
        };
        if !out
            .iter()
            .any(|u| (u - v).norm() <= EIG_TOL * (1.0 + v.norm()))
        {
            out.push(v);
        }
    }
    out
}

/// Distinct eigenvalues of H, validated: H must be square, finite, with Re(lambda) > 0.
pub fn topology_spectrum(h: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, SynthesisError> {
    if h.nrows() != h.ncols() || h.nrows() == 0 {
        return Err(SynthesisError::InvalidTopology(format!(
            "H must be square and non-empty, got {}x{}",
            h.nrows(),
            h.ncols()
        )));
    }
    if !h.iter().all(|v| v.is_finite()) {
        return Err(SynthesisError::InvalidTopology("non-finite entry".into()));
    }
    let spec = distinct(&eigenvalues(h)?);
    if let Some(l) = spec.iter().find(|l| l.re <= EIG_TOL * (1.0 + l.norm())) {
        return Err(SynthesisError::TopologyNotRooted { re: l.re, im: l.im });
    }
    Ok(spec)
}

/// The eigenvalues that need an LMI: real extremes, plus one of each complex pair (the LMI is
/// affine in lambda and conjugates give congruent embeddings).
pub(super) fn constrained_lambdas(spec: &[Complex<f64>]) -> Vec<Complex<f64>> {
    let reals: Vec<f64> = spec.iter().filter(|l| l.im == 0.0).map(|l| l.re).collect();
    let mut out = Vec::new();
    if let (Some(lo), Some(hi)) = (
        reals.iter().copied().reduce(f64::min),
        reals.iter().copied().reduce(f64::max),
    ) {
        out.push(Complex::new(lo, 0.0));
        if hi > lo {
            out.push(Complex::new(hi, 0.0));
        }
    }
    out.extend(spec.iter().filter(|l| l.im > 0.0));
    out
}

/// PBH test: the first mode of A with Re >= -alpha at which [A - mu I, B] (or [A - mu I; C]
/// for `dual`) loses rank. Only these modes matter for a decay target alpha.
pub(super) fn pbh_defect(
    a: &DMatrix<f64>,
    other: &DMatrix<f64>,
    dual: bool,
    alpha: f64,
) -> Result<Option<Complex<f64>>, SynthesisError> {
    let n = a.nrows();
    for mu in distinct(&eigenvalues(a)?) {
        if mu.re < -alpha - EIG_TOL {
            continue;
        }
        let ar = a - DMatrix::identity(n, n) * mu.re;
        let ai = DMatrix::identity(n, n) * (-mu.im);
        let zero = DMatrix::zeros(other.nrows(), other.ncols());
        let (mr, mi) = if dual {
            (stack_rows(&ar, other), stack_rows(&ai, &zero))
        } else {
            (stack_cols(&ar, other), stack_cols(&ai, &zero))
        };
        if complex_rank(&mr, &mi)? < n {
            return Ok(Some(mu));
        }
    }
    Ok(None)
}

/// Eigenvalues of A(tau) + lambda * b_sign * B(tau) K (b_sign = -1 reads B as -1/tau).
pub fn closed_loop_eigenvalues(
    tau: f64,
    k: &[f64; 3],
    lambda: Complex<f64>,
    b_sign: f64,
) -> Result<Vec<Complex<f64>>, SynthesisError> {
    let a = vehicle_a(tau)?;
    let bk = vehicle_b(tau)? * DMatrix::from_row_slice(1, 3, k) * b_sign;
    let m = DMatrix::from_fn(3, 3, |i, j| {
        Complex::new(a[(i, j)], 0.0) + lambda * bk[(i, j)]
    });
    Ok(complex_eigenvalues(&m)?)
}

/// Eigenvalues of A(tau) - G C.
pub fn observer_eigenvalues(
    tau: f64,
    g: &DMatrix<f64>,
    c: &DMatrix<f64>,
) -> Result<Vec<Complex<f64>>, SynthesisError> {
    check_c(c)?;
    if g.shape() != (3, c.nrows()) {
        return Err(SynthesisError::InvalidOutput(format!(
            "G must be 3x{} for this C, got {}x{}",
            c.nrows(),
            g.nrows(),
            g.ncols()
        )));
    }
    Ok(eigenvalues(&(vehicle_a(tau)? - g * c))?)
}

/// Largest real part (-inf for none).
pub(super) fn max_re(v: &[Complex<f64>]) -> f64 {
    v.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max)
}

/// [re, im] pairs for serialisation.
pub(super) fn pairs(v: &[Complex<f64>]) -> Vec<[f64; 2]> {
    v.iter().map(|z| [z.re, z.im]).collect()
}
