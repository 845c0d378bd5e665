//! Exact diagonal scalings: Osborne balancing by powers of two and the similarity `D^-1 M D`
//! (both exact in floating point, so a certificate of the scaled pair is one of the original).

use nalgebra::DMatrix;

/// Exact diagonal balancing (Osborne, powers of two) of the pair: D with `D^-1 M D` of
/// comparable row and column norms for `|Ms| + |Ma|`. Powers of two keep the similarity exact
/// in floating point, so a certificate of the balanced pair is one of the original pair.
pub fn balance_pair(ms: &DMatrix<f64>, ma: &DMatrix<f64>) -> Vec<i32> {
    let n = ms.nrows();
    let mut e = vec![0i32; n];
    let s = ms.abs() + ma.abs();
    for _ in 0..50 {
        let mut changed = false;
        for i in 0..n {
            let scale = |k: usize| 2f64.powi(e[k]);
            // Entry (i, j) of D^-1 S D is s_ij d_j / d_i.
            let (mut r, mut c) = (0.0, 0.0);
            for j in 0..n {
                if j != i {
                    r += s[(i, j)] * scale(j);
                    c += s[(j, i)] / scale(j);
                }
            }
            r /= scale(i);
            c *= scale(i);
            if r == 0.0 || c == 0.0 {
                continue;
            }
            // d_i -> 2 d_i halves the row sum and doubles the column sum.
            let mut f = 0i32;
            let (mut rr, mut cc) = (r, c);
            while rr > 2.0 * cc && f < 30 {
                rr /= 2.0;
                cc *= 2.0;
                f += 1;
            }
            while cc > 2.0 * rr && f > -30 {
                rr *= 2.0;
                cc /= 2.0;
                f -= 1;
            }
            if f != 0 && rr + cc < 0.95 * (r + c) {
                e[i] += f;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    e
}

/// `D^-1 M D` for `D = diag(2^e)` (exact).
pub fn similarity(m: &DMatrix<f64>, e: &[i32]) -> DMatrix<f64> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| {
        m[(i, j)] * 2f64.powi(e[j] - e[i])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balancing_is_exact_and_evens_out_scales() {
        let ms = DMatrix::from_row_slice(3, 3, &[0.9, 1e6, 0.0, 1e-6, 0.9, 1e3, 0.0, 1e-3, 0.9]);
        let ma = ms.clone() * 1.01;
        let e = balance_pair(&ms, &ma);
        let b = similarity(&ms, &e);
        // Diagonal unchanged, off-diagonal pairs within a factor 4 of each other.
        for i in 0..3 {
            assert_eq!(b[(i, i)], ms[(i, i)]);
        }
        for (i, j) in [(0, 1), (1, 2)] {
            let r = b[(i, j)] / b[(j, i)];
            assert!(
                (0.25..=4.0).contains(&r),
                "({i},{j}) ratio {r}, exponents {e:?}"
            );
        }
        // Powers of two: mapping back is exact.
        let back = DMatrix::from_fn(3, 3, |i, j| b[(i, j)] * 2f64.powi(e[i] - e[j]));
        assert_eq!(back, ms);
    }
}
