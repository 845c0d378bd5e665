//! Affine expressions in the decision variables: scalars ([`LinExpr`]), variable handles and
//! matrices of them ([`MatExpr`]) with the products, transposes and blocks LMIs are built from.

use nalgebra::DMatrix;

use super::error::LmiError;
use super::svec::svec_index;

/// Relative tolerance for the symmetry check of an LMI expression.
const SYMMETRY_TOL: f64 = 1e-9;

/// An affine scalar expression `constant + sum coef * x[index]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinExpr {
    /// The constant term.
    pub constant: f64,
    /// (variable index, coefficient) pairs, kept sorted and merged by `compact`.
    pub(super) terms: Vec<(usize, f64)>,
}

impl LinExpr {
    /// The constant expression `c`.
    pub fn constant(c: f64) -> Self {
        LinExpr {
            constant: c,
            terms: Vec::new(),
        }
    }

    /// One scalar variable times a coefficient (internal: handles build these).
    pub(super) fn term(index: usize, coef: f64) -> Self {
        LinExpr {
            constant: 0.0,
            terms: vec![(index, coef)],
        }
    }

    /// The (variable index, coefficient) pairs.
    pub fn terms(&self) -> &[(usize, f64)] {
        &self.terms
    }

    /// Sort and merge terms so that equal expressions compare equal and stay small.
    pub(super) fn compact(mut self) -> Self {
        self.terms.sort_by_key(|t| t.0);
        let mut out: Vec<(usize, f64)> = Vec::with_capacity(self.terms.len());
        for (i, c) in self.terms {
            match out.last_mut() {
                Some(last) if last.0 == i => last.1 += c,
                _ => out.push((i, c)),
            }
        }
        out.retain(|t| t.1 != 0.0);
        LinExpr {
            constant: self.constant,
            terms: out,
        }
    }

    /// `self + c * other`, compacted (the workhorse of the matrix products).
    pub(super) fn axpy(&mut self, c: f64, other: &LinExpr) {
        if c == 0.0 {
            return;
        }
        self.constant += c * other.constant;
        self.terms
            .extend(other.terms.iter().map(|&(i, a)| (i, c * a)));
    }

    /// `c * self`.
    pub fn scale(&self, c: f64) -> Self {
        LinExpr {
            constant: c * self.constant,
            terms: self.terms.iter().map(|&(i, a)| (i, c * a)).collect(),
        }
        .compact()
    }

    /// `self + other`.
    pub fn plus(&self, other: &LinExpr) -> Self {
        let mut out = self.clone();
        out.axpy(1.0, other);
        out.compact()
    }

    /// `self - other`.
    pub fn minus(&self, other: &LinExpr) -> Self {
        let mut out = self.clone();
        out.axpy(-1.0, other);
        out.compact()
    }

    /// Value at the scalar variable vector `x` (indices must be in range).
    pub(super) fn eval(&self, x: &[f64]) -> Result<f64, LmiError> {
        let mut v = self.constant;
        for &(i, c) in &self.terms {
            let xi = x.get(i).ok_or(LmiError::ForeignVariable {
                index: i,
                n_vars: x.len(),
            })?;
            v += c * xi;
        }
        Ok(v)
    }

    /// Largest variable index used, to catch handles from another problem.
    pub(super) fn max_index(&self) -> Option<usize> {
        self.terms.iter().map(|t| t.0).max()
    }

    /// Whether the constant and all coefficients are finite.
    pub(super) fn is_finite(&self) -> bool {
        self.constant.is_finite() && self.terms.iter().all(|t| t.1.is_finite())
    }

    /// Largest absolute constant or coefficient (scale for the symmetry check).
    pub(super) fn max_abs(&self) -> f64 {
        self.terms
            .iter()
            .map(|t| t.1.abs())
            .fold(self.constant.abs(), f64::max)
    }
}

impl From<f64> for LinExpr {
    fn from(c: f64) -> Self {
        LinExpr::constant(c)
    }
}

impl From<Scalar> for LinExpr {
    fn from(s: Scalar) -> Self {
        s.expr()
    }
}

/// Handle to a scalar decision variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Scalar(pub(super) usize);

impl Scalar {
    /// The variable as an affine expression.
    pub fn expr(self) -> LinExpr {
        LinExpr::term(self.0, 1.0)
    }
}

/// Handle to a symmetric n x n matrix variable (n(n+1)/2 scalars, svec-indexed).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SymVar {
    pub(super) offset: usize,
    pub(super) n: usize,
}

impl SymVar {
    /// Dimension n.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// The variable as a matrix expression (entry (i,j) and (j,i) share one scalar).
    pub fn expr(&self) -> MatExpr {
        let n = self.n;
        let mut data = Vec::with_capacity(n * n);
        for j in 0..n {
            for i in 0..n {
                data.push(LinExpr::term(self.offset + svec_index(i, j), 1.0));
            }
        }
        MatExpr {
            rows: n,
            cols: n,
            data,
        }
    }
}

