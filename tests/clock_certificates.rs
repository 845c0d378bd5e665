//! Clock-dependent certificates (`analysis::certificate::clock`).

use nalgebra::DMatrix;
use platoon_emu::analysis::certificate::clock::{
    tight_rates, verify_clock_certificate, ClockCascade, ClockCertificate, ClockLmi, ClockRecord,
};
use platoon_emu::analysis::certificate::CertificateConfig;
use platoon_emu::analysis::modes::{self, Reduced};
use platoon_emu::config::parse_scenario;
use platoon_emu::core::Strategy;
use platoon_emu::linalg::blocks::diagonal_block;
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

/// f_max(F) of the classical formula.
fn f_max(gs: f64, ga: f64, mu: f64, t: f64, f: f64) -> f64 {
    let c = 2.0 * mu.ln() + (gs + ga).abs() * t;
    let margin = gs - c * f;
    if margin <= 0.0 {
        0.0
    } else if gs + ga <= 0.0 {
        1.0
    } else {
        (margin / (gs + ga)).min(1.0)
    }
}

/// The rates every diagonal block pair's clock certificate posed at (gs, ga, mu) verifies
/// (the worst over the blocks), or None when one fails.
fn blocks_rates(
    blocks: &[(DMatrix<f64>, DMatrix<f64>)],
    l: usize,
    t: f64,
    r: (f64, f64, f64),
) -> Option<(f64, f64, f64)> {
    let cfg = CertificateConfig::default();
    let mut out = (f64::INFINITY, f64::NEG_INFINITY, 1.0f64);
    for (ms, ma) in blocks {
        let lmi = ClockLmi::for_pair(t, ms.clone(), ma.clone(), l, &cfg);
        let res = lmi
            .solve(r.0, r.1, r.2)
            .and_then(|p| tight_rates((ms, ma), &p, t));
        match res {
            Ok(((gs, ga, mu), _)) => out = (out.0.min(gs), out.1.max(ga), out.2.max(mu)),
            Err(e) => {
                if std::env::var_os("PROBE_DEBUG").is_some() {
                    eprintln!("  {r:?}: {e}");
                }
                return None;
            }
        }
    }
    Some(out)
}

/// Whether the blocks give a region at least as wide at F as the posed rates would.
fn blocks_hold(
    blocks: &[(DMatrix<f64>, DMatrix<f64>)],
    l: usize,
    t: f64,
    r: (f64, f64, f64),
) -> bool {
    blocks_rates(blocks, l, t, r).is_some_and(|got| {
        let f = 0.5;
        let read = f_max(got.0, got.1, got.2, t, f);
        if std::env::var_os("PROBE_DEBUG").is_some() {
            eprintln!("  posed {r:?} read {got:?}: f_max {read:.3}");
        }
        read >= 0.999 * f_max(r.0, r.1, r.2, t, f)
    })
}

/// Probe: per-vehicle clock certificates of `hold` on thesis case 2, the smallest ga (bisected)
/// at a few (gs, mu, L), and the f_max(0.5) the rates would give.
#[test]
#[ignore]
fn probe_hold_case2() {
    let (topology, strategy) = match std::env::var("PROBE").as_deref() {
        Ok("bd-zero") => ("bd", Strategy::Zero),
        _ => ("plf", Strategy::Hold),
    };
    let red = case2(topology, strategy);
    let t = red.control_dt;
    let ranges = red.block_ranges();
    let mut blocks: Vec<(DMatrix<f64>, DMatrix<f64>)> = Vec::new();
    for r in &ranges {
        let pair = (
            diagonal_block(&red.normal, r),
            diagonal_block(&red.attacked, r),
        );
        // Identical blocks (a homogeneous platoon) are solved once.
        if !blocks.contains(&pair) {
            blocks.push(pair);
        }
    }
    eprintln!("{} distinct blocks", blocks.len());
    eprintln!("blocks {:?}", red.blocks);
    let ls: Vec<usize> = std::env::var("PROBE_L")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or(vec![0, 4, 16]);
    let gss: Vec<f64> = std::env::var("PROBE_GS")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or(vec![1.0, 1.5]);
    let mus: Vec<f64> = std::env::var("PROBE_MU")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or(vec![1.5, 3.0, 10.0]);
    for &l in &ls {
        for &gs in &gss {
            for &mu in &mus {
                let start = std::time::Instant::now();
                let (mut lo, mut hi) = (-1.0f64, 16.0f64);
                if !blocks_hold(&blocks, l, t, (gs, hi, mu)) {
                    eprintln!("L {l} gs {gs} mu {mu}: infeasible at ga {hi}");
                    continue;
                }
                for _ in 0..9 {
                    let mid = 0.5 * (lo + hi);
                    if blocks_hold(&blocks, l, t, (gs, mid, mu)) {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                eprintln!(
                    "L {l} gs {gs} mu {mu}: ga {hi:.3} f_max 0.05/0.2/0.5 = {:.3}/{:.3}/{:.3} ({:.1} s)",
                    f_max(gs, hi, mu, t, 0.05),
                    f_max(gs, hi, mu, t, 0.2),
                    f_max(gs, hi, mu, t, 0.5),
                    start.elapsed().as_secs_f64()
                );
            }
        }
    }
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
            let found = cascade.and_then(|c| c.smallest_ga(v[1], v[2], (v[3], v[4]), 7));
            match found {
                Some(c) => eprintln!(
                    "{p}: rates gs {:.4} ga {:.4} mu {:.4}, f_max 0.05/0.2/0.5 = {:.3}/{:.3}/{:.3} ({:.1} s)",
                    c.rates.gamma_s,
                    c.rates.gamma_a,
                    c.rates.mu,
                    c.f_max(0.05),
                    c.f_max(0.2),
                    c.f_max(0.5),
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
                "{p}: rates gs {:.4} ga {:.4} mu {:.4}, f_max 0.05/0.2/0.5 = {:.3}/{:.3}/{:.3}, room {:e}, weights {:?} ({:.1} s)",
                c.rates.gamma_s,
                c.rates.gamma_a,
                c.rates.mu,
                c.f_max(0.05),
                c.f_max(0.2),
                c.f_max(0.5),
                c.room,
                c.coordinate_scale_log2.iter().step_by(7).collect::<Vec<_>>(),
                start.elapsed().as_secs_f64()
            ),
            Err(e) => eprintln!("{p}: {e} ({:.1} s)", start.elapsed().as_secs_f64()),
        }
    }
}
