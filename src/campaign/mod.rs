//! DoS attack campaigns: sweeps of scenario keys run in bulk, each run reduced to an outcome
//! row, and the campaign reduced to a summary and a (frequency, fraction) tolerance map checked
//! against the certified boundary. `runner` runs them; the CLI (`platoon campaign`) drives it.

pub mod inputs;
pub mod outcome;
pub mod replay;
pub mod report;
pub mod results;
pub mod rows;
pub mod runner;
pub mod safety;
pub mod soundness;
pub mod spec;

pub use inputs::{FileHash, InputHashes};
pub use outcome::{simulate_outcome, trajectory_outcome, Criteria, Outcome, Tracker};
pub use report::{load_certificates, render_map, summarise, CampaignSummary, CampaignTiming};
pub use results::{read_results, Results, RowWriter, RunResult};
pub use runner::{Engine, Plan, Progress, Selection};
pub use spec::{
    load_campaign, load_campaign_with, parse_campaign, parse_campaign_with, Campaign, RunSpec,
};

use crate::config::ConfigError;
use crate::output::OutputError;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use thiserror::Error;

/// A campaign that cannot be run or reported.
#[derive(Debug, Error)]
pub enum CampaignError {
    /// The campaign file (or its base scenario) is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A certificate file is unusable.
    #[error("{file}: {reason}")]
    Certificate {
        /// File.
        file: String,
        /// What is wrong.
        reason: String,
    },
    /// A results file is unusable.
    #[error("{path}: {reason}")]
    Results {
        /// File.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// File or folder.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// The output folder cannot be created.
    #[error("creating {}", path.display())]
    CreateFolder {
        /// Folder.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// An output folder that does not fit the request (results without --resume, another
    /// campaign or engine, nothing to merge).
    #[error("{0}")]
    Folder(String),
    /// Writing a report failed.
    #[error(transparent)]
    Output(#[from] OutputError),
}

/// `campaign.json` in an output folder: what `merge` needs to rebuild the reports.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CampaignMeta {
    /// Campaign name.
    pub campaign: String,
    /// Campaign file.
    pub file: String,
    /// `sim` or `emulator-lockstep`.
    pub engine: String,
    /// Runs the campaign defines.
    pub planned_runs: u64,
    /// Convergence threshold (m).
    pub threshold: f64,
    /// Final window (s).
    pub window: f64,
    /// Map bins (frequency, fraction).
    pub bins: (usize, usize),
    /// Shard `k/n` this folder holds, if any.
    pub shard: Option<(u64, u64)>,
    /// Wall seconds spent on the runs of this folder (summed over resumes).
    pub wall_s: f64,
    /// Runs done in this folder by the invocations counted in `wall_s`.
    pub timed_runs: usize,
    /// Hashes of the input files the rows come from; absent in folders written before they
    /// were kept (resume and merge refuse those).
    #[serde(default)]
    pub inputs: Option<InputHashes>,
}
