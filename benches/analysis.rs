//! Criterion benches of the analysis: synthesis for the thesis platoon, one block-diagonal
//! certificate LMI solve, and the whole certificate search for N = 6 per strategy.
//! The searches of `predict` and `observer` take ~25 s each (the time budget), so they run
//! only with `PLATOON_BENCH_ALL=1` (criterion needs at least 10 samples).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::DMatrix;
use platoon_emu::analysis::certificate::{search, BlockLmi, CertificateConfig};
use platoon_emu::analysis::modes::{extract, reduce, Reduced};
use platoon_emu::analysis::synthesis::{plf_h, synthesise, thesis_c, SynthesisConfig};
use platoon_emu::config::load_scenario;
use platoon_emu::core::{Scenario, Strategy};
use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

fn thesis() -> Option<Scenario> {
    load_scenario(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case1.toml")).ok()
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
    let mut g = c.benchmark_group("block_diagonal_lmi_solve");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    // A feasible point of each strategy (gs, ga, mu) from the CLI's search.
    for (s, gs, ga, mu) in [
        (Strategy::Zero, 0.906, 1.0, 10.0),
        (Strategy::Hold, 0.906, 3.0, 10.0),
        (Strategy::Observer, 0.906, 0.19, 10.0),
        (Strategy::Predict, 0.906, 2.0, 10.0),
    ] {
        let Some(r) = reduced(&base, s) else { continue };
        let lmi = BlockLmi::new(&r, &ccfg);
        g.bench_with_input(BenchmarkId::from_parameter(s.name()), &lmi, |b, lmi| {
            b.iter(|| black_box(lmi.solve(gs, ga, mu).ok()))
        });
    }
    g.finish();
    let all = std::env::var_os("PLATOON_BENCH_ALL").is_some();
    let mut g = c.benchmark_group("certificate_search_n6");
    g.sample_size(10).measurement_time(Duration::from_secs(30));
    for s in Strategy::ALL {
        if !all && matches!(s, Strategy::Predict | Strategy::Observer) {
            continue;
        }
        let Some(r) = reduced(&base, s) else { continue };
        g.bench_with_input(BenchmarkId::from_parameter(s.name()), &r, |b, r| {
            b.iter(|| black_box(search(r, &ccfg).ok()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