/// Handle to a full rows x cols matrix variable (column-major scalars).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MatVar {
    pub(super) offset: usize,
    pub(super) rows: usize,
    pub(super) cols: usize,
}

impl MatVar {
    /// Shape (rows, cols).
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// The variable as a matrix expression.
    pub fn expr(&self) -> MatExpr {
        let data = (0..self.rows * self.cols)
            .map(|k| LinExpr::term(self.offset + k, 1.0))
            .collect();
        MatExpr {
            rows: self.rows,
            cols: self.cols,
            data,
        }
    }
}

/// A matrix whose entries are affine in the decision variables (column-major).
#[derive(Debug, Clone, PartialEq)]
pub struct MatExpr {
    pub(super) rows: usize,
    pub(super) cols: usize,
    pub(super) data: Vec<LinExpr>,
}

impl MatExpr {
    /// The rows x cols zero matrix.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        MatExpr {
            rows,
            cols,
            data: vec![LinExpr::default(); rows * cols],
        }
    }

    /// The n x n identity.
    pub fn identity(n: usize) -> Self {
        Self::constant(&DMatrix::identity(n, n))
    }

    /// A constant matrix.
    pub fn constant(m: &DMatrix<f64>) -> Self {
        MatExpr {
            rows: m.nrows(),
            cols: m.ncols(),
            data: m.iter().map(|&c| LinExpr::constant(c)).collect(),
        }
    }

    /// A 1 x 1 expression.
    pub fn scalar(e: impl Into<LinExpr>) -> Self {
        MatExpr {
            rows: 1,
            cols: 1,
            data: vec![e.into()],
        }
    }

    /// Constant matrix times an affine scalar, e.g. `t * I`.
    pub fn constant_times(m: &DMatrix<f64>, s: &LinExpr) -> Self {
        MatExpr {
            rows: m.nrows(),
            cols: m.ncols(),
            data: m.iter().map(|&c| s.scale(c)).collect(),
        }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Shape (rows, cols).
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// Entry (i, j), if in range.
    pub fn entry(&self, i: usize, j: usize) -> Option<&LinExpr> {
        if i < self.rows && j < self.cols {
            self.data.get(j * self.rows + i)
        } else {
            None
        }
    }

    /// Entry (i, j) for indices known to be in range.
    pub(super) fn at(&self, i: usize, j: usize) -> &LinExpr {
        &self.data[j * self.rows + i]
    }

    /// The transpose.
    pub fn transpose(&self) -> Self {
        let mut data = Vec::with_capacity(self.data.len());
        for j in 0..self.rows {
            for i in 0..self.cols {
                data.push(self.at(j, i).clone());
            }
        }
        MatExpr {
            rows: self.cols,
            cols: self.rows,
            data,
        }
    }

    /// `c * self`.
    pub fn scale(&self, c: f64) -> Self {
        MatExpr {
            rows: self.rows,
            cols: self.cols,
            data: self.data.iter().map(|e| e.scale(c)).collect(),
        }
    }

    /// `self + c * other` (shared by add and sub).
    fn axpy(&self, c: f64, other: &MatExpr, op: &'static str) -> Result<Self, LmiError> {
        if self.shape() != other.shape() {
            return Err(LmiError::Shape {
                op,
                left: self.shape(),
                right: other.shape(),
            });
        }
        let data = self
            .data
            .iter()
            .zip(&other.data)
            .map(|(a, b)| {
                let mut e = a.clone();
                e.axpy(c, b);
                e.compact()
            })
            .collect();
        Ok(MatExpr {
            rows: self.rows,
            cols: self.cols,
            data,
        })
    }

    /// `self + other`.
    pub fn add(&self, other: &MatExpr) -> Result<Self, LmiError> {
        self.axpy(1.0, other, "add")
    }

    /// `self - other`.
    pub fn sub(&self, other: &MatExpr) -> Result<Self, LmiError> {
        self.axpy(-1.0, other, "sub")
    }

    /// `self + m` for a constant matrix `m`.
    pub fn add_constant(&self, m: &DMatrix<f64>) -> Result<Self, LmiError> {
        self.add(&MatExpr::constant(m))
    }

    /// `a * self` for a constant matrix `a` (e.g. `A X`, `B Y`).
    pub fn premul(&self, a: &DMatrix<f64>) -> Result<Self, LmiError> {
        if a.ncols() != self.rows {
            return Err(LmiError::Shape {
                op: "premul",
                left: a.shape(),
                right: self.shape(),
            });
        }
        let mut data = Vec::with_capacity(a.nrows() * self.cols);
        for j in 0..self.cols {
            for i in 0..a.nrows() {
                let mut e = LinExpr::default();
                for k in 0..self.rows {
                    e.axpy(a[(i, k)], self.at(k, j));
                }
                data.push(e.compact());
            }
        }
        Ok(MatExpr {
            rows: a.nrows(),
            cols: self.cols,
            data,
        })
    }

    /// `self * a` for a constant matrix `a` (e.g. `X A'`, `W C`).
    pub fn postmul(&self, a: &DMatrix<f64>) -> Result<Self, LmiError> {
        if self.cols != a.nrows() {
            return Err(LmiError::Shape {
                op: "postmul",
                left: self.shape(),
                right: a.shape(),
            });
        }
        let mut data = Vec::with_capacity(self.rows * a.ncols());
        for j in 0..a.ncols() {
            for i in 0..self.rows {
                let mut e = LinExpr::default();
                for k in 0..self.cols {
                    e.axpy(a[(k, j)], self.at(i, k));
                }
                data.push(e.compact());
            }
        }
        Ok(MatExpr {
            rows: self.rows,
            cols: a.ncols(),
            data,
        })
    }

    /// `self + self'` (e.g. `B Y + Y' B'`); square only.
    pub fn plus_transpose(&self) -> Result<Self, LmiError> {
        self.add(&self.transpose())
    }

    /// `self - self'` (e.g. `B Y - Y' B'`); square only.
    pub fn minus_transpose(&self) -> Result<Self, LmiError> {
        self.sub(&self.transpose())
    }

    /// `A X + X A'` (the Lyapunov operator; pass `A'` to get `A' P + P A`).
    pub fn lyapunov(a: &DMatrix<f64>, x: &MatExpr) -> Result<Self, LmiError> {
        x.premul(a)?.plus_transpose()
    }

    /// Block matrix from rows of blocks; blocks in a row share their row count, blocks in a
    /// column share their column count.
    pub fn block(blocks: &[&[&MatExpr]]) -> Result<Self, LmiError> {
        let first_row = blocks.first().ok_or(LmiError::Shape {
            op: "block (no block rows)",
            left: (0, 0),
            right: (0, 0),
        })?;
        let col_widths: Vec<usize> = first_row.iter().map(|b| b.cols).collect();
        let total_cols: usize = col_widths.iter().sum();
        let mut row_heights = Vec::with_capacity(blocks.len());
        for row in blocks {
            if row.len() != col_widths.len() {
                return Err(LmiError::Shape {
                    op: "block (blocks per row)",
                    left: (row.len(), 0),
                    right: (col_widths.len(), 0),
                });
            }
            let h = row.first().map_or(0, |b| b.rows);
            for (b, &w) in row.iter().zip(&col_widths) {
                if b.rows != h || b.cols != w {
                    return Err(LmiError::Shape {
                        op: "block",
                        left: b.shape(),
                        right: (h, w),
                    });
                }
            }
            row_heights.push(h);
        }
        let total_rows: usize = row_heights.iter().sum();
        let mut out = MatExpr::zeros(total_rows, total_cols);
        let mut r0 = 0;
        for (row, &h) in blocks.iter().zip(&row_heights) {
            let mut c0 = 0;
            for (b, &w) in row.iter().zip(&col_widths) {
                for j in 0..w {
                    for i in 0..h {
                        out.data[(c0 + j) * total_rows + r0 + i] = b.at(i, j).clone();
                    }
                }
                c0 += w;
            }
            r0 += h;
        }
        Ok(out)
    }

    /// The 2 x 2 block matrix `[[e11, e12], [e21, e22]]`.
    pub fn block2(
        e11: &MatExpr,
        e12: &MatExpr,
        e21: &MatExpr,
        e22: &MatExpr,
    ) -> Result<Self, LmiError> {
        Self::block(&[&[e11, e12], &[e21, e22]])
    }

    /// Numeric value at the scalar variable vector `x`.
    pub(super) fn eval(&self, x: &[f64]) -> Result<DMatrix<f64>, LmiError> {
        let mut m = DMatrix::zeros(self.rows, self.cols);
        for j in 0..self.cols {
            for i in 0..self.rows {
                m[(i, j)] = self.at(i, j).eval(x)?;
            }
        }
        Ok(m)
    }

    /// Check square, non-empty, finite and symmetric: an LMI only reads the upper triangle.
    pub(super) fn check_lmi(&self) -> Result<(), LmiError> {
        if self.rows != self.cols || self.rows == 0 {
            return Err(LmiError::NotSquare {
                rows: self.rows,
                cols: self.cols,
            });
        }
        if !self.data.iter().all(LinExpr::is_finite) {
            return Err(LmiError::NonFinite("LMI expression"));
        }
        for j in 0..self.cols {
            for i in 0..j {
                let (a, b) = (self.at(i, j), self.at(j, i));
                let d = a.minus(b);
                let tol = SYMMETRY_TOL * (1.0 + a.max_abs().max(b.max_abs()));
                if d.max_abs() > tol {
                    return Err(LmiError::NotSymmetric { row: i, col: j });
                }
            }
        }
        Ok(())
    }
}
