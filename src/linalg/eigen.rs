//! Eigenvalues and norms of dense matrices: exact for triangular ones, nalgebra's Schur form
//! otherwise, LAPACK's dgeev where nalgebra's QR iteration stalls.

use std::ops::Range;

use nalgebra::{Complex, DMatrix, Schur, SVD};

use super::blocks::upper_block_residual;
use super::error::{LinalgError, MAX_ITER};

/// Strictly upper (or lower) part is exactly zero: eigenvalues are the diagonal.
pub fn is_triangular(m: &DMatrix<f64>) -> bool {
    let n = m.nrows();
    let upper_zero = (0..n).all(|j| (0..j).all(|i| m[(i, j)] == 0.0));
    let lower_zero = (0..n).all(|j| (j + 1..n).all(|i| m[(i, j)] == 0.0));
    upper_zero || lower_zero
}

/// Eigenvalues of a real square matrix; exact for triangular ones (a Jordan block such as
/// plf's H scatters by eps^(1/n) under a dense routine).
pub fn eigenvalues(m: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, LinalgError> {
    if is_triangular(m) {
        return Ok(m.diagonal().iter().map(|&d| Complex::new(d, 0.0)).collect());
    }
    match Schur::try_new(m.clone(), f64::EPSILON, MAX_ITER) {
        Some(schur) => Ok(schur.complex_eigenvalues().iter().copied().collect()),
        // nalgebra's QR iteration stalls on some defective spectra (the Jordan blocks of the
        // attacked modes of bidirectional topologies); LAPACK's dgeev does not.
        None => lapack_eigenvalues(m),
    }
}

unsafe extern "C" {
    /// LAPACK's general eigenvalue routine (from the OpenBLAS that build.rs links).
    fn dgeev_(
        jobvl: *const std::ffi::c_char,
        jobvr: *const std::ffi::c_char,
        n: *const i32,
        a: *mut f64,
        lda: *const i32,
        wr: *mut f64,
        wi: *mut f64,
        vl: *mut f64,
        ldvl: *const i32,
        vr: *mut f64,
        ldvr: *const i32,
        work: *mut f64,
        lwork: *const i32,
        info: *mut i32,
    );
}

/// Eigenvalues by LAPACK dgeev (no eigenvectors).
fn lapack_eigenvalues(m: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, LinalgError> {
    let failed = || LinalgError::NoConvergence("eigenvalues (LAPACK dgeev)");
    let n = i32::try_from(m.nrows()).map_err(|_| failed())?;
    if m.nrows() != m.ncols() {
        return Err(failed());
    }
    let mut a: Vec<f64> = m.as_slice().to_vec(); // column-major, as LAPACK wants
    let (mut wr, mut wi) = (vec![0.0; m.nrows()], vec![0.0; m.nrows()]);
    let mut dummy = [0.0f64; 1];
    let lwork = 8 * n.max(1);
    let mut work = vec![0.0; lwork as usize];
    let (no, one) = (b'N' as std::ffi::c_char, 1i32);
    let mut info = 0i32;
    // SAFETY: every buffer has the size dgeev documents for JOBVL = JOBVR = 'N' (work >= 3n).
    unsafe {
        dgeev_(
            &no,
            &no,
            &n,
            a.as_mut_ptr(),
            &n.max(1),
            wr.as_mut_ptr(),
            wi.as_mut_ptr(),
            dummy.as_mut_ptr(),
            &one,
            dummy.as_mut_ptr(),
            &one,
            work.as_mut_ptr(),
            &lwork,
            &mut info,
        );
    }
    if info != 0 {
        return Err(failed());
    }
    Ok(wr
        .into_iter()
        .zip(wi)
        .map(|(re, im)| Complex::new(re, im))
        .collect())
}

/// Eigenvalues of a complex square matrix (diagonal of its complex Schur form).
pub fn complex_eigenvalues(m: &DMatrix<Complex<f64>>) -> Result<Vec<Complex<f64>>, LinalgError> {
    let schur = Schur::try_new(m.clone(), f64::EPSILON, MAX_ITER)
        .ok_or(LinalgError::NoConvergence("complex Schur decomposition"))?;
    let (_, t) = schur.unpack();
    Ok(t.diagonal().iter().copied().collect())
}

/// Numerical rank of a complex matrix via its real embedding (rank doubles).
pub fn complex_rank(mr: &DMatrix<f64>, mi: &DMatrix<f64>) -> Result<usize, LinalgError> {
    let (r, c) = mr.shape();
    let mut e = DMatrix::zeros(2 * r, 2 * c);
    e.view_mut((0, 0), (r, c)).copy_from(mr);
    e.view_mut((r, c), (r, c)).copy_from(mr);
    e.view_mut((0, c), (r, c)).copy_from(&(-mi));
    e.view_mut((r, 0), (r, c)).copy_from(mi);
    let svd = SVD::try_new(e, false, false, f64::EPSILON, MAX_ITER)
        .ok_or(LinalgError::NoConvergence("SVD"))?;
    let sv = svd.singular_values;
    let tol = 1e-9 * sv.max().max(1.0);
    Ok(sv.iter().filter(|&&s| s > tol).count() / 2)
}

/// Spectral norm (largest singular value).
pub fn spectral_norm(m: &DMatrix<f64>) -> Result<f64, LinalgError> {
    let svd = SVD::try_new(m.clone(), false, false, f64::EPSILON, MAX_ITER)
        .ok_or(LinalgError::NoConvergence("SVD"))?;
    Ok(svd.singular_values.max())
}

/// Largest eigenvalue modulus over the diagonal blocks (exact for block-triangular maps,
/// whose dense spectra scatter); the whole matrix when it is not block triangular.
pub fn block_spectral_radius(
    m: &DMatrix<f64>,
    blocks: &[Range<usize>],
) -> Result<f64, LinalgError> {
    let triangular = upper_block_residual(m, blocks) == 0.0;
    let parts: Vec<Range<usize>> = if triangular {
        blocks.to_vec()
    } else {
        std::iter::once(0..m.nrows()).collect()
    };
    let mut rho: f64 = 0.0;
    for r in parts {
        let b = m.view((r.start, r.start), (r.len(), r.len())).into_owned();
        rho = eigenvalues(&b)?
            .iter()
            .map(|z| z.norm())
            .fold(rho, f64::max);
    }
    Ok(rho)
}
