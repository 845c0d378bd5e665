//! Clock-dependent certificates (`analysis::certificate::clock`): a certificate re-checked from
//! its own matrices (perturbed copies refused), its record in `certificate.json`, and the
//! horizon-free V check of campaigns with a clock member of the union (genuine passes, an
//! inflated rate is caught).

mod common;

use common::{campaign_with, repo, TempDir};
use platoon_emu::analysis::certificate;
use platoon_emu::config::load_scenario;
use serde_json::Value;

use nalgebra::DMatrix;
use platoon_emu::analysis::certificate::clock::{
    verify_clock_certificate, ClockCascade, ClockCertificate, ClockRecord,
};
use platoon_emu::analysis::certificate::CertificateConfig;
use platoon_emu::analysis::modes::{self, Reduced};
use platoon_emu::config::parse_scenario;
use platoon_emu::core::Strategy;
use platoon_emu::linalg::similarity;

/// Thesis case 2 (with `topology`), reduced, for `strategy`.
fn case2(topology: &str, strategy: Strategy) -> Reduced {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/thesis_case2.toml");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{e}"));
    let text = text.replace("topology = \"plf\"", &format!("topology = \"{topology}\""));
    let scn = parse_scenario(&text, path)
        .unwrap_or_else(|e| panic!("{e}"))
        .with_strategy(strategy);
    modes::reduce(&modes::extract(&scn).unwrap_or_else(|e| panic!("{e}")))
        .unwrap_or_else(|e| panic!("{e}"))
}

/// The inequalities of a clock certificate checked here from its own matrices with nalgebra
/// (nothing of the crate's verification): every form positive definite and every gap
/// `c R - X' Q X` with a Cholesky factor (relative room 1e-9 for this check's own round-off).
fn independently_holds(
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    s: &[DMatrix<f64>],
    a: &[DMatrix<f64>],
    (gs, ga, mu): (f64, f64, f64),
    t: f64,
) -> bool {
    let pd = |m: DMatrix<f64>| nalgebra::Cholesky::new((&m + m.transpose()) * 0.5).is_some();
    let (cs, ca) = ((-gs * t).exp(), (ga * t).exp());
    let gap = |x: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>, c: f64| {
        pd(r * (c * (1.0 - 1e-9)) - x.transpose() * q * x)
    };
    let l = s.len() - 1;
    s.iter().chain(a).all(|p| pd(p.clone()))
        && (0..=l).all(|tau| {
            let next = (tau + 1).min(l);
            gap(ms, &s[next], &s[tau], cs)
                && gap(ma, &a[next], &a[tau], ca)
                && gap(ms, &a[0], &s[tau], cs * mu)
                && gap(ma, &s[0], &a[tau], ca * mu)
        })
}

