//! The horizon-free soundness check: for every run inside a certified region, each
//! certificate of the union that covers the run's realised (F, f) has its Lyapunov function
//! evaluated along the run and must stay under the bound it guarantees,
//! `ln V(t) - ln V(0) <= -gs t + (gs + ga) |attacked| + (2 ln mu + |gs + ga| Delta*) n(t)`,
//! at every control step, with the run's own DoS windows. Unlike "converged by the end of the
//! run", this does not depend on the horizon: a slow but certified decay passes, a bound that
//! does not hold fails at the step where it breaks.
//!
//! The certificate speaks about the input-free error dynamics, so the run is replayed through
//! the core's own control step ([`CoreState`]) on its linearisation scenario (the run's
//! vehicles, gains, topology, strategy and initial state, the leader cruising, noise off) with
//! the run's own attack schedule. The mode matrices are recomputed from that scenario (the
//! certificate file gives only P and the rates); the reduced state is the core's state packed
//! and projected exactly as for the analysis ([`modes::pack`], [`Reduced::project`]), scaled to
//! the certificate's coordinates, and `V = w' P w` with `Ps` or `Pa` by the mode of the next
//! map. Map k is attacked iff the DoS is active when its packets are sent, at t_{k-1}: from
//! cut k0 = 2 on, the attack acting up to cut K is the DoS over the send times
//! `[t_{k0-1}, t_{K-1})`, whose measure is `|attacked|`; `n(t)` counts the (merged) windows
//! meeting `[t_{k0-1}, t_K)`, which includes the next map's send time, since V at cut K is
//! already in that map's mode (a window starting there has cost its switch). Whether the certificate also verifies on the recomputed matrices is recorded (a
//! file computed for other gains would not), but the V check runs either way.
//!
//! Numerical tolerance: `ln V` may exceed the bound by [`LOG_V_TOLERANCE`] (relative round-off
//! of V, ~1e-12 here, with room), and the check stops once V has fallen below
//! `V(0) e^`[`LOG_V_FLOOR`]: there the round-off of the state (positions of ~1e3 m, errors of
//! ~1e-13 m) dominates what is left of it. For the same reason a run that starts in formation
//! (reduced state below [`FORMATION_FLOOR`] at the first cut) is not checked: its V would
//! follow round-off only.

use super::results::Results;
use super::rows::{on_cores, ran_rows, rows};
use super::spec::Campaign;
use super::CampaignError;
use crate::analysis::certificate::clock::{self, ClockP};
use crate::analysis::certificate::{
    verify, verify_window, CertificateFile, Rates, UnionMember, WindowBound,
};
use crate::analysis::modes::{self, CoreState, Mode, Reduced};
use crate::core::{DosTargets, DosWindow, Scenario};
use crate::linalg::similarity;
use nalgebra::{DMatrix, DVector};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// How far (in ln V) a run may go above the bound before it counts as a violation.
pub const LOG_V_TOLERANCE: f64 = 1e-6;
/// The check stops when `ln V - ln V(0)` falls below this (round-off floor of the state).
pub const LOG_V_FLOOR: f64 = -30.0;
/// A run whose reduced state at the first cut is below this (largest entry) starts in
/// formation: its V would only follow round-off, so it is not checked (the peak bound,
/// [`super::safety`], is what speaks about such runs).
pub const FORMATION_FLOOR: f64 = 1e-6;

/// One certificate of the union with its Lyapunov function, ready to evaluate.
#[derive(Debug, Clone)]
pub struct Lyapunov {
    /// Certificate file.
    pub file: String,
    /// Strategy and topology the file applies to.
    applies: (String, Option<String>),
    /// Its index in the file's `certificates`.
    pub certificate: usize,
    /// Its rates.
    pub rates: Rates,
    /// Exponents of its coordinates.
    exponents: Vec<i32>,
    /// `P_s`, `P_a`.
    ps: DMatrix<f64>,
    pa: DMatrix<f64>,
    /// A window-gain certificate's line (re-checked by its own check).
    window: Option<WindowBound>,
    /// A clock certificate's forms (V by the clock: maps of the current mode before the next).
    clock: Option<ClockP>,
}

