//! `platoon`: the command-line front end (sim, run, synth, analyze, campaign, bench, clean).

// First, so that every module below can print with `out!`/`outln!`.
#[macro_use]
mod console;

mod campaign;

mod analysis;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use platoon_emu::config::{
    effective_scenario, effective_text, parse_assignment, ConfigError, Overrides, RunOverrides,
};
use platoon_emu::core::Strategy;
use platoon_emu::emulator::launcher::{self, RunOptions};
use platoon_emu::emulator::EmulatorError;
use platoon_emu::output::compare_figure::{self, CompareColumn};
use platoon_emu::output::{self, BandCheck, OutputError, Provenance, RunOrigin, Staging, Summary};
use platoon_emu::sim;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

mod bench;

/// The exit codes, as `--help` shows them (docs/cli.md has the same table).
const EXIT_CODES: &str = "\
Exit codes:
  0  done as asked (for `sim`, also when the platoon collided: a collision is a result)
  1  `run` completed with faults (a process lost), or ended early (interrupted, --timeout,
     plant lost), or the closed loop diverged; `campaign replay` found a row that differs;
     or another failure; one line on stderr says why
  2  bad input or usage: a flag, a scenario or campaign key (named in the message)
  3  `run` could not start: shared memory, permissions, a process that did not come up,
     or the run id in use by a live run";

/// Examples of `platoon sim --help`.
const SIM_EXAMPLES: &str = "\
Examples:
  platoon sim config/thesis_case2.toml --out out/sim
  platoon sim config/thesis_case2.toml --compare zero,observer --out out/cmp
  platoon sim config/thesis_case1.toml --set attack.windows=[[5.0,9.0]] --duration 20";

/// Examples and exit codes of `platoon run --help`.
const RUN_HELP: &str = "\
Examples:
  platoon run config/thesis_case2.toml --out out/rt
  platoon run config/thesis_case2.toml --lockstep --out out/lock    # equals `platoon sim`
  platoon run config/thesis_case2.toml --control-rate 1000 --fifo 50 --pin --out out/1k
  platoon run config/thesis_case1.toml --lockstep --external 2 --out out/seat

Exit codes:
  0  done as asked
  1  completed with faults (a process lost), or ended early (interrupted, --timeout, plant
     lost), or the closed loop diverged; one line on stderr says why
  2  bad input or usage: a flag, a scenario key (named in the message)
  3  could not start: shared memory, permissions, a process that did not come up, or the
     run id in use by a live run";

/// Examples of `platoon synth --help`.
const SYNTH_EXAMPLES: &str = "\
Examples:
  platoon synth config/thesis_case2.toml --out out/synth --write-scenario out/synth/scenario.toml
  platoon synth config/thesis_case1.toml --maximize-tolerance --frequency 0.2 --out out/codesign";

/// Examples of `platoon analyze --help`.
const ANALYZE_EXAMPLES: &str = "\
Examples:
  platoon analyze config/thesis_case2.toml --out out/cert
  platoon analyze config/thesis_case1.toml --strategy zero,observer --out out/cert
  platoon analyze config/thesis_case1.toml --strategy all --set platoon.topology=pf";

/// The workflow, on `platoon --help`.
const OVERVIEW: &str = "\
Secure platooning under DoS: simulate, emulate, synthesise, certify.

A study in the order of the subcommands: sim (offline, milliseconds), run (the multi-process
emulator), synth (gains), analyze (certified DoS tolerance), campaign (sweeps), bench, clean.
Every subcommand's --help has examples; docs/ in the repository has the rest.

Example:
  platoon sim config/thesis_case2.toml --compare zero,observer --out out/cmp";

