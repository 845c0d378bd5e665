//! Criterion benches of the analysis: synthesis for the thesis platoon, one per-vehicle
//! block-diagonal certificate solve per strategy (the joint LMI and the cascade, see
//! `analysis::certificate::cascade`), and the whole certificate search for N = 6 per strategy.
//! The search of `predict` takes ~15 s, so it runs only with `PLATOON_BENCH_ALL=1` (criterion
//! needs at least 10 samples).
//! N = 10 (the thesis scenario with ten followers): one cascade solve per strategy and the
//! whole searches of `zero` and `observer`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::DMatrix;
use platoon_emu::analysis::certificate::{search, BlockLmi, Cascade, CertificateConfig};
use platoon_emu::analysis::modes::{extract, reduce, Reduced};
use platoon_emu::analysis::synthesis::{plf_h, synthesise, thesis_c, SynthesisConfig};
use platoon_emu::config::{load_scenario, parse_scenario};
use platoon_emu::core::{Scenario, Strategy};
use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

fn thesis() -> Option<Scenario> {
    load_scenario(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case1.toml")).ok()
}

/// The thesis scenario with ten followers, 10 m apart behind the leader, 2 m off the gap.
fn thesis_n10() -> Option<Scenario> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case1.toml");
    let text = std::fs::read_to_string(path).ok()?;
    let positions: Vec<String> = (1..=10)
        .map(|i| format!("{:.1}", -10.0 * i as f64 + 2.0))
        .collect();
    let text: String = text
        .lines()
        .map(|l| {
            if l.starts_with("followers") {
                "followers = 10".to_string()
            } else if l.starts_with("initial_positions") {
                format!("initial_positions = [{}]", positions.join(", "))
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    parse_scenario(&text, "thesis_n10.toml").ok()
}

fn reduced(base: &Scenario, s: Strategy) -> Option<Reduced> {
    reduce(&extract(&base.with_strategy(s)).ok()?).ok()
}

fn bench(c: &mut Criterion) {
    let h: DMatrix<f64> = plf_h(6);
    let taus = vec![0.54; 6];
    let cfg = SynthesisConfig::default();
    c.bench_function("synthesis_thesis_platoon", |b| {
        b.iter(|| black_box(synthesise(&h, &taus, &thesis_c(), &cfg).ok()))
    });
    let Some(base) = thesis() else {
        eprintln!("config/thesis_case1.toml not readable");
        return;
    };
    let ccfg = CertificateConfig::default();
    // A feasible point of each strategy (gs, ga, mu) from the CLI's search.
    let points = [
        (Strategy::Zero, 0.906, 1.0, 10.0),
        (Strategy::Hold, 0.906, 3.0, 10.0),
        (Strategy::Observer, 0.906, 0.19, 10.0),
        (Strategy::Predict, 0.906, 2.0, 10.0),
    ];
    let mut g = c.benchmark_group("block_diagonal_lmi_solve");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    for (s, gs, ga, mu) in points {
        let Some(r) = reduced(&base, s) else { continue };
        let lmi = BlockLmi::new(&r, &ccfg);
        g.bench_with_input(BenchmarkId::new("joint", s.name()), &lmi, |b, lmi| {
            b.iter(|| black_box(lmi.solve(gs, ga, mu).ok()))
        });
        let Some(cascade) = Cascade::new(&r, &ccfg) else {
            continue;
        };
        g.bench_with_input(BenchmarkId::new("cascade", s.name()), &cascade, |b, c| {
            b.iter(|| black_box(c.solve(gs, ga, mu).ok()))
        });
    }
    g.finish();
    let all = std::env::var_os("PLATOON_BENCH_ALL").is_some();
    let mut g = c.benchmark_group("certificate_search_n6");
    g.sample_size(10).measurement_time(Duration::from_secs(30));
    for s in Strategy::ALL {
        if !all && s == Strategy::Predict {
            continue;
        }
        let Some(r) = reduced(&base, s) else { continue };
        g.bench_with_input(BenchmarkId::from_parameter(s.name()), &r, |b, r| {
            b.iter(|| black_box(search(r, &ccfg).ok()))
        });
    }
    g.finish();
    let Some(n10) = thesis_n10() else {
        eprintln!("N = 10 scenario did not parse");
        return;
    };
    let mut g = c.benchmark_group("n10");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    for (s, gs, ga, mu) in [points[0], points[2]] {
        let Some(r) = reduced(&n10, s) else { continue };
        let Some(cascade) = Cascade::new(&r, &ccfg) else {
            continue;
        };
        g.bench_with_input(
            BenchmarkId::new("cascade_lmi_solve", s.name()),
            &cascade,
            |b, c| b.iter(|| black_box(c.solve(gs, ga, mu).ok())),
        );
    }
    g.measurement_time(Duration::from_secs(60));
    for s in [Strategy::Zero, Strategy::Observer] {
        let Some(r) = reduced(&n10, s) else { continue };
        g.bench_with_input(
            BenchmarkId::new("certificate_search", s.name()),
            &r,
            |b, r| b.iter(|| black_box(search(r, &ccfg).ok())),
        );
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
