//! The vehicle model the synthesis designs for, the thesis's constants and the checks of the
//! inputs (time constants, output matrix).

use nalgebra::DMatrix;

use super::error::SynthesisError;

/// The thesis's actuator time constant (s).
pub const THESIS_TAU: f64 = 0.54;

pub use crate::core::scenario::{THESIS_G, THESIS_K};

/// The thesis's output matrix C = [1, 1, 0].
pub const THESIS_C: [f64; 3] = [1.0, 1.0, 0.0];

/// Relative tolerance for telling eigenvalues apart and for calling one real.
pub(super) const EIG_TOL: f64 = 1e-7;

/// Relative tolerance for the gain-norm check after solving.
pub(super) const NORM_TOL: f64 = 1e-6;

/// A(tau) of the vehicle model.
pub fn vehicle_a(tau: f64) -> Result<DMatrix<f64>, SynthesisError> {
    check_tau(tau)?;
    let a = crate::core::model::VehicleModel::new(tau).a();
    Ok(DMatrix::from_fn(3, 3, |r, c| a[(r, c)]))
}

/// B(tau) = [0, 0, 1/tau]' of the vehicle model.
pub fn vehicle_b(tau: f64) -> Result<DMatrix<f64>, SynthesisError> {
    check_tau(tau)?;
    let b = crate::core::model::VehicleModel::new(tau).b();
    Ok(DMatrix::from_column_slice(3, 1, b.as_slice()))
}

/// The scenario's output matrix C (m x 3), as the synthesis takes it.
pub fn output_matrix(scn: &crate::core::Scenario) -> DMatrix<f64> {
    DMatrix::from_fn(scn.c_rows, 3, |i, j| scn.c[(i, j)])
}

/// The thesis's C = [1, 1, 0] as a 1 x 3 matrix.
pub fn thesis_c() -> DMatrix<f64> {
    DMatrix::from_row_slice(1, 3, &THESIS_C)
}

/// H of the `plf` topology for n followers: 2 on the diagonal, -1 below it (test reference,
/// written out independently of `core::topology`).
pub fn plf_h(n: usize) -> DMatrix<f64> {
    DMatrix::from_fn(n, n, |i, j| {
        if i == j {
            2.0
        } else if i == j + 1 {
            -1.0
        } else {
            0.0
        }
    })
}

/// Reject non-positive or non-finite time constants.
fn check_tau(tau: f64) -> Result<(), SynthesisError> {
    if tau.is_finite() && tau > 0.0 {
        Ok(())
    } else {
        Err(SynthesisError::InvalidTau(tau))
    }
}

/// Distinct time constants, validated (duplicates would only repeat LMIs).
fn distinct_taus(taus: &[f64]) -> Result<Vec<f64>, SynthesisError> {
    if taus.is_empty() {
        return Err(SynthesisError::NoVehicles);
    }
    let mut out: Vec<f64> = Vec::new();
    for &t in taus {
        check_tau(t)?;
        if !out.contains(&t) {
            out.push(t);
        }
    }
    Ok(out)
}

/// Validate C: m x 3, m >= 1, finite.
pub(super) fn check_c(c: &DMatrix<f64>) -> Result<(), SynthesisError> {
    if c.ncols() != 3 || c.nrows() == 0 {
        return Err(SynthesisError::InvalidOutput(format!(
            "C must be m x 3 with m >= 1, got {}x{}",
            c.nrows(),
            c.ncols()
        )));
    }
    if !c.iter().all(|v| v.is_finite()) {
        return Err(SynthesisError::InvalidOutput("non-finite entry".into()));
    }
    Ok(())
}

/// One vehicle model: tau, A(tau), B(tau).
pub(super) struct Model {
    /// Time constant (s).
    pub tau: f64,
    /// A(tau).
    pub a: DMatrix<f64>,
    /// B(tau).
    pub b: DMatrix<f64>,
}

/// Models for the distinct taus.
pub(super) fn models(taus: &[f64]) -> Result<Vec<Model>, SynthesisError> {
    distinct_taus(taus)?
        .into_iter()
        .map(|tau| {
            Ok(Model {
                tau,
                a: vehicle_a(tau)?,
                b: vehicle_b(tau)?,
            })
        })
        .collect()
}
