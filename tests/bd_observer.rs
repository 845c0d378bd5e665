//! `observer` on a bidirectional (`bd`) platoon: the dense single-P certificate of the barrier
//! method (`analysis::certificate::dense`) is re-checked here from its own matrices with
//! nalgebra and nothing of the crate's verification, and perturbed copies of it (rates
//! tightened by 1 %, P stretched along one coordinate) must fail that check.

use nalgebra::{Cholesky, DMatrix};
use platoon_emu::analysis::certificate::dense::{dense_single_p, two_p_at, DenseConfig, TwoP};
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

/// The spectral bounds (gs_sup, ga_inf) of `red`.
fn bounds(red: &Reduced) -> (f64, f64) {
    let t = red.control_dt;
    let blocks = red.block_ranges();
    let rho_s = spectral_radius(&red.normal, &blocks).unwrap_or_else(|e| panic!("{e}"));
    let rho_a = spectral_radius(&red.attacked, &blocks).unwrap_or_else(|e| panic!("{e}"));
    (-2.0 * rho_s.ln() / t, 2.0 * rho_a.ln() / t)
}

/// The dense stage on the spectral bounds of `red`.
fn dense(red: &Reduced) -> Vec<Certificate> {
    dense_single_p(
        red,
        &CertificateConfig::default(),
        &DenseConfig::default(),
        bounds(red),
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

/// The figures of docs/certificates.md (`cargo test --release --test bd_observer -- --ignored
/// --nocapture`): the dense stage on 3, 4 and 6 followers, and on 6 with a ceiling of 1e8.
#[test]
#[ignore]
fn print_dense_bd_observer() {
    let runs = [
        (3, DenseConfig::default()),
        (4, DenseConfig::default()),
        (6, DenseConfig::default()),
        (
            6,
            DenseConfig {
                ga_fractions: vec![0.5, 2.0],
                newton_budget: 400,
                ceiling: 1e8,
            },
        ),
    ];
    for (followers, dcfg) in runs {
        let red = bd_observer(followers);
        let (gs_sup, ga_inf) = bounds(&red);
        let out = dense_single_p(
            &red,
            &CertificateConfig::default(),
            &dcfg,
            (gs_sup, ga_inf),
            &[0.05, 0.2, 0.5],
        );
        eprintln!(
            "{followers} followers, ceiling {:.0e}: n = {}, gs_sup {gs_sup:.4}, ga_inf {ga_inf:.4}: {} Newton steps",
            dcfg.ceiling,
            red.dim(),
            out.newton
        );
        for a in &out.attempts {
            eprintln!("  ga {:.4} gs {:.4}: {}", a.gamma_a, a.gamma_s, a.outcome);
        }
        for c in &out.certificates {
            eprintln!(
                "  certificate gs {:.4} ga {:.4}: f_max {:.3} / {:.3} / {:.3}, cond {:.2e}",
                c.gamma_s,
                c.gamma_a,
                c.f_max(0.05),
                c.f_max(0.2),
                c.f_max(0.5),
                c.verification.cond_ps
            );
        }
    }
}

/// Two P's (mu > 1) at the loosest point a region with f_max(0.2) >= 0.5 needs: with
/// gs < gs_sup, `gs - (2 ln mu + |gs + ga| T) 0.2 >= 0.5 (gs + ga)` needs ga <= gs < gs_sup and
/// `ln mu <= 1.25 (gs - ga) < 1.25 gs_sup`; feasibility is monotone in the rates, so
/// infeasibility at (0, gs_sup, exp(1.25 gs_sup)) rules every such certificate out
/// (`cargo test --release --test bd_observer two_p -- --ignored --nocapture`).
#[test]
#[ignore]
fn print_two_p_at_the_loosest_point() {
    for followers in [4, 6] {
        let red = bd_observer(followers);
        let (gs_sup, _) = bounds(&red);
        let point = (0.0, gs_sup, (1.25 * gs_sup).exp());
        let (out, newton) = two_p_at(&red, &CertificateConfig::default(), point, 1e5, 150);
        let what = match out {
            TwoP::Certified(c) => format!("certified (f_max(0.2) = {:.3})", c.f_max(0.2)),
            TwoP::Infeasible => "infeasible".to_string(),
            TwoP::Undecided(why) => format!("undecided: {why}"),
        };
        eprintln!(
            "{followers} followers (n = {}): (gs, ga, mu) = ({:.3}, {:.4}, {:.3}): {what}, {newton} Newton steps",
            red.dim(),
            point.0,
            point.1,
            point.2
        );
    }
}

/// Two-P probes with gs > 0 on 4 followers (`cargo test --release --test bd_observer probes --
/// --ignored --nocapture`): points whose region would reach f_max(0.2) of 0.4 to 0.5.
#[test]
#[ignore]
fn print_two_p_probes() {
    let red = bd_observer(4);
    for point in [(0.3, 0.15, 1.2), (0.2, 0.2, 1.1), (0.1, 0.1, 1.05)] {
        let (out, newton) = two_p_at(&red, &CertificateConfig::default(), point, 1e5, 150);
        let what = match out {
            TwoP::Certified(c) => format!(
                "certified (f_max {:.3} / {:.3} / {:.3})",
                c.f_max(0.05),
                c.f_max(0.2),
                c.f_max(0.5)
            ),
            TwoP::Infeasible => "infeasible".to_string(),
            TwoP::Undecided(why) => format!("undecided: {why}"),
        };
        eprintln!("4 followers: (gs, ga, mu) = {point:?}: {what}, {newton} Newton steps");
    }
}