/// `hold` on thesis case 2: a clock certificate of the whole platoon (cascade, L = 8) is
/// re-checked from its own matrices, and a form stretched along one coordinate or a rate
/// inflated by 1 % is refused, by that check and by the crate's.
#[test]
fn hold_clock_certificate_is_rechecked_and_perturbations_fail() {
    let red = case2("plf", Strategy::Hold);
    let t = red.control_dt;
    let cfg = CertificateConfig::default();
    let cascade = ClockCascade::new(&red, 8, &cfg).unwrap_or_else(|| panic!("not a cascade"));
    let c = cascade
        .solve(1.7, 6.6, 1.2)
        .unwrap_or_else(|e| panic!("{e}"));
    let r = (c.rates.gamma_s, c.rates.gamma_a, c.rates.mu);
    assert!(r.0 >= 1.7 && r.1 <= 6.6 && r.2 <= 1.2, "rates {r:?}");
    // Wider at F = 0.5 than every classical and window-gain certificate of the union (0.143).
    assert!(c.f_max(0.5) > 0.143, "f_max(0.5) = {}", c.f_max(0.5));
    let e = &c.coordinate_scale_log2;
    let (ms, ma) = (similarity(&red.normal, e), similarity(&red.attacked, e));
    let (s, a) = (&c.forms.normal, &c.forms.attacked);
    assert!(independently_holds((&ms, &ma), s, a, r, t), "must hold");
    assert!(verify_clock_certificate((&red.normal, &red.attacked), &c, t).is_ok());
    // gs + 1 %: the rates were read off the forms' own ratios.
    let inflated = (r.0 * 1.01, r.1, r.2);
    assert!(
        !independently_holds((&ms, &ma), s, a, inflated, t),
        "gs + 1 % must fail"
    );
    let mut bad = c.clone();
    bad.rates.gamma_s *= 1.01;
    assert!(verify_clock_certificate((&red.normal, &red.attacked), &bad, t).is_err());
    // The first form after a switch to the normal mode stretched along one coordinate.
    let mut stretched = s.clone();
    let n = stretched[0].nrows();
    for k in 0..n {
        stretched[0][(0, k)] *= 30.0;
        stretched[0][(k, 0)] *= 30.0;
    }
    assert!(
        !independently_holds((&ms, &ma), &stretched, a, r, t),
        "stretched must fail"
    );
    let mut bad = c.clone();
    bad.forms.normal = stretched;
    assert!(verify_clock_certificate((&red.normal, &red.attacked), &bad, t).is_err());
    // As certificate.json writes it: read back, it verifies again; a form missing is refused.
    let record = ClockRecord::of(&c.forms);
    let text = serde_json::to_string(&record).unwrap_or_else(|e| panic!("{e}"));
    let back: ClockRecord = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}"));
    let forms = back.forms(n).unwrap_or_else(|e| panic!("{e}"));
    let again = ClockCertificate { forms, ..c.clone() };
    assert!(verify_clock_certificate((&red.normal, &red.attacked), &again, t).is_ok());
    let mut short = back.clone();
    short.normal.pop();
    assert!(short.forms(n).is_err());
    // As a member of the union: the tail forms as Ps, Pa, the same region.
    let cert = c
        .clone()
        .into_certificate(Strategy::Hold, (&red.normal, &red.attacked), t)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cert.ps, c.forms.normal[8]);
    assert_eq!(cert.f_max(0.5), c.f_max(0.5));
    assert!(cert.verification.normal_ratio <= (-cert.gamma_s * t).exp());
}

/// Rates and f_max at F = 0.05 / 0.2 / 0.5 of a certificate, for the probe.
fn describe(c: &ClockCertificate) -> String {
    format!(
        "rates gs {:.4} ga {:.4} mu {:.4}, f_max 0.05/0.2/0.5 = {:.3}/{:.3}/{:.3}",
        c.rates.gamma_s,
        c.rates.gamma_a,
        c.rates.mu,
        c.f_max(0.05),
        c.f_max(0.2),
        c.f_max(0.5)
    )
}

