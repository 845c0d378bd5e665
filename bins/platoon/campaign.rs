//! `platoon campaign`: runs a campaign file on every core (or through the emulator), one row
//! per finished run appended and flushed at once, resumable and shardable; `merge` joins shards.

use crate::UserError;
use anyhow::Result;
use clap::{Args, Subcommand};
use platoon_emu::campaign::runner::{self, Engine, Progress, Selection};
use platoon_emu::campaign::{
    load_campaign, load_certificates, CampaignError, CampaignSummary, CampaignTiming,
};
use platoon_emu::output::Provenance;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// `platoon campaign FILE --out DIR ...` or `platoon campaign merge DIR... --out DIR`.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct CampaignCmd {
    #[command(subcommand)]
    action: Option<Action>,
    /// Campaign file (TOML).
    file: Option<PathBuf>,
    /// Output folder (results.csv, summary.json, map.svg).
    #[arg(long, default_value = "out/campaign")]
    out: PathBuf,
    /// Run at most the first N runs of the campaign.
    #[arg(long)]
    runs: Option<u64>,
    /// Worker threads (default: every core; 1 with --emulate).
    #[arg(long)]
    jobs: Option<usize>,
    /// Keep the rows already in results.csv and run only the missing ones.
    #[arg(long)]
    resume: bool,
    /// Run only shard k of n (run ids with id % n == k - 1), e.g. 2/4.
    #[arg(long)]
    shard: Option<String>,
    /// Run every point through the multi-process emulator (lockstep) instead of the simulator.
    #[arg(long)]
    emulate: bool,
    /// certificate.json of `platoon analyze` (repeatable): boundary on the map, soundness count.
    #[arg(long)]
    certificate: Vec<PathBuf>,
}

#[derive(Subcommand)]
enum Action {
    /// Joins the results of shards (or any runs of one campaign) into one folder.
    Merge {
        /// Output folders of the shards.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Merged output folder.
        #[arg(long)]
        out: PathBuf,
        /// certificate.json files, as for a campaign.
        #[arg(long)]
        certificate: Vec<PathBuf>,
    },
}

/// Campaign errors the user must fix exit with code 2, like scenario errors.
fn user(e: CampaignError) -> anyhow::Error {
    match e {
        CampaignError::Config(c) => c.into(),
        CampaignError::Certificate { .. }
        | CampaignError::Results { .. }
        | CampaignError::Folder(_) => UserError(e.to_string()).into(),
        other => other.into(),
    }
}

fn parse_shard(s: &str) -> Result<(u64, u64)> {
    let bad = || UserError(format!("--shard {s}: expected k/n with 1 <= k <= n"));
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (u64, u64) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || k == 0 || k > n {
        return Err(bad().into());
    }
    Ok((k, n))
}

/// Entry point of the subcommand.
pub fn run(cmd: CampaignCmd) -> Result<()> {
    if let Some(Action::Merge {
        dirs,
        out,
        certificate,
    }) = cmd.action
    {
        return merge(&dirs, &out, &certificate);
    }
    let file = cmd.file.clone().ok_or_else(|| {
        UserError("missing the campaign file: platoon campaign FILE --out DIR".into())
    })?;
    let campaign = load_campaign(&file).map_err(user)?;
    // The scenario of the runs: the base file, or the campaign file holding an inline base.
    let scenario = campaign
        .inputs
        .base
        .as_ref()
        .map_or_else(|| file.clone(), |b| PathBuf::from(&b.file));
    let provenance = Provenance::capture(Some(&scenario))?;
    let shard = cmd.shard.as_deref().map(parse_shard).transpose()?;
    if cmd.jobs == Some(0) {
        return Err(UserError("--jobs must be at least 1".into()).into());
    }
    let certificates = load_certificates(&cmd.certificate).map_err(user)?;
    let engine = if cmd.emulate {
        Engine::EmulatorLockstep
    } else {
        Engine::Simulator
    };
    let selection = Selection {
        runs: cmd.runs,
        shard,
        resume: cmd.resume,
    };
    let out = &cmd.out;
    let mut plan = runner::plan(&campaign, out, engine, &selection).map_err(user)?;
    let jobs = cmd.jobs.unwrap_or_else(|| engine.default_jobs());
    eprintln!(
        "campaign {}: {} runs planned, {} already done, {} to run on {} thread(s) ({})",
        campaign.name,
        campaign.total_runs(),
        plan.done,
        plan.todo.len(),
        jobs,
        engine.name()
    );
    let mut on_row = progress_printer();
    let todo = &plan.todo;
    let executed = runner::execute(
        &campaign,
        todo,
        jobs,
        engine,
        out,
        &mut plan.writer,
        &mut on_row,
    );
    if !plan.todo.is_empty() {
        eprintln!();
    }
    let timing = executed.map_err(user)?;
    let all = runner::record(out, &mut plan.meta, &timing).map_err(user)?;
    let summary = runner::report(
        out,
        &all,
        &plan.meta,
        &certificates,
        Some(timing),
        &provenance,
    )
    .map_err(user)?;
    print_summary(out, &summary);
    Ok(())
}

