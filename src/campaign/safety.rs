//! The certified peak bound (`safety` of certificate.json) against a campaign's runs: which runs
//! lie inside the certified class, the bound that applies to each, the runs whose realised
//! spacing errors break it (`safety_soundness_count`, must be 0) and how far below it the runs
//! stay (`safety_conservatism`).
//!
//! A run is **inside** a file's class when (docs/campaigns.md):
//! * its strategy (and topology, if the file names one) is the file's;
//! * it is a run of the bound's model: the two-mode settings (`modes::check_supported`), no
//!   noise, no packet loss, every leader breakpoint on the control grid;
//! * its platoon is the certified one, as the V check tells it: every certificate of the
//!   file's `union` verifies on the run's recomputed mode matrices
//!   ([`super::soundness::verifies_on_run`]);
//! * its leader profile keeps `|accel| <= accel_bound` (initial_accel and every breakpoint);
//! * its DoS pattern lies in `class`: `"any"`, or `{F, f, eta, T0}` with
//!   `onset_offset(T, F) <= eta` and `duration_offset(T, f) <= T0` over its horizon T;
//! * it starts in formation (bound: `forced_max_spacing_error`) or at the certified
//!   scenario's own start (`start`; bound: `max_spacing_error`).
//!
//! The bound on |e_i| does not depend on the gap (the error dynamics are the same for every
//! gap), so "cannot collide" is judged with the run's own gap and vehicle length.

use super::results::Results;
use super::rows::{ran_rows, rows, Row};
use super::soundness::{verifies_on_run, Lyapunov, ModesCache};
use super::spec::Campaign;
use super::CampaignError;
use crate::analysis::certificate::CertificateFile;
use crate::analysis::modes;
use crate::core::model::TIME_TOLERANCE;
use crate::core::Scenario;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;

/// How far (relative) a realised |e_i| may exceed its bound before it counts (round-off of
/// the bound as written to JSON and of the run's positions).
pub const BOUND_TOLERANCE: f64 = 1e-9;
/// Initial states closer than this (m, m/s) are the same start.
pub const START_TOLERANCE: f64 = 1e-9;

/// The DoS class a bound covers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SafetyClass {
    /// `"any"`: every DoS pattern (any other string is refused when the file is read).
    Any(AnyPattern),
    /// The patterns of a point of a switched certificate's region (Assumptions 1-2).
    Point {
        /// Onset frequency (1/s).
        #[serde(rename = "F")]
        frequency: f64,
        /// Attacked-time fraction.
        f: f64,
        /// Onset offset.
        eta: f64,
        /// Attacked-time offset (s).
        #[serde(rename = "T0")]
        t0: f64,
    },
}

/// The string `"any"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum AnyPattern {
    /// Every DoS pattern.
    #[serde(rename = "any")]
    Any,
}

impl SafetyClass {
    /// Whether the DoS windows of `scn` lie in the class over its horizon.
    pub fn holds(&self, scn: &Scenario) -> bool {
        match *self {
            SafetyClass::Any(_) => true,
            SafetyClass::Point {
                frequency,
                f,
                eta,
                t0,
            } => {
                let horizon = scn.timing.duration;
                scn.attack.onset_offset(horizon, frequency) <= eta + TIME_TOLERANCE
                    && scn.attack.duration_offset(horizon, f) <= t0 + TIME_TOLERANCE
            }
        }
    }
}

/// The initial state of the certified scenario (`safety.start`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CertifiedStart {
    /// Leader position (m).
    pub leader_position: f64,
    /// Leader speed (m/s).
    pub leader_speed: f64,
    /// Follower positions (m).
    pub initial_positions: Vec<f64>,
    /// Follower speeds (m/s).
    pub initial_speeds: Vec<f64>,
    /// Initial own-state estimation error of every follower's observer.
    pub initial_estimation_error: [f64; 3],
}

impl CertifiedStart {
    /// The start of `scn`.
    pub fn of(scn: &Scenario) -> Self {
        let e = scn.initial_estimation_error;
        CertifiedStart {
            leader_position: scn.leader_position,
            leader_speed: scn.leader_speed,
            initial_positions: scn.initial_positions.clone(),
            initial_speeds: scn.initial_speeds.clone(),
            initial_estimation_error: [e[0], e[1], e[2]],
        }
    }

