//! What a solve reports: clarabel's status, the cost, and the errors of posing or solving.

use std::fmt;

use clarabel::solver::SolverStatus;
use serde::Serialize;
use thiserror::Error;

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
