//! The certified region as the union of every verified certificate (`boundary` against the
//! pointwise maximum recomputed here from the file's own certificates, each union member
//! re-checked from its own matrices), the certificate file's round trip, and the horizon-free
//! soundness check of campaigns (a genuine certificate passes, one with an inflated rate is
//! caught).

mod common;

use common::{campaign_with, repo, TempDir};
use nalgebra::{DMatrix, SymmetricEigen};
use platoon_emu::analysis::certificate::{self, CertificateConfig, CertificateFile};
use platoon_emu::config::load_scenario;
use platoon_emu::core::Strategy;
use serde_json::Value;

/// A quick analysis of the thesis platoon's `zero` strategy: single P and two switching
/// factors, so that different certificates give the union at low and at high F.
fn zero_certificate() -> CertificateFile {
    let scn = load_scenario(&repo("config/thesis_case2.toml"))
        .unwrap_or_else(|e| panic!("{e}"))
        .with_strategy(Strategy::Zero);
    let cfg = CertificateConfig {
        grid: vec![(0.8, 1.0), (0.8, 2.0), (0.8, 10.0)],
        bisection_steps: 3,
        refine_frequencies: Vec::new(),
        ..CertificateConfig::default()
    };
    let a = certificate::analyse(&scn, &cfg, false).unwrap_or_else(|e| panic!("{e}"));
    a.file(scn.attack.stats(scn.timing.duration), &cfg)
        .unwrap_or_else(|e| panic!("{e}"))
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn matrix(v: &Value) -> DMatrix<f64> {
    let rows = v.as_array().cloned().unwrap_or_default();
    let n = rows.len();
    DMatrix::from_fn(n, n, |i, j| num(&rows[i][j]))
}

fn min_eig(m: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new((m + m.transpose()) * 0.5)
        .eigenvalues
        .min()
}

/// f_max of the switched-system condition, written out here independently of the library.
fn f_max(gs: f64, ga: f64, mu: f64, delta: f64, freq: f64) -> f64 {
    let margin = gs - (2.0 * mu.ln() + (gs + ga).abs() * delta) * freq;
    if margin <= 0.0 {
        0.0
    } else if gs + ga <= 0.0 {
        1.0
    } else {
        (margin / (gs + ga)).clamp(0.0, 1.0)
    }
}

#[test]
fn boundary_is_the_pointwise_maximum_of_the_verified_certificates() {
    let file = zero_certificate();
    let v = file.to_value().unwrap_or_else(|e| panic!("{e}"));
    let delta = num(&v["delta_star"]);
    let certs = v["certificates"].as_array().cloned().unwrap_or_default();
    assert!(certs.len() >= 3, "{} certificates", certs.len());
    let boundary = v["boundary"].as_array().cloned().unwrap_or_default();
    let sources = v["boundary_source"].as_array().cloned().unwrap_or_default();
    assert_eq!(boundary.len(), sources.len());
    let mut used = std::collections::BTreeSet::new();
    for (p, src) in boundary.iter().zip(&sources) {
        let (freq, got) = (num(&p[0]), num(&p[1]));
        let each: Vec<f64> = certs
            .iter()
            .map(|c| {
                f_max(
                    num(&c["gamma_s"]),
                    num(&c["gamma_a"]),
                    num(&c["mu"]),
                    delta,
                    freq,
                )
            })
            .collect();
        let max = each.iter().copied().fold(0.0, f64::max);
        assert!(
            (got - max).abs() < 1e-12,
            "F {freq}: boundary {got}, max {max}"
        );
        if let Some(i) = src.as_u64() {
            assert!(
                (each[i as usize] - max).abs() < 1e-12,
                "F {freq}: source {i}"
            );
            used.insert(i);
        } else {
            assert_eq!(max, 0.0);
        }
    }
    // The union is wider than the best single certificate somewhere (else this tests little).
    let best = v["best_single"].as_array().cloned().unwrap_or_default();
    assert!(boundary
        .iter()
        .zip(&best)
        .any(|(u, b)| num(&u[1]) > num(&b[1]) + 0.01));
    // Every source is a union member with its P's, re-checked here from its own matrices:
    // the file's Ms, Ma (best certificate's coordinates) rescaled to the member's.
    let union = v["union"].as_array().cloned().unwrap_or_default();
    let members: Vec<u64> = union
        .iter()
        .filter_map(|m| m["certificate"].as_u64())
        .collect();
    assert_eq!(members, used.iter().copied().collect::<Vec<_>>());
    let (ms, ma) = (matrix(&v["Ms"]), matrix(&v["Ma"]));
    let best_e: Vec<i32> =
        serde_json::from_value(v["coordinate_scale_log2"].clone()).unwrap_or_default();
    let parsed = file
        .union_members()
        .unwrap_or_else(|e| panic!("{e}"))
        .unwrap_or_default();
    let t = num(&v["control_dt"]);
    let mut windows = 0;
    for (m, p) in union.iter().zip(&parsed) {
        let (gs, ga, mu) = (num(&m["gamma_s"]), num(&m["gamma_a"]), num(&m["mu"]));
        let (ps, pa) = (matrix(&m["Ps"]), matrix(&m["Pa"]));
        let (ms, ma) = (
            p.in_own_coordinates(&ms, &best_e),
            p.in_own_coordinates(&ma, &best_e),
        );
        let rel = |g: DMatrix<f64>, p: &DMatrix<f64>| min_eig(&g) / p.amax();
        assert!(
            rel(&ps * (-gs * t).exp() - ms.transpose() * &ps * &ms, &ps) > 0.0,
            "{m}"
        );
        if let Some(w) = &p.window {
            // A window-gain member: Pa = Ps, the attacked inequality is its line on the exact
            // gains of attacked intervals (tests/analysis.rs re-checks those with plain
            // eigenvalues).
            assert_eq!(ps, pa);
            certificate::verify_window((&ms, &ma), &ps, w, &p.rates, t)
                .unwrap_or_else(|e| panic!("window member {m}: {e}"));
            windows += 1;
            continue;
        }
        assert!(rel(&pa * (ga * t).exp() - ma.transpose() * &pa * &ma, &pa) > 0.0);
        assert!(rel(&pa * mu - &ps, &ps) > -1e-12 && rel(&ps * mu - &pa, &pa) > -1e-12);
    }
    // zero's attacked mode is unstable: window-gain members widen its union at high F.
    assert!(windows > 0, "no window-gain member");
}

#[test]
fn certificate_file_round_trips() {
    let file = zero_certificate();
    let text = serde_json::to_string(&file.to_value().unwrap_or_else(|e| panic!("{e}")))
        .unwrap_or_else(|e| panic!("{e}"));
    let back: CertificateFile = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(back, file);
    let (a, b) = (file.union_members(), back.union_members());
    assert!(a
        .as_ref()
        .is_ok_and(|m| m.as_ref().is_some_and(|m| !m.is_empty())));
    assert_eq!(a, b);
}

/// A small campaign of the thesis platoon under random DoS (zero strategy, 20 s).
fn small_campaign(dir: &TempDir) -> String {
    common::random_dos_campaign(
        dir,
        "union-soundness",
        "",
        "zero",
        (&[0.1, 0.3], &[0.1, 0.3]),
        3,
    )
}

#[test]
fn horizon_free_check_passes_genuine_and_catches_inflated_rates() {
    let dir = TempDir::new("union-soundness");
    let campaign = small_campaign(&dir);
    let genuine = zero_certificate()
        .to_value()
        .unwrap_or_else(|e| panic!("{e}"));
    let good = campaign_with(&dir, &campaign, &genuine, "genuine");
    let s = &good["strategies"]["zero"]["soundness"];
    assert!(s["inside"].as_u64().is_some_and(|n| n > 0), "{s}");
    assert_eq!(s["v_checked"], s["inside"], "{s}");
    assert_eq!(good["soundness_count"], 0, "{s}");
    assert!(s["worst_log_v_margin"].as_f64().is_some_and(|m| m <= 1e-6));
    // Mutation: every member claims three times its decay rate.
    let mut bad = genuine.clone();
    if let Some(union) = bad["union"].as_array_mut() {
        for m in union {
            m["gamma_s"] = Value::from(num(&m["gamma_s"]) * 3.0);
        }
    }
    let caught = campaign_with(&dir, &campaign, &bad, "inflated");
    let n = caught["soundness_count"].as_u64().unwrap_or(0);
    assert!(n > 0, "{}", caught["strategies"]["zero"]["soundness"]);
}
