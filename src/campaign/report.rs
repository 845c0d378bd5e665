//! What a campaign concludes: counts, per-strategy empirical tolerance per frequency bin, the
//! certified boundary (the union) from `certificate.json` with the soundness count (the
//! horizon-free V check of [`super::soundness`]) and the conservatism ratio, and the
//! (frequency, fraction) map.

use super::outcome::Criteria;
use super::results::Results;
use super::rows::{ran_rows, rows, Row};
use super::safety::{
    applying, summarise_safety, Claim, SafetyChecks, SafetyConservatism, SafetyFile, SafetySummary,
    Verdict,
};
use super::soundness::RunCheck;
use super::CampaignError;
use crate::analysis::certificate::safety::SafetyClass;
use crate::analysis::certificate::CertificateFile;
use crate::output::plot::{self, Category, Heatmap, Region, Series};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Reads certificate files: each an object `{strategy, boundary}` or a list of them.
pub fn load_certificates(
    paths: &[std::path::PathBuf],
) -> Result<Vec<CertificateFile>, CampaignError> {
    let mut out = Vec::new();
    for p in paths {
        let file = p.display().to_string();
        let bad = |reason: String| CampaignError::Certificate {
            file: file.clone(),
            reason,
        };
        let text = std::fs::read_to_string(p).map_err(|e| bad(format!("cannot read: {e}")))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
        let items = match v {
            serde_json::Value::Array(a) => a,
            other => vec![other],
        };
        for (n, item) in items.into_iter().enumerate() {
            let mut c: CertificateFile = serde_json::from_value(item).map_err(|e| {
                bad(format!(
                    "entry {n}: needs `strategy` (string) and `boundary` (list of [F, f_max]): {e}"
                ))
            })?;
            if c.boundary.is_empty() {
                return Err(bad(format!("entry {n}: `boundary` is empty")));
            }
            for (k, [f, m]) in c.boundary.iter().enumerate() {
                if !(f.is_finite() && m.is_finite() && *f >= 0.0 && (0.0..=1.0).contains(m)) {
                    return Err(bad(format!(
                        "entry {n}: boundary[{k}] = [{f}, {m}]: needs F >= 0 and 0 <= f_max <= 1"
                    )));
                }
            }
            c.boundary.sort_by(|a, b| a[0].total_cmp(&b[0]));
            c.file = file.clone();
            out.push(c);
        }
    }
    Ok(out)
}

/// Campaign-level run counts.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Counts {
    /// Rows in results.csv.
    pub runs: usize,
    /// Runs that went through.
    pub ok: usize,
    /// Runs stopped on a non-finite state.
    pub diverged: usize,
    /// Points whose scenario did not validate.
    pub invalid: usize,
    /// Engine failures.
    pub failed: usize,
    /// Converged runs.
    pub converged: usize,
    /// Runs with a collision.
    pub collisions: usize,
}

/// Empirical and certified tolerance in one frequency bin.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ToleranceBin {
    /// `[low, high)` realised onset frequency (1/s).
    pub frequency: [f64; 2],
    /// Runs in the bin.
    pub runs: usize,
    /// Of which not converged.
    pub failures: usize,
    /// Largest realised fraction with every run at or below it converged (a lower bound on
    /// the true tolerance when `censored`).
    pub max_tolerated_fraction: Option<f64>,
    /// Smallest realised fraction of a run that did not converge.
    pub first_failure_fraction: Option<f64>,
    /// No failure seen: the tolerance is at least `max_tolerated_fraction`.
    pub censored: bool,
    /// Largest realised fraction with every run at or below it tolerated: not diverged and
    /// under its certificates' V bounds where they were checked (inside the region), converged
    /// by the end where not (outside it, or no Lyapunov function in the file).
    pub empirical_tolerance: Option<f64>,
    /// No run failed that test: the tolerance is at least `empirical_tolerance`.
    pub empirical_censored: bool,
    /// Certified f_max (the union's) at the bin's centre.
    pub certified_fraction: Option<f64>,
    /// empirical_tolerance / certified_fraction (>= 1: the certificate is conservative).
    pub conservatism: Option<f64>,
}

