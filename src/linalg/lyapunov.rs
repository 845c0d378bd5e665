//! The discrete Lyapunov sum `P = sum_k (A')^k A^k` by Smith's doubling.

use nalgebra::DMatrix;

/// Doubling steps of the Smith iteration: `A^(2^k)` after k steps, so 2^64 steps of the map.
const MAX_DOUBLINGS: usize = 64;

/// `P = sum_k (A')^k A^k` for `A = M / sqrt(c)` by Smith's doubling, or `None` when `A` is not
/// Schur stable (the sum does not settle).
pub fn discrete_lyapunov(m: &DMatrix<f64>, c: f64) -> Option<DMatrix<f64>> {
    let n = m.nrows();
    let mut a = m / c.sqrt();
    let mut p = DMatrix::<f64>::identity(n, n);
    for _ in 0..MAX_DOUBLINGS {
        let next = &p + a.transpose() * &p * &a;
        a = &a * &a;
        let settled = (&next - &p).amax() <= 1e-14 * next.amax();
        p = (&next + next.transpose()) * 0.5;
        if !p.iter().all(|v| v.is_finite()) || p.amax() > 1e200 {
            return None;
        }
        if settled && a.amax() < 1e-12 {
            return Some(p);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smith_doubling_solves_the_equation() {
        for diag in [[0.9, 0.7, 0.6], [0.9, 0.95, 0.8]] {
            let m = DMatrix::from_row_slice(
                3,
                3,
                &[diag[0], 0.2, 0.0, 0.0, diag[1], 0.1, 0.02, 0.0, diag[2]],
            );
            let c = 0.99;
            let p = discrete_lyapunov(&m, c).unwrap_or_else(|| panic!("stable: {m}"));
            // M' P M = c (P - I)
            let resid = m.transpose() * &p * &m - (&p - DMatrix::identity(3, 3)) * c;
            assert!(resid.amax() < 1e-10 * p.amax(), "{resid}");
        }
        let unstable = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 0.5]);
        assert!(discrete_lyapunov(&unstable, 0.999).is_none());
    }
}