/// The progress bar, redrawn at most every 250 ms and at the last run.
fn progress_printer() -> impl FnMut(Progress) {
    let mut last = Instant::now() - Duration::from_secs(1);
    move |p| {
        if last.elapsed() >= Duration::from_millis(250) || p.done == p.total {
            last = Instant::now();
            progress(p);
        }
    }
}

fn progress(p: Progress) {
    let (done, total, errors) = (p.done, p.total, p.not_ok);
    let secs = p.elapsed.as_secs_f64();
    let rate = if secs > 0.0 { done as f64 / secs } else { 0.0 };
    let eta = if rate > 0.0 {
        (total - done) as f64 / rate
    } else {
        0.0
    };
    let width = 30;
    let filled = (width * done).checked_div(total).unwrap_or(width);
    let mut err = std::io::stderr().lock();
    let _ = write!(
        err,
        "\r[{}{}] {done}/{total} runs  {rate:.0} runs/s  ETA {}  ({errors} not ok)   ",
        "#".repeat(filled),
        "-".repeat(width - filled),
        fmt_secs(eta)
    );
    let _ = err.flush();
}

fn fmt_secs(s: f64) -> String {
    let s = s.round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// Prints the campaign's counts, per-strategy figures and timing.
fn print_summary(out: &Path, summary: &CampaignSummary) {
    let c = &summary.counts;
    outln!(
        "{}: {} rows ({} ok, {} diverged, {} invalid, {} failed), {} converged, {} with collisions",
        summary.campaign,
        c.runs,
        c.ok,
        c.diverged,
        c.invalid,
        c.failed,
        c.converged,
        c.collisions
    );
    for (name, s) in &summary.strategies {
        outln!(
            "  {name}: {} runs, {} converged, {} collisions{}",
            s.runs,
            s.converged,
            s.collisions,
            s.soundness
                .as_ref()
                .map(|x| format!(
                    ", {} inside the certified region: {} with a non-converging error, {} with a collision",
                    x.inside, x.inside_not_converged, x.inside_collisions
                ))
                .unwrap_or_default()
        );
    }
    if let Some(t) = &summary.timing {
        print_timing(t);
    }
    if let Some(n) = summary.soundness_count {
        outln!("  soundness count (certified, tracking error not converged): {n}");
    }
    outln!(
        "  outputs in {} (results.csv, summary.json, map.svg)",
        out.display()
    );
}

fn print_timing(t: &CampaignTiming) {
    outln!(
        "  {} runs in {:.2} s: {:.0} runs/s on {} thread(s), {:.2} CPU s ({:.2} ms per run)",
        t.runs,
        t.wall_s,
        t.runs_per_s,
        t.jobs,
        t.cpu_s,
        if t.runs > 0 {
            1e3 * t.cpu_s / t.runs as f64
        } else {
            0.0
        }
    );
}

fn merge(dirs: &[PathBuf], out: &Path, certificate: &[PathBuf]) -> Result<()> {
    let certificates = load_certificates(certificate).map_err(user)?;
    let merged = runner::merge(dirs, out).map_err(user)?;
    let provenance = merged_provenance(dirs)?;
    let summary = runner::report(
        out,
        &merged.results,
        &merged.meta,
        &certificates,
        Some(merged.timing),
        &provenance,
    )
    .map_err(user)?;
    print_summary(out, &summary);
    Ok(())
}

/// The provenance of `merge`: this command's, with the scenario file and hash the first
/// folder's summary.json names (the files need not exist here; every folder's inputs agree).
fn merged_provenance(dirs: &[PathBuf]) -> Result<Provenance> {
    let mut p = Provenance::capture(None)?;
    let first = dirs
        .first()
        .and_then(|d| std::fs::read_to_string(d.join("summary.json")).ok())
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    if let Some(s) = first {
        let text = |k: &str| s[k].as_str().map(str::to_string);
        p.scenario_file = text("scenario_file");
        p.scenario_sha256 = text("scenario_sha256");
    }
    Ok(p)
}
