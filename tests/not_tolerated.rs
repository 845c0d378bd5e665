//! Periodic DoS patterns that provably diverge (the upper bound on the true tolerance,
//! `analysis::certificate::refute`): a reported pattern re-simulated through the core's own
//! control step grows by its predicted factor per period; certified regions lie below it; a
//! pattern with its attacked part shortened does not diverge where a certificate holds.

use nalgebra::DVector;
use platoon_emu::analysis::certificate::refute::{diverges, period_map};
use platoon_emu::analysis::certificate::{self, CertificateConfig, RefuteConfig};
use platoon_emu::analysis::modes::{self, CoreState, Reduced, StateLayout};
use platoon_emu::config::parse_scenario;
use platoon_emu::core::{Scenario, Strategy};

/// Thesis case 2 with `strategy` on `topology`.
fn scenario(strategy: Strategy, topology: &str) -> Scenario {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/thesis_case2.toml");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{e}"));
    let text = text.replace("topology = \"plf\"", &format!("topology = \"{topology}\""));
    parse_scenario(&text, path)
        .unwrap_or_else(|e| panic!("{e}"))
        .with_strategy(strategy)
}

fn reduced(scn: &Scenario) -> Reduced {
    modes::reduce(&modes::extract(scn).unwrap_or_else(|e| panic!("{e}")))
        .unwrap_or_else(|e| panic!("{e}"))
}

const FREQUENCIES: [f64; 3] = [0.05, 0.2, 0.5];

/// The figures of the report (thesis case 2, plf and bd): `cargo test --release --test
/// not_tolerated -- --ignored --nocapture print`.
#[test]
#[ignore]
fn print_not_tolerated() {
    for (topology, s) in [
        ("plf", Strategy::Zero),
        ("plf", Strategy::Hold),
        ("plf", Strategy::Predict),
        ("plf", Strategy::Observer),
        ("bd", Strategy::Zero),
        ("bd", Strategy::Observer),
    ] {
        let red = reduced(&scenario(s, topology));
        let r = certificate::refute(&red, &FREQUENCIES, &RefuteConfig::default())
            .unwrap_or_else(|e| panic!("{e}"));
        println!(
            "{topology} {}: {} evaluations, {} patterns, {:.1} s",
            s.name(),
            r.evaluations,
            r.patterns.len(),
            r.refute_ms / 1e3
        );
        for p in &r.not_tolerated {
            // The core's own step over 16 periods: at least the predicted factor (on `plf` the
            // repeated blocks add a polynomial factor).
            let got = simulated_growth(&scenario(s, topology), &p.windows, 16);
            println!("  {p:?}\n    core: growth {got} per period");
        }
    }
}

/// Norm of the tracking errors of the core's state, packed as the analysis packs it.
fn tracking_norm(layout: &StateLayout, st: &CoreState, gap: f64) -> f64 {
    let z = modes::pack(layout, st, gap).unwrap_or_else(|e| panic!("{e}"));
    let idx = layout.tracking_indices();
    DVector::from_iterator(idx.len(), idx.iter().map(|&i| z[i])).norm()
}

/// The growth of the tracking errors per period when the core's own control step runs
/// `periods` periods of `windows` (`[delivered, withheld]` steps each), from the scenario's
/// initial state (generic: thesis case 2 starts off formation), measured over the last
/// `periods / 2` periods (the transient of the other eigenvalues gone).
fn simulated_growth(scn: &Scenario, windows: &[[usize; 2]], periods: usize) -> f64 {
    let lin = modes::linearisation_scenario(scn);
    let layout = StateLayout::new(&lin);
    let mut st = CoreState::new(&lin);
    // Two steps first: the packets held before step 0 are fresh at steps 0 and 1.
    for _ in 0..2 {
        st.deliver(|_, _| true);
        st.control_step(true);
    }
    let mut norms = Vec::new();
    for _ in 0..periods {
        for &[normal, attacked] in windows {
            for k in 0..normal + attacked {
                let delivered = k < normal;
                st.deliver(|_, _| delivered);
                st.control_step(true);
            }
        }
        norms.push(tracking_norm(&layout, &st, lin.gap));
    }
    let (a, b) = (periods / 2, periods - 1);
    (norms[b] / norms[a]).powf(1.0 / (b - a) as f64)
}

/// A quick certificate search (a few grid points) and the refutation, as `analyse` runs them.
fn quick(s: Strategy, topology: &str) -> (certificate::Analysis, CertificateConfig) {
    let cfg = CertificateConfig {
        grid: vec![(0.8, 1.0), (0.8, 2.0), (0.9, 10.0)],
        bisection_steps: 3,
        refine_frequencies: Vec::new(),
        ..CertificateConfig::default()
    };
    let a =
        certificate::analyse(&scenario(s, topology), &cfg, false).unwrap_or_else(|e| panic!("{e}"));
    (a, cfg)
}

