//! The analysis is about the system that runs: mode matrices against the simulator, the
//! reduction against full trajectories, certificates against their own inequalities.

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use platoon_emu::analysis::certificate::{self, CertificateConfig};
use platoon_emu::analysis::modes::{self, CoreState, Mode, ModesError};
use platoon_emu::config::parse_scenario;
use platoon_emu::core::{Scenario, Strategy, Topology, TopologyKind};
use platoon_emu::sim::simulate_trajectory;

/// Three followers, cruising leader, off-gap start, one DoS window on every link.
fn small(strategy: Strategy, extra: &str) -> Scenario {
    let text = format!(
        r#"
[scenario]
name = "analysis-test"
duration = 6.0
plant_dt = 0.002
control_dt = 0.01
[vehicle]
taus = [0.54, 0.6, 0.45]
[platoon]
followers = 3
gap = 10.0
initial_positions = [-8.0, -21.0, -29.0]
initial_speeds = [15.0, 14.0, 16.5]
topology = "plf"
[leader]
initial_speed = 15.0
[controller]
strategy = "{}"
initial_estimation_error = [0.5, -0.3, 0.1]
[attack]
windows = [[1.005, 2.5], [3.2, 3.9]]
{extra}
"#,
        strategy.name()
    );
    match parse_scenario(&text, "analysis-test.toml") {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

fn tracking_errors(scn: &Scenario, k: usize, traj: &platoon_emu::core::Trajectory) -> DVector<f64> {
    let lead = traj.leader[k];
    let rows = traj.step_rows(k);
    DVector::from_fn(3 * rows.len(), |r, _| {
        let row = &rows[r / 3];
        let i = row.vehicle as f64;
        match r % 3 {
            0 => row.p - (lead[0] - i * scn.gap),
            1 => row.v - lead[1],
            _ => row.a - lead[2],
        }
    })
}

/// The rotated loop the analysis uses equals sim.rs bit for bit.
#[test]
fn core_state_driver_is_the_simulator() {
    for s in Strategy::ALL {
        let scn = small(s, "");
        let traj = simulate_trajectory(&scn).unwrap_or_else(|e| panic!("{e}"));
        let mut st = CoreState::new(&scn);
        for k in 0..=scn.timing.steps as usize {
            st.deliver_scheduled();
            let out = st.control_step(true);
            for (i, row) in traj.step_rows(k).iter().enumerate() {
                assert_eq!(row.u, out.u[i], "{s:?} step {k} vehicle {}", i + 1);
                assert_eq!(row.p, out.states[i][0], "{s:?} step {k}");
                assert_eq!(row.mode == 1, out.degraded[i], "{s:?} step {k}");
            }
        }
    }
}

/// Ms and Ma reproduce one step of the core from a state of a real run, to round-off.
#[test]
fn mode_matrices_reproduce_a_simulated_step() {
    for s in Strategy::ALL {
        let scn = small(s, "");
        let model = modes::extract(&scn).unwrap_or_else(|e| panic!("{e}"));
        let mut st = CoreState::new(&scn);
        for _ in 0..50 {
            st.deliver_scheduled();
            st.control_step(true);
        }
        let z = modes::pack(&model.layout, &st, scn.gap).unwrap_or_else(|e| panic!("{e}"));
        assert!(z.amax() > 0.1, "the run is not trivially at rest");
        for mode in [Mode::Normal, Mode::Attacked] {
            let mut next = st.clone();
            next.deliver(|_, _| mode == Mode::Normal);
            let out = next.control_step(true);
            assert!(out.degraded.iter().all(|&d| d == (mode == Mode::Attacked)));
            let got = modes::pack(&model.layout, &next, scn.gap).unwrap_or_else(|e| panic!("{e}"));
            let (m, c) = match mode {
                Mode::Normal => (&model.normal, &model.normal_offset),
                Mode::Attacked => (&model.attacked, &model.attacked_offset),
            };
            let want = m * &z + c;
            let err = (&got - &want).amax();
            assert!(err < 1e-11 * (1.0 + z.amax()), "{s:?} {mode:?}: {err:e}");
        }
    }
}

/// Iterating the reduced matrices gives the tracking errors of the full simulation, attack
/// windows included: the reduction changes no trajectory.
#[test]
fn reduction_changes_no_trajectory() {
    for s in Strategy::ALL {
        let scn = small(s, "");
        let model = modes::extract(&scn).unwrap_or_else(|e| panic!("{e}"));
        let red = modes::reduce(&model).unwrap_or_else(|e| panic!("{e}"));
        assert!(red.dim() < model.layout.dim, "{s:?}: nothing reduced");
        assert!(red.per_vehicle, "{s:?}: blocks by vehicle");
        let traj = simulate_trajectory(&scn).unwrap_or_else(|e| panic!("{e}"));
        // From cut 2 on the two-mode model is exact (the initial packets of docs/step-order.md).
        let mut st = CoreState::new(&scn);
        for _ in 0..2 {
            st.deliver_scheduled();
            st.control_step(true);
        }
        let z = modes::pack(&model.layout, &st, scn.gap).unwrap_or_else(|e| panic!("{e}"));
        let mut r = red.project(&z);
        let mut attacked_steps = 0;
        let mut worst: f64 = 0.0;
        for k in 2..=scn.timing.steps {
            let e_sim = tracking_errors(&scn, k as usize, &traj);
            let e_red = &red.error_output * &r;
            worst = worst.max((&e_sim - &e_red).amax());
            let mode = modes::mode_of_step(&scn, k).unwrap_or_else(|e| panic!("{e}"));
            if mode == Mode::Attacked {
                attacked_steps += 1;
            }
            r = red.matrix(mode) * &r;
        }
        assert!(attacked_steps > 100, "the window must be exercised");
        assert!(worst < 1e-8, "{s:?}: reduced vs simulated error {worst:e}");
    }
}

#[test]
fn settings_outside_the_two_mode_model_are_refused() {
    let base = small(Strategy::Zero, "");
    let mut s = base.clone();
    s.timing.stale_after = 2;
    assert!(matches!(
        modes::extract(&s).unwrap_err(),
        ModesError::StaleAfter(2)
    ));
    let mut s = base.clone();
    s.u_min = -6.0;
    assert!(matches!(
        modes::extract(&s).unwrap_err(),
        ModesError::Saturation { .. }
    ));
    let mut s = base.clone();
    s.timing.beacon_steps = 2;
    assert!(matches!(
        modes::extract(&s).unwrap_err(),
        ModesError::BeaconPeriod(2)
    ));
    let s = small(Strategy::Zero, "targets = \"leader\"");
    assert!(matches!(
        modes::extract(&s).unwrap_err(),
        ModesError::PartialTargets(_)
    ));
    let s = small(Strategy::Zero, "targets = [[1, 2]]");
    assert!(matches!(
        modes::extract(&s).unwrap_err(),
        ModesError::PartialTargets(_)
    ));
    let mut s = small(Strategy::Observer, "");
    s.radar_range = 50.0;
    let e = modes::extract(&s).unwrap_err();
    assert!(matches!(e, ModesError::RadarRange(_)));
    assert!(e.to_string().contains("radar_range"), "{e}");
}

fn min_eig(m: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new((m + m.transpose()) * 0.5)
        .eigenvalues
        .min()
}

/// The certificate's two decay gaps over one control period `t`, on the modes of `red` in the
/// certificate's own coordinates: `Ps e^(-gs t) - Ms' Ps Ms` and `Pa e^(ga t) - Ma' Pa Ma` (both
/// positive definite when it holds).
fn decay_gaps(
    c: &certificate::Certificate,
    red: &modes::Reduced,
    t: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let (ms, ma) = (
        c.in_coordinates(&red.normal),
        c.in_coordinates(&red.attacked),
    );
    (
        &c.ps * (-c.gamma_s * t).exp() - ms.transpose() * &c.ps * &ms,
        &c.pa * (c.gamma_a * t).exp() - ma.transpose() * &c.pa * &ma,
    )
}

/// The exported matrices satisfy every inequality of the certificate, re-checked here with
/// plain symmetric eigenvalues; the region formula agrees with the condition.
#[test]
fn certificates_hold_on_their_matrices() {
    let cfg = CertificateConfig {
        grid: vec![(0.5, 1.0), (0.5, 10.0)],
        bisection_steps: 2,
        max_solves: 200,
        refine_frequencies: vec![0.2],
        refine_solves: 10,
        // The classical certificates are what this test reads.
        clock: false,
        ..CertificateConfig::default()
    };
    for s in [Strategy::Zero, Strategy::Observer] {
        // Two followers keep the solves in the tens of milliseconds.
        let mut scn = small(s, "");
        scn.taus.truncate(2);
        scn.initial_positions.truncate(2);
        scn.initial_speeds.truncate(2);
        scn.topology = Topology::preset(TopologyKind::Plf, 2).unwrap_or_else(|| unreachable!());
        let red = modes::reduce(&modes::extract(&scn).unwrap_or_else(|e| panic!("{e}")))
            .unwrap_or_else(|e| panic!("{e}"));
        let rep = certificate::search(&red, &cfg).unwrap_or_else(|e| panic!("{s:?}: {e}"));
        assert!(!rep.certificates.is_empty());
        let t = scn.timing.control_dt;
        for c in rep.classical() {
            // Each certificate is stated in its own (exactly scaled) coordinates.
            let (gap_s, gap_a) = decay_gaps(c, &red, t);
            assert!(min_eig(&c.ps) >= 1.0 - 1e-6 && min_eig(&c.pa) >= 1.0 - 1e-6);
            assert!(
                min_eig(&gap_s) > 0.0,
                "{s:?} normal gap {}",
                min_eig(&gap_s)
            );
            assert!(
                min_eig(&gap_a) > 0.0,
                "{s:?} attacked gap {}",
                min_eig(&gap_a)
            );
            assert!(min_eig(&(&c.pa * c.mu - &c.ps)) > -1e-9 * c.ps.amax());
            assert!(min_eig(&(&c.ps * c.mu - &c.pa)) > -1e-9 * c.pa.amax());
            assert!(c.gamma_s > 0.0 && c.gamma_s < rep.gamma_s_sup);
            assert!(c.gamma_a > rep.gamma_a_inf);
            for f in [0.05, 0.2, 0.5] {
                let fm = c.f_max(f);
                if fm > 0.0 {
                    assert!(c.admissible(f, 0.0) && c.admissible(f, 0.999 * fm));
                }
                if fm < 1.0 {
                    assert!(!c.admissible(f, (fm + 1e-6).min(1.0)));
                }
            }
        }
        if s == Strategy::Observer {
            // The attacked mode is as stable as the normal one: ga may be negative.
            assert!(rep.rho_attacked < 1.0);
        } else {
            assert!(
                (rep.rho_attacked - 1.0).abs() < 1e-6,
                "zero coasts: eigenvalue 1, got {}",
                rep.rho_attacked
            );
        }
    }
}

/// The single full-P attempt (mu = 1): both structures, every solve recorded, and what it
/// returns holds on the (exactly) balanced reduced matrices it is stated in.
#[test]
fn single_full_p_holds_on_the_reduced_matrices() {
    let mut scn = small(Strategy::Observer, "");
    scn.taus.truncate(2);
    scn.initial_positions.truncate(2);
    scn.initial_speeds.truncate(2);
    scn.topology = Topology::preset(TopologyKind::Plf, 2).unwrap_or_else(|| unreachable!());
    let red = modes::reduce(&modes::extract(&scn).unwrap_or_else(|e| panic!("{e}")))
        .unwrap_or_else(|e| panic!("{e}"));
    let cfg = CertificateConfig::default();
    let t = scn.timing.control_dt;
    for block_first in [true, false] {
        let fcfg = certificate::FullPConfig {
            targets: vec![(0.45, -1.51), (0.3, 0.0)],
            bisection_steps: 1,
            max_solves: 12,
            block_diagonal_first: block_first,
            ..certificate::FullPConfig::default()
        };
        let rep = certificate::single_p_full(&red, &cfg, &fcfg).unwrap_or_else(|e| panic!("{e}"));
        assert!(!rep.attempts.is_empty());
        assert_eq!(rep.balancing_log2.len(), red.dim());
        if !block_first {
            assert!(rep.attempts.iter().all(|a| a.outcome.starts_with("dense")));
        }
        let c = rep
            .certificate
            .unwrap_or_else(|| panic!("no single P for N = 2: {:?}", rep.attempts));
        assert!(c.single_p && c.mu == 1.0 && c.ps == c.pa);
        // Stated in the balanced coordinates it was verified in.
        assert_eq!(c.coordinate_scale_log2, rep.balancing_log2);
        let (ms, ma, p) = (
            &c.in_coordinates(&red.normal),
            &c.in_coordinates(&red.attacked),
            &c.ps,
        );
        let gap_s = p * (-c.gamma_s * t).exp() - ms.transpose() * p * ms;
        let gap_a = p * (c.gamma_a * t).exp() - ma.transpose() * p * ma;
        let scale = p.amax();
        assert!(min_eig(p) > 0.0);
        assert!(
            min_eig(&gap_s) > -1e-9 * scale,
            "normal gap {}",
            min_eig(&gap_s)
        );
        assert!(
            min_eig(&gap_a) > -1e-9 * scale,
            "attacked gap {}",
            min_eig(&gap_a)
        );
        if !block_first {
            // Full P adds nothing for block lower-triangular pairs: restricted, it certifies
            // each diagonal block pair at the same rates (the last block by its principal
            // submatrix, the first through the leading block of P^-1), which is all the
            // cascade needs (docs/analysis.md, "The cascade").
            let blocks = red.block_ranges();
            assert_eq!(blocks.len(), 2);
            let sub = |m: &DMatrix<f64>, r: &std::ops::Range<usize>| {
                m.view((r.start, r.start), (r.len(), r.len())).into_owned()
            };
            let p_inv = p
                .clone()
                .try_inverse()
                .unwrap_or_else(|| panic!("P singular"));
            let first = sub(&p_inv, &blocks[0])
                .try_inverse()
                .unwrap_or_else(|| panic!("block of P^-1 singular"));
            let last = sub(p, &blocks[1]);
            for (r, q) in [(&blocks[0], first), (&blocks[1], last)] {
                certificate::verify(
                    &sub(ms, r),
                    &sub(ma, r),
                    &q,
                    &q,
                    c.gamma_s,
                    c.gamma_a,
                    1.0,
                    t,
                )
                .unwrap_or_else(|e| panic!("block {r:?}: {e}"));
            }
        }
        // Merged into a search report, it is the single P found.
        let mut search = certificate::search(
            &red,
            &CertificateConfig {
                grid: vec![(0.5, 10.0)],
                bisection_steps: 1,
                refine_frequencies: Vec::new(),
                ..CertificateConfig::default()
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert!(!search.single_p_found);
        certificate::merge_full_p(
            &mut search,
            &certificate::FullPReport {
                certificate: Some(c.clone()),
                ..rep_without_certificate()
            },
            &cfg.frequencies,
        );
        assert!(search.single_p_found);
    }
}

fn rep_without_certificate() -> certificate::FullPReport {
    certificate::FullPReport {
        attempts: Vec::new(),
        certificate: None,
        balancing_log2: Vec::new(),
        search_ms: 0.0,
        budget_exhausted: false,
    }
}

/// The thesis platoon (6 followers, plf, thesis gains): the observer strategy gets one P for
/// both modes with a decaying attacked mode, so every DoS pattern is tolerated, while zero's
/// attacked mode (eigenvalue 1) cannot decay. Uses the cascade (block lower-triangular modes).
#[test]
fn thesis_observer_tolerates_every_dos_pattern() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let base = platoon_emu::config::load_scenario(&path).unwrap_or_else(|e| panic!("{e}"));
    // The grid's first point is the single-P attempt this test is about: no refinement.
    let cfg = CertificateConfig {
        refine_frequencies: Vec::new(),
        ..CertificateConfig::default()
    };
    let reduced = |s: Strategy| {
        modes::reduce(&modes::extract(&base.with_strategy(s)).unwrap_or_else(|e| panic!("{e}")))
            .unwrap_or_else(|e| panic!("{e}"))
    };
    let red = reduced(Strategy::Observer);
    let rep = certificate::search(&red, &cfg).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(rep.method, "cascade");
    let best = rep.best();
    assert!(best.single_p && best.mu == 1.0, "mu {}", best.mu);
    assert!(best.gamma_a < 0.0, "ga {}", best.gamma_a);
    for f in [0.05, 0.2, 0.5, 1.0] {
        assert_eq!(best.f_max(f), 1.0, "F = {f}");
    }
    // Re-check in the certificate's coordinates, independently of `verify`.
    let (gap_s, gap_a) = decay_gaps(best, &red, red.control_dt);
    assert!(min_eig(&gap_s) > 0.0 && min_eig(&gap_a) > 0.0);
    assert!(min_eig(&best.ps) >= 1.0 - 1e-6);
    let zero =
        certificate::search(&reduced(Strategy::Zero), &cfg).unwrap_or_else(|e| panic!("{e}"));
    assert!(zero.best().gamma_a > 0.0);
    assert!(zero.best().f_max(0.2) < 1.0);
}

/// A cascade certificate is one of the reduced system itself: `P = D^-1 P_w D^-1` satisfies the
/// inequalities in the reduced coordinates (checked by Cholesky, which diagonal scaling does
/// not upset), and the joint LMI agrees that the point is feasible.
#[test]
fn cascade_certificate_maps_back_to_the_reduced_state() {
    let red = modes::reduce(
        &modes::extract(&small(Strategy::Zero, "")).unwrap_or_else(|e| panic!("{e}")),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let cfg = CertificateConfig::default();
    let (gs, ga, mu) = (0.5, 2.0, 2.0);
    let cascade = certificate::Cascade::new(&red, &cfg)
        .unwrap_or_else(|| panic!("plf modes are block lower triangular"));
    let c = cascade.solve(gs, ga, mu).unwrap_or_else(|e| panic!("{e}"));
    let e = &c.coordinate_scale_log2;
    assert_eq!(e.len(), red.dim());
    let back = |p: &DMatrix<f64>| {
        DMatrix::from_fn(p.nrows(), p.ncols(), |i, j| {
            p[(i, j)] * 2f64.powi(-e[i] - e[j])
        })
    };
    let (ps, pa) = (back(&c.ps), back(&c.pa));
    let t = red.control_dt;
    let holds = |m: DMatrix<f64>| {
        let s = (&m + m.transpose()) * 0.5;
        nalgebra::Cholesky::new(s).is_some()
    };
    let (ms, ma) = (&red.normal, &red.attacked);
    assert!(holds(&ps * (-gs * t).exp() - ms.transpose() * &ps * ms));
    assert!(holds(&pa * (ga * t).exp() - ma.transpose() * &pa * ma));
    assert!(holds(&pa * mu - &ps) && holds(&ps * mu - &pa));
    let joint = certificate::BlockLmi::new(&red, &cfg)
        .solve(gs, ga, mu)
        .unwrap_or_else(|e| panic!("joint LMI: {e}"));
    assert!(joint.coordinate_scale_log2.is_empty());
}

/// Drives the core's own step over `steps` control steps under `scn.attack` and checks that
/// `V = w' P_mode w` of `c` stays below the certificate's step-by-step bound: `e^{-gs T}` per
/// normal step, `e^{ga T}` per attacked one, a factor mu at each mode switch (the inequality
/// chain behind the admissible region), until V has fallen by e^30. Returns the number of
/// switches seen and ln V_last - ln V_0.
fn check_v_bound(
    scn: &Scenario,
    model: &modes::ModeModel,
    red: &modes::Reduced,
    c: &certificate::Certificate,
    steps: u64,
) -> (usize, f64) {
    let t = scn.timing.control_dt;
    let scale: Vec<f64> = if c.coordinate_scale_log2.is_empty() {
        vec![1.0; red.dim()]
    } else {
        c.coordinate_scale_log2
            .iter()
            .map(|&e| 2f64.powi(-e))
            .collect()
    };
    let v = |r: &DVector<f64>, mode: Mode| {
        let w = DVector::from_fn(r.len(), |i, _| r[i] * scale[i]);
        let p = if mode == Mode::Normal { &c.ps } else { &c.pa };
        (w.transpose() * p * &w)[(0, 0)]
    };
    let state = |st: &CoreState| {
        red.project(&modes::pack(&model.layout, st, scn.gap).unwrap_or_else(|e| panic!("{e}")))
    };
    let mut st = CoreState::new(scn);
    for _ in 0..2 {
        st.deliver_scheduled();
        st.control_step(true);
    }
    let mut mode = modes::mode_of_step(scn, 2).unwrap_or_else(|e| panic!("{e}"));
    let v0 = v(&state(&st), mode).ln();
    let (mut bound, mut switches, mut last) = (0.0, 0, 0.0);
    for k in 2..steps {
        bound += match mode {
            Mode::Normal => -c.gamma_s * t,
            Mode::Attacked => c.gamma_a * t,
        };
        st.deliver_scheduled();
        st.control_step(true);
        let next = modes::mode_of_step(scn, k + 1).unwrap_or_else(|e| panic!("{e}"));
        if next != mode {
            bound += c.mu.ln();
            switches += 1;
        }
        mode = next;
        last = v(&state(&st), mode).ln() - v0;
        if last < -30.0 {
            // V has fallen by e^30 (the state by ~3e6): below this, round-off in the state
            // (positions of ~1e3 m) dominates what is left.
            break;
        }
        assert!(
            last <= bound + 1e-6,
            "{:?} (gs {}, ga {}, mu {}) step {k}: ln V - ln V0 = {last} > bound {bound}",
            scn.strategy,
            c.gamma_s,
            c.gamma_a,
            c.mu
        );
    }
    (switches, last)
}

/// The certificate along the running system, with DoS windows that are not aligned to the
/// control grid: every verified certificate of the search bounds V step by step.
#[test]
fn certificates_bound_v_along_simulated_runs() {
    // One short refinement: its certificates are members of the union too.
    let cfg = CertificateConfig {
        grid: vec![(0.5, 1.0), (0.8, 2.0), (0.5, 10.0)],
        bisection_steps: 2,
        refine_frequencies: vec![0.2],
        refine_solves: 10,
        // The classical certificates are what this test reads.
        clock: false,
        ..CertificateConfig::default()
    };
    for s in [Strategy::Zero, Strategy::Predict, Strategy::Observer] {
        let scn = small(s, "");
        let model = modes::extract(&scn).unwrap_or_else(|e| panic!("{e}"));
        let red = modes::reduce(&model).unwrap_or_else(|e| panic!("{e}"));
        let rep = certificate::search(&red, &cfg).unwrap_or_else(|e| panic!("{s:?}: {e}"));
        for c in rep.classical() {
            let (switches, _) = check_v_bound(&scn, &model, &red, c, scn.timing.steps);
            assert_eq!(switches, 4, "two windows: four switches");
        }
    }
}

/// The linearisation scenario of `scn` under random DoS on every link at onset frequency and
/// fraction `(F, f)` over `steps` control periods (Assumptions 1-2 with eta = 2).
fn under_random_dos(
    scn: &Scenario,
    (frequency, fraction): (f64, f64),
    seed: u64,
    steps: u64,
) -> Scenario {
    let mut scn = modes::linearisation_scenario(scn);
    scn.attack = platoon_emu::core::DosSchedule {
        windows: platoon_emu::core::RandomSpec {
            frequency,
            fraction,
            eta: 2.0,
            t0: 2.0 * fraction / frequency,
            jitter: 0.5,
            seed,
            start: 0.0,
            stop: steps as f64 * scn.timing.control_dt,
            grid: scn.timing.control_dt,
        }
        .windows(),
        ..platoon_emu::core::DosSchedule::none()
    };
    scn
}

/// The thesis platoon (6 followers, leader cruising) under long random DoS inside each
/// strategy's certified region, 80 s: V stays under the certificate's bound at every step and
/// ends far below where it started. (Campaign runs judge convergence at a fixed time instead,
/// which slow decay near the boundary can miss: docs/analysis.md, "What a certificate promises".)
#[test]
fn thesis_platoon_v_bound_under_long_random_dos() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let base = platoon_emu::config::load_scenario(&path).unwrap_or_else(|e| panic!("{e}"));
    // The best single certificate is all this test uses: no refinement of the union.
    let cfg = CertificateConfig {
        grid: vec![(0.8, 1.0)],
        bisection_steps: 5,
        refine_frequencies: Vec::new(),
        ..CertificateConfig::default()
    };
    let steps = 8000; // 80 s
    for (s, frequency, fraction) in [
        (Strategy::Zero, 0.2, 0.4),
        (Strategy::Predict, 0.1, 0.65),
        (Strategy::Observer, 0.3, 0.9),
    ] {
        let scn = under_random_dos(&base.with_strategy(s), (frequency, fraction), 11, steps);
        let model = modes::extract(&scn).unwrap_or_else(|e| panic!("{e}"));
        let red = modes::reduce(&model).unwrap_or_else(|e| panic!("{e}"));
        let rep = certificate::search(&red, &cfg).unwrap_or_else(|e| panic!("{s:?}: {e}"));
        let c = rep.best();
        let stats = scn.attack.stats(steps as f64 * scn.timing.control_dt);
        assert!(
            c.admissible(stats.frequency, stats.fraction),
            "{s:?}: realised F {} f {} outside (gs {}, ga {}, mu {})",
            stats.frequency,
            stats.fraction,
            c.gamma_s,
            c.gamma_a,
            c.mu
        );
        let (switches, drop) = check_v_bound(&scn, &model, &red, c, steps);
        assert!(switches >= 4, "{s:?}: only {switches} switches");
        assert!(drop < -5.0, "{s:?}: ln V fell by only {drop}");
    }
}

/// A bidirectional topology couples every vehicle with both neighbours, yet the reduction still
/// splits by vehicle (six states each for `zero`: the dead-reckoned estimates nothing reads are
/// quotiented out) and the search splits the pair by the eigenvectors of H (the modal solver).
/// Every certificate holds on the reduced matrices, and the union's region stays above a floor
/// the 54-state reduction did not reach (0.177 at F = 0.5; the slowest eigenvalue of H, 0.058,
/// bounds every rate: `plf` reaches 0.49).
#[test]
fn bidirectional_platoon_is_certified_by_the_modal_split() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let mut scn = platoon_emu::config::load_scenario(&path)
        .unwrap_or_else(|e| panic!("{e}"))
        .with_strategy(Strategy::Zero);
    scn.topology = Topology::preset(TopologyKind::Bd, 6).unwrap_or_else(|| unreachable!());
    let red = modes::reduce(&modes::extract(&scn).unwrap_or_else(|e| panic!("{e}")))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(red.per_vehicle, "blocks {:?}", red.blocks);
    assert_eq!(red.blocks, vec![6; 6]);
    // Without the clock stage (most of the time of a `bd` search; its members are checked in
    // tests/clock_certificates.rs): the floor holds without them.
    let cfg = CertificateConfig {
        clock: false,
        ..CertificateConfig::default()
    };
    let rep = certificate::search(&red, &cfg).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(rep.method, "modal");
    let t = red.control_dt;
    for c in rep.classical() {
        let (gap_s, gap_a) = decay_gaps(c, &red, t);
        assert!(min_eig(&gap_s) > 0.0 && min_eig(&gap_a) > 0.0);
    }
    for p in rep.union(&[0.05, 0.2, 0.5]) {
        assert!(
            p.f_max >= BD_ZERO_FLOOR,
            "f_max({}) = {}",
            p.frequency,
            p.f_max
        );
    }
}

/// Below what `bd` certifies for `zero` on thesis case 2 (0.187 at F = 0.5, 2026-12-17), above
/// what it certified before the reduction split it by vehicle (0.177).
const BD_ZERO_FLOOR: f64 = 0.18;

/// What `platoon analyze` exports holds on its own: every inequality re-checked from the JSON
/// matrices alone (as an outside reviewer would), the keys the issue names, the boundary
/// covering F = 0.01 .. 1, and the figure.
#[test]
fn exported_certificate_rechecks_from_the_json_alone() {
    let dir = std::env::temp_dir().join(format!("pe-analyze-{}", std::process::id()));
    let cfg = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_platoon"))
        .arg("analyze")
        .arg(&cfg)
        // The best single certificate and the boundary's span are what this test reads.
        .args(["--set", "certificate.clock=false"])
        .args(["--strategy", "zero,observer", "--out"])
        .arg(&dir)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let cleanup = || {
        let _ = std::fs::remove_dir_all(&dir);
    };
    if !out.status.success() {
        cleanup();
        panic!("{}", String::from_utf8_lossy(&out.stderr));
    }
    let matrix = |v: &serde_json::Value| -> DMatrix<f64> {
        let rows = v.as_array().cloned().unwrap_or_default();
        let n = rows.len();
        DMatrix::from_fn(n, n, |i, j| rows[i][j].as_f64().unwrap_or(f64::NAN))
    };
    let mut results = Vec::new();
    for s in ["zero", "observer"] {
        let text =
            std::fs::read_to_string(dir.join(format!("certificate_{s}.json"))).unwrap_or_default();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        for key in [
            "strategy",
            "control_dt",
            "gamma_s",
            "gamma_a",
            "mu",
            "delta_star",
            "max_fraction",
            "boundary",
            "Ms",
            "Ma",
            "Ps",
            "Pa",
        ] {
            assert!(!v[key].is_null(), "{s}: key {key} missing");
        }
        // Provenance: the scenario as given, its hash, the command, this build.
        assert_eq!(v["scenario_file"], cfg.display().to_string());
        assert_eq!(v["scenario_sha256"].as_str().map(str::len), Some(64), "{s}");
        assert_eq!(v["tool"]["name"], "platoon-emu");
        assert!(
            v["command"][1] == "analyze" && v["created"].is_string(),
            "{s}"
        );
        let num = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        let (t, gs, ga, mu) = (num("control_dt"), num("gamma_s"), num("gamma_a"), num("mu"));
        let (ms, ma, ps, pa) = (
            matrix(&v["Ms"]),
            matrix(&v["Ma"]),
            matrix(&v["Ps"]),
            matrix(&v["Pa"]),
        );
        // Relative margin: the smallest eigenvalue of each gap against the largest of P.
        let rel = |gap: DMatrix<f64>, p: &DMatrix<f64>| min_eig(&gap) / p.amax();
        let margins = [
            rel(&ps * (-gs * t).exp() - ms.transpose() * &ps * &ms, &ps),
            rel(&pa * (ga * t).exp() - ma.transpose() * &pa * &ma, &pa),
            rel(&pa * mu - &ps, &ps),
            rel(&ps * mu - &pa, &pa),
            min_eig(&ps) / ps.amax(),
        ];
        let b = v["boundary"].as_array().cloned().unwrap_or_default();
        let fs: Vec<f64> = b
            .iter()
            .map(|p| p[0].as_f64().unwrap_or(f64::NAN))
            .collect();
        results.push((s, margins, fs, v["gamma_a"].as_f64(), v["mu"].as_f64()));
    }
    let svg = dir.join("tolerance.svg").exists();
    let scenario = std::fs::read_to_string(dir.join("scenario.toml")).unwrap_or_default();
    cleanup();
    assert!(svg, "tolerance.svg not written");
    assert!(
        scenario.contains("name = \"thesis-case2\""),
        "scenario.toml: {scenario}"
    );
    for (s, margins, fs, ga, mu) in results {
        // The coupling gaps are 0 for a single P (mu = 1): allow round-off there only.
        assert!(
            margins[0] > 1e-9 && margins[1] > 1e-9,
            "{s}: decay margins {margins:?}"
        );
        assert!(
            margins[2] > -1e-12 && margins[3] > -1e-12,
            "{s}: coupling {margins:?}"
        );
        assert!(margins[4] > 0.0, "{s}: P not positive definite");
        assert!(fs.first().is_some_and(|&f| f <= 0.01) && fs.last().is_some_and(|&f| f >= 1.0));
        if s == "observer" {
            assert_eq!(mu, Some(1.0));
            assert!(ga.is_some_and(|g| g < 0.0));
        }
    }
}

/// `hold` on the thesis platoon reaches its widest regions only near the normal mode's rate
/// supremum (gs above 0.94 of it), where the per-vehicle LMIs end `NumericalError` in their own
/// coordinates and succeed only in whitened ones: at F = 0.2 / 0.5 in the normal mode's, at
/// F = 0.05 (mu in the hundreds, ga near 0.29) only in the coordinates balanced between both
/// modes. Four grid points (no refinement) must certify at least the figures of an independent
/// block-diagonal re-derivation (cvxpy + Clarabel), 0.59 / 0.23 / 0.11 at F = 0.05 / 0.2 / 0.5
/// (before the balanced retry the full search got 0.580 at F = 0.05; before the first whitened
/// retry 0.541 / 0.212 / 0.106), every certificate re-checked here with plain eigenvalues.
#[test]
fn hold_is_certified_near_the_rate_supremum() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let scn = platoon_emu::config::load_scenario(&path)
        .unwrap_or_else(|e| panic!("{e}"))
        .with_strategy(Strategy::Hold);
    let red = modes::reduce(&modes::extract(&scn).unwrap_or_else(|e| panic!("{e}")))
        .unwrap_or_else(|e| panic!("{e}"));
    let cfg = CertificateConfig {
        grid: vec![(0.985, 2.0), (0.96, 10.0), (0.92, 160.0), (0.985, 226.0)],
        bisection_steps: 8,
        refine_frequencies: Vec::new(),
        ..CertificateConfig::default()
    };
    let rep = certificate::search(&red, &cfg).unwrap_or_else(|e| panic!("{e}"));
    let t = scn.timing.control_dt;
    for c in rep.classical() {
        let (gap_s, gap_a) = decay_gaps(c, &red, t);
        assert!(min_eig(&c.ps) > 0.0 && min_eig(&c.pa) > 0.0);
        assert!(min_eig(&gap_s) > 0.0, "normal gap {}", min_eig(&gap_s));
        assert!(min_eig(&gap_a) > 0.0, "attacked gap {}", min_eig(&gap_a));
        assert!(min_eig(&(&c.pa * c.mu - &c.ps)) > -1e-9 * c.ps.amax());
        assert!(min_eig(&(&c.ps * c.mu - &c.pa)) > -1e-9 * c.pa.amax());
    }
    let union = rep.boundary(&[0.05, 0.2, 0.5]);
    let short: Vec<String> = union
        .iter()
        .zip([0.59, 0.23, 0.11])
        .filter(|(point, least)| point[1] < *least)
        .map(|(point, least)| format!("f_max({}) = {:.4} < {least}", point[0], point[1]))
        .collect();
    assert!(
        short.is_empty(),
        "hold: {short:?} ({} certificates, {} solves)",
        rep.certificates.len(),
        rep.solves
    );
}

/// `ln lambda_max(Ps^-1 (Ma^k)' Ps Ma^k)`, with `Ma^k` by repeated squaring (not the window
/// module's step-by-step powers) and the generalised eigenvalue through the inverse of Ps.
fn plain_window_gain(ps: &DMatrix<f64>, ma: &DMatrix<f64>, k: u32) -> f64 {
    let n = ma.nrows();
    let (mut power, mut base, mut e) = (DMatrix::<f64>::identity(n, n), ma.clone(), k);
    while e > 0 {
        if e & 1 == 1 {
            power = &power * &base;
        }
        base = &base * &base;
        e >>= 1;
    }
    let l = nalgebra::Cholesky::new(ps.clone())
        .unwrap_or_else(|| panic!("Ps not positive definite"))
        .l();
    let li = l
        .clone()
        .try_inverse()
        .unwrap_or_else(|| panic!("singular factor"));
    let q = &li * power.transpose() * ps * &power * li.transpose();
    SymmetricEigen::new((&q + q.transpose()) * 0.5)
        .eigenvalues
        .max()
        .ln()
}

/// Window-gain certificates of `hold` (a Jordan block at 1 in the attacked mode, growth
/// polynomial in the window length): every one re-checked here with plain eigenvalues (the
/// normal decay, and the line above the exact gain of attacked intervals of 1 to 2000 maps at
/// sampled lengths), a mutated one (intercept lowered, slope below the tail) refused by the
/// check, the union at F = 0.2 / 0.5 above what the classical certificates reach (0.242 /
/// 0.114 for the whole search), and along the thesis platoon under random DoS at F = 0.5
/// inside the window region, `V = z' Ps z` stays under the line's bound at every step
/// (`-gs T` per normal map, `a` per attacked interval, `b` per attacked map).
#[test]
fn hold_window_certificates_hold_and_bound_v() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let base = platoon_emu::config::load_scenario(&path).unwrap_or_else(|e| panic!("{e}"));
    let (frequency, fraction) = (0.5, 0.125);
    let steps = 8000u64;
    let scn = under_random_dos(
        &base.with_strategy(Strategy::Hold),
        (frequency, fraction),
        5,
        steps,
    );
    let model = modes::extract(&scn).unwrap_or_else(|e| panic!("{e}"));
    let red = modes::reduce(&model).unwrap_or_else(|e| panic!("{e}"));
    let cfg = CertificateConfig {
        grid: vec![(0.985, 2.0), (0.96, 10.0)],
        bisection_steps: 8,
        refine_frequencies: Vec::new(),
        ..CertificateConfig::default()
    };
    let rep = certificate::search(&red, &cfg).unwrap_or_else(|e| panic!("{e}"));
    let t = scn.timing.control_dt;
    let windows: Vec<&certificate::Certificate> = rep
        .certificates
        .iter()
        .filter(|c| c.window.is_some())
        .collect();
    assert!(!windows.is_empty(), "no window certificate");
    assert!(rep.best().window.is_none(), "best single must be classical");
    for c in &windows {
        let w = c.window.unwrap_or_else(|| unreachable!());
        let (ms, ma) = (
            &c.in_coordinates(&red.normal),
            &c.in_coordinates(&red.attacked),
        );
        assert_eq!(c.ps, c.pa);
        let gap = &c.ps * (-c.gamma_s * t).exp() - ms.transpose() * &c.ps * ms;
        assert!(min_eig(&gap) > 0.0, "normal gap {}", min_eig(&gap));
        assert!(c.gamma_a * t >= w.slope && 2.0 * c.mu.ln() >= w.intercept);
        for k in [1u32, 2, 5, 17, 60, 100, 150, 333, 700, 1200, 1999, 2000] {
            let g = plain_window_gain(&c.ps, ma, k);
            let line = w.intercept + w.slope * k as f64;
            assert!(g <= line + 1e-9, "k {k}: gain {g} above the line {line}");
        }
        // Beyond the computed lengths the tail needs b K >= G(K).
        assert!(w.slope * w.steps as f64 >= plain_window_gain(&c.ps, ma, w.steps as u32) - 1e-9);
        let r = c.rates();
        certificate::verify_window((ms, ma), &c.ps, &w, &r, t)
            .unwrap_or_else(|e| panic!("window check: {e}"));
        let lowered = certificate::WindowBound {
            intercept: w.intercept - 0.5,
            ..w
        };
        assert!(certificate::verify_window((ms, ma), &c.ps, &lowered, &r, t).is_err());
        let flat = certificate::WindowBound { slope: 0.0, ..w };
        assert!(certificate::verify_window((ms, ma), &c.ps, &flat, &r, t).is_err());
        let better = certificate::Rates {
            gamma_a: 0.9 * r.gamma_a,
            ..r
        };
        assert!(certificate::verify_window((ms, ma), &c.ps, &w, &better, t).is_err());
    }
    let union = rep.boundary(&[0.2, 0.5]);
    let classical = |f: f64| {
        rep.certificates
            .iter()
            .filter(|c| c.window.is_none())
            .map(|c| c.f_max(f))
            .fold(0.0, f64::max)
    };
    assert!(
        union[0][1] >= 0.26 && union[1][1] >= 0.135,
        "union {union:?} (classical {} / {})",
        classical(0.2),
        classical(0.5)
    );
    // The run: inside the region of the widest window certificate at F = 0.5.
    let stats = scn.attack.stats(steps as f64 * t);
    let c = windows
        .iter()
        .max_by(|a, b| a.f_max(0.5).total_cmp(&b.f_max(0.5)))
        .unwrap_or_else(|| unreachable!());
    assert!(
        c.admissible(stats.frequency, stats.fraction),
        "realised F {} f {} outside f_max {}",
        stats.frequency,
        stats.fraction,
        c.f_max(stats.frequency)
    );
    let w = c.window.unwrap_or_else(|| unreachable!());
    let scale: Vec<f64> = c
        .coordinate_scale_log2
        .iter()
        .map(|&e| 2f64.powi(-e))
        .collect();
    let v = |r: &DVector<f64>| {
        let x = DVector::from_fn(r.len(), |i, _| r[i] * scale[i]);
        (x.transpose() * &c.ps * &x)[(0, 0)]
    };
    let state = |st: &CoreState| {
        red.project(&modes::pack(&model.layout, st, scn.gap).unwrap_or_else(|e| panic!("{e}")))
    };
    let mut st = CoreState::new(&scn);
    for _ in 0..2 {
        st.deliver_scheduled();
        st.control_step(true);
    }
    let v0 = v(&state(&st)).ln();
    let (mut bound, mut intervals, mut last) = (0.0, 0, 0.0);
    let mut mode = modes::mode_of_step(&scn, 2).unwrap_or_else(|e| panic!("{e}"));
    let mut previous = Mode::Normal;
    for k in 2..steps {
        // The map about to run: a new attacked interval costs a, each attacked map b.
        bound += match mode {
            Mode::Normal => -c.gamma_s * t,
            Mode::Attacked => w.slope,
        };
        if mode == Mode::Attacked && previous == Mode::Normal {
            bound += w.intercept;
            intervals += 1;
        }
        previous = mode;
        st.deliver_scheduled();
        st.control_step(true);
        mode = modes::mode_of_step(&scn, k + 1).unwrap_or_else(|e| panic!("{e}"));
        last = v(&state(&st)).ln() - v0;
        if last < -30.0 {
            break;
        }
        assert!(
            last <= bound + 1e-6,
            "step {k}: ln V - ln V0 = {last} > bound {bound}"
        );
    }
    assert!(intervals >= 5, "only {intervals} attacked intervals");
    assert!(last < -5.0, "ln V fell by only {last}");
}
