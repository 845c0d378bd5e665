//! Running a campaign: which runs an output folder still needs (caps, shards, resume), every
//! run on a pool of threads through the simulator or the lockstep emulator with one row
//! appended per finished run, the reports, and `merge` of several folders into one.

use super::inputs::{check_merge, check_resume, require_hashes};
use super::outcome::{simulate_outcome, trajectory_outcome};
use super::report::{render_map, summarise, write_reports, CampaignSummary, CampaignTiming};
use super::results::{self, read_results, Results, RowWriter, RunResult};
use super::safety::{fill_certified_safe, SafetyChecks, SafetyFile};
use super::soundness::{check_rows, Lyapunov};
use super::spec::{load_campaign, Campaign, RunSpec};
use super::{CampaignError, CampaignMeta, Criteria};
use crate::analysis::certificate::CertificateFile;
use crate::config::{ConfigError, ScenarioFile};
use crate::emulator::launcher::{self, EmulatorRun, RunOptions};
use crate::emulator::EmulatorError;
use crate::ipc::own_cpu_us;
use crate::output::Provenance;
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// The engine every run of a campaign goes through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// The offline simulator.
    Simulator,
    /// The multi-process emulator in lockstep (the same figures as the simulator).
    EmulatorLockstep,
}

impl Engine {
    /// Name in campaign.json and summary.json.
    pub fn name(self) -> &'static str {
        match self {
            Engine::Simulator => "sim",
            Engine::EmulatorLockstep => "emulator-lockstep",
        }
    }

    /// The engine of a name in campaign.json.
    pub fn from_name(name: &str) -> Option<Self> {
        [Engine::Simulator, Engine::EmulatorLockstep]
            .into_iter()
            .find(|e| e.name() == name)
    }

    /// Worker threads by default: every core for the simulator, one for the emulator (each
    /// emulated run is already one process per vehicle).
    pub fn default_jobs(self) -> usize {
        match self {
            Engine::Simulator => std::thread::available_parallelism().map_or(1, |n| n.get()),
            Engine::EmulatorLockstep => 1,
        }
    }
}

/// Which runs of a campaign an invocation asks for.
#[derive(Debug, Clone, Copy, Default)]
pub struct Selection {
    /// Only the first this many runs.
    pub runs: Option<u64>,
    /// Only shard `k/n`: run ids with `id % n == k - 1`.
    pub shard: Option<(u64, u64)>,
    /// Keep the rows already in results.csv and run only the missing ones.
    pub resume: bool,
}

/// An output folder ready for the runs.
pub struct Plan {
    /// Run ids still to do.
    pub todo: Vec<u64>,
    /// Runs already in results.csv.
    pub done: usize,
    /// campaign.json as written before the runs.
    pub meta: CampaignMeta,
    /// Appends rows to results.csv.
    pub writer: RowWriter,
}

/// Where a running campaign stands, after each finished run.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Runs finished.
    pub done: usize,
    /// Runs to do in all.
    pub total: usize,
    /// Finished runs that are not ok (diverged, invalid or failed).
    pub not_ok: usize,
    /// Time since the runs started.
    pub elapsed: Duration,
}

