//! Criterion benches of the offline simulator: one thesis run and N-scaling (65 s runs), on
//! the same scenarios as `platoon bench sim`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use platoon_emu::bench::sim::{scaled, thesis_scenario, SCALING};
use platoon_emu::sim::simulate_trajectory;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let base = match thesis_scenario() {
        Ok(b) => b,
        Err(e) => {
            eprintln!("thesis scenario: {e}");
            return;
        }
    };
    c.bench_function("thesis_case2_run", |b| {
        b.iter(|| black_box(simulate_trajectory(black_box(&base)).ok()))
    });
    let mut g = c.benchmark_group("followers_65s");
    g.sample_size(10);
    for n in SCALING {
        let Some(s) = scaled(&base, n) else { continue };
        g.bench_with_input(BenchmarkId::from_parameter(n), &s, |b, s| {
            b.iter(|| black_box(simulate_trajectory(s).ok()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
