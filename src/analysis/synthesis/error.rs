//! Errors of the gain synthesis.

use thiserror::Error;

use crate::linalg::LinalgError;
use crate::lmi::{LmiError, Status};

/// Errors from gain synthesis.
#[derive(Debug, Error)]
pub enum SynthesisError {
    /// A time constant is not a positive finite number.
    #[error("vehicle time constant tau = {0} must be positive and finite")]
    InvalidTau(f64),
    /// No time constants were given.
    #[error("no vehicle time constants given")]
    NoVehicles,
    /// The topology matrix H is malformed.
    #[error("invalid topology matrix H: {0}")]
    InvalidTopology(String),
    /// H has an eigenvalue with non-positive real part: some follower does not reach the leader.
    #[error(
        "H has eigenvalue {re} + {im}i with non-positive real part: every follower must be \
         reachable from the leader"
    )]
    TopologyNotRooted {
        /// Real part of the offending eigenvalue.
        re: f64,
        /// Imaginary part.
        im: f64,
    },
    /// The output matrix C is malformed.
    #[error("invalid output matrix C: {0}")]
    InvalidOutput(String),
    /// A configuration value is out of range.
    #[error("invalid synthesis configuration: {0}")]
    InvalidConfig(String),
    /// (A, B) has an uncontrollable mode that the decay target needs to move.
    #[error(
        "(A, B) is not stabilisable for tau = {tau}: mode {re} + {im}i is uncontrollable \
         (PBH rank test)"
    )]
    NotStabilisable {
        /// Time constant of the model.
        tau: f64,
        /// Real part of the uncontrollable mode.
        re: f64,
        /// Imaginary part.
        im: f64,
    },
    /// (A, C) has an unobservable mode that the observer decay target needs to move.
    #[error(
        "(A, C) is not observable for tau = {tau}: mode {re} + {im}i is unobservable \
         (PBH rank test); measure more of the state"
    )]
    NotObservable {
        /// Time constant of the model.
        tau: f64,
        /// Real part of the unobservable mode.
        re: f64,
        /// Imaginary part.
        im: f64,
    },
    /// No gain within the bound achieves the required decay.
    #[error(
        "{what} LMI infeasible: no gain with |gain| <= {gain_bound} reaches decay rate {alpha} \
         1/s; raise the gain bound or lower the decay target"
    )]
    Infeasible {
        /// "controller" or "observer".
        what: &'static str,
        /// The gain bound in force.
        gain_bound: f64,
        /// The decay rate that could not be reached.
        alpha: f64,
    },
    /// The SDP solver ended without a full-accuracy answer at a point that had to be solved.
    #[error(
        "{what} LMI solver failed at alpha = {alpha} with status {status} (often a problem at \
         the edge of feasibility: the gain bound may be too small for this decay target)"
    )]
    SolverFailed {
        /// "controller" or "observer".
        what: &'static str,
        /// Decay rate of the failing solve.
        alpha: f64,
        /// clarabel's status.
        status: Status,
    },
    /// A solved gain failed the eigenvalue or norm check.
    #[error("{what} gain failed verification: {detail}")]
    VerificationFailed {
        /// "controller" or "observer".
        what: &'static str,
        /// What was violated.
        detail: String,
    },
    /// An eigenvalue or singular value routine did not converge.
    #[error("{0} did not converge")]
    NoConvergence(&'static str),
    /// An error from the LMI layer (a bug in posing the problem, not infeasibility).
    #[error(transparent)]
    Lmi(#[from] LmiError),
}

impl From<LinalgError> for SynthesisError {
    fn from(e: LinalgError) -> Self {
        match e {
            LinalgError::NoConvergence(what) => SynthesisError::NoConvergence(what),
        }
    }
}
