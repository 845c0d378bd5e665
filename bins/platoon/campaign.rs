//! `platoon campaign`: runs a campaign file on every core (or through the emulator), one row
//! per finished run appended and flushed at once, resumable and shardable; `merge` joins
//! shards; `replay` runs one row again.

use crate::UserError;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use platoon_emu::campaign::replay::{load_replay, Field, Replay};
use platoon_emu::campaign::results::LEADING;
use platoon_emu::campaign::runner::{self, Engine, Progress, Selection, DEFINITION_FILE};
use platoon_emu::campaign::safety::{SafetyConservatism, SafetySummary};
use platoon_emu::campaign::{
    load_campaign_with, load_certificates, CampaignError, CampaignSummary, CampaignTiming,
};
use platoon_emu::config::effective_text;
use platoon_emu::output::{self, Provenance, RunOrigin, Staging, Summary};
use platoon_emu::sim;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Examples of `platoon campaign --help`.
const CAMPAIGN_EXAMPLES: &str = "\
Examples:
  platoon campaign config/campaign_thesis_grid.toml --out out/grid
  platoon campaign config/campaign_thesis_grid.toml --out out/grid --set scenario.duration=30
  platoon campaign config/campaign_thesis_grid.toml --out out/s1 --shard 1/2   # then 2/2, merge
  platoon campaign merge out/s1 out/s2 --out out/grid
  platoon campaign replay out/grid 17 --out out/run17

An --out that exists is replaced when the campaign has finished (--resume continues it in
place instead); a folder that is not a platoon output folder is refused.";

/// `platoon campaign FILE --out DIR ...`, `platoon campaign merge DIR... --out DIR` or
/// `platoon campaign replay DIR RUN_ID`.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, after_help = CAMPAIGN_EXAMPLES)]
pub struct CampaignCmd {
    #[command(subcommand)]
    action: Option<Action>,
    /// Campaign file (TOML).
    #[arg(value_name = "FILE")]
    file: Option<PathBuf>,
    /// Set a key of the base scenario after the file's `[set]`, before the axes (the dotted
    /// keys and TOML values of `platoon sim --set`); repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Output folder (results.csv, summary.json, map.svg, campaign.toml).
    #[arg(long, value_name = "DIR", default_value = "out/campaign")]
    out: PathBuf,
    /// Run at most the first N runs of the campaign.
    #[arg(long, value_name = "N")]
    runs: Option<u64>,
    /// Worker threads (default: every core; 1 with --emulate).
    #[arg(long, value_name = "N")]
    jobs: Option<usize>,
    /// Keep the rows already in results.csv and run only the missing ones.
    #[arg(long)]
    resume: bool,
    /// Run only shard K of N (run ids with id % N == K - 1), e.g. 2/4.
    #[arg(long, value_name = "K/N")]
    shard: Option<String>,
    /// Run every point through the multi-process emulator (lockstep) instead of the simulator.
    #[arg(long)]
    emulate: bool,
    /// certificate.json of `platoon analyze` (repeatable): boundary on the map, soundness count.
    #[arg(long, value_name = "FILE")]
    certificate: Vec<PathBuf>,
}

