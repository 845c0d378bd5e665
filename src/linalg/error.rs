//! The error type of the linear-algebra routines.

use thiserror::Error;

/// Iteration cap of the Schur and SVD routines (they return None instead of looping).
pub(super) const MAX_ITER: usize = 10_000;

/// A numerical routine that gave no answer.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LinalgError {
    /// An iterative decomposition did not converge (the routine is named).
    #[error("{0} did not converge")]
    NoConvergence(&'static str),
}
