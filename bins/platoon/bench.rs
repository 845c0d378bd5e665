//! `platoon bench`: the CLI shell over `platoon_emu::bench` (ipc, loop, sim, hidden peer).

use super::UserError;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use platoon_emu::bench::{cycle, floor, ipc, sim, soak, BenchError, BenchReport};
use platoon_emu::output::Provenance;
use std::path::{Path, PathBuf};

/// Latency benchmarks of the emulator against its alternatives.
#[derive(Debug, Args)]
#[command(after_help = "Examples:
  platoon bench ipc --out out/bench/ipc
  platoon bench ipc --only emulator,iceoryx2-waitset --samples 50000
  platoon bench loop --out out/bench/loop --duration 5
  platoon bench soak --duration 600 --out out/bench/soak
  platoon bench sim --only sim-thesis")]
pub struct BenchArgs {
    #[command(subcommand)]
    kind: Kind,
}

#[derive(Debug, Subcommand)]
enum Kind {
    /// Round-trip ping-pong: emulator path, raw iceoryx2, Unix/UDP sockets, crossbeam.
    Ipc {
        /// Output folder (bench.json, bench-meta.json, bench.md).
        #[arg(long, value_name = "DIR", default_value = "out/bench/ipc")]
        out: PathBuf,
        /// Measured round trips per variant (>= 10000 for a meaningful p99.9).
        #[arg(long, value_name = "N", default_value_t = 20_000)]
        samples: usize,
        /// Unmeasured round trips before each variant.
        #[arg(long, value_name = "N", default_value_t = 1_000)]
        warmup: usize,
        /// Only these variants: families (emulator, iceoryx2-busy, iceoryx2-waitset,
        /// unix-dgram, udp, crossbeam, crossbeam-spin) or id prefixes (udp/blocking/64B).
        #[arg(long, value_name = "VARIANT,...", value_delimiter = ',')]
        only: Vec<String>,
    },
    /// The full emulator cycle at 1 kHz, plain and with SCHED_FIFO + pinning, and a bare tick.
    Loop {
        /// Output folder.
        #[arg(long, value_name = "DIR", default_value = "out/bench/loop")]
        out: PathBuf,
        /// Number of followers.
        #[arg(long, value_name = "N", default_value_t = 6)]
        followers: usize,
        /// Emulated seconds per configuration.
        #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
        duration: f64,
        /// Cycles per configuration (overrides --duration; 1 cycle = 1 ms).
        #[arg(long, value_name = "N")]
        samples: Option<u64>,
        /// SCHED_FIFO priority of the fifo-pin configuration.
        #[arg(long, value_name = "PRIORITY", default_value_t = 50)]
        fifo: i32,
        /// Only these configurations: default, fifo-pin.
        #[arg(long, value_name = "CONFIG,...", value_delimiter = ',')]
        only: Vec<String>,
    },
    /// The 1 kHz emulator for a long run: per-second p50/p99 and misses by cause (CSV, SVG).
    Soak {
        /// Output folder (run/, soak.csv, soak.svg).
        #[arg(long, value_name = "DIR", default_value = "out/bench/soak")]
        out: PathBuf,
        /// Seconds to run (more than 0, at most 86400).
        #[arg(long, value_name = "SECONDS", default_value_t = 60.0)]
        duration: f64,
        /// Number of followers.
        #[arg(long, value_name = "N", default_value_t = 6)]
        followers: usize,
        /// Pin processes to CPUs (plant 0, gate 1, vehicles round-robin).
        #[arg(long)]
        pin: bool,
        /// SCHED_FIFO priority for every process (plus mlockall).
        #[arg(long, value_name = "PRIORITY")]
        fifo: Option<i32>,
    },
    /// Offline simulator timing: thesis run and N = 10, 100, 1000.
    Sim {
        /// Output folder.
        #[arg(long, value_name = "DIR", default_value = "out/bench/sim")]
        out: PathBuf,
        /// Measured runs per case.
        #[arg(long, value_name = "N", default_value_t = 10)]
        samples: usize,
        /// Only these cases: sim-thesis, sim-n10, sim-n100, sim-n1000.
        #[arg(long, value_name = "CASE,...", value_delimiter = ',')]
        only: Vec<String>,
    },
    /// The peer side of `bench ipc` (started by it).
    #[command(hide = true)]
    Peer {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// One process of the machine's floor in `bench loop` (started by it).
    #[command(hide = true)]
    FloorRole {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

/// Usage mistakes become `UserError` (exit code 2).
fn user(e: BenchError) -> anyhow::Error {
    match e {
        BenchError::Usage(m) => UserError(m).into(),
        BenchError::Config(c) => c.into(),
        other => other.into(),
    }
}

fn finish(report: &BenchReport, out: &Path, provenance: &Provenance) -> Result<()> {
    let md = report.write(out, provenance).map_err(user)?;
    out!("{}\n{}", report.table(), report.conclusions());
    outln!(
        "written: {} and {}",
        out.join("bench.json").display(),
        md.display()
    );
    Ok(())
}

/// Runs `platoon bench …`.
pub fn run(args: BenchArgs) -> Result<()> {
    // No scenario file is given to a bench: the scenario it ran is in its scenario.toml.
    let provenance = Provenance::capture(None)?;
    let command = provenance.command.join(" ");
    match args.kind {
        Kind::Ipc {
            out,
            samples,
            warmup,
            only,
        } => {
            let exe = std::env::current_exe().context("locating the platoon binary")?;
            let opts = ipc::IpcOptions {
                exe,
                peer_args: vec!["bench".into(), "peer".into()],
                samples,
                warmup,
                only,
            };
            let report = ipc::bench(&opts, &command).map_err(user)?;
            finish(&report, &out, &provenance)
        }
        Kind::Loop {
            out,
            followers,
            duration,
            samples,
            fifo,
            only,
        } => {
            let opts = cycle::LoopOptions {
                out: out.clone(),
                followers,
                duration_s: samples.map_or(duration, |s| s as f64 / 1000.0),
                fifo,
                only,
                exe: std::env::current_exe().context("locating the platoon binary")?,
            };
            let report = cycle::bench(&opts, &command).map_err(user)?;
            finish(&report, &out, &provenance)
        }
        Kind::Soak {
            out,
            duration,
            followers,
            pin,
            fifo,
        } => {
            let opts = soak::SoakOptions {
                out: out.clone(),
                followers,
                duration_s: duration,
                pin,
                fifo,
            };
            let result = soak::soak(&opts).map_err(user)?;
            out!("{}", soak::table(&result));
            outln!(
                "written: {}, {} and the run in {}",
                out.join("soak.csv").display(),
                out.join("soak.svg").display(),
                result.run.out.display()
            );
            Ok(())
        }
        Kind::Sim { out, samples, only } => {
            let report = sim::bench(&sim::SimOptions { samples, only }, &command).map_err(user)?;
            finish(&report, &out, &provenance)
        }
        Kind::Peer { args } => Ok(ipc::peer_main(&args).map_err(user)?),
        Kind::FloorRole { args } => Ok(floor::role_main(&args).map_err(user)?),
    }
}