#[derive(Parser)]
#[command(
    name = "platoon",
    version,
    about = "Secure platooning under DoS: simulate, emulate, synthesise, certify",
    long_about = OVERVIEW,
    after_help = EXIT_CODES
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Offline simulation of a scenario (milliseconds per run).
    #[command(after_help = SIM_EXAMPLES)]
    Sim {
        /// Scenario file (TOML).
        #[arg(value_name = "SCENARIO")]
        scenario: PathBuf,
        #[command(flatten)]
        set: ScenarioSet,
        /// Output folder (replaced as a whole when the run has finished).
        #[arg(long, value_name = "DIR", default_value = "out/sim")]
        out: PathBuf,
        /// Override `[controller] strategy`: zero, hold, predict or observer.
        #[arg(long, value_name = "STRATEGY")]
        strategy: Option<String>,
        /// Run several strategies side by side, e.g. `zero,observer`, or `all`.
        #[arg(long, value_name = "STRATEGY,...", value_delimiter = ',')]
        compare: Vec<String>,
        /// A certificate.json with `safety` (`platoon analyze --accel-bound`): spacing.svg draws
        /// each follower's certified band and summary.json says whether the run stayed inside.
        #[arg(long, value_name = "FILE")]
        certificate: Option<PathBuf>,
    },
    /// Multi-process emulation over iceoryx2 shared memory (real time or lockstep).
    #[command(after_help = RUN_HELP)]
    Run(RunArgs),
    /// Synthesise K and G by SDPs (gains.json; optionally a scenario with them).
    #[command(after_help = SYNTH_EXAMPLES)]
    Synth {
        /// Scenario file (TOML).
        #[arg(value_name = "SCENARIO")]
        scenario: PathBuf,
        #[command(flatten)]
        set: ScenarioSet,
        /// Output folder.
        #[arg(long, value_name = "DIR", default_value = "out/synth")]
        out: PathBuf,
        /// Bound on |K| (default 6, the thesis's order of magnitude).
        #[arg(long, value_name = "BOUND")]
        gain_bound: Option<f64>,
        /// Bound on |G| (default 6).
        #[arg(long, value_name = "BOUND")]
        observer_gain_bound: Option<f64>,
        /// Also write the scenario with the synthesised gains to this file.
        #[arg(long, value_name = "FILE")]
        write_scenario: Option<PathBuf>,
        /// Co-design: pick |K|, |G| bounds and radar poles from a small grid by the certified
        /// f_max at --frequency (the scenario's strategy).
        #[arg(long)]
        maximize_tolerance: bool,
        /// Onset frequency (1/s) of the co-design objective (default 0.2).
        #[arg(long, value_name = "ONSETS_PER_S")]
        frequency: Option<f64>,
    },
    /// Certify DoS tolerance per strategy (certificate.json, tolerance.svg, sign_check.json).
    #[command(after_help = ANALYZE_EXAMPLES)]
    Analyze {
        /// Scenario file (TOML).
        #[arg(value_name = "SCENARIO")]
        scenario: PathBuf,
        #[command(flatten)]
        set: ScenarioSet,
        /// Strategy, comma list or `all` (default: the scenario's).
        #[arg(long, value_name = "STRATEGY,...")]
        strategy: Option<String>,
        /// Output folder.
        #[arg(long, value_name = "DIR", default_value = "out/analyze")]
        out: PathBuf,
        /// Also try one dense P for both modes (strategies with a Schur-stable attacked mode;
        /// about a minute per try at n = 54).
        #[arg(long)]
        full_p: bool,
        /// Also certify a peak bound on every spacing error for |leader accel| <= this (m/s^2;
        /// bare flag: the profile's largest |accel|), every DoS pattern (docs/certificates.md).
        #[arg(long, value_name = "M/S2", num_args = 0..=1, default_missing_value = "profile")]
        accel_bound: Option<String>,
    },
    /// DoS attack campaign: sweep scenario keys, tolerance map, certificate check; `merge`,
    /// `replay`.
    Campaign(campaign::CampaignCmd),
    /// Latency benchmarks: IPC round trips, the 1 kHz emulator cycle, simulator timing.
    Bench(bench::BenchArgs),
    /// Remove the shared-memory files of crashed or killed runs (live runs are left alone).
    #[command(after_help = "Examples:\n  platoon clean\n  platoon clean --run-id lab3")]
    Clean {
        /// Also clean this run id (ids given with `--run-id`); exactly this id, never ids that
        /// merely start with it.
        #[arg(long, value_name = "RUN_ID")]
        run_id: Vec<String>,
    },
}

