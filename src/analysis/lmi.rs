//! A small LMI layer over clarabel that reads like the math.
//!
//! Variables (scalars, symmetric and full matrices) are scalar decision variables underneath;
//! a [`MatExpr`] is a matrix whose entries are affine in them ([`LinExpr`]), so `A X + X A'`,
//! `B Y`, transposes and block matrices (Schur complements) are built with ordinary methods.
//! Each `expr >= margin I` becomes its own PSD cone (block-diagonal LMIs are much faster as
//! separate cones than as one big cone). clarabel's convention is `s = b - A x` in the cone,
//! with PSD slacks in [`svec`] order (upper triangle by columns, off-diagonals times sqrt 2).
//! Only clarabel's `Solved` counts as feasible: anything else is an error.

use std::fmt;
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::DMatrix;
use serde::Serialize;
use thiserror::Error;

/// Relative tolerance for the symmetry check of an LMI expression.
const SYMMETRY_TOL: f64 = 1e-9;

/// Solver status, mirroring clarabel's `SolverStatus` (serialisable, printable).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Status {
    /// The solver has not run.
    Unsolved,
    /// Solved to full accuracy: the only status counted as feasible.
    Solved,
    /// Primal infeasibility certificate found.
    PrimalInfeasible,
    /// Dual infeasibility certificate found (primal unbounded).
    DualInfeasible,
    /// Solved to reduced accuracy (not counted as feasible).
    AlmostSolved,
    /// Primal infeasible to reduced accuracy.
    AlmostPrimalInfeasible,
    /// Dual infeasible to reduced accuracy.
    AlmostDualInfeasible,
    /// Iteration limit reached.
    MaxIterations,
    /// Time limit reached.
    MaxTime,
    /// Numerical error inside the solver.
    NumericalError,
    /// The solver stopped making progress.
    InsufficientProgress,
    /// Stopped by a user callback.
    CallbackTerminated,
}

impl From<SolverStatus> for Status {
    fn from(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Unsolved => Status::Unsolved,
            SolverStatus::Solved => Status::Solved,
            SolverStatus::PrimalInfeasible => Status::PrimalInfeasible,
            SolverStatus::DualInfeasible => Status::DualInfeasible,
            SolverStatus::AlmostSolved => Status::AlmostSolved,
            SolverStatus::AlmostPrimalInfeasible => Status::AlmostPrimalInfeasible,
            SolverStatus::AlmostDualInfeasible => Status::AlmostDualInfeasible,
            SolverStatus::MaxIterations => Status::MaxIterations,
            SolverStatus::MaxTime => Status::MaxTime,
            SolverStatus::NumericalError => Status::NumericalError,
            SolverStatus::InsufficientProgress => Status::InsufficientProgress,
            SolverStatus::CallbackTerminated => Status::CallbackTerminated,
        }
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self, f)
    }
}

/// Cost of one solve: wall time (assembly + setup + solve) and interior-point iterations.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SolveStats {
    /// Wall time of assembly, solver setup and solve, in milliseconds.
    pub solve_ms: f64,
    /// clarabel's own solve time, in milliseconds.
    pub solver_ms: f64,
    /// Interior-point iterations.
    pub iterations: u32,
}