/// Certificate check for one strategy.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Soundness {
    /// Certificate file.
    pub certificate: String,
    /// Runs whose realised (F, f) is inside the certified region (the union).
    pub inside: usize,
    /// Of those, runs whose Lyapunov functions were checked along the run (every certificate
    /// of the union covering the run; [`super::soundness`]).
    pub v_checked: usize,
    /// Of those, runs where a covering certificate's V went above its guaranteed bound: the
    /// certificate is unsound there (must be 0).
    pub v_violations: usize,
    /// Their run ids (first 20).
    pub violations: Vec<u64>,
    /// Runs inside that could not be checked (a file without `union`, or a run outside the
    /// two-mode model).
    pub v_unchecked: usize,
    /// Why the first of them could not be checked.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub v_unchecked_reason: Option<String>,
    /// Checked (run, certificate) pairs whose certificate does not verify on the run's
    /// recomputed mode matrices (a file computed for another scenario).
    pub not_verified_on_run_modes: usize,
    /// Largest `ln V - ln V(0) - bound` over every check (<= 0: under the bound everywhere).
    pub worst_log_v_margin: Option<f64>,
    /// Descriptive, not a soundness figure: runs inside whose tracking error had not
    /// converged by the end of the run (a slow certified decay can still be above threshold).
    pub inside_not_converged: usize,
    /// Their run ids (first 20).
    pub not_converged_runs: Vec<u64>,
    /// Runs inside with a collision (outside what the certificate bounds).
    pub inside_collisions: usize,
}

/// Per-strategy figures (per strategy and topology when the campaign varies the topology).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StrategySummary {
    /// Strategy.
    pub strategy: String,
    /// Topology.
    pub topology: String,
    /// Runs (ok or diverged).
    pub runs: usize,
    /// Converged runs.
    pub converged: usize,
    /// Runs with a collision.
    pub collisions: usize,
    /// Tolerance per frequency bin.
    pub tolerance: Vec<ToleranceBin>,
    /// Against the certificate, when one was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub soundness: Option<Soundness>,
    /// Against the certificate's peak bound (`safety`), when it has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety: Option<SafetySummary>,
    /// The bound over the largest realised |e_i| of the runs inside its class.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety_conservatism: Option<SafetyConservatism>,
}

/// Wall-clock figures of one invocation.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct CampaignTiming {
    /// Runs done by this invocation.
    pub runs: usize,
    /// Elapsed seconds.
    pub wall_s: f64,
    /// runs / wall_s.
    pub runs_per_s: f64,
    /// CPU seconds the process used meanwhile (all threads; differs from jobs x wall_s when
    /// the machine is shared).
    pub cpu_s: f64,
    /// Worker threads.
    pub jobs: usize,
}

impl CampaignTiming {
    /// Figures of `runs` runs in `wall_s` seconds (`runs_per_s` is 0 when no time passed).
    pub fn new(runs: usize, wall_s: f64, cpu_s: f64, jobs: usize) -> Self {
        Self {
            runs,
            wall_s,
            runs_per_s: if wall_s > 0.0 {
                runs as f64 / wall_s
            } else {
                0.0
            },
            cpu_s,
            jobs,
        }
    }
}

/// `summary.json` of a campaign.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignSummary {
    /// Campaign name.
    pub campaign: String,
    /// Campaign file.
    pub file: String,
    /// `sim` or `emulator-lockstep`.
    pub engine: String,
    /// Runs the campaign defines (before caps and shards).
    pub planned_runs: u64,
    /// Convergence criterion used.
    pub criteria: Criteria,
    /// Counts over results.csv.
    pub counts: Counts,
    /// Runs inside a certified region where a covering certificate's Lyapunov function went
    /// above its guaranteed bound (the horizon-free check), over all certified strategies
    /// (null without a certificate).
    pub soundness_count: Option<usize>,
    /// Runs inside a certified safety class that break the peak bound (a realised max |e_i|
    /// above its bound, a collision where it keeps every gap positive, a divergence), over all
    /// strategies with a bound (null when no certificate has `safety`): must be 0.
    pub safety_soundness_count: Option<usize>,
    /// Per strategy, keyed `strategy` (or `strategy@topology` when several topologies ran).
    pub strategies: BTreeMap<String, StrategySummary>,
    /// This invocation's timing (merge: the inputs' sum).
    pub timing: Option<CampaignTiming>,
}