/// Overrides of the scenario file, the same for every subcommand that reads one.
#[derive(clap::Args)]
struct ScenarioSet {
    /// Set a scenario key before validation, in the campaigns' dotted-key syntax, the value in
    /// TOML (a bare word is a string); repeatable, applied in order. Example:
    /// `--set attack.windows=[[10.0,12.5]] --set controller.strategy=hold`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Seed of the attack generator and of the noise (`attack.seed`, `noise.seed`).
    #[arg(long, value_name = "SEED")]
    seed: Option<u64>,
    /// Run length (`scenario.duration`).
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
}

/// A refused `--set`: the user's to fix (exit code 2).
fn bad_set(e: platoon_emu::config::overrides::OverrideError) -> UserError {
    UserError(format!("--set {}: {}", e.key, e.reason))
}

/// Every `--set KEY=VALUE`, in order (one parser for every subcommand that takes them).
pub(crate) fn set_overrides(texts: &[String]) -> Result<Overrides> {
    let mut out = Overrides::default();
    for text in texts {
        let (key, value) = parse_assignment(text).map_err(bad_set)?;
        out.set(&key, value).map_err(bad_set)?;
    }
    Ok(out)
}

impl ScenarioSet {
    /// The overrides, in order: every `--set`, then `--seed`, then `--duration`.
    fn overrides(&self) -> Result<Overrides> {
        let mut out = set_overrides(&self.set)?;
        let bad = bad_set;
        if let Some(seed) = self.seed {
            let seed = i64::try_from(seed).map_err(|_| {
                UserError(format!("--seed must be at most {}, got {seed}", i64::MAX))
            })?;
            for key in ["attack.seed", "noise.seed"] {
                out.set(key, toml::Value::Integer(seed)).map_err(bad)?;
            }
        }
        if let Some(d) = self.duration {
            out.set("scenario.duration", toml::Value::Float(d))
                .map_err(bad)?;
        }
        Ok(out)
    }
}

/// The flags of `platoon run`.
#[derive(clap::Args)]
struct RunArgs {
    /// Scenario file (TOML).
    #[arg(value_name = "SCENARIO")]
    scenario: PathBuf,
    #[command(flatten)]
    set: ScenarioSet,
    /// Output folder (replaced as a whole when the run has finished).
    #[arg(long, value_name = "DIR", default_value = "out/run")]
    out: PathBuf,
    /// Override `[controller] strategy`: zero, hold, predict or observer.
    #[arg(long, value_name = "STRATEGY")]
    strategy: Option<String>,
    /// The plant waits for every command each step: output equals `platoon sim`.
    #[arg(long)]
    lockstep: bool,
    /// Control rate in Hz (default from the scenario's control_dt).
    #[arg(long, value_name = "HZ")]
    control_rate: Option<f64>,
    /// Plant rate in Hz (default from the scenario's plant_dt).
    #[arg(long, value_name = "HZ")]
    plant_rate: Option<f64>,
    /// Real-time speed factor (0.5 = half speed, 2 = twice as fast).
    #[arg(long, value_name = "FACTOR", default_value_t = 1.0)]
    speed: f64,
    /// Spin instead of blocking waits (burns a core per process).
    #[arg(long)]
    busy_poll: bool,
    /// Pin processes to CPUs (plant 0, gate 1, vehicles round-robin).
    #[arg(long)]
    pin: bool,
    /// SCHED_FIFO priority for every process (plus mlockall).
    #[arg(long, value_name = "PRIORITY")]
    fifo: Option<i32>,
    /// Run id (1..=47 chars of [A-Za-z0-9_-]): names every shared-memory file and service of
    /// the run (unique by default); a second run with a live run's id exits with code 3.
    #[arg(long, value_name = "RUN_ID")]
    run_id: Option<String>,
    /// Start no process for follower I: an outside controller takes its seat.
    #[arg(long, value_name = "I")]
    external: Vec<usize>,
    /// How long to wait for the `--external` seats to be ready, in whole seconds (default
    /// 300); a seat that has not come by then ends the start with exit 3.
    #[arg(long, value_name = "SECONDS")]
    seat_wait: Option<u64>,
    /// Wall-clock limit of the whole run in seconds, start-up included; when it is reached
    /// the run is stopped and exits 1.
    #[arg(long, value_name = "SECONDS")]
    timeout: Option<f64>,
}