/// Probe of whole-platoon clock certificates (cascade): `PROBE_POINTS = "L:gs:ga:mu;..."`.
#[test]
#[ignore]
fn probe_cascade() {
    let (topology, strategy) = match std::env::var("PROBE").as_deref() {
        Ok("bd-zero") => ("bd", Strategy::Zero),
        _ => ("plf", Strategy::Hold),
    };
    let red = case2(topology, strategy);
    let cfg = CertificateConfig::default();
    let points = std::env::var("PROBE_POINTS").unwrap_or("8:1.7:6.6:1.2".into());
    for p in points.split(';') {
        let v: Vec<f64> = p.split(':').filter_map(|x| x.parse().ok()).collect();
        let start = std::time::Instant::now();
        if v.len() == 5 {
            // L:gs:mu:ga_lo:ga_hi: the smallest ga, bisected in 7 solves.
            let cascade = if topology == "bd" {
                ClockCascade::modal(&red, v[0] as usize, &cfg)
            } else {
                ClockCascade::new(&red, v[0] as usize, &cfg)
            };
            let found = cascade.and_then(|c| c.smallest_ga(v[1], v[2], (v[3], v[4]), 7).0);
            match found {
                Some(c) => eprintln!(
                    "{p}: {} ({:.1} s)",
                    describe(&c),
                    start.elapsed().as_secs_f64()
                ),
                None => eprintln!("{p}: none ({:.1} s)", start.elapsed().as_secs_f64()),
            }
            continue;
        }
        let cascade = if topology == "bd" {
            ClockCascade::modal(&red, v[0] as usize, &cfg)
        } else {
            ClockCascade::new(&red, v[0] as usize, &cfg)
        };
        let Some(cascade) = cascade else {
            eprintln!("not a cascade");
            return;
        };
        match cascade.solve(v[1], v[2], v[3]) {
            Ok(c) => eprintln!(
                "{p}: {}, room {:e} ({:.1} s)",
                describe(&c),
                c.room,
                start.elapsed().as_secs_f64()
            ),
            Err(e) => eprintln!("{p}: {e} ({:.1} s)", start.elapsed().as_secs_f64()),
        }
    }
}

/// A quick analysis of `hold` on the thesis platoon whose union has a clock member (the clock
/// stage at F = 0.5 only, where it widens the classical certificates), as `certificate.json`.
fn hold_clock_file() -> Value {
    let scn = load_scenario(&repo("config/thesis_case2.toml"))
        .unwrap_or_else(|e| panic!("{e}"))
        .with_strategy(Strategy::Hold);
    let cfg = CertificateConfig {
        grid: vec![(0.8, 2.0), (0.8, 10.0)],
        bisection_steps: 3,
        refine_frequencies: vec![0.5],
        refine_solves: 4,
        ..CertificateConfig::default()
    };
    let a = certificate::analyse(&scn, &cfg, false).unwrap_or_else(|e| panic!("{e}"));
    a.file(scn.attack.stats(scn.timing.duration), &cfg)
        .unwrap_or_else(|e| panic!("{e}"))
        .to_value()
        .unwrap_or_else(|e| panic!("{e}"))
}

/// Only the clock members of the union kept (so the check speaks of them alone).
fn clock_members_only(file: &Value) -> Value {
    let mut out = file.clone();
    if let Some(union) = out["union"].as_array_mut() {
        union.retain(|m| m.get("clock").is_some());
    }
    out
}

#[test]
fn horizon_free_check_follows_the_clock_and_catches_inflated_rates() {
    let file = hold_clock_file();
    let genuine = clock_members_only(&file);
    let members = genuine["union"].as_array().map_or(0, |u| u.len());
    assert!(members > 0, "no clock member in the union");
    let dir = TempDir::new("clock-soundness");
    let campaign = common::random_dos_campaign(
        &dir,
        "clock-soundness",
        "",
        "hold",
        (&[0.3, 0.5], &[0.1]),
        5,
    );
    let good = campaign_with(&dir, &campaign, &genuine, "genuine");
    let s = &good["strategies"]["hold"]["soundness"];
    assert!(s["inside"].as_u64().is_some_and(|n| n > 0), "{s}");
    assert_eq!(s["v_checked"], s["inside"], "{s}");
    assert_eq!(good["soundness_count"], 0, "{s}");
    // Mutation: the clock members claim three times their decay rate.
    let mut bad = genuine.clone();
    if let Some(union) = bad["union"].as_array_mut() {
        for m in union {
            m["gamma_s"] = Value::from(m["gamma_s"].as_f64().unwrap_or(f64::NAN) * 3.0);
        }
    }
    let caught = campaign_with(&dir, &campaign, &bad, "inflated");
    let n = caught["soundness_count"].as_u64().unwrap_or(0);
    assert!(n > 0, "{}", caught["strategies"]["hold"]["soundness"]);
}