    /// Whether `scn` starts here (to [`START_TOLERANCE`]).
    fn matches(&self, scn: &Scenario) -> bool {
        let other = Self::of(scn);
        let close = |a: &[f64], b: &[f64]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .all(|(x, y)| (x - y).abs() <= START_TOLERANCE)
        };
        close(
            &[self.leader_position, self.leader_speed],
            &[other.leader_position, other.leader_speed],
        ) && close(&self.initial_positions, &other.initial_positions)
            && close(&self.initial_speeds, &other.initial_speeds)
            && close(
                &self.initial_estimation_error,
                &other.initial_estimation_error,
            )
    }
}

/// `safety` of certificate.json as campaigns read it: the bound with what it covers, or `none`
/// with the reason. (The writer is `SafetyBound` of the analysis; this reads the keys the
/// campaign needs.)
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SafetyClaim {
    /// Largest |leader acceleration| covered (m/s^2).
    pub accel_bound: f64,
    /// DoS class covered.
    pub class: SafetyClass,
    /// Why there is no bound (then the bounds are absent).
    #[serde(default)]
    pub none: Option<String>,
    /// Peak |e_i| from formation, per follower (m).
    #[serde(default)]
    pub forced_max_spacing_error: Vec<f64>,
    /// Gap minus forced bound minus vehicle length, per follower (m).
    #[serde(default)]
    pub min_gap_in_formation: Vec<f64>,
    /// Forced plus free bound from the certified scenario's start, per follower (m).
    #[serde(default)]
    pub max_spacing_error: Vec<f64>,
    /// The certified scenario's start (absent in older files: then only formation runs are
    /// inside).
    #[serde(default)]
    pub start: Option<CertifiedStart>,
}

/// A certificate file with a `safety` bound, ready to judge runs.
#[derive(Debug, Clone)]
pub struct SafetyFile {
    /// The certificate file.
    pub file: CertificateFile,
    /// Its `safety`.
    pub claim: SafetyClaim,
    /// Its union's Lyapunov functions (what the platoon check verifies).
    members: Vec<Lyapunov>,
}

impl SafetyFile {
    /// The files of `files` that hold `safety` (files without it give none).
    pub fn from_files(files: &[CertificateFile]) -> Result<Vec<SafetyFile>, CampaignError> {
        let mut out = Vec::new();
        for f in files {
            let Some(v) = f.record.get("safety") else {
                continue;
            };
            let claim: SafetyClaim =
                serde_json::from_value(v.clone()).map_err(|e| CampaignError::Certificate {
                    file: f.file.clone(),
                    reason: format!(
                        "`safety`: {e} (needs accel_bound, class \"any\" or {{F, f, eta, T0}}, and the bounds or `none`)"
                    ),
                })?;
            let n = claim.forced_max_spacing_error.len();
            if claim.none.is_none()
                && (n == 0
                    || claim.max_spacing_error.len() != n
                    || claim.min_gap_in_formation.len() != n)
            {
                return Err(CampaignError::Certificate {
                    file: f.file.clone(),
                    reason: "`safety`: forced_max_spacing_error, max_spacing_error and min_gap_in_formation need one entry per follower".into(),
                });
            }
            out.push(SafetyFile {
                members: Lyapunov::from_files(std::slice::from_ref(f))?,
                file: f.clone(),
                claim,
            });
        }
        Ok(out)
    }
}

/// Which start a run inside the class has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Start {
    /// In formation: the forced bound.
    Formation,
    /// The certified scenario's own start: forced plus free.
    Certified,
}

/// Why a run lies outside the certified class (the first reason that applies, in this order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outside {
    /// Settings outside the bound's model (saturation, noise, loss, partial targets, a radar
    /// range, off-grid leader breakpoints, ...).
    Model,
    /// Not the certified platoon (the union does not verify on the run's mode matrices).
    Platoon,
    /// The leader's |accel| exceeds `accel_bound` somewhere in its profile.
    Accel,
    /// The DoS pattern is not in `class`.
    Dos,
    /// Neither in formation nor at the certified scenario's start.
    Start,
}

impl Outside {
    /// Its name in summary.json.
    pub fn name(self) -> &'static str {
        match self {
            Outside::Model => "model",
            Outside::Platoon => "platoon",
            Outside::Accel => "accel",
            Outside::Dos => "dos",
            Outside::Start => "start",
        }
    }
}