impl RunArgs {
    /// The launcher's options (a bad `--strategy` is a `UserError`).
    fn into_options(self) -> Result<RunOptions> {
        Ok(RunOptions {
            set: self.set.overrides()?,
            scenario: self.scenario,
            out: self.out,
            strategy: self.strategy.as_deref().map(parse_strategy).transpose()?,
            lockstep: self.lockstep,
            control_rate: self.control_rate,
            plant_rate: self.plant_rate,
            speed: self.speed,
            busy_poll: self.busy_poll,
            pin: self.pin,
            fifo: self.fifo,
            run_id: self.run_id,
            external: self.external,
            progress: true,
            timeout: self.timeout.map(run_timeout).transpose()?,
            seat_wait: match self.seat_wait {
                Some(s) if (1..=300).contains(&s) => Some(std::time::Duration::from_secs(s)),
                Some(s) => {
                    return Err(
                        UserError(format!("--seat-wait must be in 1..=300 s, got {s}")).into(),
                    )
                }
                None => None,
            },
        })
    }
}

/// Longest `--timeout` (s): a year; longer is a typo.
const MAX_RUN_TIMEOUT: f64 = 3.2e7;

/// `--timeout SECONDS` as a duration: finite, > 0 and at most a year.
fn run_timeout(s: f64) -> Result<std::time::Duration> {
    if s.is_finite() && s > 0.0 && s <= MAX_RUN_TIMEOUT {
        Ok(std::time::Duration::from_secs_f64(s))
    } else {
        Err(UserError(format!(
            "--timeout must be in (0, {MAX_RUN_TIMEOUT}] s, got {s}"
        ))
        .into())
    }
}

/// Input the user must fix: exit code 2.
#[derive(Debug)]
pub(crate) struct UserError(pub(crate) String);
impl std::fmt::Display for UserError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for UserError {}

pub(crate) fn parse_strategy(s: &str) -> Result<Strategy> {
    Strategy::parse(s).ok_or_else(|| {
        UserError(format!(
            "unknown strategy `{s}`: use one of zero, hold, predict, observer"
        ))
        .into()
    })
}

fn print_summary(s: &Summary, dir: &Path) {
    outln!(
        "{} [{}] {}: collision {}{}, min gap {:.3} m, attack fraction {:.3} ({} onsets)",
        s.scenario,
        s.strategy,
        s.engine,
        if s.collision { "YES" } else { "no" },
        s.first_collision
            .map(|c| format!(" at t = {:.2} s (vehicles {}-{})", c.t, c.ahead, c.behind))
            .unwrap_or_default(),
        s.min_gap,
        s.attack.fraction,
        s.attack.onsets
    );
    for v in &s.vehicles {
        outln!(
            "  vehicle {}: max|e| {:8.3} m  rms {:7.3} m  min gap {:8.3} m  final e {:+.4} m  final dv {:+.4} m/s",
            v.id, v.max_abs_spacing_error, v.rms_spacing_error, v.min_gap, v.final_spacing_error, v.final_speed_error
        );
    }
    if let Some(b) = &s.certified_band {
        outln!(
            "  certified band ({}, start: {}): {} (largest |e_i| / bound per follower {:.3?})",
            b.certificate,
            b.start,
            if b.inside {
                "every spacing error stayed inside"
            } else {
                "LEFT THE BAND: the certified bound does not hold on this run"
            },
            b.largest_ratio
        );
    }
    if s.collision {
        if s.on_collision == "stop" {
            outln!(
                "  run stopped at the first collision (on_collision = stop): {:.2} s of the configured run recorded",
                s.duration
            );
        }
        outln!("  (a collision is a result of the run, not an error: exit code 0)");
    }
    outln!("  outputs in {}", dir.display());
}