impl Lyapunov {
    /// Every union member of `files` (files without `union` give none).
    pub fn from_files(files: &[CertificateFile]) -> Result<Vec<Lyapunov>, CampaignError> {
        let mut out = Vec::new();
        for f in files {
            let bad = |reason: String| CampaignError::Certificate {
                file: f.file.clone(),
                reason,
            };
            for m in f.union_members().map_err(bad)?.unwrap_or_default() {
                out.push(Self::of_member(f, &m).map_err(bad)?);
            }
        }
        Ok(out)
    }

    fn of_member(f: &CertificateFile, m: &UnionMember) -> Result<Lyapunov, String> {
        let (ps, pa) = m.matrices()?;
        let n = ps.nrows();
        if !(m.coordinate_scale_log2.is_empty() || m.coordinate_scale_log2.len() == n) {
            return Err(format!(
                "certificate {}: coordinate_scale_log2 has {} entries for P of size {n}",
                m.certificate,
                m.coordinate_scale_log2.len()
            ));
        }
        let exponents = if m.coordinate_scale_log2.is_empty() {
            vec![0; n]
        } else {
            m.coordinate_scale_log2.clone()
        };
        Ok(Lyapunov {
            file: f.file.clone(),
            applies: (f.strategy.clone(), f.topology.clone()),
            certificate: m.certificate,
            rates: m.rates,
            exponents,
            ps,
            pa,
            window: m.window,
            clock: m.clock.as_ref().map(|c| c.forms(n)).transpose()?,
        })
    }

    /// Whether it is about `strategy` on `topology` and its own region holds (F, f).
    pub fn covers(&self, strategy: &str, topology: &str, frequency: f64, fraction: f64) -> bool {
        let (s, t) = &self.applies;
        s == strategy
            && t.as_deref().is_none_or(|t| t == topology)
            && frequency.is_finite()
            && fraction < self.rates.f_max(frequency)
    }

    /// `V = w' P w` of reduced state `z` (`w = D^-1 z`) in `mode`, `tau` maps of that mode
    /// before the next one (used by clock certificates only).
    fn value(&self, z: &DVector<f64>, mode: Mode, tau: usize) -> f64 {
        let w = DVector::from_fn(z.len(), |i, _| z[i] * 2f64.powi(-self.exponents[i]));
        let p = match &self.clock {
            Some(c) => clock::form(c, mode, tau),
            None if mode == Mode::Normal => &self.ps,
            None => &self.pa,
        };
        w.dot(&(p * &w))
    }

    /// Whether it verifies on the reduced matrices of `reduced`.
    fn verifies_on(&self, reduced: &Reduced) -> bool {
        if reduced.dim() != self.ps.nrows() {
            return false;
        }
        let r = &self.rates;
        let (ms, ma) = (
            similarity(&reduced.normal, &self.exponents),
            similarity(&reduced.attacked, &self.exponents),
        );
        if let Some(w) = &self.window {
            return verify_window((&ms, &ma), &self.ps, w, r, reduced.control_dt).is_ok();
        }
        if let Some(c) = &self.clock {
            let rates = (r.gamma_s, r.gamma_a, r.mu);
            return clock::verify_clock((&ms, &ma), c, rates, reduced.control_dt).is_ok();
        }
        verify(
            &ms,
            &ma,
            &self.ps,
            &self.pa,
            r.gamma_s,
            r.gamma_a,
            r.mu,
            reduced.control_dt,
        )
        .is_ok()
    }
}

/// Where V first went above its bound.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Violation {
    /// Time of the cut (s).
    pub time: f64,
    /// `ln V - ln V(0)` there.
    pub log_v: f64,
    /// The bound there.
    pub bound: f64,
}

/// One certificate checked along one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MemberCheck {
    /// Index into the [`Lyapunov`] list the check was given.
    pub member: usize,
    /// Whether the certificate verifies on the run's recomputed mode matrices.
    pub verified_on_run_modes: bool,
    /// The first step above the bound, if any.
    pub violation: Option<Violation>,
    /// Largest `ln V - ln V(0) - bound` over the steps checked (<= 0: under the bound).
    pub worst_margin: f64,
}