/// A run against the safety bound of its strategy's file.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Inside the certified class.
    Inside {
        /// Which start.
        start: Start,
        /// The bound on max |e_i| per follower (m).
        bound: Vec<f64>,
        /// The bound keeps every gap of the run positive: it cannot collide.
        safe: bool,
    },
    /// Outside it (not counted).
    Outside(Outside),
}

/// Platoon checks done so far, by the scenario the modes are taken on.
type PlatoonCache = Mutex<HashMap<String, bool>>;

/// Judges the run of `scn` against `sf` (whose strategy and topology it has).
fn judge(sf: &SafetyFile, scn: &Scenario, modes: &ModesCache, seen: &PlatoonCache) -> Verdict {
    let claim = &sf.claim;
    let dt = scn.timing.control_dt;
    let on_grid = |t: f64| (t / dt - (t / dt).round()).abs() * dt <= TIME_TOLERANCE;
    let model_ok = modes::check_supported(scn).is_ok()
        && scn.noise.sensor_std == 0.0
        && scn.noise.radar_std == 0.0
        && scn.attack.loss.is_none()
        && scn.leader_profile.breakpoints.iter().all(|b| on_grid(b.t));
    if !model_ok {
        return Verdict::Outside(Outside::Model);
    }
    let key = super::soundness::modes_key(scn);
    let cached = seen.lock().ok().and_then(|c| c.get(&key).copied());
    let platoon = cached.unwrap_or_else(|| {
        let ok = !sf.members.is_empty()
            && verifies_on_run(scn, &sf.members, modes).unwrap_or(false)
            && claim.forced_max_spacing_error.len() == scn.followers();
        if let Ok(mut c) = seen.lock() {
            c.insert(key, ok);
        }
        ok
    });
    if !platoon {
        return Verdict::Outside(Outside::Platoon);
    }
    let p = &scn.leader_profile;
    let within = |a: f64| a.abs() <= claim.accel_bound;
    if !(within(p.initial_accel) && p.breakpoints.iter().all(|b| within(b.accel))) {
        return Verdict::Outside(Outside::Accel);
    }
    if !claim.class.holds(scn) {
        return Verdict::Outside(Outside::Dos);
    }
    let start = if in_formation(scn) {
        Start::Formation
    } else if claim.start.as_ref().is_some_and(|s| s.matches(scn)) {
        Start::Certified
    } else {
        return Verdict::Outside(Outside::Start);
    };
    let bound = match start {
        Start::Formation => claim.forced_max_spacing_error.clone(),
        Start::Certified => claim.max_spacing_error.clone(),
    };
    let room = scn.gap - scn.vehicle_length;
    let safe = bound.iter().all(|&b| room - b > 0.0);
    Verdict::Inside { start, bound, safe }
}

/// Whether `scn` starts in formation: every follower at its reference (the analysis's
/// [`crate::analysis::leader_input::in_formation`]), at the leader's speed, with no initial
/// estimation error.
fn in_formation(scn: &Scenario) -> bool {
    let formation = crate::analysis::leader_input::in_formation(scn);
    let close = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= START_TOLERANCE)
    };
    close(&scn.initial_positions, &formation.initial_positions)
        && close(&scn.initial_speeds, &formation.initial_speeds)
        && scn.initial_estimation_error.iter().all(|&e| e == 0.0)
}

/// The verdict of every ran row (ok or diverged) of `res` whose strategy (and topology) has a
/// file in `files` with a bound, keyed by run id; the index of that file beside it.
pub fn judge_rows(
    campaign: &Campaign,
    res: &Results,
    files: &[SafetyFile],
) -> Result<BTreeMap<u64, (usize, Verdict)>, CampaignError> {
    let all = rows(res)?;
    let modes: ModesCache = Mutex::new(HashMap::new());
    let seen: PlatoonCache = Mutex::new(HashMap::new());
    let mut out = BTreeMap::new();
    for r in ran_rows(&all) {
        let Some(i) = file_of(files, r.strategy, r.topology) else {
            continue;
        };
        if files[i].claim.none.is_some() {
            continue;
        }
        let (_, scn) = campaign.scenario(&campaign.run(r.id))?;
        out.insert(r.id, (i, judge(&files[i], &scn, &modes, &seen)));
    }
    Ok(out)
}

/// The file about `strategy` on `topology`, if any.
fn file_of(files: &[SafetyFile], strategy: &str, topology: &str) -> Option<usize> {
    files
        .iter()
        .position(|f| f.file.applies(strategy, topology))
}

