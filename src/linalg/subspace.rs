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

/// How far the orthonormal columns `u` are from spanning a subspace inside `ker C` that every
/// matrix of `modes` maps into itself: the largest of `|C u|` and `|(I - u u') M u|` (max
/// entry), relative to the largest entry of `C` and the modes (at least 1). Zero for an exact
/// jointly unobservable subspace, whatever tolerance found it.
pub fn invariance_residual(c: &DMatrix<f64>, modes: &[&DMatrix<f64>], u: &DMatrix<f64>) -> f64 {
    if u.ncols() == 0 {
        return 0.0;
    }
    let scale = modes
        .iter()
        .map(|m| m.amax())
        .fold(c.amax(), f64::max)
        .max(1.0);
    let mut worst = (c * u).amax();
    for m in modes {
        let mu = *m * u;
        let outside = &mu - u * (u.transpose() * &mu);
        worst = worst.max(outside.amax());
    }
    worst / scale
}

/// The orthogonal complement of the smallest row space that contains the rows of `c` and is
/// closed under right multiplication by every matrix of `modes` (orthonormal columns): the
/// jointly unobservable subspace, found from the observable side. It adds rows instead of
/// intersecting kernels, so its rank decisions do not compound the way
/// [`unobservable_subspace`]'s do on long Jordan chains.
pub fn observable_complement(
    c: &DMatrix<f64>,
    modes: &[&DMatrix<f64>],
    tol: f64,
) -> Result<DMatrix<f64>, LinalgError> {
    let n = c.ncols();
    // Columns spanning the row space: row r M is column M' r.
    let mut rows = range_space(&c.transpose(), tol)?;
    let transposed: Vec<DMatrix<f64>> = modes.iter().map(|m| m.transpose()).collect();
    loop {
        let r = rows.ncols();
        if r == n {
            return Ok(DMatrix::zeros(n, 0));
        }
        let mut stacked = DMatrix::zeros(n, r * (modes.len() + 1));
        stacked.columns_mut(0, r).copy_from(&rows);
        for (i, mt) in transposed.iter().enumerate() {
            stacked.columns_mut(r * (i + 1), r).copy_from(&(mt * &rows));
        }
        let next = range_space(&stacked, tol)?;
        if next.ncols() == r {
            return null_space(&rows.transpose(), tol);
        }
        rows = next;
    }
}
