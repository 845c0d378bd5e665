//! Certified safety (docs/certificates.md): the leader-input maps against real core steps, and
//! the peak bound on every spacing error against simulated runs.

use nalgebra::DVector;
use platoon_emu::analysis::certificate::safety::adversary::{worst_case_run, worst_cases};
use platoon_emu::analysis::certificate::safety::{
    safety_bound, PeakSolver, SafetyBound, SafetyConfig,
};
use platoon_emu::analysis::leader_input::{extract_leader_input, in_formation};
use platoon_emu::analysis::modes::{mode_of_step, pack, CoreState, Mode};
use platoon_emu::config::load_scenario;
use platoon_emu::core::attack::{DosSchedule, DosWindow};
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

/// Random DoS windows over `duration`: mean on and off lengths drawn per run (any fraction,
/// any frequency, from 10 ms bursts to long outages).
fn random_dos(g: &mut GaussianNoise, duration: f64) -> DosSchedule {
    let on = 10f64.powf(-2.0 + 3.0 * g.uniform());
    let off = 10f64.powf(-2.0 + 3.0 * g.uniform());
    let mut windows = Vec::new();
    let mut t = g.uniform() * off;
    while t < duration {
        let len = on * (0.2 + 1.6 * g.uniform());
        windows.push(DosWindow {
            start: t,
            end: (t + len).min(duration),
        });
        t += len + off * (0.2 + 1.6 * g.uniform()) + 0.01;
    }
    let mut attack = DosSchedule::none();
    attack.windows = windows;
    attack
}

/// Largest |spacing error| per follower at the control instants of one run of the core.
fn realised_peaks(scn: &Scenario, followers: usize) -> Vec<f64> {
    let mut st = CoreState::new(scn);
    let mut peak = vec![0.0f64; followers];
    let steps = (scn.timing.duration / scn.timing.control_dt) as u64;
    for _ in 0..steps {
        let plant = &st.platoon.plant;
        for (i, p) in peak.iter_mut().enumerate() {
            let ahead = if i == 0 {
                plant.leader[0]
            } else {
                plant.followers[i - 1][0]
            };
            *p = p.max((ahead - plant.followers[i][0] - scn.gap).abs());
        }
        st.deliver_scheduled();
        st.control_step(true);
    }
    peak
}

/// Bound of the first `followers` followers of the thesis platoon, observer strategy.
fn observer_bound(followers: usize, accel_bound: f64) -> SafetyBound {
    observer_bound_with(followers, accel_bound, true)
}

/// [`observer_bound`], on the reachable subspaces or (`reachable = false`) the whole leading
/// subsystems.
fn observer_bound_with(followers: usize, accel_bound: f64, reachable: bool) -> SafetyBound {
    let mut scn = thesis("thesis_case2", Strategy::Observer);
    if std::env::var("SAFETY_FORMATION").is_ok_and(|v| v == "1") {
        scn = in_formation(&scn);
    }
    let mut cfg = SafetyConfig::new(accel_bound);
    cfg.followers = Some(followers);
    cfg.reachable = reachable;
    match safety_bound(&scn, &cfg) {
        Ok(Ok(b)) => b,
        Ok(Err(none)) => panic!("no bound: {}", none.reason),
        Err(e) => panic!("{e}"),
    }
}

/// The certified bound holds along simulated runs: random DoS of any fraction and frequency,
/// random leader profiles inside the bound (hard braking included), in formation (forced
/// bound) and from the thesis's initial state (forced plus free).
#[test]
fn peak_bound_holds_along_simulated_runs() {
    let followers = 2;
    let bound = observer_bound(followers, 2.0);
    let base = thesis("thesis_case2", Strategy::Observer);
    let mut g = GaussianNoise::new(2026);
    let mut worst = vec![0.0f64; followers];
    for run in 0..16 {
        let mut scn = if run % 2 == 0 {
            in_formation(&base)
        } else {
            base.clone()
        };
        scn.timing.duration = 30.0;
        scn.attack = random_dos(&mut g, scn.timing.duration);
        let hold = 0.05 + 3.0 * g.uniform();
        scn.leader_profile = random_profile(&mut g, 2.0, hold, scn.timing.duration);
        if run % 4 == 1 {
            // Hard braking at the bound for the whole run, under attack.
            scn.leader_profile = LeaderProfile {
                initial_accel: -2.0,
                breakpoints: Vec::new(),
            };
            scn.leader_speed = 60.0;
            scn.initial_speeds = vec![60.0; scn.followers()];
        }
        let peaks = realised_peaks(&scn, followers);
        let limit = if run % 2 == 0 {
            &bound.forced_max_spacing_error
        } else {
            &bound.max_spacing_error
        };
        for i in 0..followers {
            assert!(
                peaks[i] <= limit[i],
                "run {run}, follower {}: |e| reached {:.4} m above the certified {:.4} m",
                i + 1,
                peaks[i],
                limit[i]
            );
            if run % 2 == 0 {
                worst[i] = worst[i].max(peaks[i]);
            }
        }
    }
    eprintln!(
        "forced bound {:?}, realised in formation {worst:?}",
        bound.forced_max_spacing_error
    );
    // The bound is about the runs, not vacuous: the free part covers the initial error.
    assert!(
        bound.max_spacing_error[0] >= 3.0,
        "thesis follower 1 starts 3 m off"
    );
}