fn cmd_sim(
    scenario: &Path,
    set: &Overrides,
    out: &Path,
    (strategy, compare): (Option<String>, Vec<String>),
    certificate: Option<&Path>,
) -> Result<()> {
    // Every input is checked before `--out` is looked at.
    let file = scenario.display().to_string();
    let (mut raw, mut scn) = effective_scenario(scenario, &RunOverrides::with_set(set.clone()))?;
    if strategy.is_some() && !compare.is_empty() {
        return Err(UserError(
            "--strategy and --compare exclude each other: --compare runs every strategy it names"
                .into(),
        )
        .into());
    }
    if let Some(s) = strategy {
        scn.strategy = parse_strategy(&s)?;
        raw.controller.strategy = Some(scn.strategy);
    }
    if certificate.is_some() && !compare.is_empty() {
        return Err(UserError(
            "--certificate and --compare exclude each other: a certificate is about one strategy"
                .into(),
        )
        .into());
    }
    let strategies = compare_list(&compare)?;
    let band = certificate
        .map(|c| analysis::certified_band(c, &scn))
        .transpose()?;
    // What makes each folder replayable: its effective scenario and where it came from.
    let provenance = Provenance::capture(Some(scenario))?;
    let origin = |strategy: Strategy| -> Result<RunOrigin> {
        let mut raw = raw.clone();
        raw.controller.strategy = Some(strategy);
        Ok(RunOrigin {
            scenario_toml: effective_text(&raw, &file)?,
            provenance: provenance.clone(),
        })
    };
    let staging = Staging::begin(out).map_err(output_error)?;
    let dir = staging.path();
    if strategies.is_empty() {
        let written = (|| {
            let run = sim::simulate(&scn)
                .with_context(|| format!("simulating {}", scenario.display()))?;
            let mut summary = Summary::new(&scn, &run.metrics, &run.trajectory, "sim");
            let mut bands = Vec::new();
            if let Some((file, bound, start)) = &band {
                let (check, drawn) = BandCheck::of_run(
                    file.clone(),
                    analysis::start_name(*start),
                    &run.trajectory,
                    |i, t| bound.radius(i, t, *start),
                );
                summary.certified_band = Some(check);
                bands = drawn;
            }
            let origin = origin(scn.strategy)?;
            output::write_run_banded(dir, &scn, &run.trajectory, &summary, &origin, bands)?;
            Ok(summary)
        })();
        let summary = settle(staging, out, written)?;
        print_summary(&summary, out);
        return Ok(());
    }
    let written = (|| {
        let mut columns = Vec::new();
        let mut summaries = Vec::new();
        for (name, strategy) in &strategies {
            let s = scn.with_strategy(*strategy);
            let run = sim::simulate(&s)
                .with_context(|| format!("simulating {} with {name}", scenario.display()))?;
            let summary = Summary::new(&s, &run.metrics, &run.trajectory, "sim");
            let sub = dir.join(name);
            output::write_run(&sub, &s, &run.trajectory, &summary, &origin(*strategy)?)?;
            let (spacing, velocity) = output::trajectory_panels(&s, &run.trajectory, name);
            columns.push(CompareColumn { spacing, velocity });
            summaries.push((name, summary));
        }
        output::write_text(dir, "compare.svg", &compare_figure::render(&columns))?;
        Ok(summaries)
    })();
    for (name, summary) in settle(staging, out, written)? {
        print_summary(&summary, &out.join(name));
    }
    outln!("comparison figure: {}", out.join("compare.svg").display());
    Ok(())
}

