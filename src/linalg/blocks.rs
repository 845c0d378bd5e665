//! Block matrices: stacking, block diagonals, the symmetric part and the block-triangular test.

use std::ops::Range;

use nalgebra::DMatrix;

/// Symmetric part `(M + M') / 2`.
pub fn sym(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}

/// `[top; bottom]`.
pub fn stack_rows(top: &DMatrix<f64>, bottom: &DMatrix<f64>) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(top.nrows() + bottom.nrows(), top.ncols());
    m.view_mut((0, 0), top.shape()).copy_from(top);
    m.view_mut((top.nrows(), 0), bottom.shape())
        .copy_from(bottom);
    m
}

/// `[left, right]`.
pub fn stack_cols(left: &DMatrix<f64>, right: &DMatrix<f64>) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(left.nrows(), left.ncols() + right.ncols());
    m.view_mut((0, 0), left.shape()).copy_from(left);
    m.view_mut((0, left.ncols()), right.shape())
        .copy_from(right);
    m
}

/// `diag(blocks)` of total size n.
pub fn block_diagonal(blocks: &[DMatrix<f64>], n: usize) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(n, n);
    let mut off = 0;
    for b in blocks {
        out.view_mut((off, off), b.shape()).copy_from(b);
        off += b.nrows();
    }
    out
}

/// The diagonal block of `m` on the index range `r`.
pub fn diagonal_block(m: &DMatrix<f64>, r: &Range<usize>) -> DMatrix<f64> {
    m.view((r.start, r.start), (r.len(), r.len())).into_owned()
}

/// Largest |entry| above the block diagonal, relative to the largest entry (0: block lower
/// triangular).
pub fn upper_block_residual(m: &DMatrix<f64>, blocks: &[Range<usize>]) -> f64 {
    let mut worst: f64 = 0.0;
    for (bi, ri) in blocks.iter().enumerate() {
        for rj in &blocks[bi + 1..] {
            for r in ri.clone() {
                for c in rj.clone() {
                    worst = worst.max(m[(r, c)].abs());
                }
            }
        }
    }
    worst / m.amax().max(f64::MIN_POSITIVE)
}
