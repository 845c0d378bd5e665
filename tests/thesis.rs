//! The thesis's Chapter 3 claims and the step order of docs/step-order.md, checked on the
//! offline simulator.

use nalgebra::{Matrix3, Vector3};
use platoon_emu::config::{load_scenario, parse_scenario};
use platoon_emu::core::attack::{DosTargets, DosWindow};
use platoon_emu::core::model::VehicleModel;
use platoon_emu::core::{Scenario, Strategy, Topology, TopologyKind};
use platoon_emu::sim::{simulate, SimError};
use std::path::Path;

fn thesis(case: &str) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/thesis_{case}.toml"));
    match load_scenario(&path) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

fn run(scn: &Scenario) -> platoon_emu::sim::SimRun {
    match simulate(scn) {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn without_attack_every_follower_converges() {
    for s in Strategy::ALL {
        let r = run(&thesis("no_attack").with_strategy(s));
        assert!(!r.metrics.collision);
        for v in &r.metrics.vehicles {
            assert!(v.final_spacing_error.abs() < 0.01, "{s:?} {v:?}");
            assert!(v.final_speed_error.abs() < 0.01, "{s:?} {v:?}");
        }
        assert!(r.trajectory.rows.iter().all(|r| r.mode == 0));
    }
}

#[test]
fn case2_zero_collides_and_observer_does_not() {
    let zero = run(&thesis("case2").with_strategy(Strategy::Zero));
    assert!(zero.metrics.collision);
    let c = zero
        .metrics
        .first_collision
        .unwrap_or_else(|| unreachable!());
    // The leader brakes at 35 s while the followers coast with u = 0.
    assert!(c.t > 35.0 && c.t < 45.0, "{c:?}");
    let obs = run(&thesis("case2").with_strategy(Strategy::Observer));
    assert!(!obs.metrics.collision);
    assert!(obs.metrics.min_gap > 5.0, "{}", obs.metrics.min_gap);
    for v in &obs.metrics.vehicles {
        assert!(v.final_spacing_error.abs() < 0.05, "{v:?}");
    }
}

#[test]
fn case1_observer_tracks_and_zero_drifts() {
    let obs = run(&thesis("case1").with_strategy(Strategy::Observer));
    let zero = run(&thesis("case1").with_strategy(Strategy::Zero));
    assert!(!obs.metrics.collision);
    // After the initial gaps have closed (t > 16 s), only the second window disturbs.
    let worst = |r: &platoon_emu::sim::SimRun| {
        r.trajectory
            .rows
            .iter()
            .filter(|row| row.t > 16.0)
            .map(|row| row.spacing_error.abs())
            .fold(0.0, f64::max)
    };
    assert!(
        worst(&zero) > 2.0 * worst(&obs),
        "{} vs {}",
        worst(&zero),
        worst(&obs)
    );
}

#[test]
fn thesis_k_is_stabilising_with_positive_b_and_printed_g_sign_is_not() {
    let m = VehicleModel::new(0.54);
    let k = nalgebra::RowVector3::new(-2.7386, -5.3068, -2.7725);
    // plf: H is lower triangular with eigenvalue 2 (a single Jordan block).
    let h = Topology::preset(TopologyKind::Plf, 6).map(|t| t.h_matrix());
    let lam = h.map(|h| h[(0, 0)]).unwrap_or(0.0);
    assert_eq!(lam, 2.0);
    let max_re = |a: Matrix3<f64>| {
        a.complex_eigenvalues()
            .iter()
            .map(|z| z.re)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    assert!(max_re(m.a() + m.b() * k * lam) < 0.0);
    // With the printed B = -1/tau the same K destabilises.
    assert!(max_re(m.a() - m.b() * k * lam) > 0.0);
    let c = nalgebra::RowVector3::new(1.0, 1.0, 0.0);
    let g = Vector3::new(1.2247, 2.6814, 1.3229);
    let corrected = max_re(m.a() - g * c);
    let printed = max_re(m.a() + g * c);
    assert!(corrected < -0.9 && corrected > -1.0, "{corrected}");
    assert!(printed > 4.0, "{printed}");
}

#[test]
fn freshness_flips_exactly_at_window_edges() {
    // Case 2: packets sent at step m are usable from m+1 and fresh while k - m <= 1.
    let r = run(&thesis("case2").with_strategy(Strategy::Observer));
    let n = r.trajectory.followers;
    for s in 0..r.trajectory.steps() {
        let k = s as u64;
        let expect = (2..=1000).contains(&k) || (1601..=4500).contains(&k);
        for row in r.trajectory.step_rows(s) {
            assert_eq!(row.mode == 1, expect, "step {k} vehicle {}", row.vehicle);
        }
    }
    assert_eq!(r.trajectory.rows.len(), 6501 * n);
}

#[test]
fn strategies_follow_their_rules_while_degraded() {
    let zero = run(&thesis("case1").with_strategy(Strategy::Zero));
    assert!(zero
        .trajectory
        .rows
        .iter()
        .filter(|r| r.mode == 1)
        .all(|r| r.u == 0.0));
    let hold = run(&thesis("case1").with_strategy(Strategy::Hold));
    let n = hold.trajectory.followers;
    for s in 1..hold.trajectory.steps() {
        for i in 0..n {
            let now = hold.trajectory.step_rows(s)[i];
            let before = hold.trajectory.step_rows(s - 1)[i];
            if now.mode == 1 {
                assert_eq!(now.u, before.u, "hold changed u at step {s}");
            }
        }
    }
    // predict keeps the normal law: with packets dead-reckoned the commands stay non-zero.
    let predict = run(&thesis("case1").with_strategy(Strategy::Predict));
    assert!(predict
        .trajectory
        .rows
        .iter()
        .any(|r| r.mode == 1 && r.u != 0.0 && r.t > 11.0));
}

#[test]
fn observer_without_reweight_loses_leader_weight() {
    let base = thesis("case2").with_strategy(Strategy::Observer);
    let mut no_rw = base.clone();
    no_rw.reweight = false;
    let a = run(&base);
    let b = run(&no_rw);
    // Follower 1's links all come from its predecessor (the leader), so it is unaffected;
    // the others lose the leader link's weight and behave differently.
    let differs = a
        .trajectory
        .rows
        .iter()
        .zip(&b.trajectory.rows)
        .any(|(x, y)| x.vehicle > 1 && (x.u - y.u).abs() > 1e-6);
    assert!(differs);
    let same_v1 = a
        .trajectory
        .rows
        .iter()
        .zip(&b.trajectory.rows)
        .filter(|(x, _)| x.vehicle == 1)
        .all(|(x, y)| x.u == y.u);
    assert!(same_v1);
}

#[test]
fn leader_only_attack_degrades_and_link_list_targets_one_link() {
    let mut s = thesis("case2").with_strategy(Strategy::Predict);
    s.attack.targets = DosTargets::Leader;
    let r = run(&s);
    assert!(r.trajectory.rows.iter().any(|r| r.mode == 1));
    s.attack.targets = DosTargets::Links(vec![(2, 3)]);
    let r = run(&s);
    for row in &r.trajectory.rows {
        if row.mode == 1 {
            assert_eq!(row.vehicle, 3);
        }
    }
    assert!(r.trajectory.rows.iter().any(|r| r.mode == 1));
}

#[test]
fn every_preset_converges_without_attack() {
    for kind in TopologyKind::PRESETS {
        let mut s = thesis("no_attack");
        s.topology_kind = kind;
        s.topology = Topology::preset(kind, 6).unwrap_or_else(|| unreachable!());
        s.timing.steps = 12000;
        s.timing.duration = 120.0;
        let r = run(&s);
        assert!(!r.metrics.collision, "{kind:?}");
        for v in &r.metrics.vehicles {
            assert!(v.final_spacing_error.abs() < 0.05, "{kind:?} {v:?}");
        }
    }
}

#[test]
fn heterogeneous_platoon_and_saturation() {
    let mut s = thesis("case1").with_strategy(Strategy::Observer);
    s.taus = vec![0.4, 0.5, 0.6, 0.7, 0.5, 0.45];
    s.u_min = -3.0;
    s.u_max = 2.0;
    let r = run(&s);
    assert!(r.trajectory.rows.iter().all(|r| r.u >= -3.0 && r.u <= 2.0));
    assert!(r.trajectory.rows.iter().any(|r| r.u == 2.0 || r.u == -3.0));
    assert!(!r.metrics.collision);
}

#[test]
fn noise_is_seeded() {
    let mut s = thesis("case2");
    s.noise.sensor_std = 0.05;
    s.noise.radar_std = 0.05;
    s.noise.seed = 11;
    let a = run(&s);
    let b = run(&s);
    assert_eq!(a.trajectory.rows, b.trajectory.rows);
    s.noise.seed = 12;
    let c = run(&s);
    assert_ne!(a.trajectory.rows, c.trajectory.rows);
    assert!(!a.metrics.collision);
}

#[test]
fn unstable_gain_is_reported_as_divergence() {
    let mut s = thesis("no_attack");
    s.k = nalgebra::RowVector3::new(50.0, 50.0, 50.0);
    s.timing.steps = 100_000;
    s.timing.duration = 1000.0;
    match simulate(&s) {
        Err(SimError::Diverged { vehicle, step, .. }) => {
            assert!(vehicle >= 1 && step > 0);
        }
        Ok(_) => panic!("an unstable gain must diverge"),
    }
}

#[test]
fn windows_off_the_grid_and_config_round_trip() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml"),
    )
    .unwrap_or_default()
    .replace("[[0.0, 10.0], [16.0, 45.0]]", "[[0.005, 10.004]]");
    let s = match parse_scenario(&text, "inline") {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(
        s.attack.windows,
        vec![DosWindow {
            start: 0.005,
            end: 10.004
        }]
    );
    let r = run(&s);
    // First withheld packet is step 1 (t = 0.01), so step 2 is the first stale one; the last
    // withheld one is step 1000 (t = 10.00 < 10.004), so step 1001 is still stale.
    let modes: Vec<u8> = (0..r.trajectory.steps())
        .map(|st| r.trajectory.step_rows(st)[0].mode)
        .collect();
    assert_eq!(modes[1], 0);
    assert_eq!(modes[2], 1);
    assert_eq!(modes[1001], 1);
    assert_eq!(modes[1002], 0);
}