/// The strategies of `--compare` with their folder names, in order: `all` is every strategy;
/// an unknown or repeated name is refused before anything runs.
fn compare_list(names: &[String]) -> Result<Vec<(String, Strategy)>> {
    let mut out: Vec<(String, Strategy)> = Vec::new();
    for name in names.iter().map(|n| n.trim()) {
        let expanded = if name == "all" {
            Strategy::ALL.to_vec()
        } else {
            vec![parse_strategy(name)?]
        };
        for s in expanded {
            if out.iter().any(|(_, t)| *t == s) {
                return Err(UserError(format!("--compare names {} twice", s.name())).into());
            }
            out.push((s.name().to_string(), s));
        }
    }
    Ok(out)
}

/// A refused `--out` is the user's to fix (exit code 2).
fn output_error(e: OutputError) -> anyhow::Error {
    match e {
        OutputError::NotReplaceable { .. } => UserError(e.to_string()).into(),
        other => other.into(),
    }
}

/// Puts finished outputs in place; after an error keeps the partial folder and says where.
fn settle<T>(staging: Staging, out: &Path, written: Result<T>) -> Result<T> {
    match written {
        Ok(v) => {
            staging.commit().map_err(output_error)?;
            Ok(v)
        }
        Err(e) => Err(match staging.keep() {
            Some(partial) => e.context(format!(
                "{} left as it was; the partial output is in {}",
                out.display(),
                partial.display()
            )),
            None => e,
        }),
    }
}

fn cmd_clean(run_ids: &[String]) -> Result<()> {
    use platoon_emu::ipc::{clean_stale_runs, RunPrefix};
    let mut prefixes = Vec::new();
    for id in run_ids {
        prefixes.push(RunPrefix::new(id).map_err(|e| UserError(format!("--run-id {id:?}: {e}")))?);
    }
    let mut c = clean_stale_runs(&[launcher::DEFAULT_RUN_TAG, "pet"], &prefixes)?;
    outln!(
        "removed {} files of {} stale run(s){}",
        c.removed_files,
        c.removed_runs.len(),
        if c.removed_runs.is_empty() {
            String::new()
        } else {
            format!(": {}", c.removed_runs.join(", "))
        }
    );
    if !c.live_runs.is_empty() {
        let live: Vec<String> = c.live_runs.iter().map(ToString::to_string).collect();
        outln!(
            "left {} live run(s) alone: {}",
            c.live_runs.len(),
            live.join(", ")
        );
    }
    c.skipped.sort();
    c.skipped.dedup();
    if !c.skipped.is_empty() {
        let skipped: Vec<String> = c.skipped.iter().map(|p| p.display().to_string()).collect();
        outln!(
            "skipped {} file(s) named like a run's but not iceoryx2's: {}",
            skipped.len(),
            skipped.join(", ")
        );
    }
    Ok(())
}

/// A scenario or override error stays a `ConfigError` (exit code 2), as for `platoon sim`;
/// a bad `--run-id` or `--out` is a `UserError` (exit code 2).
fn emulator_error(e: EmulatorError) -> anyhow::Error {
    match e {
        EmulatorError::Config(c) => c.into(),
        EmulatorError::Output(o) => output_error(o),
        e @ EmulatorError::RunId { .. } => {
            UserError(format!("{:#}", anyhow::Error::from(e))).into()
        }
        other => other.into(),
    }
}