#[derive(Subcommand)]
enum Action {
    /// Joins the results of shards (or any runs of one campaign) into one folder.
    #[command(after_help = "Example:\n  platoon campaign merge out/s1 out/s2 --out out/grid")]
    Merge {
        /// Output folders of the shards.
        #[arg(required = true, value_name = "DIR")]
        dirs: Vec<PathBuf>,
        /// Merged output folder.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// certificate.json files, as for a campaign.
        #[arg(long, value_name = "FILE")]
        certificate: Vec<PathBuf>,
    },
    /// Runs one row of a campaign folder again from that folder alone, writes its run
    /// folder and checks that every column equals the stored row (exit 1 if not).
    #[command(after_help = "Example:\n  platoon campaign replay out/grid 17 --out out/run17")]
    Replay {
        /// A campaign output folder (holding campaign.toml, campaign.json, results.csv).
        #[arg(value_name = "DIR")]
        dir: PathBuf,
        /// The row's run id (column run_id of results.csv).
        #[arg(value_name = "RUN_ID")]
        run_id: u64,
        /// Run folder of the replayed run (trajectory.csv, summary.json, scenario.toml, ...).
        #[arg(long, value_name = "DIR", default_value = "out/replay")]
        out: PathBuf,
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
    match cmd.action {
        Some(Action::Merge {
            dirs,
            out,
            certificate,
        }) => return merge(&dirs, &out, &certificate),
        Some(Action::Replay { dir, run_id, out }) => return replay(&dir, run_id, &out),
        None => {}
    }
    let file = cmd.file.clone().ok_or_else(|| {
        UserError("missing the campaign file: platoon campaign FILE --out DIR".into())
    })?;
    let set = crate::set_overrides(&cmd.set)?;
    let campaign = load_campaign_with(&file, &set).map_err(user)?;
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
    // Every point's scenario is built and validated before any folder is touched.
    campaign
        .check_runs(&runner::selected_ids(&campaign, &selection))
        .map_err(|e| user(e.into()))?;
    // A fresh folder is written in place (an interrupted campaign resumes there); one that
    // exists is replaced only when the new campaign has finished.
    let staging = if !cmd.resume && occupied(&cmd.out) {
        Some(Staging::begin(&cmd.out).map_err(crate::output_error)?)
    } else {
        None
    };
    let out = staging.as_ref().map_or(cmd.out.as_path(), Staging::path);
    let done = run_campaign(
        &campaign,
        out,
        engine,
        &selection,
        &cmd,
        &provenance,
        &certificates,
    );
    let summary = match staging {
        Some(s) => crate::settle(s, &cmd.out, done)?,
        None => done?,
    };
    print_summary(&cmd.out, &summary);
    Ok(())
}

/// `out` exists and is not an empty folder.
fn occupied(out: &Path) -> bool {
    match std::fs::read_dir(out) {
        Ok(mut entries) => entries.next().is_some(),
        Err(_) => std::fs::symlink_metadata(out).is_ok(),
    }
}

/// Plans, runs and reports the campaign into `out`.
fn run_campaign(
    campaign: &platoon_emu::campaign::Campaign,
    out: &Path,
    engine: Engine,
    selection: &Selection,
    cmd: &CampaignCmd,
    provenance: &Provenance,
    certificates: &[platoon_emu::analysis::certificate::CertificateFile],
) -> Result<CampaignSummary> {
    let mut plan = runner::plan(campaign, out, engine, selection).map_err(user)?;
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
        campaign,
        todo,
        jobs,
        engine,
        out,
        &mut plan.writer,
        &mut on_row,
    );
    if !plan.todo.is_empty() && std::io::stderr().is_terminal() {
        eprintln!();
    }
    let timing = executed.map_err(user)?;
    let all = runner::record(out, &mut plan.meta, &timing).map_err(user)?;
    let summary = runner::report(
        out,
        &all,
        &plan.meta,
        certificates,
        Some(timing),
        provenance,
    )
    .map_err(user)?;
    Ok(summary)
}

/// The progress: on a terminal a bar redrawn at most every 250 ms and at the last run;
/// otherwise (a log file) one line per tenth of the runs, never a `\r`.
fn progress_printer() -> impl FnMut(Progress) {
    let terminal = std::io::stderr().is_terminal();
    let mut last = Instant::now() - Duration::from_secs(1);
    let mut tenths = 0;
    move |p| {
        if terminal {
            if last.elapsed() >= Duration::from_millis(250) || p.done == p.total {
                last = Instant::now();
                progress(p, "\r", "");
            }
            return;
        }
        let now = (10 * p.done).checked_div(p.total).unwrap_or(10);
        if now > tenths {
            tenths = now;
            progress(p, "", "\n");
        }
    }
}

/// One progress line, between `start` and `end`.
fn progress(p: Progress, start: &str, end: &str) {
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
        "{start}[{}{}] {done}/{total} runs  {rate:.0} runs/s  ETA {}  ({errors} not ok)   {end}",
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
                    ", {} inside the certified region: {} V-checked, {} above their certificate's V bound{}; {} not converged by the end (descriptive), {} with a collision",
                    x.inside,
                    x.v_checked,
                    x.v_violations,
                    if x.v_unchecked > 0 {
                        format!(", {} unchecked", x.v_unchecked)
                    } else {
                        String::new()
                    },
                    x.inside_not_converged,
                    x.inside_collisions
                ))
                .unwrap_or_default()
        );
        if let Some(x) = &s.safety {
            print_safety(x, s.safety_conservatism.as_ref());
        }
    }
    if let Some(t) = &summary.timing {
        print_timing(t);
    }
    if let Some(n) = summary.soundness_count {
        outln!("  soundness count (certified runs above a certificate's V bound): {n}");
    }
    if let Some(n) = summary.safety_soundness_count {
        outln!("  safety soundness count (certified runs above their peak bound): {n}");
    }
    outln!(
        "  outputs in {} (results.csv, summary.json, map.svg)",
        out.display()
    );
}

