//! Certified safety (docs/certificates.md): the leader-input maps against real core steps, and
//! the peak bound on every spacing error against simulated runs.

use nalgebra::DVector;
use platoon_emu::analysis::leader_input::extract_leader_input;
use platoon_emu::analysis::modes::{mode_of_step, pack, CoreState, Mode};
use platoon_emu::config::load_scenario;
use platoon_emu::core::model::{LeaderProfile, ProfileBreakpoint};
use platoon_emu::core::noise::GaussianNoise;
use platoon_emu::core::{Scenario, Strategy};
use std::path::Path;

fn thesis(case: &str, strategy: Strategy) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/{case}.toml"));
    match load_scenario(&path) {
        Ok(s) => s.with_strategy(strategy),
        Err(e) => panic!("{e}"),
    }
}

/// A leader profile with a new acceleration in [-bound, bound] every `hold` seconds (on the
/// control grid).
fn random_profile(g: &mut GaussianNoise, bound: f64, hold: f64, duration: f64) -> LeaderProfile {
    let mut draw = || (2.0 * g.uniform() - 1.0) * bound;
    let initial_accel = draw();
    let breakpoints = (1..)
        .map(|j| j as f64 * hold)
        .take_while(|&t| t < duration)
        .map(|t| ProfileBreakpoint { t, accel: draw() })
        .collect();
    LeaderProfile {
        initial_accel,
        breakpoints,
    }
}

/// `E_s`, `E_a` with `Ms`, `Ma` reproduce real core steps of an accelerating leader under the
/// thesis's DoS windows, in the stacked and in the reduced coordinates.
#[test]
fn leader_input_maps_reproduce_real_steps() {
    for strategy in [Strategy::Observer, Strategy::Zero] {
        let mut scn = thesis("thesis_case2", strategy);
        let mut g = GaussianNoise::new(11);
        scn.leader_profile = random_profile(&mut g, 3.0, 0.37, scn.timing.duration);
        let model = extract_leader_input(&scn).unwrap_or_else(|e| panic!("{e}"));
        let layout = &model.modes.layout;
        let mut st = CoreState::new(&scn);
        let (mut worst, mut worst_reduced, mut seen) = (0.0f64, 0.0f64, [0usize; 2]);
        let accel = |k: u64| scn.leader_profile.accel_at(scn.timing.time_of(k));
        for k in 0..2500u64 {
            let before =
                (k >= 2).then(|| pack(layout, &st, scn.gap).unwrap_or_else(|e| panic!("{e}")));
            st.deliver_scheduled();
            st.control_step(true);
            let Some(z) = before else { continue };
            let mode = mode_of_step(&scn, k).unwrap_or_else(|e| panic!("{e}"));
            seen[usize::from(mode == Mode::Attacked)] += 1;
            let a = DVector::from_row_slice(&[accel(k - 1), accel(k), accel(k + 1)]);
            let got = pack(layout, &st, scn.gap).unwrap_or_else(|e| panic!("{e}"));
            let want = model.matrix(mode) * &z + model.input(mode) * &a;
            worst = worst.max((&got - &want).amax() / (1.0 + got.amax()));
            let r = &model.reduced;
            let want_r = r.matrix(mode) * r.project(&z) + model.reduced_input(mode) * &a;
            let got_r = r.project(&got);
            // Relative to the whole stacked state: the quotient's round-off scales with it.
            worst_reduced =
                worst_reduced.max((&got_r - &want_r).amax() / (1.0 + z.amax().max(got.amax())));
        }
        assert!(
            seen[0] > 100 && seen[1] > 100,
            "{strategy:?}: modes seen {seen:?}"
        );
        assert!(worst < 1e-11, "{strategy:?}: stacked residual {worst:e}");
        eprintln!("{strategy:?}: residuals {worst:e} (stacked), {worst_reduced:e} (reduced)");
        assert!(
            worst_reduced < 1e-11,
            "{strategy:?}: reduced residual {worst_reduced:e}"
        );
        // The leader input matters: without it the steps are not reproduced.
        let e = model.input(Mode::Normal).amax() + model.input(Mode::Attacked).amax();
        assert!(e > 1e-3, "{strategy:?}: input maps vanish");
    }
}