/// Largest finite value, 0 when there is none.
fn max_finite(values: impl Iterator<Item = f64>) -> f64 {
    values.filter(|v| v.is_finite()).fold(0.0, f64::max)
}

/// Frequency bin edges over the realised frequencies: `n` equal bins on `[0, max]`.
fn edges(max: f64, n: usize) -> Vec<f64> {
    let top = if max > 0.0 { max * (1.0 + 1e-9) } else { 1.0 };
    (0..=n).map(|i| top * i as f64 / n as f64).collect()
}

/// Groups of runs: per strategy, or per strategy and topology when more than one topology ran.
fn groups<'a>(ran: &[&Row<'a>]) -> Vec<(String, &'a str, &'a str)> {
    let topologies: std::collections::BTreeSet<&str> = ran.iter().map(|r| r.topology).collect();
    let pairs: std::collections::BTreeSet<(&str, &str)> =
        ran.iter().map(|r| (r.strategy, r.topology)).collect();
    if topologies.len() > 1 {
        pairs
            .into_iter()
            .map(|(s, t)| (format!("{s}@{t}"), s, t))
            .collect()
    } else {
        let strategies: std::collections::BTreeSet<&str> = ran.iter().map(|r| r.strategy).collect();
        let t = topologies.into_iter().next().unwrap_or("");
        strategies
            .into_iter()
            .map(|s| (s.to_string(), s, t))
            .collect()
    }
}

fn bin_of(edges: &[f64], x: f64) -> Option<usize> {
    if !x.is_finite() || x < edges[0] {
        return None;
    }
    let n = edges.len() - 1;
    (0..n)
        .find(|&i| x < edges[i + 1])
        .or((x <= edges[n]).then_some(n - 1))
}

/// Counts over every row.
fn counts(all: &[Row]) -> Counts {
    let mut counts = Counts {
        runs: all.len(),
        ..Counts::default()
    };
    for r in all {
        match r.status {
            "ok" => counts.ok += 1,
            "diverged" => counts.diverged += 1,
            "invalid" => counts.invalid += 1,
            _ => counts.failed += 1,
        }
        counts.converged += usize::from(r.converged);
        counts.collisions += usize::from(r.collision);
    }
    counts
}

/// The smallest fraction of a run in `runs` that fails `ok`, and the largest fraction with
/// every run at or below it passing.
fn tolerated(runs: &[&&Row], ok: impl Fn(&Row) -> bool) -> (Option<f64>, Option<f64>) {
    let first_fail = runs
        .iter()
        .filter(|r| !ok(r))
        .map(|r| r.fraction)
        .fold(None, |m: Option<f64>, f| Some(m.map_or(f, |m| m.min(f))));
    let tol = runs
        .iter()
        .filter(|r| ok(r) && first_fail.is_none_or(|ff| r.fraction < ff))
        .map(|r| r.fraction)
        .fold(None, |m: Option<f64>, f| Some(m.map_or(f, |m| m.max(f))));
    (first_fail, tol)
}

/// Whether a run behaved as tolerated: not diverged and, when its certificates' V was
/// checked, under every bound; otherwise (no V check: outside the region, or no Lyapunov
/// function) converged by the end.
fn stable(r: &Row, checks: &BTreeMap<u64, RunCheck>) -> bool {
    r.status != "diverged"
        && match checks.get(&r.id) {
            Some(c @ RunCheck::Checked(_)) => !c.violated(),
            _ => r.converged,
        }
}

/// Empirical (and certified) tolerance in every frequency bin of `fedges` that holds runs.
fn tolerance(
    mine: &[&Row],
    fedges: &[f64],
    cert: Option<&CertificateFile>,
    checks: &BTreeMap<u64, RunCheck>,
) -> Vec<ToleranceBin> {
    let mut tolerance = Vec::new();
    for b in 0..fedges.len() - 1 {
        let inb: Vec<&&Row> = mine
            .iter()
            .filter(|r| bin_of(fedges, r.frequency) == Some(b))
            .collect();
        if inb.is_empty() {
            continue;
        }
        let (first_fail, tol) = tolerated(&inb, |r| r.converged);
        let (first_unstable, empirical) = tolerated(&inb, |r| stable(r, checks));
        let centre = 0.5 * (fedges[b] + fedges[b + 1]);
        let certified = cert.and_then(|c| c.f_max(centre));
        tolerance.push(ToleranceBin {
            frequency: [fedges[b], fedges[b + 1]],
            runs: inb.len(),
            failures: inb.iter().filter(|r| !r.converged).count(),
            max_tolerated_fraction: tol,
            first_failure_fraction: first_fail,
            censored: first_fail.is_none(),
            empirical_tolerance: empirical,
            empirical_censored: first_unstable.is_none(),
            certified_fraction: certified,
            conservatism: match (empirical, certified) {
                (Some(t), Some(c)) if c > 0.0 => Some(t / c),
                _ => None,
            },
        });
    }
    tolerance
}

