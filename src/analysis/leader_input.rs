//! The leader's acceleration as an input of the mode maps (docs/certificates.md), taken from the
//! core exactly as [`crate::analysis::modes`] takes `Ms`, `Ma`: by running the core's own step
//! on basis vectors.
//!
//! **Taps.** With the leader's profile piecewise constant on the control grid, let `a(k)` be its
//! acceleration over control period k (= the leader state's third entry at the cut before step
//! k). One map `z(k) -> z(k+1)` then reads three of them: `a(k-1)` (the beacon in flight, state
//! and input), `a(k)` (the leader's state at the cut, its motion over the period and its next
//! beacon) and `a(k+1)` (the reference the next cut's tracking errors are taken against):
//! `z(k+1) = M z(k) + E [a(k-1), a(k), a(k+1)]'`, one `E` per mode (`E_s`, `E_a`, three
//! columns each). The reduced maps are `W' E` (the quotiented subspace is invariant under both
//! modes and unseen by the error output, so the quotient keeps the input exact).
//!
//! **Initial state.** Real runs are at a cut from step 2 on. [`InitialCut`] gives the stacked
//! state at cut 2 of the scenario's initial state with the leader cruising (`z0`, one per
//! mode of step 1: whether the packets of step 0 got through), and the linear map from the
//! leader's first three accelerations to it from a platoon in formation; the spacing errors at
//! t_0 and t_1 are reported beside them.

use nalgebra::{DMatrix, DVector, Vector3};

use super::modes::{
    extract, linearisation_scenario, pack, reduce, unpack, CoreState, Mode, ModeModel, ModesError,
    Reduced, StateLayout,
};
use crate::core::model::{LeaderProfile, ProfileBreakpoint};
use crate::core::noise::GaussianNoise;
use crate::core::Scenario;

/// Control step at which the input maps are taken (any k >= 2 gives the same map).
const MAP_STEP: u64 = 10;
/// Relative tolerance of the affinity check of the extracted input maps.
const AFFINE_TOL: f64 = 1e-9;
/// Number of leader-acceleration taps of one map.
pub const TAPS: usize = 3;

/// Both mode maps with the leader's acceleration as input, stacked and reduced.
#[derive(Debug, Clone)]
pub struct LeaderInputModel {
    /// The mode maps (`Ms`, `Ma`, layout, error output).
    pub modes: ModeModel,
    /// Their reduction.
    pub reduced: Reduced,
    /// Stacked `E_s` (dim x 3: taps a(k-1), a(k), a(k+1)).
    pub normal_input: DMatrix<f64>,
    /// Stacked `E_a`.
    pub attacked_input: DMatrix<f64>,
    /// Reduced `W' E_s`.
    pub reduced_normal_input: DMatrix<f64>,
    /// Reduced `W' E_a`.
    pub reduced_attacked_input: DMatrix<f64>,
    /// Spacing-error rows on the reduced state (`e_i = p_{i-1} - p_i - gap`, followers 1..N).
    pub spacing_output: DMatrix<f64>,
    /// Relative residual of the affinity check (both modes).
    pub affine_residual: f64,
}

/// FNV-1a (64 bits) over `bytes`, as 16 hex digits: an identity of exactly given numbers, not
/// a checksum against tampering.
fn fnv(bytes: impl Iterator<Item = u8>) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// [`fnv`] over the bit patterns of `values`.
fn fingerprint<'a>(values: impl Iterator<Item = &'a f64>) -> String {
    fnv(values.flat_map(|v| v.to_bits().to_le_bytes()))
}

/// Identity of the error dynamics a bound speaks of: every scenario parameter the mode and
/// input maps depend on (engine lags, C, saturation, topology, gains, strategy, reweighting,
/// radar, the three periods and the freshness limit), exactly (shortest round-trip text of
/// each number). Not the operating point: the model is linear, so the leader's speed, the gap,
/// the start, the profile and the attack leave the error dynamics as they are, while the
/// numerically reduced maps themselves differ in their last bits between operating points.
pub fn dynamics_fingerprint(scn: &Scenario) -> String {
    let t = &scn.timing;
    let text = format!(
        "{:?}|{:?}|{}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}",
        scn.taus,
        scn.c,
        scn.c_rows,
        (scn.u_min, scn.u_max),
        scn.topology,
        scn.k,
        scn.g,
        scn.strategy,
        scn.reweight,
        scn.radar_range,
        scn.radar_poles,
        t.plant_dt,
        t.control_dt,
        t.substeps,
        t.beacon_steps,
        t.stale_after
    );
    fnv(text.into_bytes().into_iter())
}