/// Prepares `out` for the selected runs of `campaign`: creates it, checks a results.csv left
/// there (resume only: same input files, engine and columns) and writes campaign.json.
pub fn plan(
    campaign: &Campaign,
    out: &Path,
    engine: Engine,
    selection: &Selection,
) -> Result<Plan, CampaignError> {
    let total = campaign.total_runs();
    let shard = selection.shard;
    let ids = selected_ids(campaign, selection);
    std::fs::create_dir_all(out).map_err(|source| CampaignError::CreateFolder {
        path: out.to_path_buf(),
        source,
    })?;
    let path = out.join("results.csv");
    let header = results::header(campaign);
    let mut meta = CampaignMeta {
        campaign: campaign.name.clone(),
        file: campaign.file.clone(),
        engine: engine.name().into(),
        planned_runs: total,
        threshold: campaign.criteria.threshold,
        window: campaign.criteria.window,
        bins: campaign.bins,
        shard,
        wall_s: 0.0,
        timed_runs: 0,
        inputs: Some(campaign.inputs.clone()),
    };
    let (done, keep) = if path.exists() {
        if !selection.resume {
            return Err(CampaignError::Folder(format!(
                "{} exists: pass --resume to continue it, or choose another --out",
                path.display()
            )));
        }
        let (done, keep) = resumed_rows(out, &header, &mut meta)?;
        (done, Some(keep))
    } else {
        (HashSet::new(), None)
    };
    let todo: Vec<u64> = ids.into_iter().filter(|id| !done.contains(id)).collect();
    // campaign.json first: a results.csv never exists without the hashes of its inputs.
    crate::output::write_json(out, "campaign.json", &meta)?;
    // The base with `[set]` merged, before the axes: defaults are not filled in, since a
    // run's (the random generator's T0, say) may depend on its axis values.
    let base = toml::to_string(&campaign.base).map_err(|e| ConfigError::Encode {
        file: campaign.file.clone(),
        message: e.to_string(),
    })?;
    crate::output::write_scenario(out, &base)?;
    write_definition(out, campaign)?;
    let writer = RowWriter::open(&path, &header, keep)?;
    Ok(Plan {
        todo,
        done: done.len(),
        meta,
        writer,
    })
}

/// The file in an output folder that defines its runs by itself (see [`Campaign::definition`]).
pub const DEFINITION_FILE: &str = "campaign.toml";

/// Writes `campaign.toml`: the campaign with its base inline, what `replay` reads.
fn write_definition(out: &Path, campaign: &Campaign) -> Result<(), CampaignError> {
    let text = toml::to_string(&campaign.definition).map_err(|e| ConfigError::Encode {
        file: campaign.file.clone(),
        message: e.to_string(),
    })?;
    crate::output::write_text(out, DEFINITION_FILE, &text)?;
    Ok(())
}

/// The run ids a selection asks for, ascending: the first `runs` of the campaign (all by
/// default), of shard `k/n` only. What [`plan`] lists before it looks at the output folder;
/// at most [`super::spec::MAX_CAMPAIGN_RUNS`] ids, since a loaded campaign has no more runs.
pub fn selected_ids(campaign: &Campaign, selection: &Selection) -> Vec<u64> {
    let total = campaign.total_runs();
    let cap = selection.runs.map_or(total, |r| r.min(total));
    (0..cap)
        .filter(|id| selection.shard.is_none_or(|(k, n)| id % n == k - 1))
        .collect()
}

/// The run ids and byte length of the complete rows in `out`'s results.csv, after checking
/// they come from the same input files (by hash), engine and columns; carries the earlier
/// timing into `meta`.
fn resumed_rows(
    out: &Path,
    header: &[String],
    meta: &mut CampaignMeta,
) -> Result<(HashSet<u64>, u64), CampaignError> {
    let path = out.join("results.csv");
    let old = read_meta(&out.join("campaign.json")).map_err(|e| {
        CampaignError::Folder(format!(
            "{e}: cannot check that the rows of {} come from this campaign; run it into a \
             new --out",
            path.display()
        ))
    })?;
    if let Some(now) = &meta.inputs {
        check_resume(out, old.inputs.as_ref(), now)?;
    }
    if old.engine != meta.engine {
        return Err(CampaignError::Folder(format!(
            "{}: was run with engine {}, not {}",
            out.display(),
            old.engine,
            meta.engine
        )));
    }
    let (res, keep) = read_results(&path)?;
    if res.header != header {
        return Err(CampaignError::Folder(format!(
            "{}: written by a different campaign (its columns differ); choose another --out",
            path.display()
        )));
    }
    meta.wall_s = old.wall_s;
    meta.timed_runs = old.timed_runs;
    Ok((res.rows.iter().map(|r| res.id(r)).collect(), keep))
}

