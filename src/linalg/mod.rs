//! Dense linear algebra beyond nalgebra's own routines: eigenvalues that survive defective
//! spectra (with LAPACK as the fallback), subspaces, discrete Lyapunov sums, exact power-of-two
//! scalings and block matrices. It imports nothing else of the project.

pub mod blocks;
pub mod eigen;
mod error;
pub mod lyapunov;
pub mod scaling;
pub mod subspace;

pub use blocks::{block_diagonal, stack_cols, stack_rows, sym, upper_block_residual};
pub use eigen::{
    block_spectral_radius, complex_eigenvalues, complex_rank, eigenvalues, is_triangular,
    spectral_norm,
};
pub use error::LinalgError;
pub use lyapunov::discrete_lyapunov;
pub use scaling::{balance_pair, similarity};
pub use subspace::{
    closure_residual, invariance_residual, invariant_closure, null_space, observable_complement,
    range_space, unobservable_subspace,
};