/// From formation the free part vanishes: the whole bound is the forced one (and it is not
/// the scenario's: thesis case 2 starts follower 1 three metres off).
#[test]
fn bound_from_formation_is_the_forced_bound() {
    let scn = in_formation(&thesis("thesis_case2", Strategy::Observer));
    let mut cfg = SafetyConfig::new(2.0);
    cfg.followers = Some(1);
    let bound = match safety_bound(&scn, &cfg) {
        Ok(Ok(b)) => b,
        Ok(Err(none)) => panic!("no bound: {}", none.reason),
        Err(e) => panic!("{e}"),
    };
    let (forced, total) = (
        bound.forced_max_spacing_error[0],
        bound.max_spacing_error[0],
    );
    assert!(
        forced > 0.0 && (total - forced).abs() <= 1e-9 * forced,
        "{total} vs {forced}"
    );
    assert!(
        bound.free_envelope.amplitude[0] <= 1e-9,
        "{:?}",
        bound.free_envelope
    );
    let from_start = observer_bound(1, 2.0);
    assert!(from_start.max_spacing_error[0] >= forced + 2.9);
}

/// The window cascade (w = 2) is verified wherever it answers and never looser than the dense
/// leading subsystem: followers 1-2 have no coupling (the same problems), follower 3's coupled
/// window verifies no bound on the thesis platoon and falls back to its leading subsystem.
/// (A short lambda search, the same on both sides, on the whole leading subsystems: the
/// comparison needs the same problems, not the best.)
#[test]
fn cascade_is_verified_and_no_looser_than_the_dense_bound() {
    let scn = in_formation(&thesis("thesis_case2", Strategy::Observer));
    let bound_of = |window: usize, followers: usize| {
        let mut cfg = SafetyConfig::new(2.0);
        cfg.followers = Some(followers);
        cfg.window = window;
        (cfg.lambda_grid, cfg.lambda_refinements) = (2, 0);
        (cfg.reachable, cfg.follow_lambda) = (false, false);
        // One solve per point (the barrier method's ceiling rounds would count more).
        cfg.solver = PeakSolver::Clarabel;
        match safety_bound(&scn, &cfg) {
            Ok(Ok(b)) => b,
            Ok(Err(none)) => panic!("window {window}: no bound: {}", none.reason),
            Err(e) => panic!("{e}"),
        }
    };
    let (dense, cascade) = (bound_of(0, 2), bound_of(2, 3));
    eprintln!(
        "dense {:?} ({} solves), cascade {:?} ({} solves, {})",
        dense.forced_max_spacing_error,
        dense.solves,
        cascade.forced_max_spacing_error,
        cascade.solves,
        cascade.method
    );
    for (i, c) in cascade.forced_max_spacing_error.iter().enumerate() {
        assert!(c.is_finite() && *c > 0.0, "follower {}: {c}", i + 1);
        // Runs that exist stay below it.
        assert!(cascade.worst_case_found[i].spacing_error <= *c);
    }
    for i in 0..2 {
        let (d, c) = (
            dense.forced_max_spacing_error[i],
            cascade.forced_max_spacing_error[i],
        );
        assert!(
            c <= d * (1.0 + 1e-9),
            "follower {}: cascade {c} > dense {d}",
            i + 1
        );
    }
    // Follower 3's window was tried (2 solves) before its leading subsystem (2 more).
    assert_eq!(cascade.solves, dense.solves + 4);
}

