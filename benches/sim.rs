//! Criterion benches of the offline simulator: one thesis run and N-scaling (65 s runs), on
//! the same scenarios as `platoon bench sim`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use platoon_emu::bench::sim::{scaled, thesis_scenario, SCALING};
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
    match every_kind() {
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

/// Thesis case 2 with one rule of every kind besides its `[attack]` windows.
fn every_kind() -> Result<Scenario, String> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/thesis_case2.toml");
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    let rules = "
[[attack.rule]]\nkind = \"delay\"\ndelay = 0.03\njitter = 0.02\nwindows = [[10.0, 16.0]]
[[attack.rule]]\nkind = \"queue\"\nwindows = [[50.0, 52.0]]
[[attack.rule]]\nkind = \"replay\"\nlag = 1.0\nwindows = [[45.0, 50.0]]
[[attack.rule]]\nkind = \"fdi\"\nbias = [1.0, 0.0, 0.0]\nwindows = [[52.0, 60.0]]
[[attack.rule]]\nkind = \"burst_loss\"\np_good_bad = 0.01\np_bad_good = 0.3
[[attack.rule]]\nkind = \"latency\"\nbase = 0.005\njitter = 0.004
[[attack.rule]]\nkind = \"dos\"\nwindows = [[60.0, 61.0]]
";
    platoon_emu::config::parse_scenario(&format!("{text}{rules}"), path).map_err(|e| e.to_string())
}

criterion_group!(benches, bench);
criterion_main!(benches);