impl LeaderInputModel {
    /// The reduced input map of a mode.
    pub fn reduced_input(&self, mode: Mode) -> &DMatrix<f64> {
        match mode {
            Mode::Normal => &self.reduced_normal_input,
            Mode::Attacked => &self.reduced_attacked_input,
        }
    }

    /// The stacked input map of a mode.
    pub fn input(&self, mode: Mode) -> &DMatrix<f64> {
        match mode {
            Mode::Normal => &self.normal_input,
            Mode::Attacked => &self.attacked_input,
        }
    }

    /// The stacked mode matrix of a mode.
    pub fn matrix(&self, mode: Mode) -> &DMatrix<f64> {
        match mode {
            Mode::Normal => &self.modes.normal,
            Mode::Attacked => &self.modes.attacked,
        }
    }
}

/// The scenario with the leader's acceleration `now` over period 0 (plant time) and `next`
/// from the end of it on: what one map with taps (.., now, next) integrates.
fn with_period_profile(lin: &Scenario, now: f64, next: f64) -> Scenario {
    let mut s = lin.clone();
    s.leader_profile = LeaderProfile {
        initial_accel: now,
        breakpoints: vec![ProfileBreakpoint {
            t: lin.timing.control_dt,
            accel: next,
        }],
    };
    s
}

/// One real control step of the core from stacked state `z` with taps `a` in mode `mode`.
fn apply(
    lin: &Scenario,
    layout: &StateLayout,
    z: &DVector<f64>,
    a: [f64; TAPS],
    mode: Mode,
) -> Result<DVector<f64>, ModesError> {
    let scn = with_period_profile(lin, a[1], a[2]);
    let t = lin.timing.control_dt;
    let v = lin.leader_speed;
    let leader_prev = Vector3::new(0.0, v, a[0]);
    let leader_now = Vector3::new(v * t + 0.5 * a[0] * t * t, v + a[0] * t, a[1]);
    let mut st = unpack(&scn, layout, z, MAP_STEP, leader_prev, leader_now)?;
    st.deliver(|_, _| mode == Mode::Normal);
    st.control_step(true);
    pack(layout, &st, lin.gap)
}

/// `E` of one mode from unit taps, with an affinity check against `M`.
fn input_matrix(
    lin: &Scenario,
    model: &ModeModel,
    mode: Mode,
) -> Result<(DMatrix<f64>, f64), ModesError> {
    let layout = &model.layout;
    let n = layout.dim;
    let zero = DVector::zeros(n);
    let c = apply(lin, layout, &zero, [0.0; TAPS], mode)?;
    let mut e = DMatrix::zeros(n, TAPS);
    for j in 0..TAPS {
        let mut a = [0.0; TAPS];
        a[j] = 1.0;
        e.set_column(j, &(apply(lin, layout, &zero, a, mode)? - &c));
    }
    let m = match mode {
        Mode::Normal => &model.normal,
        Mode::Attacked => &model.attacked,
    };
    let mut g = GaussianNoise::new(0xacce1);
    let z = DVector::from_fn(n, |_, _| g.standard_normal());
    let a = [
        g.standard_normal(),
        g.standard_normal(),
        g.standard_normal(),
    ];
    let got = apply(lin, layout, &z, a, mode)?;
    let want = m * &z + &e * DVector::from_row_slice(&a) + &c;
    let residual = (&got - &want).norm() / (1.0 + got.norm());
    if residual.is_nan() || residual > AFFINE_TOL {
        return Err(ModesError::NotAffine {
            mode: mode.name(),
            residual,
        });
    }
    Ok((e, residual))
}

/// Spacing-error rows `p_{i-1} - p_i` (tracking-error positions; the leader's is 0) on the
/// stacked state.
fn spacing_rows(layout: &StateLayout) -> DMatrix<f64> {
    let n = layout.followers;
    let idx = layout.tracking_indices();
    let mut c = DMatrix::zeros(n, layout.dim);
    for i in 0..n {
        c[(i, idx[3 * i])] = -1.0;
        if i > 0 {
            c[(i, idx[3 * (i - 1)])] = 1.0;
        }
    }
    c
}

/// Extracts both mode maps and their leader-input maps from the core, and reduces them.
pub fn extract_leader_input(scn: &Scenario) -> Result<LeaderInputModel, ModesError> {
    let modes = extract(scn)?;
    let reduced = reduce(&modes)?;
    let lin = linearisation_scenario(scn);
    let (normal_input, r1) = input_matrix(&lin, &modes, Mode::Normal)?;
    let (attacked_input, r2) = input_matrix(&lin, &modes, Mode::Attacked)?;
    let wt = reduced.basis.transpose();
    Ok(LeaderInputModel {
        reduced_normal_input: &wt * &normal_input,
        reduced_attacked_input: &wt * &attacked_input,
        spacing_output: spacing_rows(&modes.layout) * &reduced.basis,
        affine_residual: modes.affine_residual.max(r1).max(r2),
        normal_input,
        attacked_input,
        modes,
        reduced,
    })
}