/// `certified_safe` of a run: `true`/`false` inside the class, empty outside it.
pub fn certified_safe(verdict: Option<&(usize, Verdict)>) -> String {
    match verdict {
        Some((_, Verdict::Inside { safe, .. })) => safe.to_string(),
        _ => String::new(),
    }
}

/// Sets the `certified_safe` column of `res` from `verdicts` (empty where none applies);
/// whether any field changed.
pub fn fill_certified_safe(res: &mut Results, verdicts: &BTreeMap<u64, (usize, Verdict)>) -> bool {
    let Some(c) = res.col(super::results::CERTIFIED_SAFE) else {
        return false;
    };
    let mut changed = false;
    for r in 0..res.rows.len() {
        let id = res.id(&res.rows[r]);
        let v = certified_safe(verdicts.get(&id));
        if res.rows[r][c] != v {
            res.rows[r][c] = v;
            changed = true;
        }
    }
    changed
}

/// Per follower, the run's realised max |e_i| (empty when the column is missing or unreadable).
fn realised(r: &Row) -> Vec<f64> {
    r.max_errors
        .split_whitespace()
        .map(|s| s.parse().unwrap_or(f64::NAN))
        .collect()
}

/// Whether the run of row `r`, inside with `bound`, breaks it: a realised |e_i| above its
/// bound, a collision the bound excludes, or a divergence (the bound keeps every error
/// finite). A row without per-follower errors (written before the column) is judged by the
/// last two only.
fn breaks(r: &Row, bound: &[f64], safe: bool) -> bool {
    let e = realised(r);
    r.status == "diverged"
        || (r.collision && safe)
        || (!e.is_empty() && e.len() != bound.len())
        || e.iter()
            .zip(bound)
            .any(|(&x, &b)| x.is_nan() || x > b * (1.0 + BOUND_TOLERANCE))
}

/// The safety check of one strategy's runs (summary.json, `strategies.*.safety`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SafetySummary {
    /// Certificate file.
    pub certificate: String,
    /// Largest |leader acceleration| covered (m/s^2).
    pub accel_bound: f64,
    /// DoS class covered.
    pub class: SafetyClass,
    /// Why the file has no bound (then nothing is checked).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub none: Option<String>,
    /// The bound from formation, per follower (m).
    pub forced_max_spacing_error: Vec<f64>,
    /// The bound from the certified scenario's start, per follower (m).
    pub max_spacing_error: Vec<f64>,
    /// Runs inside the certified class.
    pub inside: usize,
    /// Of those, starting in formation (the forced bound applies).
    pub inside_formation: usize,
    /// Of those, starting at the certified scenario's start (forced plus free).
    pub inside_certified_start: usize,
    /// Of those, runs whose bound keeps every gap positive (`certified_safe = true`).
    pub certified_safe: usize,
    /// Runs of the strategy outside the class (not checked), by the first reason.
    pub outside: usize,
    /// `outside` by reason (`model`, `platoon`, `accel`, `dos`, `start`).
    pub outside_by_reason: BTreeMap<Outside, usize>,
    /// Runs inside that break their bound (a realised |e_i| above it, a collision where it
    /// keeps every gap positive, or a divergence): must be 0.
    pub violations: usize,
    /// Their run ids (first 20).
    pub violation_runs: Vec<u64>,
    /// Runs inside with a collision.
    pub inside_collisions: usize,
    /// Runs inside whose row has no per-follower errors (a folder written before
    /// `max_abs_spacing_errors`): judged by collision and divergence only.
    pub inside_without_errors: usize,
    /// Largest realised max |e_i| over the runs inside, per follower (m).
    pub realised_max_spacing_error: Vec<f64>,
}

/// Certified bound over the largest realised |e_i| (`strategies.*.safety_conservatism`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SafetyConservatism {
    /// Per follower: the smallest `bound_i / max|e_i|` over the runs inside (the bound over
    /// the largest realised error when they share one bound; >= 1 when sound).
    pub per_follower: Vec<Option<f64>>,
    /// The same with the largest bound and the largest error over all followers.
    pub overall: Option<f64>,
}

