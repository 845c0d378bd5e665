//! clarabel's svec order for symmetric matrices (upper triangle by columns, off-diagonals
//! times sqrt 2), in which PSD slacks are stored.

use nalgebra::DMatrix;

use super::error::LmiError;

/// Length of the svec of an n x n symmetric matrix: n(n+1)/2.
pub fn svec_len(n: usize) -> usize {
    n * (n + 1) / 2
}

/// Position of entry (i, j), i <= j, in clarabel's svec order (upper triangle by columns).
pub fn svec_index(i: usize, j: usize) -> usize {
    let (i, j) = if i <= j { (i, j) } else { (j, i) };
    j * (j + 1) / 2 + i
}

/// clarabel's svec: upper triangle stacked by columns, off-diagonals times sqrt 2.
pub fn svec(m: &DMatrix<f64>) -> Result<Vec<f64>, LmiError> {
    let n = m.nrows();
    if n != m.ncols() {
        return Err(LmiError::NotSquare {
            rows: n,
            cols: m.ncols(),
        });
    }
    let mut out = Vec::with_capacity(svec_len(n));
    for j in 0..n {
        for i in 0..=j {
            let s = if i == j {
                1.0
            } else {
                std::f64::consts::SQRT_2
            };
            out.push(s * m[(i, j)]);
        }
    }
    Ok(out)
}

/// Inverse of [`svec`]: the symmetric n x n matrix whose svec is `v`.
pub fn smat(v: &[f64], n: usize) -> Result<DMatrix<f64>, LmiError> {
    if v.len() != svec_len(n) {
        return Err(LmiError::Shape {
            op: "smat",
            left: (v.len(), 1),
            right: (svec_len(n), 1),
        });
    }
    let mut m = DMatrix::zeros(n, n);
    for j in 0..n {
        for i in 0..=j {
            let s = if i == j {
                1.0
            } else {
                std::f64::consts::FRAC_1_SQRT_2
            };
            let x = s * v[svec_index(i, j)];
            m[(i, j)] = x;
            m[(j, i)] = x;
        }
    }
    Ok(m)
}