/// The runs inside `c`'s certified region, their V checks (`checks`, by run id) and, apart,
/// those that had not converged.
fn soundness(mine: &[&Row], c: &CertificateFile, checks: &BTreeMap<u64, RunCheck>) -> Soundness {
    let inside: Vec<&&Row> = mine
        .iter()
        .filter(|r| c.covers(r.frequency, r.fraction))
        .collect();
    let (mut checked, mut violations, mut unchecked) = (0, Vec::new(), 0);
    let (mut reason, mut not_verified, mut worst) = (None, 0, None::<f64>);
    for r in &inside {
        match checks.get(&r.id) {
            Some(RunCheck::Checked(members)) => {
                checked += 1;
                for m in members {
                    not_verified += usize::from(!m.verified_on_run_modes);
                    worst = Some(worst.map_or(m.worst_margin, |w| w.max(m.worst_margin)));
                }
                if members.iter().any(|m| m.violation.is_some()) {
                    violations.push(r.id);
                }
            }
            other => {
                unchecked += 1;
                if reason.is_none() {
                    reason = Some(match other {
                        Some(RunCheck::Unchecked(why)) => why.clone(),
                        _ => "no certificate of the union with its P covers the run".into(),
                    });
                }
            }
        }
    }
    // The certificate bounds the decay of the tracking error; a collision is a
    // transient-amplitude event it does not speak about, so it is counted apart.
    let slow: Vec<u64> = inside
        .iter()
        .filter(|r| !r.error_converged)
        .map(|r| r.id)
        .collect();
    Soundness {
        certificate: c.file.clone(),
        inside: inside.len(),
        v_checked: checked,
        v_violations: violations.len(),
        violations: violations.into_iter().take(20).collect(),
        v_unchecked: unchecked,
        v_unchecked_reason: reason,
        not_verified_on_run_modes: not_verified,
        worst_log_v_margin: worst,
        inside_not_converged: slow.len(),
        not_converged_runs: slow.into_iter().take(20).collect(),
        inside_collisions: inside.iter().filter(|r| r.collision).count(),
    }
}

/// Computes the summary of a whole results table.
#[allow(clippy::too_many_arguments)]
pub fn summarise(
    res: &Results,
    campaign: &str,
    file: &str,
    engine: &str,
    planned_runs: u64,
    criteria: Criteria,
    bins: (usize, usize),
    certificates: &[CertificateFile],
    checks: &BTreeMap<u64, RunCheck>,
    safety: &SafetyChecks,
    timing: Option<CampaignTiming>,
) -> Result<CampaignSummary, CampaignError> {
    let all = rows(res)?;
    let ran = ran_rows(&all);
    let fmax = max_finite(ran.iter().map(|r| r.frequency));
    let fedges = edges(fmax, bins.0);
    let mut strategies = BTreeMap::new();
    let mut soundness_total: Option<usize> = None;
    let mut safety_total: Option<usize> = None;
    for (name, strategy, topology) in groups(&ran) {
        let mine: Vec<&Row> = ran
            .iter()
            .filter(|r| r.strategy == strategy && r.topology == topology)
            .copied()
            .collect();
        let cert = certificates.iter().find(|c| c.applies(strategy, topology));
        let soundness = cert.map(|c| soundness(&mine, c, checks));
        if let Some(s) = &soundness {
            *soundness_total.get_or_insert(0) += s.v_violations;
        }
        let (safety_summary, conservatism) = match applying(&safety.files, strategy, topology) {
            Some(sf) => {
                let (s, c) = summarise_safety(&mine, sf, &safety.verdicts);
                let bounded = s.none.is_none();
                if bounded {
                    *safety_total.get_or_insert(0) += s.violations;
                }
                (Some(s), bounded.then_some(c))
            }
            None => (None, None),
        };
        let summary = StrategySummary {
            strategy: strategy.into(),
            topology: topology.into(),
            runs: mine.len(),
            converged: mine.iter().filter(|r| r.converged).count(),
            collisions: mine.iter().filter(|r| r.collision).count(),
            tolerance: tolerance(&mine, &fedges, cert, checks),
            soundness,
            safety: safety_summary,
            safety_conservatism: conservatism,
        };
        strategies.insert(name, summary);
    }
    Ok(CampaignSummary {
        campaign: campaign.into(),
        file: file.into(),
        engine: engine.into(),
        planned_runs,
        criteria,
        counts: counts(&all),
        soundness_count: soundness_total,
        safety_soundness_count: safety_total,
        strategies,
        timing,
    })
}

