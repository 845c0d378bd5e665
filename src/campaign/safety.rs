//! The certified peak bound (`safety` of certificate.json) against a campaign's runs: which runs
//! lie inside the certified class, the bound that applies to each, the runs whose realised
//! spacing errors break it (`safety_soundness_count`, must be 0) and how far below it the runs
//! stay (`safety_conservatism`).
//!
//! Which runs a bound covers is [`SafetyBound::covers`], the one reading of `safety` that
//! `platoon sim --certificate` shares (docs/campaigns.md#certified-safety): the run's strategy
//! and topology are the file's, its settings are the bound's model, its error dynamics are the
//! certified ones (fingerprint), its leader stays inside `accel_bound`, its DoS windows lie in
//! `class`, and it starts in formation (bound: `forced_max_spacing_error`) or where the
//! certified scenario starts (`max_spacing_error`). The bound on |e_i| does not depend on the
//! gap, so "cannot collide" is judged with the run's own gap and vehicle length.

use super::results::Results;
use super::rows::{on_cores, ran_rows, rows, Row};
use super::spec::Campaign;
use super::CampaignError;
use crate::analysis::certificate::safety::{CoveredStart, SafetyBound, SafetyClass};
use crate::analysis::certificate::CertificateFile;
use crate::core::Scenario;
use serde::Serialize;
use std::collections::BTreeMap;

/// How far (relative) a realised |e_i| may exceed its bound before it counts (round-off of
/// the bound as written to JSON and of the run's positions).
pub const BOUND_TOLERANCE: f64 = 1e-9;
/// Distinct reasons `outside_by_reason` lists; the others count under `other`.
pub const MAX_REASONS: usize = 12;

/// A certificate file's `safety`: a bound, or why there is none.
#[derive(Debug, Clone)]
pub enum Claim {
    /// The bound.
    Bound(Box<SafetyBound>),
    /// `none`: no finite bound, and why.
    None(String),
}

/// A certificate file with a `safety` key, ready to judge runs.
#[derive(Debug, Clone)]
pub struct SafetyFile {
    /// The certificate file.
    pub file: CertificateFile,
    /// Its `safety`.
    pub claim: Claim,
}

impl SafetyFile {
    /// The files of `files` that hold `safety` (files without it give none).
    pub fn from_files(files: &[CertificateFile]) -> Result<Vec<SafetyFile>, CampaignError> {
        let mut out = Vec::new();
        for f in files {
            let Some(v) = f.record.get("safety") else {
                continue;
            };
            let claim = match v.get("none") {
                Some(why) => Claim::None(why.as_str().unwrap_or("no bound").to_string()),
                None => Claim::Bound(Box::new(serde_json::from_value(v.clone()).map_err(
                    |e| CampaignError::Certificate {
                        file: f.file.clone(),
                        reason: format!("`safety`: {e}"),
                    },
                )?)),
            };
            out.push(SafetyFile {
                file: f.clone(),
                claim,
            });
        }
        Ok(out)
    }

    /// The bound, if the file has one.
    pub fn bound(&self) -> Option<&SafetyBound> {
        match &self.claim {
            Claim::Bound(b) => Some(b),
            Claim::None(_) => None,
        }
    }
}

/// A run against the safety bound of its strategy's file.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Inside the certified class.
    Inside {
        /// Which start.
        start: CoveredStart,
        /// The bound on max |e_i| per follower (m).
        bound: Vec<f64>,
        /// The bound keeps every gap of the run positive: it cannot collide.
        safe: bool,
    },
    /// Outside it (not counted), and why.
    Outside(String),
}

