//! The "explain the sign" report: eigenvalues of given gains under both sign readings of B
//! and G (the thesis prints both with a sign slip).

use nalgebra::DMatrix;
use serde::Serialize;

use super::error::SynthesisError;
use super::model::{plf_h, THESIS_C, THESIS_G, THESIS_K, THESIS_TAU};
use super::spectrum::topology_spectrum;
use super::spectrum::{closed_loop_eigenvalues, max_re, observer_eigenvalues, pairs};

/// Controller eigenvalues under one reading of B's sign.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerReading {
    /// +1: B = [0,0,+1/tau]'; -1: B = [0,0,-1/tau]'.
    pub b_sign: f64,
    /// Eigenvalues of A + lambda B K over the distinct lambdas of H, [re, im].
    pub eigenvalues: Vec<[f64; 2]>,
    /// Largest real part.
    pub max_real_part: f64,
    /// Whether every block is Hurwitz.
    pub stabilising: bool,
}

/// Observer eigenvalues under one reading of G's sign.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObserverReading {
    /// +1: the gain as given; -1: its negative.
    pub g_sign: f64,
    /// Eigenvalues of A - (g_sign G) C, [re, im].
    pub eigenvalues: Vec<[f64; 2]>,
    /// Largest real part.
    pub max_real_part: f64,
    /// Whether A - G C is Hurwitz.
    pub stable: bool,
}

/// Eigenvalues of given gains under both sign readings (the "explain the sign" report).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SignReport {
    /// Time constant used.
    pub tau: f64,
    /// Controller gain checked.
    pub k: [f64; 3],
    /// Observer gain checked (single output).
    pub g: [f64; 3],
    /// Output matrix row used.
    pub c: [f64; 3],
    /// Distinct eigenvalues of H, [re, im].
    pub lambdas: Vec<[f64; 2]>,
    /// Readings B = +1/tau and B = -1/tau.
    pub controller: Vec<ControllerReading>,
    /// Readings G and -G.
    pub observer: Vec<ObserverReading>,
}

/// Check gains K and G (single output row c) under both sign readings of B and G.
pub fn check_gain_signs(
    tau: f64,
    h: &DMatrix<f64>,
    k: [f64; 3],
    g: [f64; 3],
    c: [f64; 3],
) -> Result<SignReport, SynthesisError> {
    let spec = topology_spectrum(h)?;
    let mut controller = Vec::new();
    for b_sign in [1.0, -1.0] {
        let mut e = Vec::new();
        for &l in &spec {
            e.extend(closed_loop_eigenvalues(tau, &k, l, b_sign)?);
        }
        let worst = max_re(&e);
        controller.push(ControllerReading {
            b_sign,
            eigenvalues: pairs(&e),
            max_real_part: worst,
            stabilising: worst < 0.0,
        });
    }
    let cm = DMatrix::from_row_slice(1, 3, &c);
    let mut observer = Vec::new();
    for g_sign in [1.0, -1.0] {
        let gm = DMatrix::from_column_slice(3, 1, &g) * g_sign;
        let e = observer_eigenvalues(tau, &gm, &cm)?;
        let worst = max_re(&e);
        observer.push(ObserverReading {
            g_sign,
            eigenvalues: pairs(&e),
            max_real_part: worst,
            stable: worst < 0.0,
        });
    }
    Ok(SignReport {
        tau,
        k,
        g,
        c,
        lambdas: pairs(&spec),
        controller,
        observer,
    })
}

/// The thesis's printed K and (sign-corrected) G on the thesis model, plf with n followers.
pub fn check_thesis_signs(n_followers: usize) -> Result<SignReport, SynthesisError> {
    check_gain_signs(
        THESIS_TAU,
        &plf_h(n_followers),
        THESIS_K,
        THESIS_G,
        THESIS_C,
    )
}
