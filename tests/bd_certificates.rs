//! Certificates on a bidirectional (`bd`) topology: the modal solver's certificate is re-checked
//! here from the matrices `certificate.json` holds, with nalgebra and nothing of the crate's
//! own verification, and a mutated certificate must fail that check; its window-gain members
//! are re-checked and bound V along runs under random DoS.

mod common;

use common::{json, ok, platoon, repo, TempDir};
use nalgebra::{Cholesky, DMatrix};
use platoon_emu::analysis::certificate::{self, CertificateFile};
use serde_json::Value;

/// A matrix from a JSON array of rows.
fn matrix(v: &Value, key: &str) -> DMatrix<f64> {
    let rows = v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} is not an array"));
    let n = rows.len();
    DMatrix::from_fn(n, n, |i, j| {
        rows[i][j]
            .as_f64()
            .unwrap_or_else(|| panic!("{key}[{i}][{j}] is not a number"))
    })
}

/// A number from the file.
fn number(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number"))
}

/// The certificate's inequalities, checked independently: `P > 0` and the gaps
/// `c P - M' P M` positive definite (Cholesky of the symmetric part), the couplings when
/// `Ps != Pa`. The relative room `1e-9` keeps round-off of the check itself out.
fn holds(
    ms: &DMatrix<f64>,
    ma: &DMatrix<f64>,
    ps: &DMatrix<f64>,
    pa: &DMatrix<f64>,
    rates: (f64, f64, f64),
    t: f64,
) -> bool {
    let (gs, ga, mu) = rates;
    let pd = |m: DMatrix<f64>| Cholesky::new((&m + m.transpose()) * 0.5).is_some();
    let gap =
        |m: &DMatrix<f64>, p: &DMatrix<f64>, c: f64| p * (c * (1.0 - 1e-9)) - m.transpose() * p * m;
    let couplings = ps == pa || (pd(pa * mu - ps) && pd(ps * mu - pa));
    pd(ps.clone())
        && pd(pa.clone())
        && pd(gap(ms, ps, (-gs * t).exp()))
        && pd(gap(ma, pa, (ga * t).exp()))
        && couplings
}

/// Initial positions of thesis case 2, the first `followers` of them.
const POSITIONS: [f64; 6] = [-7.0, -15.0, -35.0, -44.0, -57.0, -68.0];