/// Reads campaign.json; the message says which file and what failed.
pub fn read_meta(path: &Path) -> Result<CampaignMeta, String> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("parsing {}: {e}", path.display()))
}

/// Runs `todo` on `jobs` threads; the calling thread writes rows as they finish and reports
/// each to `on_row`. Returns the wall-clock figures of the runs.
pub fn execute(
    campaign: &Campaign,
    todo: &[u64],
    jobs: usize,
    engine: Engine,
    out: &Path,
    writer: &mut RowWriter,
    on_row: &mut dyn FnMut(Progress),
) -> Result<CampaignTiming, CampaignError> {
    let cpu0 = own_cpu_us();
    let started = Instant::now();
    let next = AtomicUsize::new(0);
    let (tx, rx) = crossbeam::channel::bounded::<(String, bool)>(1024);
    let mut written = 0usize;
    let mut not_ok = 0usize;
    std::thread::scope(|s| -> Result<(), CampaignError> {
        for _ in 0..jobs.min(todo.len().max(1)) {
            let tx = tx.clone();
            let next = &next;
            s.spawn(move || loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&id) = todo.get(i) else { break };
                let spec = campaign.run(id);
                let res = run_one(campaign, &spec, engine, out);
                let ok = matches!(&res, RunResult::Done { diverged: None, .. });
                if tx.send((results::format_row(&spec, &res), ok)).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        for (line, ok) in rx.iter() {
            if let Err(e) = writer.write(&line) {
                // Stop handing out work; the workers finish their current run and exit.
                next.store(todo.len(), Ordering::Relaxed);
                return Err(e);
            }
            written += 1;
            not_ok += usize::from(!ok);
            on_row(Progress {
                done: written,
                total: todo.len(),
                not_ok,
                elapsed: started.elapsed(),
            });
        }
        Ok(())
    })?;
    let wall = started.elapsed().as_secs_f64();
    let cpu = own_cpu_us().saturating_sub(cpu0) as f64 * 1e-6;
    Ok(CampaignTiming::new(written, wall, cpu, jobs))
}

/// One run of the campaign, reduced to its row (an emulated run's folder is
/// `out/runs/<id>`).
pub fn run_one(campaign: &Campaign, spec: &RunSpec, engine: Engine, out: &Path) -> RunResult {
    run_in(
        campaign,
        spec,
        engine,
        &out.join("runs").join(spec.id.to_string()),
    )
}

/// One run of the campaign, reduced to its row; the emulator writes its run folder in `dir`
/// (the simulator writes nothing).
pub fn run_in(campaign: &Campaign, spec: &RunSpec, engine: Engine, dir: &Path) -> RunResult {
    let (raw, scn) = match campaign.scenario(spec) {
        Ok(x) => x,
        Err(e) => {
            let strategy = campaign
                .scenario_value(spec)
                .ok()
                .and_then(|v| {
                    v.get("controller")
                        .and_then(|c| c.get("strategy"))
                        .and_then(|s| s.as_str().map(String::from))
                })
                .unwrap_or_else(|| "observer".into());
            return RunResult::Invalid {
                strategy,
                error: e.to_string(),
            };
        }
    };
    let strategy = scn.strategy.name().to_string();
    let topology = format!("{:?}", scn.topology_kind).to_lowercase();
    let followers = scn.followers();
    let criteria: Criteria = campaign.criteria;
    let (outcome, diverged) = match engine {
        Engine::Simulator => {
            let (outcome, err) = simulate_outcome(&scn, criteria);
            (outcome, err.map(|e| e.to_string()))
        }
        Engine::EmulatorLockstep => {
            match emulate_in(&raw, dir) {
                Ok(run) => {
                    let complete = run.trajectory.steps() as u64 == scn.timing.steps + 1;
                    let outcome = trajectory_outcome(&scn, &run.trajectory, criteria, complete);
                    let diverged = "the emulated run stopped early (diverged)";
                    (outcome, (!complete).then(|| diverged.into()))
                }
                // A divergence is a result, recorded in the simulator's words.
                Err(EmulatorError::Diverged {
                    divergence,
                    trajectory,
                }) => (
                    trajectory_outcome(&scn, &trajectory, criteria, false),
                    Some(divergence.to_string()),
                ),
                Err(e) => {
                    return RunResult::Failed {
                        strategy,
                        error: error_chain(&e),
                    }
                }
            }
        }
    };
    RunResult::Done {
        strategy,
        topology,
        followers,
        outcome: Box::new(outcome),
        diverged,
    }
}

/// Writes the run's scenario next to `dir` and runs it into `dir` through the lockstep
/// emulator (which keeps the effective scenario in `dir/processes/scenario.toml`; the file
/// stays outside `dir`, which the launcher replaces as a whole).
fn emulate_in(raw: &ScenarioFile, dir: &Path) -> Result<EmulatorRun, EmulatorError> {
    let io = |what: String| move |source| EmulatorError::Io { what, source };
    let file = dir.with_extension("toml");
    if let Some(parent) = file.parent() {
        std::fs::create_dir_all(parent).map_err(io(format!("creating {}", parent.display())))?;
    }
    let text = toml::to_string(raw).map_err(EmulatorError::EncodeScenario)?;
    std::fs::write(&file, text).map_err(io(format!("writing {}", file.display())))?;
    let run = launcher::run(&RunOptions {
        scenario: file.clone(),
        out: dir.to_path_buf(),
        set: Default::default(),
        strategy: None,
        lockstep: true,
        control_rate: None,
        plant_rate: None,
        speed: 1.0,
        busy_poll: false,
        pin: false,
        fifo: None,
        run_id: None,
        external: Vec::new(),
        seat_wait: None,
        progress: false,
        timeout: None,
    });
    let _ = std::fs::remove_file(&file);
    run
}

/// An error and its causes, outermost first, joined by ": " (as a `Failed` row records it).
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}

