//! Errors of the certificate search.

use thiserror::Error;

use crate::analysis::modes::ModesError;
use crate::lmi::LmiError;

/// Errors of the certificate search.
#[derive(Debug, Error)]
pub enum CertificateError {
    /// The scenario is outside what the two-mode model covers.
    #[error(transparent)]
    Modes(#[from] ModesError),
    /// An LMI solve failed (infeasible, or clarabel's status when it did not finish).
    #[error(transparent)]
    Lmi(#[from] LmiError),
    /// The normal mode itself is not stable: no DoS tolerance to certify.
    #[error("the normal mode of strategy {strategy} is not stable (spectral radius {rho:.6} >= 1): fix the gains before certifying DoS tolerance")]
    NormalUnstable {
        /// Strategy.
        strategy: &'static str,
        /// Spectral radius of the normal step map.
        rho: f64,
    },
    /// No (gs, ga, mu) of the search passed the LMIs and the numerical checks.
    #[error("strategy {strategy}: no certificate found ({solves} LMI solves; last status {last_status}): {reason}")]
    Uncertifiable {
        /// Strategy.
        strategy: &'static str,
        /// Solves run.
        solves: usize,
        /// Status of the last failed solve.
        last_status: String,
        /// Why.
        reason: String,
    },
    /// A solved LMI whose numbers fail the checks.
    #[error("certificate check failed: {0}")]
    NotVerified(String),
    /// Bad search settings.
    #[error("invalid certificate search setting: {0}")]
    InvalidConfig(String),
    /// The certificate file could not be built.
    #[error("certificate file: {0}")]
    Json(#[from] serde_json::Error),
}