fn cmd_run(opts: &RunOptions) -> Result<()> {
    if !(opts.speed.is_finite() && opts.speed > 0.0) {
        return Err(UserError(format!("--speed must be > 0, got {}", opts.speed)).into());
    }
    for (flag, v) in [
        ("--control-rate", opts.control_rate),
        ("--plant-rate", opts.plant_rate),
    ] {
        if let Some(hz) = v {
            if !(hz.is_finite() && hz > 0.0) {
                return Err(UserError(format!("{flag} must be > 0 Hz, got {hz}")).into());
            }
        }
    }
    let run = launcher::run(opts).map_err(emulator_error)?;
    print_summary(&run.summary, &run.out);
    out!("{}", run.latency_table);
    for f in &run.faults {
        eprintln!(
            "fault: {} lost at step {} (t = {:.3} s): {}",
            f.process, f.step, f.time, f.action
        );
    }
    if !run.committed {
        let reason = run
            .summary
            .emulator
            .as_ref()
            .and_then(|e| e.ended_early.clone())
            .unwrap_or_else(|| "not every step recorded".into());
        anyhow::bail!(
            "run ended early ({reason}) after {} of {} steps: {} left as it was; the partial output is in {}",
            run.summary.steps,
            run.scenario.timing.steps + 1,
            opts.out.display(),
            run.out.display()
        );
    }
    if !run.faults.is_empty() {
        anyhow::bail!(
            "{} process(es) lost during the run; outputs up to the end are in {}",
            run.faults.len(),
            run.out.display()
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    let result = dispatch(Cli::parse().command);
    // A closed pipe is the reader's choice (quiet); a full or failing stdout is an error,
    // reported after the command has finished its output files.
    let result = match (result, console::exit_status()) {
        (Ok(()), Err(stdout)) => Err(anyhow::anyhow!(stdout)),
        (Err(e), Err(stdout)) => {
            eprintln!("error: {stdout}");
            Err(e)
        }
        (result, Ok(())) => result,
    };
    exit_code(result)
}

/// Runs one subcommand.
fn dispatch(command: Command) -> Result<()> {
    match command {
        Command::Sim {
            scenario,
            set,
            out,
            strategy,
            compare,
            certificate,
        } => cmd_sim(
            &scenario,
            &set.overrides()?,
            &out,
            (strategy, compare),
            certificate.as_deref(),
        ),
        Command::Clean { run_id } => cmd_clean(&run_id),
        Command::Run(args) => cmd_run(&args.into_options()?),
        Command::Bench(args) => bench::run(args),
        Command::Campaign(c) => campaign::run(c),
        Command::Synth {
            scenario,
            set,
            out,
            gain_bound,
            observer_gain_bound,
            write_scenario,
            maximize_tolerance,
            frequency,
        } => analysis::cmd_synth(&analysis::SynthRequest {
            scenario: &scenario,
            set: &set.overrides()?,
            out: &out,
            gain_bound,
            observer_gain_bound,
            write_scenario: write_scenario.as_deref(),
            maximize_tolerance,
            frequency,
        }),
        Command::Analyze {
            scenario,
            set,
            strategy,
            out,
            full_p,
            accel_bound,
        } => analysis::cmd_analyze(
            &scenario,
            strategy.as_deref(),
            &out,
            (full_p, accel_bound.as_deref()),
            &set.overrides()?,
        ),
    }
}

/// Prints the error chain; the exit code of [`EXIT_CODES`]: 2 for input the user must fix
/// (flags, scenario, overrides), 3 for a run that could not start (shared memory, a process,
/// its run id in use), 1 for everything else.
fn exit_code(result: Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            let emulator = e.downcast_ref::<EmulatorError>();
            if e.downcast_ref::<UserError>().is_some()
                || e.downcast_ref::<ConfigError>().is_some()
                || matches!(emulator, Some(EmulatorError::RunId { .. }))
            {
                ExitCode::from(2)
            } else if matches!(
                emulator,
                Some(
                    EmulatorError::NotStarted(_)
                        | EmulatorError::RunIdInUse { .. }
                        | EmulatorError::RunIdNodesAlive { .. }
                )
            ) {
                ExitCode::from(3)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