/// The check of one run.
#[derive(Debug, Clone, PartialEq)]
pub enum RunCheck {
    /// Every covering certificate, checked.
    Checked(Vec<MemberCheck>),
    /// Why the run could not be checked (settings outside the two-mode model, or no
    /// certificate with a Lyapunov function covers it).
    Unchecked(String),
}

impl RunCheck {
    /// Whether a certificate claiming the run was violated.
    pub fn violated(&self) -> bool {
        matches!(self, RunCheck::Checked(m) if m.iter().any(|c| c.violation.is_some()))
    }
}

/// Reduced systems computed so far, by the scenario they were computed from (the runs of a
/// campaign share a handful).
pub type ModesCache = Mutex<HashMap<String, Arc<Reduced>>>;

/// The scenario the modes are computed from, normalised so that runs differing only in what
/// the maps do not depend on (name, duration, noise seed, attack) share it.
fn modes_scenario(scn: &Scenario) -> Scenario {
    let mut s = modes::linearisation_scenario(scn);
    s.name = String::new();
    s.noise.seed = 0;
    s
}

/// The reduced system of `scn`, from the cache when an equal scenario was seen.
fn reduced_of(scn: &Scenario, cache: &ModesCache) -> Result<Arc<Reduced>, String> {
    let lin = modes_scenario(scn);
    let key = format!("{lin:?}");
    if let Some(r) = cache.lock().ok().and_then(|c| c.get(&key).cloned()) {
        return Ok(r);
    }
    let model = modes::extract(&lin).map_err(|e| e.to_string())?;
    let reduced = Arc::new(modes::reduce(&model).map_err(|e| e.to_string())?);
    if let Ok(mut c) = cache.lock() {
        c.insert(key, reduced.clone());
    }
    Ok(reduced)
}

/// Windows merged where they touch or overlap, in order.
fn merged(windows: &[DosWindow]) -> Vec<(f64, f64)> {
    let mut w: Vec<(f64, f64)> = windows.iter().map(|x| (x.start, x.end)).collect();
    w.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out: Vec<(f64, f64)> = Vec::new();
    for (a, b) in w {
        match out.last_mut() {
            Some(last) if a <= last.1 => last.1 = last.1.max(b),
            _ => out.push((a, b)),
        }
    }
    out
}

/// DoS time and number of windows meeting `[from, to)`.
fn attack_over(windows: &[(f64, f64)], from: f64, to: f64) -> (f64, usize) {
    let mut time = 0.0;
    let mut count = 0;
    for &(a, b) in windows {
        let (lo, hi) = (a.max(from), b.min(to));
        if hi > lo {
            time += hi - lo;
            count += 1;
        }
    }
    (time, count)
}

/// Checks `members` (indices into `all`) along the run of `scn` (module docs).
pub fn check_run(
    scn: &Scenario,
    all: &[Lyapunov],
    members: &[usize],
    cache: &ModesCache,
) -> RunCheck {
    match check_members(scn, all, members, cache) {
        Ok(c) => RunCheck::Checked(c),
        Err(reason) => RunCheck::Unchecked(reason),
    }
}

