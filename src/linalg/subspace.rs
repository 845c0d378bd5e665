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

/// The smallest subspace that contains the columns of `b` and that every matrix of `modes` maps
/// into itself (orthonormal columns): the subspace reachable from `b` under any product of the
/// modes (a Krylov closure), rank decided by SVD at relative tolerance `tol`. Whether the basis
/// found is invariant must be checked on the numbers ([`closure_residual`]).
pub fn invariant_closure(
    b: &DMatrix<f64>,
    modes: &[&DMatrix<f64>],
    tol: f64,
) -> Result<DMatrix<f64>, LinalgError> {
    let n = b.nrows();
    let mut basis = range_space(b, tol)?;
    loop {
        let r = basis.ncols();
        if r == n || r == 0 {
            return Ok(basis);
        }
        let mut stacked = DMatrix::zeros(n, r * (modes.len() + 1));
        stacked.columns_mut(0, r).copy_from(&basis);
        for (i, m) in modes.iter().enumerate() {
            stacked
                .columns_mut(r * (i + 1), r)
                .copy_from(&(*m * &basis));
        }
        let next = range_space(&stacked, tol)?;
        if next.ncols() == r {
            return Ok(basis);
        }
        basis = next;
    }
}

/// How far the orthonormal columns `u` are from spanning a subspace that contains the columns
/// of `b` and that every matrix of `modes` maps into itself: the largest entry of
/// `(I - u u') [b, M u]`, relative to the largest entry of `b` and the modes (at least 1).
pub fn closure_residual(b: &DMatrix<f64>, modes: &[&DMatrix<f64>], u: &DMatrix<f64>) -> f64 {
    let scale = modes
        .iter()
        .map(|m| m.amax())
        .fold(if b.is_empty() { 0.0 } else { b.amax() }, f64::max)
        .max(1.0);
    let outside = |x: &DMatrix<f64>| {
        if x.is_empty() {
            0.0
        } else {
            (x - u * (u.transpose() * x)).amax()
        }
    };
    let worst = modes
        .iter()
        .map(|m| outside(&(*m * u)))
        .fold(outside(b), f64::max);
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
    // Row r M is column M' r: the closure of c' under the transposed modes.
    let transposed: Vec<DMatrix<f64>> = modes.iter().map(|m| m.transpose()).collect();
    let refs: Vec<&DMatrix<f64>> = transposed.iter().collect();
    let rows = invariant_closure(&c.transpose(), &refs, tol)?;
    if rows.ncols() == n {
        return Ok(DMatrix::zeros(n, 0));
    }
    null_space(&rows.transpose(), tol)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closure of e1 under a shift that maps e1 -> e2 -> 0 (and leaves e3 alone) is span
    /// {e1, e2}, with a zero residual; a basis that misses e2 has a residual of order 1.
    #[test]
    fn closure_of_a_shift_and_its_residual() {
        let mut a = DMatrix::zeros(3, 3);
        a[(1, 0)] = 2.0;
        a[(2, 2)] = 0.5;
        let b = DMatrix::from_column_slice(3, 1, &[1.0, 0.0, 0.0]);
        let u = invariant_closure(&b, &[&a], 1e-9).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(u.ncols(), 2);
        assert!(u.row(2).amax() < 1e-12, "{u}");
        assert!(closure_residual(&b, &[&a], &u) < 1e-15);
        assert!(
            closure_residual(&b, &[&a], &b) > 0.5,
            "e1 alone is not invariant"
        );
        // The complement of the closure of c' under the transposes: e1' M = 2 e2', so the
        // rows of c = e2' reach e1 and e3 stays unobservable.
        let c = DMatrix::from_row_slice(1, 3, &[0.0, 1.0, 0.0]);
        let hidden = observable_complement(&c, &[&a], 1e-9).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(hidden.ncols(), 1);
        assert!((hidden[(2, 0)].abs() - 1.0).abs() < 1e-12, "{hidden}");
    }
}
