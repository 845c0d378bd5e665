//! An LMI problem (variables, cone constraints, a linear objective) and its solve by clarabel.

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SupportedConeT};
use nalgebra::DMatrix;
use serde::Serialize;

use super::error::{LmiError, SolveStats, Status};
use super::expr::{LinExpr, MatExpr, MatVar, Scalar, SymVar};
use super::svec::svec_len;

/// Solver options passed to clarabel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SolveOptions {
    /// Interior-point iteration limit.
    pub max_iter: u32,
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
            verbose: false,
            accept_almost_solved: false,
            tolerance: 1e-8,
        }
    }
}

impl SolveOptions {
    /// clarabel's settings for these options (no time limit: a solve is bounded by its
    /// iteration cap alone, so its result does not depend on the machine).
    fn settings(&self) -> DefaultSettings<f64> {
        DefaultSettings::<f64> {
            verbose: self.verbose,
            max_iter: self.max_iter,
            tol_gap_abs: self.tolerance,
            tol_gap_rel: self.tolerance,
            tol_feas: self.tolerance,
            ..DefaultSettings::default()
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
        let cone_rows = self.cone_rows();
        let a = CscMatrix::new_from_triplets(
            cone_rows.b.len(),
            n,
            cone_rows.rows,
            cone_rows.cols,
            cone_rows.vals,
        );
        let p = CscMatrix::<f64>::zeros((n, n));
        let mut q = vec![0.0; n];
        for &(k, c) in &self.objective.terms {
            q[k] += c;
        }
        let mut solver = DefaultSolver::new(
            &p,
            &q,
            &a,
            &cone_rows.b,
            &cone_rows.cones,
            self.options.settings(),
        )
        .map_err(|e| LmiError::Setup(e.to_string()))?;
        solver.solve();
        let sol = &solver.solution;
        let stats = SolveStats {
            solve_ms: start.elapsed().as_secs_f64() * 1e3,
            solver_ms: sol.solve_time * 1e3,
            iterations: sol.iterations,
        };
        self.outcome(Status::from(sol.status), stats, &sol.x, sol.obj_val)
    }

    /// The constraints in clarabel's form `s = b - A x` in the cones: a row with affine value
    /// `c + sum a_k x_k` has b = c and A = -a.
    fn cone_rows(&self) -> ConeRows {
        let mut out = ConeRows::default();
        for c in &self.constraints {
            match c {
                Constraint::Psd(e) if e.rows == 1 => {
                    out.push_row(e.at(0, 0), 1.0);
                    out.cones.push(SupportedConeT::NonnegativeConeT(1));
                }
                Constraint::Psd(e) => {
                    for j in 0..e.cols {
                        for i in 0..=j {
                            let s = if i == j {
                                1.0
                            } else {
                                std::f64::consts::SQRT_2
                            };
                            out.push_row(e.at(i, j), s);
                        }
                    }
                    out.cones.push(SupportedConeT::PSDTriangleConeT(e.rows));
                }
                Constraint::NonNeg(e) => {
                    out.push_row(e, 1.0);
                    out.cones.push(SupportedConeT::NonnegativeConeT(1));
                }
                Constraint::Zero(e) => {
                    out.push_row(e, 1.0);
                    out.cones.push(SupportedConeT::ZeroConeT(1));
                }
            }
        }
        out
    }

    /// clarabel's verdict as a [`Solution`] (Solved, or AlmostSolved when accepted) or an error.
    fn outcome(
        &self,
        status: Status,
        stats: SolveStats,
        x: &[f64],
        obj_val: f64,
    ) -> Result<Solution, LmiError> {
        match status {
            Status::Solved | Status::AlmostSolved
                if status == Status::Solved || self.options.accept_almost_solved =>
            {
                Ok(Solution {
                    x: x.to_vec(),
                    status,
                    objective: obj_val + self.objective.constant,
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

/// The sparse constraint data of one problem in clarabel's form.
#[derive(Default)]
struct ConeRows {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

impl ConeRows {
    /// Appends the row `scale * e` (b gets the constant, A the negated coefficients).
    fn push_row(&mut self, e: &LinExpr, scale: f64) {
        let row = self.b.len();
        self.b.push(scale * e.constant);
        for &(k, a) in &e.terms {
            self.rows.push(row);
            self.cols.push(k);
            self.vals.push(-scale * a);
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