/// After the runs: adds their timing to campaign.json and rewrites results.csv sorted by run
/// id without duplicates; returns the rows.
pub fn record(
    out: &Path,
    meta: &mut CampaignMeta,
    timing: &CampaignTiming,
) -> Result<Results, CampaignError> {
    meta.wall_s += timing.wall_s;
    meta.timed_runs += timing.runs;
    crate::output::write_json(out, "campaign.json", meta)?;
    let path = out.join("results.csv");
    let (mut all, _) = read_results(&path)?;
    all.sort_dedup();
    results::write_results(&path, &all)?;
    Ok(all)
}

/// Writes summary.json (ending with the provenance keys) and map.svg of `all` into `out`, and
/// the `certified_safe` column of its results.csv from the certificates' `safety`; returns
/// the summary.
pub fn report(
    out: &Path,
    all: &Results,
    meta: &CampaignMeta,
    certificates: &[CertificateFile],
    timing: Option<CampaignTiming>,
    provenance: &Provenance,
) -> Result<CampaignSummary, CampaignError> {
    let criteria = Criteria {
        threshold: meta.threshold,
        window: meta.window,
    };
    let lyapunov = Lyapunov::from_files(certificates)?;
    let safety_files = SafetyFile::from_files(certificates)?;
    // The runs are rebuilt from the folder's campaign.toml (so a merged folder is checked
    // like a campaign's own), read only when a certificate needs them.
    let campaign = if lyapunov.is_empty() && safety_files.is_empty() {
        None
    } else {
        Some(load_campaign(&out.join(DEFINITION_FILE))?)
    };
    let (checks, safety) = match &campaign {
        Some(c) => (
            if lyapunov.is_empty() {
                BTreeMap::new()
            } else {
                check_rows(c, all, &lyapunov)?
            },
            SafetyChecks::new(c, all, safety_files)?,
        ),
        None => (BTreeMap::new(), SafetyChecks::default()),
    };
    let mut all = all.clone();
    if fill_certified_safe(&mut all, &safety.verdicts) {
        results::write_results(&out.join("results.csv"), &all)?;
    }
    let summary = summarise(
        &all,
        &meta.campaign,
        &meta.file,
        &meta.engine,
        meta.planned_runs,
        criteria,
        meta.bins,
        certificates,
        &checks,
        &safety,
        timing,
    )?;
    let map = render_map(&all, meta.bins, certificates, &checks, &safety)?;
    write_reports(out, &summary, &map, provenance)?;
    Ok(summary)
}

