//! The rows of `results.csv` as the campaign's summary and its soundness check read them:
//! the parsed columns they need, per run.

use super::results::Results;
use super::spec::Campaign;
use super::CampaignError;
use crate::core::Scenario;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// The parsed columns the summary needs, per row.
#[derive(Debug, Clone, Copy)]
pub(super) struct Row<'a> {
    pub(super) id: u64,
    pub(super) strategy: &'a str,
    pub(super) topology: &'a str,
    pub(super) status: &'a str,
    pub(super) converged: bool,
    pub(super) error_converged: bool,
    pub(super) collision: bool,
    pub(super) frequency: f64,
    pub(super) fraction: f64,
    /// Per follower max |e_i|, space-separated (empty in folders written before the column).
    pub(super) max_errors: &'a str,
}

/// Runs that produced an outcome (converged or not, diverged included), not error rows.
pub(super) fn ran_rows<'a, 'b>(all: &'b [Row<'a>]) -> Vec<&'b Row<'a>> {
    all.iter()
        .filter(|r| r.status == "ok" || r.status == "diverged")
        .collect()
}

/// The rows of `res` with the columns the summary needs.
pub(super) fn rows(res: &Results) -> Result<Vec<Row<'_>>, CampaignError> {
    let need = |n: &str| {
        res.col(n).ok_or_else(|| CampaignError::Results {
            path: "results.csv".into(),
            reason: format!("no `{n}` column"),
        })
    };
    let (cs, ct, cst, cc, cec, ccol, cf, cfr) = (
        need("strategy")?,
        need("topology")?,
        need("status")?,
        need("converged")?,
        need("error_converged")?,
        need("collision")?,
        need("attack_frequency")?,
        need("attack_fraction")?,
    );
    let cm = res.col("max_abs_spacing_errors");
    Ok(res
        .rows
        .iter()
        .map(|r| Row {
            max_errors: cm.map_or("", |c| r[c].as_str()),
            id: res.id(r),
            strategy: &r[cs],
            topology: &r[ct],
            status: &r[cst],
            converged: r[cc] == "true",
            error_converged: r[cec] == "true",
            collision: r[ccol] == "true",
            frequency: r[cf].parse().unwrap_or(f64::NAN),
            fraction: r[cfr].parse().unwrap_or(f64::NAN),
        })
        .collect())
}

/// `check(scenario, item)` for every `(run id, item)` of `todo`, each run's scenario rebuilt
/// from `campaign` (a scenario that does not build gives `failed(message)`), on the available
/// cores; keyed by run id. `what` names the check in the error when a thread panics.
pub(super) fn on_cores<T: Sync, R: Send>(
    campaign: &Campaign,
    todo: &[(u64, T)],
    what: &str,
    check: impl Fn(&Scenario, &T) -> R + Sync,
    failed: impl Fn(String) -> R + Sync,
) -> Result<BTreeMap<u64, R>, CampaignError> {
    let next = AtomicUsize::new(0);
    let jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    let found: Mutex<BTreeMap<u64, R>> = Mutex::new(BTreeMap::new());
    std::thread::scope(|s| {
        for _ in 0..jobs.min(todo.len()) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some((id, item)) = todo.get(i) else {
                    break;
                };
                let r = match campaign.scenario(&campaign.run(*id)) {
                    Ok((_, scn)) => check(&scn, item),
                    Err(e) => failed(e.to_string()),
                };
                if let Ok(mut f) = found.lock() {
                    f.insert(*id, r);
                }
            });
        }
    });
    found
        .into_inner()
        .map_err(|_| CampaignError::Folder(format!("a {what} thread panicked")))
}
