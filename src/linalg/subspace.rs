//! Orthonormal bases of null spaces, ranges and the largest invariant subspace inside a kernel
//! (the jointly unobservable part of a switched system), all by SVD with a relative tolerance.

use nalgebra::{DMatrix, SVD};

use super::error::{LinalgError, MAX_ITER};

/// The SVD gave no answer.
const SVD_FAILED: LinalgError = LinalgError::NoConvergence("SVD");

/// Orthonormal basis of the null space of `m` (columns), relative tolerance `tol`.
pub fn null_space(m: &DMatrix<f64>, tol: f64) -> Result<DMatrix<f64>, LinalgError> {
    let cols = m.ncols();
    if m.nrows() == 0 {
        return Ok(DMatrix::identity(cols, cols));
    }
    // Pad to at least as many rows as columns so that V is square.
    let mut a = m.clone();
    if a.nrows() < cols {
        a = a.resize_vertically(cols, 0.0);
    }
    let svd = SVD::try_new(a, false, true, f64::EPSILON, MAX_ITER).ok_or(SVD_FAILED)?;
    let v_t = svd.v_t.ok_or(SVD_FAILED)?;
    let scale = svd.singular_values.max().max(1.0);
    let keep: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&r| svd.singular_values[r] <= tol * scale)
        .collect();
    let mut out = DMatrix::zeros(cols, keep.len());
    for (c, &r) in keep.iter().enumerate() {
        out.set_column(c, &v_t.row(r).transpose());
    }
    Ok(out)
}

/// Orthonormal basis of the range of `m` (columns), relative tolerance `tol`.
pub fn range_space(m: &DMatrix<f64>, tol: f64) -> Result<DMatrix<f64>, LinalgError> {
    if m.ncols() == 0 {
        return Ok(DMatrix::zeros(m.nrows(), 0));
    }
    let svd = SVD::try_new(m.clone(), true, false, f64::EPSILON, MAX_ITER).ok_or(SVD_FAILED)?;
    let u = svd.u.ok_or(SVD_FAILED)?;
    let scale = svd.singular_values.max().max(1.0);
    let keep: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&r| svd.singular_values[r] > tol * scale)
        .collect();
    let mut out = DMatrix::zeros(m.nrows(), keep.len());
    for (c, &r) in keep.iter().enumerate() {
        out.set_column(c, &u.column(r));
    }
    Ok(out)
}

/// The largest subspace inside `ker C` invariant under every matrix of `modes` (orthonormal
/// basis): `U_0 = ker C`, `U_{t+1} = {x in U_t : M x in U_t for every M}`.
pub fn unobservable_subspace(
    c: &DMatrix<f64>,
    modes: &[&DMatrix<f64>],
    tol: f64,
) -> Result<DMatrix<f64>, LinalgError> {
    let n = c.ncols();
    let mut b = null_space(c, tol)?;
    loop {
        let m = b.ncols();
        if m == 0 {
            return Ok(b);
        }
        let proj = DMatrix::identity(n, n) - &b * b.transpose();
        let mut stacked = DMatrix::zeros(modes.len() * n, m);
        for (r, mode) in modes.iter().enumerate() {
            stacked
                .view_mut((r * n, 0), (n, m))
                .copy_from(&(&proj * *mode * &b));
        }
        let a = null_space(&stacked, tol)?;
        if a.ncols() == m {
            return Ok(b);
        }
        b = range_space(&(&b * a), tol)?;
    }
}