/// On the reachable subspaces (lifted and checked on the whole leading subsystems) the bound
/// of followers 1-2 is found with smaller problems and is no looser than on the whole
/// subsystems (thesis case 2 from its initial state: the free part is solved on its own
/// subspace too); a subspace as large as the whole subsystem would fail the size check.
#[test]
fn reachable_bound_is_no_looser_than_the_whole_subsystem() {
    let (reduced, whole) = (
        observer_bound_with(2, 2.0, true),
        observer_bound_with(2, 2.0, false),
    );
    eprintln!(
        "reachable {:?} / {:?} ({} solves, {} iterations, {} AlmostSolved, states {:?}), whole {:?} / {:?} ({} solves, {} iterations, {} AlmostSolved)",
        reduced.forced_max_spacing_error,
        reduced.max_spacing_error,
        reduced.solves,
        reduced.iterations,
        reduced.almost_solved,
        reduced.states,
        whole.forced_max_spacing_error,
        whole.max_spacing_error,
        whole.solves,
        whole.iterations,
        whole.almost_solved
    );
    for i in 0..2 {
        let [r, n] = reduced.states[i];
        assert!(r < n, "follower {}: {r} of {n} states", i + 1);
        assert_eq!(whole.states[i], [n, n]);
        let (a, b) = (
            reduced.forced_max_spacing_error[i],
            whole.forced_max_spacing_error[i],
        );
        assert!(
            a.is_finite() && a <= b * 1.001,
            "follower {}: {a} vs {b}",
            i + 1
        );
        let (a, b) = (reduced.max_spacing_error[i], whole.max_spacing_error[i]);
        assert!(
            a.is_finite() && a <= b * 1.05,
            "follower {}: {a} vs {b}",
            i + 1
        );
        assert!(reduced.worst_case_found[i].spacing_error <= reduced.forced_max_spacing_error[i]);
    }
    assert!(reduced.method.contains("reachable"), "{}", reduced.method);
}

/// The barrier method (every problem, followers 1-2 in formation) and clarabel (every
/// problem) give the same bound to within 1 %, each verified by the same checks.
#[test]
fn barrier_bound_agrees_with_clarabel() {
    let scn = in_formation(&thesis("thesis_case2", Strategy::Observer));
    let bound_with = |solver: PeakSolver| {
        let mut cfg = SafetyConfig::new(2.0);
        cfg.followers = Some(2);
        cfg.solver = solver;
        match safety_bound(&scn, &cfg) {
            Ok(Ok(b)) => b,
            Ok(Err(none)) => panic!("{solver:?}: no bound: {}", none.reason),
            Err(e) => panic!("{e}"),
        }
    };
    let (barrier, clarabel) = (
        bound_with(PeakSolver::Barrier),
        bound_with(PeakSolver::Clarabel),
    );
    eprintln!(
        "barrier {:?} ({} solves, {} Newton steps), clarabel {:?} ({} solves)",
        barrier.forced_max_spacing_error,
        barrier.solves,
        barrier.iterations,
        clarabel.forced_max_spacing_error,
        clarabel.solves
    );
    for i in 0..2 {
        let (b, c) = (
            barrier.forced_max_spacing_error[i],
            clarabel.forced_max_spacing_error[i],
        );
        assert!(
            b.is_finite() && (b - c).abs() <= 0.01 * c,
            "follower {}: barrier {b} vs clarabel {c}",
            i + 1
        );
    }
    assert!(barrier.method.contains("barrier"), "{}", barrier.method);
    assert!(!clarabel.method.contains("barrier"), "{}", clarabel.method);
}

/// The realisable worst case: a periodic DoS pattern with a bang-bang leader inside the bound,
/// run through the real core from formation. It reaches what the linear maps predict, stays
/// below the certified bound, and is close enough to it that a bound a quarter of the size
/// (a mutation) would be caught by a real run. Random runs do not come near it: they rarely
/// line the leader's braking up with the attack.
#[test]
fn worst_case_run_reaches_its_prediction_below_the_bound() {
    let bound = observer_bound(1, 2.0);
    let found = &bound.worst_case_found;
    assert_eq!(found.len(), 1);
    let wc = &found[0];
    let scn = thesis("thesis_case2", Strategy::Observer);
    let model = extract_leader_input(&scn).unwrap_or_else(|e| panic!("{e}"));
    let (run, last) = worst_case_run(&scn, &model, wc, 2.0);
    assert!(run
        .leader_profile
        .breakpoints
        .iter()
        .all(|b| b.accel.abs() <= 2.0));
    let mut st = CoreState::new(&run);
    for _ in 0..last {
        st.deliver_scheduled();
        st.control_step(true);
    }
    let plant = &st.platoon.plant;
    let realised = (plant.leader[0] - plant.followers[0][0] - run.gap).abs();
    eprintln!(
        "worst case {wc:?}: realised {realised:.4} m, certified {:.4} m",
        bound.forced_max_spacing_error[0]
    );
    assert!(
        (realised - wc.spacing_error).abs() <= 1e-6 * (1.0 + realised),
        "realised {realised} vs predicted {}",
        wc.spacing_error
    );
    assert!(realised <= bound.forced_max_spacing_error[0]);
    assert!(
        realised > 0.25 * bound.forced_max_spacing_error[0],
        "a bound of a quarter ({:.3} m) must be caught by this run ({realised:.3} m)",
        0.25 * bound.forced_max_spacing_error[0]
    );
    // Far above what random runs reach (0.95 m over 1000 runs in formation).
    assert!(realised > 2.0, "{realised}");
}

