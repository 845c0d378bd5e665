//! `platoon campaign`: runs a campaign file on every core (or through the emulator), one row
//! per finished run appended and flushed at once, resumable and shardable; `merge` joins shards.

use crate::UserError;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use platoon_emu::analysis::certificate::CertificateFile;
use platoon_emu::campaign::{
    self, load_campaign, load_certificates, read_results, render_map, results, summarise, Campaign,
    CampaignError, CampaignMeta, Criteria, Results, RowWriter, RunResult, RunSpec,
};
use platoon_emu::emulator::launcher::{self, RunOptions};
use platoon_emu::emulator::report::process_cpu_us;
use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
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
        CampaignError::Certificate { .. } | CampaignError::Results { .. } => {
            UserError(e.to_string()).into()
        }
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
    let shard = cmd.shard.as_deref().map(parse_shard).transpose()?;
    if cmd.jobs == Some(0) {
        return Err(UserError("--jobs must be at least 1".into()).into());
    }
    let certificates = load_certificates(&cmd.certificate).map_err(user)?;
    let total = campaign.total_runs();
    let cap = cmd.runs.map_or(total, |r| r.min(total));
    let ids: Vec<u64> = (0..cap)
        .filter(|id| shard.is_none_or(|(k, n)| id % n == k - 1))
        .collect();

    let out = &cmd.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("results.csv");
    let header = results::header(&campaign);
    let engine = if cmd.emulate {
        "emulator-lockstep"
    } else {
        "sim"
    };
    let meta_path = out.join("campaign.json");
    let mut meta = CampaignMeta {
        campaign: campaign.name.clone(),
        file: campaign.file.clone(),
        engine: engine.into(),
        planned_runs: total,
        threshold: campaign.criteria.threshold,
        window: campaign.criteria.window,
        bins: campaign.bins,
        shard,
        wall_s: 0.0,
        timed_runs: 0,
    };
    let (done, keep) = if path.exists() {
        if !cmd.resume {
            return Err(UserError(format!(
                "{} exists: pass --resume to continue it, or choose another --out",
                path.display()
            ))
            .into());
        }
        let (res, keep) = read_results(&path).map_err(user)?;
        if res.header != header {
            return Err(UserError(format!(
                "{}: written by a different campaign (its columns differ); choose another --out",
                path.display()
            ))
            .into());
        }
        if let Ok(old) = read_meta(&meta_path) {
            if old.engine != engine {
                return Err(UserError(format!(
                    "{}: was run with engine {}, not {engine}",
                    out.display(),
                    old.engine
                ))
                .into());
            }
            meta.wall_s = old.wall_s;
            meta.timed_runs = old.timed_runs;
        }
        let done: HashSet<u64> = res.rows.iter().map(|r| res.id(r)).collect();
        (done, Some(keep))
    } else {
        (HashSet::new(), None)
    };
    let todo: Vec<u64> = ids.into_iter().filter(|id| !done.contains(id)).collect();
    let mut writer = RowWriter::open(&path, &header, keep).map_err(user)?;
    platoon_emu::output::write_json(out, "campaign.json", &meta)?;

    let jobs = cmd.jobs.unwrap_or_else(|| {
        if cmd.emulate {
            1
        } else {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        }
    });
    eprintln!(
        "campaign {}: {} runs planned, {} already done, {} to run on {} thread(s) ({engine})",
        campaign.name,
        total,
        done.len(),
        todo.len(),
        jobs
    );
    let started = Instant::now();
    let cpu0 = process_cpu_us();
    let finished = execute(&campaign, &todo, jobs, cmd.emulate, out, &mut writer)?;
    let wall = started.elapsed().as_secs_f64();
    let cpu = process_cpu_us().saturating_sub(cpu0) as f64 * 1e-6;
    meta.wall_s += wall;
    meta.timed_runs += finished;
    platoon_emu::output::write_json(out, "campaign.json", &meta)?;

    let (mut all, _) = read_results(&path).map_err(user)?;
    all.sort_dedup();
    results::write_results(&path, &all).map_err(user)?;
    let timing = campaign::report::Timing {
        runs: finished,
        wall_s: wall,
        runs_per_s: if wall > 0.0 {
            finished as f64 / wall
        } else {
            0.0
        },
        cpu_s: cpu,
        jobs,
    };
    report(out, &all, &meta, &certificates, Some(timing))
}

