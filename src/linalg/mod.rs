//! Dense linear algebra beyond nalgebra's own routines: eigenvalues that survive defective
//! spectra (with LAPACK as the fallback), subspaces, discrete Lyapunov sums, exact power-of-two
//! scalings and block matrices. It imports nothing else of the project.

pub mod blocks;
pub mod eigen;
pub mod lyapunov;
pub mod scaling;
pub mod subspace;

pub use blocks::{block_diagonal, stack_cols, stack_rows, sym, upper_block_residual};
pub use eigen::{
    block_spectral_radius, complex_eigenvalues, complex_rank, eigenvalues, is_triangular,
    spectral_norm,
};
pub use lyapunov::discrete_lyapunov;
pub use scaling::{balance_pair, similarity};
pub use subspace::{null_space, range_space, unobservable_subspace};

use thiserror::Error;

/// Iteration cap of the Schur and SVD routines (they return None instead of looping).
const MAX_ITER: usize = 10_000;

/// A numerical routine that gave no answer.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LinalgError {
    /// An iterative decomposition did not converge (the routine is named).
    #[error("{0} did not converge")]
    NoConvergence(&'static str),
}