/// The measurement for the report (run by hand: `SAFETY_FOLLOWERS=6 cargo test --release
/// --test safety -- --ignored --nocapture measure_bound_against_1000_runs`; ignored because
/// the 1000 runs of 65 s take minutes): the bound of the first followers and the largest
/// realised |e_i| over 1000 runs in formation with random DoS and random leader profiles
/// inside the bound. `SAFETY_RUNS` sets the number of runs, `SAFETY_WHOLE=1` poses the bound on
/// the whole leading subsystems (for comparison).
#[test]
#[ignore]
fn measure_bound_against_1000_runs() {
    let env = |key: &str, default: usize| {
        std::env::var(key)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let followers = env("SAFETY_FOLLOWERS", 6);
    let runs = env("SAFETY_RUNS", 1000);
    let started = std::time::Instant::now();
    let bound = observer_bound_with(followers, 2.0, env("SAFETY_WHOLE", 0) == 0);
    eprintln!(
        "bound in {:.1} s ({} solves, {} iterations, {} AlmostSolved; states {:?}): forced {:.3?} m, lambda {:.5?}",
        started.elapsed().as_secs_f64(),
        bound.solves,
        bound.iterations,
        bound.almost_solved,
        bound.states,
        bound.forced_max_spacing_error,
        bound.lambda
    );
    eprintln!(
        "max (thesis initial state) {:.3?} m; free envelope {:?}",
        bound.max_spacing_error, bound.free_envelope
    );
    let scn6 = thesis("thesis_case2", Strategy::Observer);
    let model6 = extract_leader_input(&scn6).unwrap_or_else(|e| panic!("{e}"));
    let t0 = std::time::Instant::now();
    for wc in worst_cases(&model6, 2.0, 6) {
        eprintln!("worst case found (periodic DoS, bang-bang leader): {wc:?}");
    }
    eprintln!(
        "worst-case search of 6 followers: {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let base = in_formation(&thesis("thesis_case2", Strategy::Observer));
    let mut g = GaussianNoise::new(7);
    let mut worst = vec![0.0f64; 6];
    let mut above = 0;
    for _ in 0..runs {
        let mut scn = base.clone();
        scn.attack = random_dos(&mut g, scn.timing.duration);
        let hold = 0.05 + 5.0 * g.uniform();
        scn.leader_profile = random_profile(&mut g, 2.0, hold, scn.timing.duration);
        let peaks = realised_peaks(&scn, 6);
        for i in 0..6 {
            worst[i] = worst[i].max(peaks[i]);
            if i < followers {
                above += usize::from(peaks[i] > bound.forced_max_spacing_error[i]);
            }
        }
    }
    eprintln!("{runs} runs: largest |e_i| {worst:.3?} m; runs above the bound: {above}");
    assert_eq!(above, 0);
}

/// `--accel-bound` on the command line: a strategy with an unstable attacked mode gets the
/// reason there is no bound for every pattern (`safety.any_none`) and the bound over the class
/// of the scenario's windows (`safety.class` a point); a negative bound exits 2.
#[test]
fn analyze_reports_why_there_is_no_bound() {
    let out = std::env::temp_dir().join(format!("platoon-safety-{}", std::process::id()));
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let run = |bound: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_platoon"))
            .arg("analyze")
            .arg(&cfg)
            .args([
                "--strategy",
                "zero",
                &format!("--accel-bound={bound}"),
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap_or_else(|e| panic!("{e}"))
    };
    let bad = run("-1");
    assert_eq!(
        bad.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    let ok = run("2");
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let stdout = String::from_utf8_lossy(&ok.stdout);
    // No bound for every pattern, and why; then the bound over the class of the windows.
    assert!(
        stdout.contains("zero: no bound for every DoS pattern"),
        "{stdout}"
    );
    assert!(
        stdout.contains("for the class of the scenario's windows"),
        "{stdout}"
    );
    let text = std::fs::read_to_string(out.join("certificate.json")).unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        v["safety"]["any_none"]
            .as_str()
            .is_some_and(|r| r.contains("attacked mode")),
        "{v}"
    );
    for key in ["F", "f", "eta", "T0"] {
        assert!(
            v["safety"]["class"][key].is_f64(),
            "class.{key}: {}",
            v["safety"]
        );
    }
    assert_eq!(
        v["safety"]["forced_max_spacing_error"]
            .as_array()
            .map(Vec::len),
        Some(6)
    );
    assert_eq!(v["safety"]["accel_bound"].as_f64(), Some(2.0));
    let _ = std::fs::remove_dir_all(&out);
}

/// `zero` has no bound for every DoS pattern (its attacked mode is not stable), but one over
/// the class of the thesis's case 1 and case 2 windows, from a quick search's certificates:
/// the class holds the windows, refuses a longer attack, and real runs of the core with those
/// windows, in formation, with random leader profiles inside the bound (hard braking during
/// the attacks included) stay inside it, while the same bound shrunk 1e-9 is caught.
#[test]
fn zero_class_bound_holds_on_the_thesis_windows() {
    use platoon_emu::analysis::certificate::safety::{class_bound, SafetyClass};
    use platoon_emu::analysis::certificate::{self, CertificateConfig};
    let cfg = CertificateConfig {
        grid: vec![(0.8, 1.0), (0.8, 2.0), (0.9, 10.0)],
        bisection_steps: 3,
        refine_frequencies: Vec::new(),
        ..CertificateConfig::default()
    };
    for case in ["thesis_case1", "thesis_case2"] {
        let scn = in_formation(&thesis(case, Strategy::Zero));
        let safety = SafetyConfig::new(2.0);
        assert!(
            matches!(safety_bound(&scn, &safety), Ok(Err(_))),
            "{case}: zero got a bound for every pattern"
        );
        let a = certificate::analyse(&scn, &cfg, false).unwrap_or_else(|e| panic!("{e}"));
        let bound = match class_bound(&scn, &safety, &a.report.certificates) {
            Ok(Ok(b)) => b,
            other => panic!("{case}: no class bound: {other:?}"),
        };
        let SafetyClass::Point(point) = bound.class else {
            panic!("{case}: class bound without a point")
        };
        let horizon = scn.timing.duration;
        assert!(point.holds(&scn.attack, horizon), "{case}: {point:?}");
        let mut longer = scn.attack.clone();
        longer.windows[1].end += point.t0 + 1.0;
        assert!(
            !point.holds(&longer, horizon + point.t0 + 1.0),
            "{case}: {point:?}"
        );
        let n = scn.followers();
        assert_eq!(bound.forced_max_spacing_error.len(), n);
        assert!(bound
            .forced_max_spacing_error
            .iter()
            .all(|b| b.is_finite() && *b > 0.0));
        // In formation the free part is round-off: the whole bound is the forced one.
        for (m, f) in bound
            .max_spacing_error
            .iter()
            .zip(&bound.forced_max_spacing_error)
        {
            assert!(*m <= f * (1.0 + 1e-9) + 1e-9, "{case}: {m} > {f}");
        }
        let mut g = GaussianNoise::new(0x5afe ^ horizon as u64);
        let mut worst = vec![0.0f64; n];
        for run in 0..12 {
            let mut s = scn.clone();
            s.leader_profile = if run % 3 == 2 {
                // Full braking through the second window, then full throttle.
                let w = &scn.attack.windows[1];
                LeaderProfile {
                    initial_accel: 0.0,
                    breakpoints: vec![
                        ProfileBreakpoint {
                            t: w.start,
                            accel: -2.0,
                        },
                        ProfileBreakpoint {
                            t: w.end,
                            accel: 2.0,
                        },
                        ProfileBreakpoint {
                            t: w.end + 3.0,
                            accel: 0.0,
                        },
                    ],
                }
            } else {
                let hold = 0.5 + 4.0 * g.uniform();
                random_profile(&mut g, 2.0, hold, horizon)
            };
            for (w, p) in worst.iter_mut().zip(realised_peaks(&s, n)) {
                *w = w.max(p);
            }
        }
        eprintln!(
            "{case}: class {point:?}, bound {:?} m, realised {worst:.3?} m",
            bound.forced_max_spacing_error
        );
        for (i, (w, b)) in worst
            .iter()
            .zip(&bound.forced_max_spacing_error)
            .enumerate()
        {
            assert!(
                w <= b,
                "{case}: follower {}: {w} m above the bound {b} m",
                i + 1
            );
        }
        assert!(
            (0..n).any(|i| worst[i] > 1e-9 * bound.forced_max_spacing_error[i]),
            "{case}: a bound shrunk 1e-9 was not caught"
        );
    }
}