fn read_meta(path: &Path) -> Result<CampaignMeta> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Runs `todo` on `jobs` threads; the calling thread writes rows as they finish.
fn execute(
    campaign: &Campaign,
    todo: &[u64],
    jobs: usize,
    emulate: bool,
    out: &Path,
    writer: &mut RowWriter,
) -> Result<usize> {
    let next = AtomicUsize::new(0);
    let (tx, rx) = crossbeam::channel::bounded::<(String, bool)>(1024);
    let mut written = 0usize;
    let mut errors = 0usize;
    let started = Instant::now();
    let result = std::thread::scope(|s| -> Result<()> {
        for _ in 0..jobs.min(todo.len().max(1)) {
            let tx = tx.clone();
            let next = &next;
            s.spawn(move || loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&id) = todo.get(i) else { break };
                let spec = campaign.run(id);
                let res = run_one(campaign, &spec, emulate, out);
                let ok = matches!(&res, RunResult::Done { diverged: None, .. });
                if tx.send((results::format_row(&spec, &res), ok)).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        let mut last = Instant::now() - Duration::from_secs(1);
        for (line, ok) in rx.iter() {
            if let Err(e) = writer.write(&line) {
                // Stop handing out work; the workers finish their current run and exit.
                next.store(todo.len(), Ordering::Relaxed);
                return Err(user(e));
            }
            written += 1;
            errors += usize::from(!ok);
            if last.elapsed() >= Duration::from_millis(250) || written == todo.len() {
                last = Instant::now();
                progress(written, todo.len(), errors, started.elapsed());
            }
        }
        Ok(())
    });
    if !todo.is_empty() {
        eprintln!();
    }
    result?;
    Ok(written)
}

fn progress(done: usize, total: usize, errors: usize, elapsed: Duration) {
    let secs = elapsed.as_secs_f64();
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

fn run_one(campaign: &Campaign, spec: &RunSpec, emulate: bool, out: &Path) -> RunResult {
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
    if !emulate {
        let (outcome, err) = campaign::simulate_outcome(&scn, criteria);
        return RunResult::Done {
            strategy,
            topology,
            followers,
            outcome,
            diverged: err.map(|e| e.to_string()),
        };
    }
    let dir = out.join("runs").join(spec.id.to_string());
    let emulated = (|| -> Result<_> {
        std::fs::create_dir_all(&dir)?;
        let file = dir.join("scenario.toml");
        std::fs::write(&file, toml::to_string(&raw)?)?;
        let run = launcher::run(&RunOptions {
            scenario: file,
            out: dir.clone(),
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
            progress: false,
        })?;
        Ok(run)
    })();
    match emulated {
        Ok(run) => {
            let complete = run.trajectory.steps() as u64 == scn.timing.steps + 1;
            let outcome = campaign::trajectory_outcome(&scn, &run.trajectory, criteria, complete);
            RunResult::Done {
                strategy,
                topology,
                followers,
                outcome,
                diverged: (!complete).then(|| "the emulated run stopped early (diverged)".into()),
            }
        }
        Err(e) => RunResult::Failed {
            strategy,
            error: format!("{e:#}"),
        },
    }
}

fn report(
    out: &Path,
    all: &Results,
    meta: &CampaignMeta,
    certificates: &[CertificateFile],
    timing: Option<campaign::report::Timing>,
) -> Result<()> {
    let criteria = Criteria {
        threshold: meta.threshold,
        window: meta.window,
    };
    let summary = summarise(
        all,
        &meta.campaign,
        &meta.file,
        &meta.engine,
        meta.planned_runs,
        criteria,
        meta.bins,
        certificates,
        timing,
    )
    .map_err(user)?;
    let map = render_map(all, meta.bins, certificates).map_err(user)?;
    campaign::report::write_reports(out, &summary, &map).map_err(user)?;
    let c = &summary.counts;
    println!(
        "{}: {} rows ({} ok, {} diverged, {} invalid, {} failed), {} converged, {} with collisions",
        summary.campaign, c.runs, c.ok, c.diverged, c.invalid, c.failed, c.converged, c.collisions
    );
    for (name, s) in &summary.strategies {
        println!(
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
    if let Some(t) = timing {
        println!(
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
    if let Some(n) = summary.soundness_count {
        println!("  soundness count (certified, tracking error not converged): {n}");
    }
    println!(
        "  outputs in {} (results.csv, summary.json, map.svg)",
        out.display()
    );
    Ok(())
}

fn merge(dirs: &[PathBuf], out: &Path, certificate: &[PathBuf]) -> Result<()> {
    let certificates = load_certificates(certificate).map_err(user)?;
    let mut merged = Results::default();
    let mut meta: Option<CampaignMeta> = None;
    for d in dirs {
        let path = d.join("results.csv");
        if !path.exists() {
            return Err(UserError(format!("{}: no results.csv", d.display())).into());
        }
        let (res, _) = read_results(&path).map_err(user)?;
        let m = read_meta(&d.join("campaign.json"))
            .map_err(|e| UserError(format!("{}: {e:#}", d.display())))?;
        if merged.header.is_empty() {
            merged.header = res.header.clone();
        } else if merged.header != res.header {
            return Err(UserError(format!(
                "{}: its columns differ from {}: not the same campaign",
                path.display(),
                dirs[0].display()
            ))
            .into());
        }
        match &mut meta {
            None => meta = Some(m),
            Some(acc) => {
                if acc.file != m.file
                    || acc.engine != m.engine
                    || acc.planned_runs != m.planned_runs
                {
                    return Err(UserError(format!(
                        "{}: from campaign {} ({}), not {} ({})",
                        d.display(),
                        m.file,
                        m.engine,
                        acc.file,
                        acc.engine
                    ))
                    .into());
                }
                acc.wall_s += m.wall_s;
                acc.timed_runs += m.timed_runs;
            }
        }
        merged.rows.extend(res.rows);
    }
    let Some(mut meta) = meta else {
        return Err(UserError("nothing to merge".into()).into());
    };
    meta.shard = None;
    merged.sort_dedup();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    results::write_results(&out.join("results.csv"), &merged).map_err(user)?;
    platoon_emu::output::write_json(out, "campaign.json", &meta)?;
    let timing = campaign::report::Timing {
        runs: meta.timed_runs,
        wall_s: meta.wall_s,
        runs_per_s: if meta.wall_s > 0.0 {
            meta.timed_runs as f64 / meta.wall_s
        } else {
            0.0
        },
        cpu_s: 0.0,
        jobs: 0,
    };
    report(out, &merged, &meta, &certificates, Some(timing))
}
