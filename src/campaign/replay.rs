//! `platoon campaign replay`: one row of a campaign folder run again from that folder alone
//! (`campaign.toml`, the campaign with its base inline, and the engine in `campaign.json`),
//! field by field against the stored row.

use super::results::{format_row, header, read_results, split_record, RunResult, REPORT_COLUMNS};
use super::runner::{read_meta, run_in, Engine, DEFINITION_FILE};
use super::spec::{load_campaign, Campaign, RunSpec};
use super::CampaignError;
use std::path::Path;

/// A stored row and everything needed to run it again.
pub struct Replay {
    /// The campaign, read from the folder's `campaign.toml`.
    pub campaign: Campaign,
    /// The run of the row.
    pub spec: RunSpec,
    /// The engine the campaign used.
    pub engine: Engine,
    /// Column names of results.csv.
    pub header: Vec<String>,
    /// The stored row, one field per column.
    pub stored: Vec<String>,
}

/// One column of a replayed row.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    /// Column name.
    pub column: String,
    /// As stored in results.csv.
    pub stored: String,
    /// As the replay produced it.
    pub replayed: String,
}

impl Field {
    /// The replay gave the stored text exactly.
    pub fn matches(&self) -> bool {
        self.stored == self.replayed
    }
}

fn folder(dir: &Path, reason: impl std::fmt::Display) -> CampaignError {
    CampaignError::Folder(format!("{}: {reason}", dir.display()))
}

/// Reads row `id` of the campaign folder `dir` and the campaign that made it.
pub fn load_replay(dir: &Path, id: u64) -> Result<Replay, CampaignError> {
    let meta = read_meta(&dir.join("campaign.json")).map_err(|e| folder(dir, e))?;
    let engine = Engine::from_name(&meta.engine)
        .ok_or_else(|| folder(dir, format!("unknown engine `{}`", meta.engine)))?;
    let definition = dir.join(DEFINITION_FILE);
    if !definition.is_file() {
        return Err(folder(
            dir,
            format!("no {DEFINITION_FILE} (written by an older platoon): run the campaign again"),
        ));
    }
    let campaign = load_campaign(&definition)?;
    if id >= campaign.total_runs() {
        return Err(folder(
            dir,
            format!(
                "run {id} is not in the campaign: it has runs 0..{}",
                campaign.total_runs()
            ),
        ));
    }
    let (results, _) = read_results(&dir.join("results.csv"))?;
    if results.header != header(&campaign) {
        return Err(folder(
            dir,
            format!("the columns of results.csv do not fit {DEFINITION_FILE}"),
        ));
    }
    let stored = results
        .rows
        .iter()
        .find(|r| results.id(r) == id)
        .cloned()
        .ok_or_else(|| folder(dir, format!("results.csv has no row for run {id}")))?;
    Ok(Replay {
        spec: campaign.run(id),
        campaign,
        engine,
        header: results.header,
        stored,
    })
}

impl Replay {
    /// Runs the row again (an emulated run writes its run folder in `dir`) and pairs every
    /// column with the stored one (except the columns the reports fill, `certified_safe`).
    pub fn run(&self, dir: &Path) -> (RunResult, Vec<Field>) {
        let result = run_in(&self.campaign, &self.spec, self.engine, dir);
        let line = format_row(&self.spec, &result);
        let replayed = split_record(line.trim_end_matches('\n'));
        let fields = self
            .header
            .iter()
            .zip(&self.stored)
            .zip(replayed.into_iter().chain(std::iter::repeat(String::new())))
            .filter(|((column, _), _)| !REPORT_COLUMNS.contains(&column.as_str()))
            .map(|((column, stored), replayed)| Field {
                column: column.clone(),
                stored: stored.clone(),
                replayed,
            })
            .collect();
        (result, fields)
    }
}
