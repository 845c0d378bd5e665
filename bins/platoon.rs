//! `platoon`: the command-line front end (sim, run, synth, analyze, clean).

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use platoon_emu::config::{load_scenario, ConfigError};
use platoon_emu::core::{Scenario, Strategy};
use platoon_emu::output::{self, plot, Summary};
use platoon_emu::sim;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "platoon",
    version,
    about = "Secure platooning under DoS: simulate, emulate, synthesise, certify"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Offline simulation of a scenario (milliseconds per run).
    Sim {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Output folder.
        #[arg(long, default_value = "out/sim")]
        out: PathBuf,
        /// Override `[controller] strategy`.
        #[arg(long)]
        strategy: Option<String>,
        /// Run several strategies side by side, e.g. `zero,observer`.
        #[arg(long, value_delimiter = ',')]
        compare: Vec<String>,
    },
}

/// Input the user must fix: exit code 2.
#[derive(Debug)]
struct UserError(String);
impl std::fmt::Display for UserError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for UserError {}

fn parse_strategy(s: &str) -> Result<Strategy> {
    Strategy::parse(s).ok_or_else(|| {
        UserError(format!(
            "unknown strategy `{s}`: use one of zero, hold, predict, observer"
        ))
        .into()
    })
}

fn load(path: &Path) -> Result<Scenario> {
    load_scenario(path).map_err(|e: ConfigError| UserError(e.to_string()).into())
}

fn print_summary(s: &Summary, dir: &Path) {
    println!(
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
        println!(
            "  vehicle {}: max|e| {:8.3} m  rms {:7.3} m  min gap {:8.3} m  final e {:+.4} m  final dv {:+.4} m/s",
            v.id, v.max_abs_spacing_error, v.rms_spacing_error, v.min_gap, v.final_spacing_error, v.final_speed_error
        );
    }
    println!("  outputs in {}", dir.display());
}

fn cmd_sim(
    scenario: &Path,
    out: &Path,
    strategy: Option<String>,
    compare: Vec<String>,
) -> Result<()> {
    let mut scn = load(scenario)?;
    if let Some(s) = strategy {
        scn.strategy = parse_strategy(&s)?;
    }
    if compare.is_empty() {
        let run =
            sim::simulate(&scn).with_context(|| format!("simulating {}", scenario.display()))?;
        let summary = Summary::new(&scn, &run.metrics, &run.trajectory, "sim");
        output::write_run(out, &scn, &run.trajectory, &summary)?;
        print_summary(&summary, out);
        return Ok(());
    }
    let mut panels = Vec::new();
    for name in &compare {
        let s = scn.with_strategy(parse_strategy(name)?);
        let run = sim::simulate(&s)
            .with_context(|| format!("simulating {} with {name}", scenario.display()))?;
        let dir = out.join(name);
        let summary = Summary::new(&s, &run.metrics, &run.trajectory, "sim");
        output::write_run(&dir, &s, &run.trajectory, &summary)?;
        print_summary(&summary, &dir);
        let (spacing, _) = output::trajectory_panels(&s, &run.trajectory, name);
        panels.push(spacing);
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = output::write_text(out, "compare.svg", &plot::render(&panels))?;
    println!("side-by-side figure: {}", path.display());
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim {
            scenario,
            out,
            strategy,
            compare,
        } => cmd_sim(&scenario, &out, strategy, compare),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<UserError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