/// `platoon analyze` of a `followers`-follower `bd` copy of thesis case 2 for `strategy`, without
/// the clock stage; the certificate file.
fn analyze_bd(dir: &TempDir, strategy: &str, followers: usize) -> Value {
    let out = dir.path("cert");
    let scenario = repo("config/thesis_case2.toml").display().to_string();
    let count = format!("platoon.followers={followers}");
    let positions = format!("platoon.initial_positions={:?}", &POSITIONS[..followers]);
    let o = platoon(&[
        "analyze",
        &scenario,
        "--strategy",
        strategy,
        "--set",
        "platoon.topology=bd",
        // These tests read the classical and window members; the clock stage is most of the
        // time of a `bd` search (tests/clock_certificates.rs covers it).
        "--set",
        "certificate.clock=false",
        "--set",
        &count,
        "--set",
        &positions,
        "--out",
        &out,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // One strategy: `certificate.json`.
    json(&dir.join("cert/certificate.json"))
}

/// f_max at F from the file's `boundary`.
fn boundary_at(c: &Value, f: f64) -> f64 {
    c["boundary"]
        .as_array()
        .and_then(|b| b.iter().find(|p| p[0].as_f64() == Some(f)))
        .and_then(|p| p[1].as_f64())
        .unwrap_or(0.0)
}

/// The rates of the file's top-level certificate.
fn rates(c: &Value) -> (f64, f64, f64) {
    (number(c, "gamma_s"), number(c, "gamma_a"), number(c, "mu"))
}

/// The `bd` pair is not block lower triangular (no cascade); the modal solver certifies `zero`
/// with a region wider than the Lyapunov candidates gave (f_max(0.05) = 0.029 on the thesis
/// platoon), and its matrices pass the independent check; inflating gs past what the normal
/// mode allows, or distorting Ps, fails it.
#[test]
fn bd_certificate_is_rechecked_from_its_own_matrices() {
    let dir = TempDir::new("bd-cert");
    let c = analyze_bd(&dir, "zero", 3);
    assert_eq!(c["method"], "modal", "{}", c["method"]);
    let (ms, ma) = (matrix(&c, "Ms"), matrix(&c, "Ma"));
    let (ps, pa) = (matrix(&c, "Ps"), matrix(&c, "Pa"));
    assert!(
        c["coordinate_scale_log2"]
            .as_array()
            .is_some_and(Vec::is_empty),
        "reported in the reduced coordinates"
    );
    let t = number(&c, "control_dt");
    let rates = rates(&c);
    assert!(
        holds(&ms, &ma, &ps, &pa, rates, t),
        "the certificate must hold"
    );
    let f = boundary_at(&c, 0.05);
    assert!(f > 0.1, "f_max(0.05) = {f}");
    // Mutations: gs beyond its supremum (no P decays that fast), and Ps with one coordinate
    // stretched (the gaps no longer hold).
    let gs_sup = number(&c, "gamma_s_sup");
    let inflated = (gs_sup + 0.05, rates.1, rates.2);
    assert!(
        !holds(&ms, &ma, &ps, &pa, inflated, t),
        "inflated gs must fail"
    );
    let mut stretched = ps.clone();
    let n = stretched.nrows();
    for k in 0..n {
        stretched[(0, k)] *= 30.0;
        stretched[(k, 0)] *= 30.0;
    }
    let pa_m = if rates.2 == 1.0 {
        stretched.clone()
    } else {
        pa.clone()
    };
    assert!(
        !holds(&ms, &ma, &stretched, &pa_m, rates, t),
        "a distorted Ps must fail"
    );
}

/// A campaign of the `followers`-follower `bd` copy of thesis case 2 (`zero`, 20 s runs under
/// random DoS at low fractions, inside the certified region) checked against `cert`: its
/// summary.
fn bd_campaign(dir: &TempDir, followers: usize, cert: &Value, tag: &str) -> Value {
    let set = format!(
        "[set.platoon]\ntopology = \"bd\"\nfollowers = {followers}\ninitial_positions = {:?}",
        &POSITIONS[..followers]
    );
    let campaign = common::random_dos_campaign(
        dir,
        &format!("campaign-{tag}"),
        &set,
        "zero",
        (&[0.1, 0.2], &[0.05, 0.1]),
        5,
    );
    let path = dir.path(&format!("{tag}.json"));
    std::fs::write(&path, cert.to_string()).unwrap_or_else(|e| panic!("{e}"));
    let out = dir.path(&format!("out-{tag}"));
    ok(&platoon(&[
        "campaign",
        &campaign,
        "--out",
        &out,
        "--certificate",
        &path,
    ]));
    json(std::path::Path::new(&format!("{out}/summary.json")))
}

/// The window-gain members of a `bd` certificate take the largest normal rate their `Ps`
/// verifies, not the base's: each is re-checked here (the normal gap at its gs by an
/// independent Cholesky factor, the line by `verify_window`) and refused with gs raised by 2 %;
/// under random DoS inside the region the campaign's horizon-free check finds every run under
/// the members' V bounds, and catches the members claiming three times their rate.
#[test]
fn bd_window_members_take_the_tightest_rate_and_bound_v_under_random_dos() {
    let dir = TempDir::new("bd-window");
    let followers = 3;
    let c = analyze_bd(&dir, "zero", followers);
    let (ms, ma) = (matrix(&c, "Ms"), matrix(&c, "Ma"));
    let t = number(&c, "control_dt");
    let file: CertificateFile = serde_json::from_value(c.clone()).unwrap_or_else(|e| panic!("{e}"));
    let members = file
        .union_members()
        .unwrap_or_else(|e| panic!("{e}"))
        .unwrap_or_default();
    let best_e: Vec<i32> =
        serde_json::from_value(c["coordinate_scale_log2"].clone()).unwrap_or_default();
    let pd = |m: DMatrix<f64>| Cholesky::new((&m + m.transpose()) * 0.5).is_some();
    let mut windows = 0;
    for m in &members {
        let Some(w) = &m.window else { continue };
        windows += 1;
        let (ms, ma) = (
            m.in_own_coordinates(&ms, &best_e),
            m.in_own_coordinates(&ma, &best_e),
        );
        let (ps, _) = m.matrices().unwrap_or_else(|e| panic!("{e}"));
        let gs = m.rates.gamma_s;
        let gap = |gs: f64| &ps * (-gs * t).exp() - ms.transpose() * &ps * &ms;
        assert!(pd(gap(gs)), "normal gap at gs {gs}");
        certificate::verify_window((&ms, &ma), &ps, w, &m.rates, t)
            .unwrap_or_else(|e| panic!("window member: {e}"));
        let raised = certificate::Rates {
            gamma_s: 1.02 * gs,
            ..m.rates
        };
        assert!(!pd(gap(raised.gamma_s)), "gs {gs} is not the tightest");
        assert!(certificate::verify_window((&ms, &ma), &ps, w, &raised, t).is_err());
    }
    assert!(windows > 0, "no window-gain member in the union");
    let good = bd_campaign(&dir, followers, &c, "genuine");
    let s = &good["strategies"]["zero"]["soundness"];
    assert!(s["inside"].as_u64().is_some_and(|n| n > 0), "{s}");
    assert_eq!(s["v_checked"], s["inside"], "{s}");
    assert_eq!(good["soundness_count"], 0, "{s}");
    let mut bad = c.clone();
    if let Some(union) = bad["union"].as_array_mut() {
        for m in union {
            m["gamma_s"] = Value::from(number(m, "gamma_s") * 3.0);
        }
    }
    let caught = bad_count(&bd_campaign(&dir, followers, &bad, "inflated"));
    assert!(caught > 0, "inflated rates not caught");
}

/// `soundness_count` of a campaign summary.
fn bad_count(summary: &Value) -> u64 {
    summary["soundness_count"].as_u64().unwrap_or(0)
}