/// The safety figures of the runs `mine` (one strategy, one topology) against `sf`.
pub(super) fn summarise_safety(
    mine: &[&Row],
    sf: &SafetyFile,
    verdicts: &BTreeMap<u64, (usize, Verdict)>,
) -> (SafetySummary, SafetyConservatism) {
    let claim = &sf.claim;
    let n = claim.forced_max_spacing_error.len();
    let mut s = SafetySummary {
        certificate: sf.file.file.clone(),
        accel_bound: claim.accel_bound,
        class: claim.class,
        none: claim.none.clone(),
        forced_max_spacing_error: claim.forced_max_spacing_error.clone(),
        max_spacing_error: claim.max_spacing_error.clone(),
        inside: 0,
        inside_formation: 0,
        inside_certified_start: 0,
        certified_safe: 0,
        outside: 0,
        outside_by_reason: BTreeMap::new(),
        violations: 0,
        violation_runs: Vec::new(),
        inside_collisions: 0,
        inside_without_errors: 0,
        realised_max_spacing_error: vec![0.0; n],
    };
    let mut ratio: Vec<Option<f64>> = vec![None; n];
    let mut overall: Option<f64> = None;
    let low = |m: &mut Option<f64>, x: f64| {
        if x.is_finite() {
            *m = Some(m.map_or(x, |m| m.min(x)));
        }
    };
    for r in mine {
        match verdicts.get(&r.id) {
            Some((_, Verdict::Inside { start, bound, safe })) => {
                s.inside += 1;
                match start {
                    Start::Formation => s.inside_formation += 1,
                    Start::Certified => s.inside_certified_start += 1,
                }
                s.certified_safe += usize::from(*safe);
                s.inside_collisions += usize::from(r.collision);
                if breaks(r, bound, *safe) {
                    s.violations += 1;
                    if s.violation_runs.len() < 20 {
                        s.violation_runs.push(r.id);
                    }
                }
                let e = realised(r);
                s.inside_without_errors += usize::from(e.is_empty());
                for (i, (&x, &b)) in e.iter().zip(bound).enumerate().take(n) {
                    if x.is_finite() {
                        s.realised_max_spacing_error[i] = s.realised_max_spacing_error[i].max(x);
                        if x > 0.0 {
                            low(&mut ratio[i], b / x);
                        }
                    }
                }
                let top = e.iter().copied().fold(0.0, f64::max);
                if top > 0.0 {
                    low(
                        &mut overall,
                        bound.iter().copied().fold(0.0, f64::max) / top,
                    );
                }
            }
            Some((_, Verdict::Outside(why))) => {
                s.outside += 1;
                *s.outside_by_reason.entry(*why).or_insert(0) += 1;
            }
            None => {}
        }
    }
    (
        s,
        SafetyConservatism {
            per_follower: ratio,
            overall,
        },
    )
}

/// The file of `files` about `strategy` on `topology`, if any.
pub fn applying<'a>(
    files: &'a [SafetyFile],
    strategy: &str,
    topology: &str,
) -> Option<&'a SafetyFile> {
    file_of(files, strategy, topology).map(|i| &files[i])
}

/// The safety files of a campaign's certificates and the verdict of every run they apply to.
#[derive(Debug, Clone, Default)]
pub struct SafetyChecks {
    /// The certificate files with `safety`.
    pub files: Vec<SafetyFile>,
    /// By run id: the index into `files` and the run's verdict.
    pub verdicts: BTreeMap<u64, (usize, Verdict)>,
}

impl SafetyChecks {
    /// The verdicts of the runs of `res` (rebuilt from `campaign`) against `files`.
    pub fn new(
        campaign: &Campaign,
        res: &Results,
        files: Vec<SafetyFile>,
    ) -> Result<Self, CampaignError> {
        let verdicts = if files.is_empty() {
            BTreeMap::new()
        } else {
            judge_rows(campaign, res, &files)?
        };
        Ok(SafetyChecks { files, verdicts })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_is_any_or_a_point() {
        let any: SafetyClass = serde_json::from_value(serde_json::json!("any")).unwrap();
        assert_eq!(any, SafetyClass::Any(AnyPattern::Any));
        let point: Result<SafetyClass, _> =
            serde_json::from_value(serde_json::json!({"F": 0.1, "f": 0.2, "eta": 2.0, "T0": 1.0}));
        assert!(matches!(point, Ok(SafetyClass::Point { t0, .. }) if t0 == 1.0));
        assert!(serde_json::from_value::<SafetyClass>(serde_json::json!("some")).is_err());
        assert!(serde_json::from_value::<SafetyClass>(serde_json::json!({"F": 0.1})).is_err());
    }
}
