//! The numerical checks every candidate must pass, whatever the solver said: P > 0, both
//! decay inequalities and both couplings, by Cholesky factors and generalised eigenvalues.

use std::ops::Range;

use nalgebra::{Cholesky, DMatrix, SymmetricEigen};

use super::error::CertificateError;
use crate::linalg::{block_spectral_radius, sym};
use serde::{Deserialize, Serialize};

/// Numbers behind a verified certificate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Verification {
    /// `lambda_max(Ps^-1/2 Ms' Ps Ms Ps^-1/2)`: must be <= exp(-gs T).
    pub normal_ratio: f64,
    /// `lambda_max(Pa^-1/2 Ma' Pa Ma Pa^-1/2)`: must be <= exp(ga T).
    pub attacked_ratio: f64,
    /// `max(lambda_max(Pa^-1 Ps), lambda_max(Ps^-1 Pa))`: must be <= mu.
    pub mu_needed: f64,
    /// Round-off allowance the ratios were checked with.
    pub allowance: f64,
    /// Condition number of Ps.
    pub cond_ps: f64,
    /// Condition number of Pa.
    pub cond_pa: f64,
    /// Smallest eigenvalue of `exp(-gs T) Ps - Ms' Ps Ms` (>= 0 by Cholesky).
    pub normal_gap_min_eig: f64,
    /// Smallest eigenvalue of `exp(ga T) Pa - Ma' Pa Ma`.
    pub attacked_gap_min_eig: f64,
}

/// Eigenvalue modulus maximum over the diagonal blocks (exact for block-triangular maps,
/// whose dense spectra scatter); the whole matrix when it is not block triangular.
pub fn spectral_radius(m: &DMatrix<f64>, blocks: &[Range<usize>]) -> Result<f64, CertificateError> {
    block_spectral_radius(m, blocks).map_err(|e| CertificateError::NotVerified(e.to_string()))
}

/// Cholesky factor of a symmetric matrix, or an error naming it.
fn chol(m: &DMatrix<f64>, what: &str) -> Result<Cholesky<f64, nalgebra::Dyn>, CertificateError> {
    Cholesky::new(sym(m))
        .ok_or_else(|| CertificateError::NotVerified(format!("{what} is not positive definite")))
}

/// Largest eigenvalue of `L^-1 Q L^-T` for `P = L L'`.
pub(super) fn generalized_max(
    l: &Cholesky<f64, nalgebra::Dyn>,
    q: &DMatrix<f64>,
) -> Result<f64, CertificateError> {
    let lm = l.l();
    let x = lm
        .solve_lower_triangular(&sym(q))
        .ok_or_else(|| CertificateError::NotVerified("singular Cholesky factor".into()))?;
    let y = lm
        .solve_lower_triangular(&x.transpose())
        .ok_or_else(|| CertificateError::NotVerified("singular Cholesky factor".into()))?;
    let e = SymmetricEigen::new(sym(&y)).eigenvalues;
    Ok(e.max())
}

/// Smallest and largest eigenvalue of the symmetric part.
fn eig_range(m: &DMatrix<f64>) -> (f64, f64) {
    let e = SymmetricEigen::new(sym(m)).eigenvalues;
    (e.min(), e.max())
}