/// A reported pattern is re-simulated through the core's own control step (not the mode
/// matrices): its errors grow by the predicted factor per period. `bd`, `zero` at F = 0.2 (at
/// the edge: a factor just above 1), and the same with twice its attack. (On `plf` the
/// followers' identical blocks repeat the eigenvalue down the string, a Jordan chain whose
/// errors grow like `k^4 rho^k`: the factor per period is not what a few periods show.)
#[test]
fn reported_pattern_grows_by_its_factor_in_the_core() {
    let scn = scenario(Strategy::Zero, "bd");
    let red = reduced(&scn);
    let r = certificate::refute(&red, &[0.2], &RefuteConfig::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let p = r
        .at(0.2)
        .unwrap_or_else(|| panic!("no diverging pattern for zero"))
        .clone();
    assert!(p.rho > 1.0 && p.fraction < p.grid_fraction, "{p:?}");
    let doubled: Vec<[usize; 2]> = p.windows.iter().map(|w| [w[0], 2 * w[1]]).collect();
    for windows in [p.windows.clone(), doubled] {
        let predicted = diverges(&period_map(&red, &windows), &red)
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("{windows:?} does not diverge"));
        if windows == p.windows {
            assert!(
                (predicted - p.rho).abs() <= 1e-9 * p.rho,
                "{predicted} {p:?}"
            );
        }
        let got = simulated_growth(&scn, &windows, 24);
        assert!(
            (got.ln() - predicted.ln()).abs() <= 0.03 * predicted.ln(),
            "{windows:?}: core {got}, predicted {predicted}"
        );
    }
}

/// Soundness cross-check: no certified f_max lies above the fraction at which a periodic
/// pattern diverges, at any F of the certificate (if it ever failed, the certificate or the
/// refutation would be wrong). And a mutation: the pattern at F = 0.2 with its attacked part
/// shortened until the certificate covers it does not diverge (in the matrices nor in the
/// core).
#[test]
fn certified_regions_lie_below_the_diverging_patterns() {
    for (s, topology) in [
        (Strategy::Zero, "plf"),
        (Strategy::Hold, "plf"),
        (Strategy::Zero, "bd"),
    ] {
        let (a, cfg) = quick(s, topology);
        let union = a.report.union(&cfg.frequencies);
        let r = &a.refutation;
        assert!(
            !r.not_tolerated.is_empty(),
            "{}: nothing diverges",
            s.name()
        );
        for p in &union {
            if let Some(n) = r.at(p.frequency) {
                assert!(
                    p.f_max <= n.fraction,
                    "{} on {topology}: certified {} above the diverging {n:?}",
                    s.name(),
                    p.f_max
                );
            }
        }
        let p = r
            .at(0.2)
            .unwrap_or_else(|| panic!("no pattern at 0.2"))
            .clone();
        // Grid-aligned windows of the attacked steps: DoS fraction attacked / period, one
        // onset per window.
        let certified = |windows: &[[usize; 2]]| {
            let period: usize = windows.iter().map(|w| w[0] + w[1]).sum();
            let attacked: usize = windows.iter().map(|w| w[1]).sum();
            let freq = windows.len() as f64 / (period as f64 * a.reduced.control_dt);
            a.report
                .certificates
                .iter()
                .any(|c| (attacked as f64) / (period as f64) < c.f_max(freq))
        };
        // Every window's attack shortened by the same factor until the certificate covers it.
        let shortened = (1..100)
            .rev()
            .map(|pct| {
                p.windows
                    .iter()
                    .map(|w| [w[0], (w[1] * pct / 100).max(1)])
                    .collect::<Vec<_>>()
            })
            .find(|w| certified(w))
            .unwrap_or_else(|| panic!("{}: no shortened pattern is certified", s.name()));
        let red = &a.reduced;
        let m = period_map(red, &shortened);
        assert_eq!(
            diverges(&m, red).unwrap_or_else(|e| panic!("{e}")),
            None,
            "{} on {topology}: {shortened:?} diverges inside the certified region",
            s.name()
        );
        if topology == "plf" {
            let got = simulated_growth(&scenario(s, topology), &shortened, 8);
            assert!(
                got < 1.0,
                "{}: the core grows by {got} per period",
                s.name()
            );
        }
    }
}

/// The core's growth per period over many periods for one pattern (figures of the report):
/// `PATTERN="550,1552" STRATEGY=hold cargo test --release --test not_tolerated -- --ignored
/// --nocapture long`.
#[test]
#[ignore]
fn long_simulation_of_one_pattern() {
    let text = std::env::var("PATTERN").unwrap_or_else(|_| "550,1552".into());
    let v: Vec<usize> = text.split(',').filter_map(|x| x.parse().ok()).collect();
    let windows: Vec<[usize; 2]> = v.chunks(2).map(|c| [c[0], c[1]]).collect();
    let s = match std::env::var("STRATEGY").as_deref() {
        Ok("zero") => Strategy::Zero,
        _ => Strategy::Hold,
    };
    for periods in [16, 64, 256] {
        let got = simulated_growth(&scenario(s, "plf"), &windows, periods);
        println!("{windows:?}: {periods} periods, growth {got} per period");
    }
}