/// Folders joined by [`merge`].
pub struct Merged {
    /// Every row, sorted by run id without duplicates.
    pub results: Results,
    /// The joined campaign.json (timing summed, no shard).
    pub meta: CampaignMeta,
    /// The inputs' summed timing.
    pub timing: CampaignTiming,
}

/// Joins the results of shards (or any runs of one campaign) in `dirs` into `out`.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<Merged, CampaignError> {
    let mut merged = Results::default();
    let mut meta: Option<CampaignMeta> = None;
    for d in dirs {
        let path = d.join("results.csv");
        if !path.exists() {
            return Err(CampaignError::Folder(format!(
                "{}: no results.csv",
                d.display()
            )));
        }
        let (res, _) = read_results(&path)?;
        let m = read_meta(&d.join("campaign.json"))
            .map_err(|e| CampaignError::Folder(format!("{}: {e}", d.display())))?;
        require_hashes(d, m.inputs.as_ref())?;
        // The inputs first: their message says which file differs, the columns' does not.
        match &mut meta {
            None => meta = Some(m),
            Some(acc) => add_meta(acc, m, &dirs[0], d)?,
        }
        if merged.header.is_empty() {
            merged.header = res.header.clone();
        } else if merged.header != res.header {
            return Err(CampaignError::Folder(format!(
                "{}: its columns differ from {}: not the same campaign",
                path.display(),
                dirs[0].display()
            )));
        }
        merged.rows.extend(res.rows);
    }
    let Some(mut meta) = meta else {
        return Err(CampaignError::Folder("nothing to merge".into()));
    };
    meta.shard = None;
    merged.sort_dedup();
    std::fs::create_dir_all(out).map_err(|source| CampaignError::CreateFolder {
        path: out.to_path_buf(),
        source,
    })?;
    results::write_results(&out.join("results.csv"), &merged)?;
    crate::output::write_json(out, "campaign.json", &meta)?;
    // Every folder comes from the same inputs (their hashes agree): the first one's base
    // and definition.
    for name in [crate::output::SCENARIO_FILE, DEFINITION_FILE] {
        let from = dirs[0].join(name);
        if from.is_file() {
            let text = std::fs::read_to_string(&from).map_err(|source| CampaignError::Io {
                path: from.clone(),
                source,
            })?;
            crate::output::write_text(out, name, &text)?;
        }
    }
    let timing = CampaignTiming::new(meta.timed_runs, meta.wall_s, 0.0, 0);
    Ok(Merged {
        results: merged,
        meta,
        timing,
    })
}

/// Adds folder `d`'s campaign.json `m` to `acc` (from folder `first`), refusing other input
/// files or another engine. The inputs are compared by content, not by path: shards run on
/// other machines name the same campaign file by other paths.
fn add_meta(
    acc: &mut CampaignMeta,
    m: CampaignMeta,
    first: &Path,
    d: &Path,
) -> Result<(), CampaignError> {
    let (a, b) = (acc.inputs.as_ref(), m.inputs.as_ref());
    check_merge(first, require_hashes(first, a)?, d, require_hashes(d, b)?)?;
    if acc.engine != m.engine || acc.planned_runs != m.planned_runs {
        return Err(CampaignError::Folder(format!(
            "{}: from campaign {} ({}, {} runs), not {} ({}, {} runs)",
            d.display(),
            m.file,
            m.engine,
            m.planned_runs,
            acc.file,
            acc.engine,
            acc.planned_runs
        )));
    }
    acc.wall_s += m.wall_s;
    acc.timed_runs += m.timed_runs;
    Ok(())
}