/// Checks a candidate on the numbers: P > 0, both decay inequalities and both couplings, with a
/// round-off allowance that grows with the condition numbers.
#[allow(clippy::too_many_arguments)]
pub fn verify(
    ms: &DMatrix<f64>,
    ma: &DMatrix<f64>,
    ps: &DMatrix<f64>,
    pa: &DMatrix<f64>,
    gamma_s: f64,
    gamma_a: f64,
    mu: f64,
    t: f64,
) -> Result<Verification, CertificateError> {
    let (ps_lo, ps_hi) = eig_range(ps);
    let (pa_lo, pa_hi) = eig_range(pa);
    if !(ps_lo > 0.0 && pa_lo > 0.0) {
        return Err(CertificateError::NotVerified(format!(
            "P not positive definite (smallest eigenvalues {ps_lo:e}, {pa_lo:e})"
        )));
    }
    let cond_ps = ps_hi / ps_lo;
    let cond_pa = pa_hi / pa_lo;
    let ls = chol(ps, "Ps")?;
    let la = chol(pa, "Pa")?;
    let qs = ms.transpose() * ps * ms;
    let qa = ma.transpose() * pa * ma;
    let allowance = ratio_allowance(cond_ps.max(cond_pa), ms, ma);
    let normal_ratio = generalized_max(&ls, &qs)?;
    let attacked_ratio = generalized_max(&la, &qa)?;
    let mu_needed = generalized_max(&la, ps)?.max(generalized_max(&ls, pa)?);
    let cs = (-gamma_s * t).exp();
    let ca = (gamma_a * t).exp();
    if normal_ratio + allowance > cs {
        return Err(CertificateError::NotVerified(format!(
            "normal mode: ratio {normal_ratio:.9} + allowance {allowance:e} > exp(-gs T) = {cs:.9}"
        )));
    }
    if attacked_ratio + allowance > ca {
        return Err(CertificateError::NotVerified(format!(
            "attacked mode: ratio {attacked_ratio:.9} + allowance {allowance:e} > exp(ga T) = {ca:.9}"
        )));
    }
    // One P for both modes couples with mu = 1 exactly; two must leave room for round-off.
    if ps != pa {
        if mu_needed * (1.0 + allowance) > mu {
            return Err(CertificateError::NotVerified(format!(
                "coupling: needs mu {mu_needed:.9} (+ allowance {allowance:e}), posed {mu}"
            )));
        }
        chol(&(pa * mu - ps), "mu Pa - Ps")?;
        chol(&(ps * mu - pa), "mu Ps - Pa")?;
    }
    // Direct forms by Cholesky, too.
    let gap_s = ps * cs - &qs;
    let gap_a = pa * ca - &qa;
    chol(&gap_s, "exp(-gs T) Ps - Ms' Ps Ms")?;
    chol(&gap_a, "exp(ga T) Pa - Ma' Pa Ma")?;
    Ok(Verification {
        normal_ratio,
        attacked_ratio,
        mu_needed,
        allowance,
        cond_ps,
        cond_pa,
        normal_gap_min_eig: eig_range(&gap_s).0,
        attacked_gap_min_eig: eig_range(&gap_a).0,
    })
}

/// Relative round-off of the generalised eigenvalues `lambda_max(P^-1 M' P' M)` of forms with
/// condition number at most `cond`: ~ n eps cond |M|^2, with room.
pub(super) fn ratio_allowance(cond: f64, ms: &DMatrix<f64>, ma: &DMatrix<f64>) -> f64 {
    let n = ms.nrows() as f64;
    let norm2 = |m: &DMatrix<f64>| SymmetricEigen::new(m.transpose() * m).eigenvalues.max();
    8.0 * n * f64::EPSILON * cond * (1.0 + norm2(ms).max(norm2(ma)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verify_rejects_what_does_not_hold() {
        let ms = DMatrix::from_row_slice(2, 2, &[0.99, 0.01, 0.0, 0.98]);
        let ma = DMatrix::from_row_slice(2, 2, &[1.0, 0.01, 0.0, 1.0]);
        let p = DMatrix::identity(2, 2);
        let t = 0.01;
        // |Ms|^2 is about 0.9802 + coupling: a decay of 0.5/s (e^-0.005) does not hold with P = I
        // for Ma, and ga = 0 cannot hold for a Jordan block at 1.
        assert!(verify(&ms, &ma, &p, &p, 0.5, 0.0, 1.0, t).is_err());
        assert!(verify(&ms, &ma, &p, &p, 0.5, 3.0, 1.0, t).is_ok());
        let pa = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1.0, 4.0]));
        assert!(
            verify(&ms, &ma, &p, &pa, 0.5, 5.0, 2.0, t).is_err(),
            "mu 2 < 4"
        );
        assert!(verify(&ms, &ma, &p, &pa, 0.5, 5.0, 4.01, t).is_ok());
    }
}