/// One strategy's runs against its certificate's peak bound.
fn print_safety(x: &SafetySummary, c: Option<&SafetyConservatism>) {
    if let Some(why) = &x.none {
        outln!("    safety: no peak bound ({why})");
        return;
    }
    let ratio = |r: &Option<f64>| r.map_or("-".to_string(), |r| format!("{r:.2}"));
    outln!(
        "    safety: {} runs inside the certified class ({} in formation, {} from the certified start; {} certified safe), {} outside ({}); {} above their bound, {} with a collision; realised max |e_i| {:.3?} m against {:.3?} m (formation); conservatism {} (overall {})",
        x.inside,
        x.inside_formation,
        x.inside_certified_start,
        x.certified_safe,
        x.outside,
        x.outside_by_reason
            .iter()
            .map(|(k, n)| format!("{n}: {k}"))
            .collect::<Vec<_>>()
            .join(", "),
        x.violations,
        x.inside_collisions,
        x.realised_max_spacing_error,
        x.forced_max_spacing_error,
        c.map_or("-".into(), |c| c.per_follower.iter().map(ratio).collect::<Vec<_>>().join(" / ")),
        c.map_or("-".into(), |c| ratio(&c.overall)),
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

/// `platoon campaign merge DIR... --out OUT`: written next to OUT, moved in place when done.
fn merge(dirs: &[PathBuf], out: &Path, certificate: &[PathBuf]) -> Result<()> {
    let certificates = load_certificates(certificate).map_err(user)?;
    let provenance = merged_provenance(dirs)?;
    let staging = Staging::begin(out).map_err(crate::output_error)?;
    let dir = staging.path();
    let written = runner::merge(dirs, dir).and_then(|merged| {
        runner::report(
            dir,
            &merged.results,
            &merged.meta,
            &certificates,
            Some(merged.timing),
            &provenance,
        )
    });
    let summary = crate::settle(staging, out, written.map_err(user))?;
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

/// `platoon campaign replay DIR RUN_ID --out OUT`: the row run again; exit 1 if any column
/// differs from the stored one.
fn replay(dir: &Path, run_id: u64, out: &Path) -> Result<()> {
    let r = load_replay(dir, run_id).map_err(user)?;
    let values: Vec<String> = r
        .campaign
        .axes
        .iter()
        .zip(&r.spec.values)
        .map(|(a, v)| format!("{} = {v}", a.key))
        .collect();
    outln!(
        "campaign {}, run {} (point {}, repeat {}, seed {}), engine {}: {}",
        r.campaign.name,
        run_id,
        r.spec.point,
        r.spec.repeat,
        r.spec.seed,
        r.engine.name(),
        values.join(", ")
    );
    let fields = match r.engine {
        // The emulator writes its run folder itself (in `out`, replaced when it has finished).
        Engine::EmulatorLockstep => r.run(out).1,
        Engine::Simulator => {
            let fields = r.run(out).1;
            write_sim_folder(&r, dir, out)?;
            fields
        }
    };
    print_fields(&fields);
    let differ: Vec<&str> = fields
        .iter()
        .filter(|f| !f.matches())
        .map(|f| f.column.as_str())
        .collect();
    outln!("  run folder in {}", out.display());
    if !differ.is_empty() {
        anyhow::bail!(
            "the replay of run {run_id} differs from {}/results.csv in {} column(s): {}",
            dir.display(),
            differ.len(),
            differ.join(", ")
        );
    }
    outln!(
        "replay matches results.csv exactly ({} columns)",
        fields.len()
    );
    Ok(())
}

/// The columns after the run's place (id, point, repeat, seed): replayed value, and the
/// stored one where it differs.
fn print_fields(fields: &[Field]) {
    let width = fields.iter().map(|f| f.column.len()).max().unwrap_or(0);
    for f in fields.iter().skip(LEADING.len()) {
        if f.matches() {
            outln!("  {:width$}  {}", f.column, f.replayed);
        } else {
            outln!(
                "  {:width$}  {}   DIFFERS: stored {}",
                f.column,
                f.replayed,
                f.stored
            );
        }
    }
}

/// The run folder of a simulated row, as `platoon sim` writes it (a diverged run has no
/// complete trajectory: no folder, said on stderr).
fn write_sim_folder(r: &Replay, dir: &Path, out: &Path) -> Result<()> {
    let file = format!("{} [run {}]", r.campaign.file, r.spec.id);
    let (raw, scn) = r.campaign.scenario(&r.spec)?;
    let run = match sim::simulate(&scn) {
        Ok(run) => run,
        Err(e) => {
            eprintln!("no run folder written: {e}");
            return Ok(());
        }
    };
    let origin = RunOrigin {
        scenario_toml: effective_text(&raw, &file)?,
        provenance: Provenance::capture(Some(&dir.join(DEFINITION_FILE)))?,
    };
    let staging = Staging::begin(out).map_err(crate::output_error)?;
    let summary = Summary::new(&scn, &run.metrics, &run.trajectory, "sim");
    let written = output::write_run(staging.path(), &scn, &run.trajectory, &summary, &origin)
        .with_context(|| format!("writing {}", out.display()));
    crate::settle(staging, out, written).map(|_| ())
}