/// Errors from building or solving an LMI problem.
#[derive(Debug, Error)]
pub enum LmiError {
    /// Two operands have incompatible shapes.
    #[error("shape mismatch in {op}: {left:?} vs {right:?}")]
    Shape {
        /// The operation that failed.
        op: &'static str,
        /// Shape of the left operand (rows, cols).
        left: (usize, usize),
        /// Shape of the right operand (rows, cols).
        right: (usize, usize),
    },
    /// An LMI expression must be square.
    #[error("LMI expression must be square and non-empty, got {rows}x{cols}")]
    NotSquare {
        /// Rows of the expression.
        rows: usize,
        /// Columns of the expression.
        cols: usize,
    },
    /// An LMI expression differs from its transpose.
    #[error("LMI expression is not symmetric: entry ({row}, {col}) differs from ({col}, {row})")]
    NotSymmetric {
        /// Row of the first offending entry.
        row: usize,
        /// Column of the first offending entry.
        col: usize,
    },
    /// A constant, coefficient or margin is NaN or infinite.
    #[error("non-finite number in {0}")]
    NonFinite(&'static str),
    /// A variable handle or expression refers to variables this problem does not have.
    #[error("variable index {index} out of range: the problem has {n_vars} scalar variables")]
    ForeignVariable {
        /// The offending scalar index.
        index: usize,
        /// Number of scalar variables in the problem.
        n_vars: usize,
    },
    /// The problem has no variables.
    #[error("the problem has no variables")]
    Empty,
    /// clarabel rejected the problem data or settings.
    #[error("solver rejected the problem: {0}")]
    Setup(String),
    /// The constraints cannot all hold (primal infeasibility certificate).
    #[error("LMI problem is infeasible (solver status {status})")]
    Infeasible {
        /// clarabel's status (PrimalInfeasible or AlmostPrimalInfeasible).
        status: Status,
        /// Cost of the solve.
        stats: SolveStats,
    },
    /// The objective is unbounded below (dual infeasibility certificate).
    #[error("LMI problem is unbounded (solver status {status})")]
    Unbounded {
        /// clarabel's status (DualInfeasible or AlmostDualInfeasible).
        status: Status,
        /// Cost of the solve.
        stats: SolveStats,
    },
    /// The solver ended without a full-accuracy answer.
    #[error("LMI solver failed with status {status}")]
    SolverFailed {
        /// clarabel's status.
        status: Status,
        /// Cost of the solve.
        stats: SolveStats,
    },
}

impl LmiError {
    /// Cost of the solve, when the error came out of one.
    pub fn stats(&self) -> Option<SolveStats> {
        match self {
            LmiError::Infeasible { stats, .. }
            | LmiError::Unbounded { stats, .. }
            | LmiError::SolverFailed { stats, .. } => Some(*stats),
            _ => None,
        }
    }
}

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

/// An affine scalar expression `constant + sum coef * x[index]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinExpr {
    /// The constant term.
    pub constant: f64,
    /// (variable index, coefficient) pairs, kept sorted and merged by `compact`.
    terms: Vec<(usize, f64)>,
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
    fn term(index: usize, coef: f64) -> Self {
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
    fn compact(mut self) -> Self {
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
    fn axpy(&mut self, c: f64, other: &LinExpr) {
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
    fn eval(&self, x: &[f64]) -> Result<f64, LmiError> {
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
    fn max_index(&self) -> Option<usize> {
        self.terms.iter().map(|t| t.0).max()
    }

    /// Whether the constant and all coefficients are finite.
    fn is_finite(&self) -> bool {
        self.constant.is_finite() && self.terms.iter().all(|t| t.1.is_finite())
    }

    /// Largest absolute constant or coefficient (scale for the symmetry check).
    fn max_abs(&self) -> f64 {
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
pub struct Scalar(usize);

impl Scalar {
    /// The variable as an affine expression.
    pub fn expr(self) -> LinExpr {
        LinExpr::term(self.0, 1.0)
    }
}

/// Handle to a symmetric n x n matrix variable (n(n+1)/2 scalars, svec-indexed).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SymVar {
    offset: usize,
    n: usize,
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
    offset: usize,
    rows: usize,
    cols: usize,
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
    rows: usize,
    cols: usize,
    data: Vec<LinExpr>,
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
    fn at(&self, i: usize, j: usize) -> &LinExpr {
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
    fn eval(&self, x: &[f64]) -> Result<DMatrix<f64>, LmiError> {
        let mut m = DMatrix::zeros(self.rows, self.cols);
        for j in 0..self.cols {
            for i in 0..self.rows {
                m[(i, j)] = self.at(i, j).eval(x)?;
            }
        }
        Ok(m)
    }

    /// Check square, non-empty, finite and symmetric: an LMI only reads the upper triangle.
    fn check_lmi(&self) -> Result<(), LmiError> {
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

/// Solver options passed to clarabel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SolveOptions {
    /// Interior-point iteration limit.
    pub max_iter: u32,
    /// Time limit in seconds (infinite: none).
    pub time_limit_s: f64,
    /// Print clarabel's progress.
    pub verbose: bool,
    /// Also return `AlmostSolved` points, for callers that verify the numbers themselves
    /// (certificates are checked by Cholesky and eigenvalues, whatever the solver says).
    pub accept_almost_solved: bool,
    /// Gap and feasibility tolerance (clarabel's tol_gap_abs, tol_gap_rel, tol_feas).
    pub tolerance: f64,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            max_iter: 200,
            time_limit_s: f64::INFINITY,
            verbose: false,
            accept_almost_solved: false,
            tolerance: 1e-8,
        }
    }
}

/// One constraint, stored in the cone form `expr >= 0` (PSD) or `lin >= 0` / `lin == 0`.
#[derive(Debug, Clone)]
enum Constraint {
    /// `expr >= 0` in the PSD sense (1 x 1 goes to a nonnegative cone).
    Psd(MatExpr),
    /// `lin >= 0`.
    NonNeg(LinExpr),
    /// `lin == 0`.
    Zero(LinExpr),
}

/// An LMI problem: variables, constraints and a linear objective to minimise.
#[derive(Debug, Clone, Default)]
pub struct Problem {
    n_vars: usize,
    constraints: Vec<Constraint>,
    objective: LinExpr,
    options: SolveOptions,
}

impl Problem {
    /// An empty problem with default options.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty problem with the given solver options.
    pub fn with_options(options: SolveOptions) -> Self {
        Problem {
            options,
            ..Self::default()
        }
    }

    /// Number of scalar decision variables so far.
    pub fn num_vars(&self) -> usize {
        self.n_vars
    }

    /// Number of constraints (cones) so far.
    pub fn num_constraints(&self) -> usize {
        self.constraints.len()
    }

    /// Reserve `k` consecutive scalar variables and return the first index.
    fn alloc(&mut self, k: usize) -> usize {
        let off = self.n_vars;
        self.n_vars += k;
        off
    }

    /// A new scalar variable.
    pub fn scalar(&mut self) -> Scalar {
        Scalar(self.alloc(1))
    }

    /// A new symmetric n x n matrix variable.
    pub fn symmetric(&mut self, n: usize) -> SymVar {
        SymVar {
            offset: self.alloc(svec_len(n)),
            n,
        }
    }

    /// A new full rows x cols matrix variable.
    pub fn matrix(&mut self, rows: usize, cols: usize) -> MatVar {
        MatVar {
            offset: self.alloc(rows * cols),
            rows,
            cols,
        }
    }

    /// Reject expressions that use variables this problem never created.
    fn check_indices<'a>(&self, exprs: impl Iterator<Item = &'a LinExpr>) -> Result<(), LmiError> {
        for e in exprs {
            if let Some(i) = e.max_index() {
                if i >= self.n_vars {
                    return Err(LmiError::ForeignVariable {
                        index: i,
                        n_vars: self.n_vars,
                    });
                }
            }
        }
        Ok(())
    }

    /// Constrain `expr >= margin * I` (its own PSD cone).
    pub fn psd(&mut self, expr: &MatExpr, margin: f64) -> Result<(), LmiError> {
        if !margin.is_finite() {
            return Err(LmiError::NonFinite("margin"));
        }
        expr.check_lmi()?;
        self.check_indices(expr.data.iter())?;
        let shifted = expr.add_constant(&DMatrix::from_diagonal_element(
            expr.rows, expr.rows, -margin,
        ))?;
        self.constraints.push(Constraint::Psd(shifted));
        Ok(())
    }

    /// Constrain `expr <= -margin * I` (its own PSD cone, on `-expr`).
    pub fn nsd(&mut self, expr: &MatExpr, margin: f64) -> Result<(), LmiError> {
        self.psd(&expr.scale(-1.0), margin)
    }

    /// Constrain the scalar `lhs >= rhs`.
    pub fn scalar_geq(&mut self, lhs: impl Into<LinExpr>, rhs: f64) -> Result<(), LmiError> {
        let e = lhs.into().minus(&LinExpr::constant(rhs));
        self.push_scalar(e, false)
    }

    /// Constrain the scalar `lhs <= rhs`.
    pub fn scalar_leq(&mut self, lhs: impl Into<LinExpr>, rhs: f64) -> Result<(), LmiError> {
        let e = LinExpr::constant(rhs).minus(&lhs.into());
        self.push_scalar(e, false)
    }

    /// Constrain the scalar `lhs == rhs`.
    pub fn scalar_eq(&mut self, lhs: impl Into<LinExpr>, rhs: f64) -> Result<(), LmiError> {
        let e = lhs.into().minus(&LinExpr::constant(rhs));
        self.push_scalar(e, true)
    }

    /// Validate and store a scalar constraint `e >= 0` or `e == 0`.
    fn push_scalar(&mut self, e: LinExpr, eq: bool) -> Result<(), LmiError> {
        if !e.is_finite() {
            return Err(LmiError::NonFinite("scalar constraint"));
        }
        self.check_indices(std::iter::once(&e))?;
        self.constraints.push(if eq {
            Constraint::Zero(e)
        } else {
            Constraint::NonNeg(e)
        });
        Ok(())
    }

    /// Set the objective to minimise (default: 0, a feasibility problem).
    pub fn minimize(&mut self, objective: impl Into<LinExpr>) -> Result<(), LmiError> {
        let e = objective.into().compact();
        if !e.is_finite() {
            return Err(LmiError::NonFinite("objective"));
        }
        self.check_indices(std::iter::once(&e))?;
        self.objective = e;
        Ok(())
    }

    /// Solve with clarabel; only `Solved` is returned as a [`Solution`].
    pub fn solve(&self) -> Result<Solution, LmiError> {
        single_threaded_blas();
        let start = Instant::now();
        let n = self.n_vars;
        if n == 0 {
            return Err(LmiError::Empty);
        }
        let (mut ri, mut ci, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::new();
        let mut cones = Vec::with_capacity(self.constraints.len());
        // s = b - A x: a row with affine value `c + sum a_k x_k` has b = c and A = -a.
        let mut push_row = |e: &LinExpr, scale: f64, b: &mut Vec<f64>| {
            let row = b.len();
            b.push(scale * e.constant);
            for &(k, a) in &e.terms {
                ri.push(row);
                ci.push(k);
                vals.push(-scale * a);
            }
        };
        for c in &self.constraints {
            match c {
                Constraint::Psd(e) if e.rows == 1 => {
                    push_row(e.at(0, 0), 1.0, &mut b);
                    cones.push(SupportedConeT::NonnegativeConeT(1));
                }
                Constraint::Psd(e) => {
                    for j in 0..e.cols {
                        for i in 0..=j {
                            let s = if i == j {
                                1.0
                            } else {
                                std::f64::consts::SQRT_2
                            };
                            push_row(e.at(i, j), s, &mut b);
                        }
                    }
                    cones.push(SupportedConeT::PSDTriangleConeT(e.rows));
                }
                Constraint::NonNeg(e) => {
                    push_row(e, 1.0, &mut b);
                    cones.push(SupportedConeT::NonnegativeConeT(1));
                }
                Constraint::Zero(e) => {
                    push_row(e, 1.0, &mut b);
                    cones.push(SupportedConeT::ZeroConeT(1));
                }
            }
        }
        let m = b.len();
        let a = CscMatrix::new_from_triplets(m, n, ri, ci, vals);
        let p = CscMatrix::<f64>::zeros((n, n));
        let mut q = vec![0.0; n];
        for &(k, c) in &self.objective.terms {
            q[k] += c;
        }
        let settings = DefaultSettings::<f64> {
            verbose: self.options.verbose,
            max_iter: self.options.max_iter,
            time_limit: self.options.time_limit_s,
            tol_gap_abs: self.options.tolerance,
            tol_gap_rel: self.options.tolerance,
            tol_feas: self.options.tolerance,
            ..DefaultSettings::default()
        };
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| LmiError::Setup(e.to_string()))?;
        solver.solve();
        let sol = &solver.solution;
        let status = Status::from(sol.status);
        let stats = SolveStats {
            solve_ms: start.elapsed().as_secs_f64() * 1e3,
            solver_ms: sol.solve_time * 1e3,
            iterations: sol.iterations,
        };
        match status {
            Status::Solved | Status::AlmostSolved
                if status == Status::Solved || self.options.accept_almost_solved =>
            {
                Ok(Solution {
                    x: sol.x.clone(),
                    status,
                    objective: sol.obj_val + self.objective.constant,
                    stats,
                })
            }
            Status::PrimalInfeasible | Status::AlmostPrimalInfeasible => {
                Err(LmiError::Infeasible { status, stats })
            }
            Status::DualInfeasible | Status::AlmostDualInfeasible => {
                Err(LmiError::Unbounded { status, stats })
            }
            _ => Err(LmiError::SolverFailed { status, stats }),
        }
    }
}

unsafe extern "C" {
    /// OpenBLAS's thread-count switch (the library is linked by build.rs).
    fn openblas_set_num_threads(num_threads: std::ffi::c_int);
}

/// clarabel's dense calls are on matrices of a few dozen rows: OpenBLAS's own threads cost
/// far more than they save there (measured: 17 s of system time in a 21 s certificate search)
/// and fight the per-vehicle solver threads, so BLAS runs on the calling thread.
fn single_threaded_blas() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    // SAFETY: a plain setter of OpenBLAS's global thread count, called once before any solve.
    ONCE.call_once(|| unsafe { openblas_set_num_threads(1) });
}

/// A solved problem: variable values and the cost of the solve.
#[derive(Debug, Clone)]
pub struct Solution {
    x: Vec<f64>,
    /// `Solved`, or `AlmostSolved` when the options accept it (other statuses are errors).
    pub status: Status,
    /// Objective value (including its constant).
    pub objective: f64,
    /// Cost of the solve.
    pub stats: SolveStats,
}

impl Solution {
    /// The raw scalar variable vector.
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// Value of a scalar variable.
    pub fn value(&self, s: Scalar) -> Result<f64, LmiError> {
        s.expr().eval(&self.x)
    }

    /// Value of a symmetric matrix variable.
    pub fn sym(&self, v: &SymVar) -> Result<DMatrix<f64>, LmiError> {
        v.expr().eval(&self.x)
    }

    /// Value of a full matrix variable.
    pub fn mat(&self, v: &MatVar) -> Result<DMatrix<f64>, LmiError> {
        v.expr().eval(&self.x)
    }

    /// Value of a matrix expression.
    pub fn eval(&self, e: &MatExpr) -> Result<DMatrix<f64>, LmiError> {
        e.eval(&self.x)
    }

    /// Value of a scalar expression.
    pub fn eval_scalar(&self, e: &LinExpr) -> Result<f64, LmiError> {
        e.eval(&self.x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type R<T> = Result<T, Box<dyn std::error::Error>>;

    fn trace(e: &MatExpr) -> LinExpr {
        (0..e.rows()).fold(LinExpr::default(), |acc, i| acc.plus(e.at(i, i)))
    }

    /// Solve A'P + PA = -Q by Kronecker: (I (x) A' + A' (x) I) vec P = -vec Q.
    fn lyapunov_eq(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
        let n = a.nrows();
        let i = DMatrix::<f64>::identity(n, n);
        let at = a.transpose();
        let big = i.kronecker(&at) + at.kronecker(&i);
        let rhs = -DMatrix::from_column_slice(n * n, 1, q.as_slice());
        let v = big.lu().solve(&rhs)?;
        Some(DMatrix::from_column_slice(n, n, v.as_slice()))
    }

    #[test]
    fn lyapunov_min_trace_matches_equation() -> R<()> {
        let a = DMatrix::from_row_slice(3, 3, &[-1.0, 2.0, 0.0, -0.5, -2.0, 1.0, 0.3, 0.0, -3.0]);
        let mut p = Problem::new();
        let pv = p.symmetric(3);
        let px = pv.expr();
        p.nsd(&MatExpr::lyapunov(&a.transpose(), &px)?, 1.0)?;
        p.psd(&px, 0.0)?;
        p.minimize(trace(&px))?;
        let sol = p.solve()?;
        let pl = lyapunov_eq(&a, &DMatrix::identity(3, 3)).ok_or("singular")?;
        let ps = sol.sym(&pv)?;
        assert!((ps.trace() - pl.trace()).abs() < 1e-5 * (1.0 + pl.trace()));
        assert!((&ps - &pl).amax() < 1e-4, "P {ps} vs {pl}");
        assert!((sol.objective - pl.trace()).abs() < 1e-5 * (1.0 + pl.trace()));
        assert!(sol.stats.iterations > 0);
        Ok(())
    }

    #[test]
    fn schur_complement_bound() -> R<()> {
        let m = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, -0.2, 0.5, -0.2, 2.0]);
        let bv = DMatrix::from_column_slice(3, 1, &[1.0, -2.0, 0.7]);
        let mut p = Problem::new();
        let t = p.scalar();
        let bm = MatExpr::constant(&bv);
        let lmi = MatExpr::block2(
            &MatExpr::scalar(t),
            &bm.transpose(),
            &bm,
            &MatExpr::constant(&m),
        )?;
        p.psd(&lmi, 0.0)?;
        p.minimize(t)?;
        let sol = p.solve()?;
        let minv = m.clone().try_inverse().ok_or("singular")?;
        let exact = (bv.transpose() * minv * &bv)[(0, 0)];
        assert!(
            (sol.value(t)? - exact).abs() < 1e-6,
            "{} vs {exact}",
            sol.value(t)?
        );
        Ok(())
    }

    #[test]
    fn max_eigenvalue_checks_svec_orientation() -> R<()> {
        // Distinct off-diagonals: a wrong triangle order would give another matrix's eigenvalue.
        let m = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, -3.0, 2.0, 0.5, 0.25, -3.0, 0.25, -1.0]);
        let mut p = Problem::new();
        let t = p.scalar();
        let lmi = MatExpr::constant_times(&DMatrix::identity(3, 3), &t.expr())
            .sub(&MatExpr::constant(&m))?;
        p.psd(&lmi, 0.0)?;
        p.minimize(t)?;
        let sol = p.solve()?;
        let lmax = m.symmetric_eigenvalues().max();
        assert!((sol.value(t)? - lmax).abs() < 1e-6);
        Ok(())
    }

    #[test]
    fn contradictory_lmis_are_infeasible() -> R<()> {
        let mut p = Problem::new();
        let x = p.symmetric(2).expr();
        p.psd(&x, 1.0)?;
        p.nsd(&x, 1.0)?;
        assert!(matches!(p.solve(), Err(LmiError::Infeasible { .. })));
        Ok(())
    }

    #[test]
    fn unstable_lyapunov_is_infeasible() -> R<()> {
        let a = DMatrix::from_row_slice(2, 2, &[0.5, 1.0, 0.0, -1.0]);
        let mut p = Problem::new();
        let px = p.symmetric(2).expr();
        p.psd(&px, 1.0)?;
        p.nsd(&MatExpr::lyapunov(&a.transpose(), &px)?, 0.0)?;
        let r = p.solve();
        assert!(matches!(r, Err(LmiError::Infeasible { .. })), "{r:?}");
        Ok(())
    }

    #[test]
    fn svec_round_trip_and_order() -> R<()> {
        let m = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 4.0, 2.0, 3.0, 5.0, 4.0, 5.0, 6.0]);
        let v = svec(&m)?;
        let s2 = std::f64::consts::SQRT_2;
        let want = [1.0, 2.0 * s2, 3.0, 4.0 * s2, 5.0 * s2, 6.0];
        for (a, b) in v.iter().zip(want) {
            assert!((a - b).abs() < 1e-15);
        }
        assert!((smat(&v, 3)? - &m).amax() < 1e-15);
        assert_eq!(svec_index(1, 2), 4);
        assert_eq!(svec_index(2, 1), 4);
        assert!(smat(&v, 2).is_err());
        Ok(())
    }

    #[test]
    fn symmetric_variable_round_trip() -> R<()> {
        // Pin every entry of X with scalar equalities and read it back.
        let m = DMatrix::from_row_slice(3, 3, &[5.0, 1.0, 2.0, 1.0, 6.0, 3.0, 2.0, 3.0, 7.0]);
        let mut p = Problem::new();
        let xv = p.symmetric(3);
        let x = xv.expr();
        for j in 0..3 {
            for i in 0..=j {
                let e = x.entry(i, j).ok_or("entry")?.clone();
                p.scalar_eq(e, m[(i, j)])?;
            }
        }
        p.psd(&x, 0.0)?;
        let sol = p.solve()?;
        assert!((sol.sym(&xv)? - &m).amax() < 1e-7);
        Ok(())
    }

    #[test]
    fn shape_and_symmetry_errors() -> R<()> {
        let mut p = Problem::new();
        let y = p.matrix(1, 3).expr();
        assert!(matches!(y.add(&y.transpose()), Err(LmiError::Shape { .. })));
        assert!(matches!(p.psd(&y, 0.0), Err(LmiError::NotSquare { .. })));
        let b = DMatrix::from_column_slice(3, 1, &[0.0, 0.0, 1.0]);
        let by = y.premul(&b)?;
        assert!(matches!(
            p.psd(&by, 0.0),
            Err(LmiError::NotSymmetric { .. })
        ));
        assert!(p.psd(&by.plus_transpose()?, 0.0).is_ok());
        let mut other = Problem::new();
        assert!(matches!(
            other.psd(&by.plus_transpose()?, 0.0),
            Err(LmiError::ForeignVariable { .. })
        ));
        assert!(matches!(Problem::new().solve(), Err(LmiError::Empty)));
        Ok(())
    }
}
