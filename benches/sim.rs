//! Criterion benches of the offline simulator: one thesis run and N-scaling (65 s runs), on
//! the same scenarios as `platoon bench sim`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use platoon_emu::bench::sim::{every_rule_kind_scenario, scaled, thesis_scenario, SCALING};
use platoon_emu::core::network::realised_gate;
use platoon_emu::core::{AttackExposure, Scenario};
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
    // The same run with every attack-rule kind active (docs/attacks.md): the gate's cost.
    match every_rule_kind_scenario() {
        Ok(s) => {
            c.bench_function("thesis_every_rule_kind_run", |b| {
                b.iter(|| black_box(simulate_trajectory(black_box(&s)).ok()))
            });
            // Its two attack parts alone, to see where the extra cost sits.
            c.bench_function("every_rule_kind_exposure", |b| {
                b.iter(|| black_box(exposure_marks(black_box(&s))))
            });
            c.bench_function("every_rule_kind_gate", |b| {
                b.iter(|| black_box(realised_gate(black_box(&s)).releases()))
            });
        }
        Err(e) => eprintln!("every-kind scenario: {e}"),
    }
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

/// Every step's marks of the scenario's followers, as both engines compute them (the number
/// of attacked follower-steps, so the work cannot be optimised away).
fn exposure_marks(scn: &Scenario) -> usize {
    let n = scn.followers();
    let (mut attacked, mut kinds) = (vec![false; n], vec![0u8; n]);
    let mut exposure = AttackExposure::new(scn);
    let mut count = 0;
    for k in 0..=scn.timing.steps {
        exposure.mark(k, &mut attacked, &mut kinds);
        count += attacked.iter().filter(|&&a| a).count();
    }
    count
}

criterion_group!(benches, bench);
criterion_main!(benches);