/// Judges the run of `scn` against `bound`.
fn judge(bound: &SafetyBound, scn: &Scenario) -> Verdict {
    let start = match bound.covers(scn) {
        Ok(s) => s,
        Err(why) => return Verdict::Outside(why),
    };
    let per = match start {
        CoveredStart::Formation => bound.forced_max_spacing_error.clone(),
        CoveredStart::Certified => bound.max_spacing_error.clone(),
    };
    let room = scn.gap - scn.vehicle_length;
    let safe = per.iter().all(|&b| room - b > 0.0);
    Verdict::Inside {
        start,
        bound: per,
        safe,
    }
}

/// The verdict of every ran row (ok or diverged) of `res` whose strategy (and topology) has a
/// file in `files` with a bound, keyed by run id; on the available cores.
pub fn judge_rows(
    campaign: &Campaign,
    res: &Results,
    files: &[SafetyFile],
) -> Result<BTreeMap<u64, Verdict>, CampaignError> {
    let all = rows(res)?;
    let todo: Vec<(u64, usize)> = ran_rows(&all)
        .into_iter()
        .filter_map(|r| {
            let i = file_of(files, r.strategy, r.topology)?;
            files[i].bound().is_some().then_some((r.id, i))
        })
        .collect();
    on_cores(
        campaign,
        &todo,
        "safety-check",
        |scn, &i| match files[i].bound() {
            Some(bound) => judge(bound, scn),
            None => Verdict::Outside("no bound".into()),
        },
        Verdict::Outside,
    )
}

/// The file about `strategy` on `topology`, if any.
fn file_of(files: &[SafetyFile], strategy: &str, topology: &str) -> Option<usize> {
    files
        .iter()
        .position(|f| f.file.applies(strategy, topology))
}

/// `certified_safe` of a run: `true`/`false` inside the class, empty outside it.
pub fn certified_safe(verdict: Option<&Verdict>) -> String {
    match verdict {
        Some(Verdict::Inside { safe, .. }) => safe.to_string(),
        _ => String::new(),
    }
}

/// Sets the `certified_safe` column of `res` from `verdicts` (empty where none applies);
/// whether any field changed.
pub fn fill_certified_safe(res: &mut Results, verdicts: &BTreeMap<u64, Verdict>) -> bool {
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
    /// Largest |leader acceleration| covered (m/s^2; absent without a bound).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accel_bound: Option<f64>,
    /// DoS class covered (absent without a bound).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub class: Option<SafetyClass>,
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
    /// `outside` by reason (as [`SafetyBound::covers`] gives it; at most [`MAX_REASONS`]
    /// distinct ones, the rest under `other`).
    pub outside_by_reason: BTreeMap<String, usize>,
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
    verdicts: &BTreeMap<u64, Verdict>,
) -> (SafetySummary, SafetyConservatism) {
    let b = sf.bound();
    let n = b.map_or(0, |b| b.forced_max_spacing_error.len());
    let mut s = SafetySummary {
        certificate: sf.file.file.clone(),
        accel_bound: b.map(|b| b.accel_bound),
        class: b.map(|b| b.class),
        none: match &sf.claim {
            Claim::None(why) => Some(why.clone()),
            Claim::Bound(_) => None,
        },
        forced_max_spacing_error: b.map_or(Vec::new(), |b| b.forced_max_spacing_error.clone()),
        max_spacing_error: b.map_or(Vec::new(), |b| b.max_spacing_error.clone()),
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
            Some(Verdict::Inside { start, bound, safe }) => {
                s.inside += 1;
                match start {
                    CoveredStart::Formation => s.inside_formation += 1,
                    CoveredStart::Certified => s.inside_certified_start += 1,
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
            Some(Verdict::Outside(why)) => {
                s.outside += 1;
                let full = s.outside_by_reason.len() >= MAX_REASONS
                    && !s.outside_by_reason.contains_key(why);
                let key = if full {
                    "other".to_string()
                } else {
                    why.clone()
                };
                *s.outside_by_reason.entry(key).or_insert(0) += 1;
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
    /// By run id: the run's verdict against its strategy's file.
    pub verdicts: BTreeMap<u64, Verdict>,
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
