//! `observer` on a bidirectional (`bd`) platoon: the dense single-P certificate of the barrier
//! method (`analysis::certificate::dense`) is re-checked here from its own matrices with
//! nalgebra and nothing of the crate's verification, and perturbed copies of it (rates
//! tightened by 1 %, P stretched along one coordinate) must fail that check.

use nalgebra::{Cholesky, DMatrix};
use platoon_emu::analysis::certificate::dense::{dense_single_p, DenseConfig};
use platoon_emu::analysis::certificate::{spectral_radius, Certificate, CertificateConfig};
use platoon_emu::analysis::modes::{self, Reduced};
use platoon_emu::config::parse_scenario;
use platoon_emu::core::Strategy;

/// Thesis case 2 on `bd` with its first `followers` followers, reduced, for `observer`.
fn bd_observer(followers: usize) -> Reduced {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/thesis_case2.toml");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{e}"));
    let positions = [-7.0, -15.0, -35.0, -44.0, -57.0, -68.0];
    let text = text
        .replace("topology = \"plf\"", "topology = \"bd\"")
        .replace("followers = 6", &format!("followers = {followers}"))
        .replace(
            "initial_positions = [-7.0, -15.0, -35.0, -44.0, -57.0, -68.0]",
            &format!("initial_positions = {:?}", &positions[..followers]),
        );
    let scn = parse_scenario(&text, path)
        .unwrap_or_else(|e| panic!("{e}"))
        .with_strategy(Strategy::Observer);
    modes::reduce(&modes::extract(&scn).unwrap_or_else(|e| panic!("{e}")))
        .unwrap_or_else(|e| panic!("{e}"))
}

/// The certificate's inequalities for one P, checked independently: `P > 0` and the gaps
/// `c P - M' P M` positive definite (Cholesky of the symmetric part; relative room 1e-9 for the
/// check's own round-off).
fn holds(
    ms: &DMatrix<f64>,
    ma: &DMatrix<f64>,
    p: &DMatrix<f64>,
    (gs, ga): (f64, f64),
    t: f64,
) -> bool {
    let pd = |m: DMatrix<f64>| Cholesky::new((&m + m.transpose()) * 0.5).is_some();
    let gap = |m: &DMatrix<f64>, c: f64| p * (c * (1.0 - 1e-9)) - m.transpose() * p * m;
    pd(p.clone()) && pd(gap(ms, (-gs * t).exp())) && pd(gap(ma, (ga * t).exp()))
}

/// The dense stage on the spectral bounds of `red`.
fn dense(red: &Reduced) -> Vec<Certificate> {
    let t = red.control_dt;
    let blocks = red.block_ranges();
    let rho_s = spectral_radius(&red.normal, &blocks).unwrap_or_else(|e| panic!("{e}"));
    let rho_a = spectral_radius(&red.attacked, &blocks).unwrap_or_else(|e| panic!("{e}"));
    let bounds = (-2.0 * rho_s.ln() / t, 2.0 * rho_a.ln() / t);
    dense_single_p(
        red,
        &CertificateConfig::default(),
        &DenseConfig::default(),
        bounds,
        &[0.05, 0.2, 0.5],
    )
    .certificates
}

/// Three followers on `bd` (27 reduced states, blocks of 9): the per-vehicle block-diagonal
/// LMI gives `observer` f_max(0.2) = 0.012 only; one dense P for both modes reaches at least
/// 0.5, holds on its own matrices, and fails once perturbed.
#[test]
fn bd_observer_dense_certificate_is_rechecked_and_perturbations_fail() {
    let red = bd_observer(3);
    let found = dense(&red);
    let c = found
        .iter()
        .max_by(|a, b| a.f_max(0.2).total_cmp(&b.f_max(0.2)))
        .unwrap_or_else(|| panic!("no dense certificate"));
    assert!(c.f_max(0.2) >= 0.5, "f_max(0.2) = {}", c.f_max(0.2));
    assert!(c.single_p && c.ps == c.pa && c.mu == 1.0);
    let t = c.control_dt;
    let (ms, ma) = (
        c.in_coordinates(&red.normal),
        c.in_coordinates(&red.attacked),
    );
    let rates = (c.gamma_s, c.gamma_a);
    assert!(
        holds(&ms, &ma, &c.ps, rates, t),
        "the certificate must hold"
    );
    // Rates tightened by 1 %: gs is lambda(P)'s own, so the normal gap closes.
    let tight = (c.gamma_s * 1.01, c.gamma_a);
    assert!(!holds(&ms, &ma, &c.ps, tight, t), "gs + 1 % must fail");
    // P stretched along one coordinate.
    let mut stretched = c.ps.clone();
    let n = stretched.nrows();
    for k in 0..n {
        stretched[(0, k)] *= 30.0;
        stretched[(k, 0)] *= 30.0;
    }
    assert!(
        !holds(&ms, &ma, &stretched, rates, t),
        "a distorted P must fail"
    );
}