/// The outcomes `map.svg` tells apart, in the order a cell shows them (left to right).
fn map_categories() -> Vec<Category> {
    [
        ("converged", "#2ca02c"),
        ("not converged", "#f2b134"),
        ("collision", "#d62728"),
        ("diverged", "#5e3c99"),
    ]
    .into_iter()
    .map(|(label, colour)| Category {
        label: label.into(),
        colour: colour.into(),
    })
    .collect()
}

/// The index of a run's outcome in [`map_categories`]: a divergence before a collision
/// before a tracking error that did not decay.
fn map_category(r: &Row) -> usize {
    if r.status == "diverged" {
        3
    } else if r.collision {
        2
    } else if !r.converged {
        1
    } else {
        0
    }
}

/// `map.svg`: per strategy, the runs in each (frequency, fraction) cell split by outcome
/// (converged, not converged, collision, diverged), with the certified boundary (the union)
/// and the empirical tolerance per frequency bin on top, and the certified-safe region of
/// the peak bound (`safety`) shaded apart from both.
pub fn render_map(
    res: &Results,
    bins: (usize, usize),
    certificates: &[CertificateFile],
    checks: &BTreeMap<u64, RunCheck>,
    safety: &SafetyChecks,
) -> Result<String, CampaignError> {
    let all = rows(res)?;
    let ran = ran_rows(&all);
    let fmax = max_finite(ran.iter().map(|r| r.frequency));
    let amax = max_finite(ran.iter().map(|r| r.fraction));
    let xe = edges(fmax, bins.0);
    let ye = edges(amax, bins.1);
    let categories = map_categories();
    let mut maps = Vec::new();
    for (name, strategy, topology) in groups(&ran) {
        let mine: Vec<&Row> = ran
            .iter()
            .filter(|r| r.strategy == strategy && r.topology == topology)
            .copied()
            .collect();
        let mut cells = vec![vec![0usize; categories.len()]; bins.0 * bins.1];
        for r in ran
            .iter()
            .filter(|r| r.strategy == strategy && r.topology == topology)
        {
            if let (Some(x), Some(y)) = (bin_of(&xe, r.frequency), bin_of(&ye, r.fraction)) {
                cells[y * bins.0 + x][map_category(r)] += 1;
            }
        }
        maps.push(Heatmap {
            title: format!("{name}: outcome of the runs"),
            x_label: "realised onset frequency F (1/s)".into(),
            y_label: "realised attack fraction f".into(),
            x_edges: xe.clone(),
            y_edges: ye.clone(),
            cells,
            categories: categories.clone(),
            regions: applying(&safety.files, strategy, topology)
                .and_then(|sf| {
                    let extent = (xe.last().copied(), ye.last().copied());
                    safe_region(
                        sf,
                        &mine,
                        safety,
                        (extent.0.unwrap_or(1.0), extent.1.unwrap_or(1.0)),
                    )
                })
                .into_iter()
                .collect(),
            lines: {
                let mut lines = certified_lines(certificates, strategy, topology);
                lines.push(empirical_line(&tolerance(&mine, &xe, None, checks)));
                lines
            },
        });
    }
    Ok(plot::render_heatmaps(&maps))
}

