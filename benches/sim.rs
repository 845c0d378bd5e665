//! Criterion benches of the offline simulator: one thesis run and N-scaling (65 s runs).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use platoon_emu::config::load_scenario;
use platoon_emu::core::{Scenario, Topology, TopologyKind};
use platoon_emu::sim::simulate_trajectory;
use std::hint::black_box;
use std::path::Path;

fn thesis() -> Option<Scenario> {
    load_scenario(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml")).ok()
}

/// The thesis platoon stretched to `n` followers (plf, 10 m gaps, same taus and gains).
fn scaled(base: &Scenario, n: usize) -> Scenario {
    let mut s = base.clone();
    s.taus = vec![base.taus[0]; n];
    s.initial_positions = (1..=n).map(|i| -(i as f64) * 10.0 - 1.0).collect();
    s.initial_speeds = vec![base.initial_speeds[0]; n];
    s.topology_kind = TopologyKind::Plf;
    s.topology = Topology::preset(TopologyKind::Plf, n).unwrap_or_else(|| unreachable!());
    s
}

fn bench(c: &mut Criterion) {
    let Some(base) = thesis() else {
        eprintln!("config/thesis_case2.toml not readable");
        return;
    };
    c.bench_function("thesis_case2_run", |b| {
        b.iter(|| black_box(simulate_trajectory(black_box(&base)).ok()))
    });
    let mut g = c.benchmark_group("followers_65s");
    g.sample_size(10);
    for n in [10usize, 100, 1000] {
        let s = scaled(&base, n);
        g.bench_with_input(BenchmarkId::from_parameter(n), &s, |b, s| {
            b.iter(|| black_box(simulate_trajectory(s).ok()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