/// The scenario's start, seen from the first cut (step 2).
#[derive(Debug, Clone)]
pub struct InitialCut {
    /// Reduced `z0` at cut 2 from the scenario's initial state, leader cruising, for each mode
    /// of step 1 (packets of step 0 delivered, withheld).
    pub z0: [DVector<f64>; 2],
    /// Spacing errors at t_0 and t_1 from the scenario's initial state, leader cruising.
    pub early_free: [DVector<f64>; 2],
    /// Reduced state at cut 2 from formation per unit leader acceleration a(0), a(1), a(2)
    /// (columns), for each mode of step 1.
    pub formation_response: [DMatrix<f64>; 2],
    /// Largest |spacing error| at t_1 per unit bound on a(0..3) from formation (t_0: none).
    pub early_forced: DVector<f64>,
}

impl InitialCut {
    /// Identity of the start a free part speaks of (`z0` of both modes).
    pub fn fingerprint(&self) -> String {
        fingerprint(self.z0[0].iter().chain(self.z0[1].iter()))
    }

    /// Whether the start is formation up to round-off (`|z0| <= 1e-9`): no free part.
    pub fn in_formation(&self) -> bool {
        self.z0.iter().all(|z| z.amax() <= 1e-9)
    }
}

/// The scenario in formation: every follower at its reference, at the leader's speed.
pub fn in_formation(scn: &Scenario) -> Scenario {
    let mut s = scn.clone();
    let n = s.followers();
    s.initial_positions = (1..=n)
        .map(|i| s.leader_position - i as f64 * s.gap)
        .collect();
    s.initial_speeds = vec![s.leader_speed; n];
    s
}

/// Runs steps 0 and 1 of `scn` (packets of step 0 through iff `deliver`) and returns the
/// stacked state at cut 2 with the spacing errors at t_0 and t_1.
fn first_cut(
    scn: &Scenario,
    layout: &StateLayout,
    deliver: bool,
) -> Result<(DVector<f64>, [DVector<f64>; 2]), ModesError> {
    let mut st = CoreState::new(scn);
    let spacing = |st: &CoreState| {
        let plant = &st.platoon.plant;
        DVector::from_fn(layout.followers, |i, _| {
            let ahead = if i == 0 {
                plant.leader[0]
            } else {
                plant.followers[i - 1][0]
            };
            ahead - plant.followers[i][0] - scn.gap
        })
    };
    let e0 = spacing(&st);
    st.control_step(true);
    let e1 = spacing(&st);
    st.deliver(|_, _| deliver);
    st.control_step(true);
    Ok((pack(layout, &st, scn.gap)?, [e0, e1]))
}

/// The scenario's first cut: `z0` and the formation response to the first accelerations.
pub fn initial_cut(scn: &Scenario, model: &LeaderInputModel) -> Result<InitialCut, ModesError> {
    let lin = linearisation_scenario(scn);
    let layout = &model.modes.layout;
    let project = |z: &DVector<f64>| model.reduced.project(z);
    let (zd, early) = first_cut(&lin, layout, true)?;
    let (zw, _) = first_cut(&lin, layout, false)?;
    let formation = in_formation(&lin);
    let (zero_d, base) = first_cut(&formation, layout, true)?;
    let (zero_w, _) = first_cut(&formation, layout, false)?;
    let dim = model.reduced.dim();
    let mut resp = [DMatrix::zeros(dim, TAPS), DMatrix::zeros(dim, TAPS)];
    let mut early_forced = DVector::zeros(layout.followers);
    let t = lin.timing.control_dt;
    for j in 0..TAPS {
        let unit = |p: usize| if p == j { 1.0 } else { 0.0 };
        let mut s = formation.clone();
        s.leader_profile = LeaderProfile {
            initial_accel: unit(0),
            breakpoints: (1..=TAPS)
                .map(|p| ProfileBreakpoint {
                    t: p as f64 * t,
                    accel: unit(p),
                })
                .collect(),
        };
        let (d, e) = first_cut(&s, layout, true)?;
        let (w, _) = first_cut(&s, layout, false)?;
        resp[0].set_column(j, &project(&(d - &zero_d)));
        resp[1].set_column(j, &project(&(w - &zero_w)));
        early_forced += (&e[1] - &base[1]).abs();
    }
    Ok(InitialCut {
        z0: [project(&zd), project(&zw)],
        early_free: early,
        formation_response: resp,
        early_forced,
    })
}