fn check_members(
    scn: &Scenario,
    all: &[Lyapunov],
    members: &[usize],
    cache: &ModesCache,
) -> Result<Vec<MemberCheck>, String> {
    modes::check_supported(scn).map_err(|e| e.to_string())?;
    let reduced = reduced_of(scn, cache)?;
    let mine: Vec<&Lyapunov> = members.iter().map(|&i| &all[i]).collect();
    if let Some(l) = mine.iter().find(|l| l.ps.nrows() != reduced.dim()) {
        return Err(format!(
            "{}: certificate {} has P of size {}, the run's reduced state has {}",
            l.file,
            l.certificate,
            l.ps.nrows(),
            reduced.dim()
        ));
    }
    let mut run = modes::linearisation_scenario(scn);
    run.attack = scn.attack.clone();
    let model_layout = modes::StateLayout::new(&run);
    let windows = merged(&run.attack.windows);
    let t = run.timing.control_dt;
    let state = |st: &CoreState| -> Result<DVector<f64>, String> {
        let z = modes::pack(&model_layout, st, run.gap).map_err(|e| e.to_string())?;
        Ok(reduced.project(&z))
    };
    // Every link attacked, no loss, no rules: map k is attacked iff the DoS is active when its
    // packets are sent (what `mode_of_step` finds link by link, far cheaper per step).
    let plain = run.attack.loss.is_none() && run.attack.targets == DosTargets::All;
    let mode_of = |k: u64| -> Result<Mode, String> {
        if plain {
            let sent = k.checked_sub(1).map(|j| run.timing.time_of(j));
            Ok(match sent {
                Some(t) if run.attack.active_at(t) => Mode::Attacked,
                _ => Mode::Normal,
            })
        } else {
            modes::mode_of_step(&run, k).map_err(|e| e.to_string())
        }
    };
    let mut st = CoreState::new(&run);
    for _ in 0..2 {
        st.deliver_scheduled();
        st.control_step(true);
    }
    let mut mode = mode_of(2)?;
    // The clock: maps of `mode` before the next one in its current run (0 at the start: V(0)
    // may use any clock value, every inequality holds for all of them).
    let mut tau = 0usize;
    let z0 = state(&st)?;
    // A start in formation leaves only round-off to decay: ln V - ln V(0) is then noise.
    if z0.amax() < FORMATION_FLOOR {
        return Err(format!(
            "starts in formation (reduced state {:.1e} at the first cut): no error for V to follow",
            z0.amax()
        ));
    }
    let v0: Vec<f64> = mine.iter().map(|l| l.value(&z0, mode, tau).ln()).collect();
    let mut checks: Vec<MemberCheck> = members
        .iter()
        .map(|&member| MemberCheck {
            member,
            verified_on_run_modes: all[member].verifies_on(&reduced),
            violation: None,
            worst_margin: f64::NEG_INFINITY,
        })
        .collect();
    let mut live: Vec<bool> = v0.iter().map(|v| v.is_finite()).collect();
    for k in 2..run.timing.steps {
        if !live.iter().any(|&l| l) {
            break;
        }
        st.deliver_scheduled();
        st.control_step(true);
        let next = mode_of(k + 1)?;
        tau = if next == mode { tau + 1 } else { 0 };
        mode = next;
        let z = state(&st)?;
        let elapsed = (k + 1 - 2) as f64 * t;
        // The maps so far were sent over [t_1, t_k); V is in the mode of the next map, sent
        // at t_k, so a window starting there has already cost its switch.
        let (attacked, _) = attack_over(&windows, t, k as f64 * t);
        let (_, n) = attack_over(&windows, t, (k + 1) as f64 * t);
        for (i, l) in mine.iter().enumerate() {
            if !live[i] {
                continue;
            }
            let log_v = l.value(&z, mode, tau).ln() - v0[i];
            let bound = l.rates.log_v_bound(elapsed, attacked, n);
            let c = &mut checks[i];
            // NaN (a diverged state) never passes.
            if log_v.is_nan() || log_v > bound + LOG_V_TOLERANCE {
                c.violation = Some(Violation {
                    time: (k + 1) as f64 * t,
                    log_v,
                    bound,
                });
                c.worst_margin = c.worst_margin.max(log_v - bound);
                live[i] = false;
                continue;
            }
            c.worst_margin = c.worst_margin.max(log_v - bound);
            if log_v < LOG_V_FLOOR {
                live[i] = false;
            }
        }
    }
    Ok(checks)
}

/// The V check of every run of `res` inside some certificate of `lyapunov` (ok or diverged
/// rows), on the available cores; keyed by run id. Runs inside no member's region are not
/// listed.
pub fn check_rows(
    campaign: &Campaign,
    res: &Results,
    lyapunov: &[Lyapunov],
) -> Result<BTreeMap<u64, RunCheck>, CampaignError> {
    let all = rows(res)?;
    let todo: Vec<(u64, Vec<usize>)> = ran_rows(&all)
        .into_iter()
        .filter_map(|r| {
            let m: Vec<usize> = (0..lyapunov.len())
                .filter(|&i| lyapunov[i].covers(r.strategy, r.topology, r.frequency, r.fraction))
                .collect();
            (!m.is_empty()).then_some((r.id, m))
        })
        .collect();
    let cache: ModesCache = Mutex::new(HashMap::new());
    on_cores(
        campaign,
        &todo,
        "V-check",
        |scn, members| check_run(scn, lyapunov, members, &cache),
        RunCheck::Unchecked,
    )
}