/// The (F, f) region where the peak bound keeps every gap positive, for leader profiles inside
/// its `accel_bound`: every pattern (the whole map) for class `"any"`, `F <= F_c, f <= f_c` for
/// a class point (its patterns' long-run rates). Drawn when the strategy has runs inside the
/// class and the bound keeps every gap of each of them positive (their own gap and vehicle
/// length); otherwise the legend says why there is no such region.
fn safe_region(
    sf: &SafetyFile,
    mine: &[&Row],
    safety: &SafetyChecks,
    extent: (f64, f64),
) -> Option<Region> {
    let legend = |label: String| Region {
        label,
        colour: "#1f77b4".into(),
        points: Vec::new(),
    };
    let c = match &sf.claim {
        Claim::None(why) => {
            return Some(legend(format!(
                "no certified-safe region: no peak bound ({why})"
            )))
        }
        Claim::Bound(b) => b,
    };
    let inside: Vec<bool> = mine
        .iter()
        .filter_map(|r| match safety.verdicts.get(&r.id) {
            Some(Verdict::Inside { safe, .. }) => Some(*safe),
            _ => None,
        })
        .collect();
    let top = c.max_spacing_error.iter().copied().fold(0.0, f64::max);
    if inside.is_empty() {
        return Some(legend(
            "no certified-safe region: no run inside the certified class".into(),
        ));
    }
    if !inside.iter().all(|&s| s) {
        return Some(legend(format!(
            "no certified-safe region: the peak bound ({top:.2} m) does not keep every gap positive"
        )));
    }
    let (fx, fy, which) = match c.class {
        SafetyClass::Any => (extent.0, extent.1, "any DoS pattern".to_string()),
        SafetyClass::Point(p) => (
            p.frequency,
            p.fraction,
            format!(
                "F <= {}, f <= {} (eta {}, T0 {})",
                p.frequency, p.fraction, p.eta, p.t0
            ),
        ),
    };
    Some(Region {
        label: format!(
            "certified safe: {which}, |a0| <= {} m/s², |e_i| <= {top:.2} m",
            c.accel_bound
        ),
        colour: "#1f77b4".into(),
        points: vec![(0.0, 0.0), (fx, 0.0), (fx, fy), (0.0, fy)],
    })
}

/// The empirical tolerance per frequency bin, at the bins' centres.
fn empirical_line(bins: &[ToleranceBin]) -> Series {
    Series {
        label: "empirical tolerance".into(),
        points: bins
            .iter()
            .filter_map(|b| {
                let centre = 0.5 * (b.frequency[0] + b.frequency[1]);
                b.empirical_tolerance.map(|t| (centre, t))
            })
            .collect(),
    }
}

/// The certified boundaries that apply to a strategy (and topology), from F = 0.
fn certified_lines(
    certificates: &[CertificateFile],
    strategy: &str,
    topology: &str,
) -> Vec<Series> {
    let mut lines = Vec::new();
    for c in certificates
        .iter()
        .filter(|c| c.applies(strategy, topology))
    {
        let mut pts: Vec<(f64, f64)> = c.boundary.iter().map(|p| (p[0], p[1])).collect();
        if let Some(&(f0, m0)) = pts.first() {
            if f0 > 0.0 {
                pts.insert(0, (0.0, m0));
            }
        }
        lines.push(Series {
            label: "certified f_max".into(),
            points: pts,
        });
    }
    lines
}

/// Writes summary.json and map.svg into `dir`.
pub fn write_reports(
    dir: &Path,
    summary: &CampaignSummary,
    map: &str,
    provenance: &crate::output::Provenance,
) -> Result<(), CampaignError> {
    let stamped = crate::output::Stamped {
        body: summary,
        provenance,
    };
    crate::output::write_json(dir, "summary.json", &stamped)?;
    crate::output::write_text(dir, "map.svg", map)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boundary_interpolates_and_ends() {
        let c = CertificateFile {
            strategy: "observer".into(),
            topology: None,
            boundary: vec![[0.1, 0.8], [0.3, 0.4]],
            record: serde_json::Map::new(),
            file: String::new(),
        };
        assert_eq!(c.f_max(0.0), Some(0.8));
        assert!((c.f_max(0.2).unwrap_or(0.0) - 0.6).abs() < 1e-12);
        assert_eq!(c.f_max(0.31), None);
        assert!(c.covers(0.2, 0.59));
        assert!(!c.covers(0.2, 0.61));
    }
}
