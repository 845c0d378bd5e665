//! Gain synthesis and DoS-tolerance analysis (docs/analysis.md): the thesis's (3.38) synthesis
//! stated soundly, the mode matrices taken from the simulator, the switched-system certificate
//! and the co-design of gains by certified tolerance. The numerics underneath are the
//! domain-free [`crate::lmi`] (LMIs over clarabel) and [`crate::linalg`].

pub mod certificate;
pub mod codesign;
pub mod leader_input;
pub mod modes;
pub mod side_by_side;
pub mod synthesis;

/// A subspace routine that did not converge while reducing the stacked state (the only
/// linear-algebra failure the mode extraction can meet).
impl From<crate::linalg::LinalgError> for modes::ModesError {
    fn from(_: crate::linalg::LinalgError) -> Self {
        modes::ModesError::NoConvergence
    }
}
