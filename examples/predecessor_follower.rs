//! A follower law of your own, in Rust, through the seat API (`core::Controller`): a PD law
//! on the radar's gap and range rate to the predecessor,
//!
//!     u = KP (gap - d) + KD (v_{i-1} - v_i),
//!
//! falling back on the predecessor's last V2V packet (dead-reckoned at constant speed) when
//! the radar has no reading, and on u = 0 when it has neither. It broadcasts its own-state
//! estimate from the scenario's observer (G, C and its own discrete model), so its followers
//! can use its packets. The same law runs offline and as a seat of the emulator:
//!
//!     cargo build --release --examples
//!     # offline: follower 2 runs this law, the others the built-in one
//!     target/release/examples/predecessor_follower sim config/thesis_case1.toml --id 2 --out /tmp/pf-sim
//!     # emulated: the launcher waits for seat 2 and prints its arguments
//!     target/release/platoon run config/thesis_case1.toml --external 2 --out /tmp/pf-run
//!     target/release/examples/predecessor_follower seat --id 2 <the printed arguments>
//!
//! In `--lockstep` both write the same `trajectory.csv`.

use anyhow::Context;
use clap::{Parser, Subcommand};
use nalgebra::{Matrix3, Vector3};
use platoon_emu::core::estimation::OwnObserver;
use platoon_emu::core::model::Discrete;
use platoon_emu::core::{
    Controller, Follower, FollowerOutput, Scenario, SensorReading, V2vMessage,
};
use platoon_emu::emulator::{vehicle, ProcessArgs};
use std::io::Write;
use std::path::PathBuf;

// Counts allocations, as the built-in vehicle process does, so the seat's report is honest.
#[global_allocator]
static ALLOCATOR: platoon_emu::ipc::alloc::CountingAllocator =
    platoon_emu::ipc::alloc::CountingAllocator;

/// Proportional gain on the gap error (1/s²): well damped with an engine lag of 0.54 s.
const KP: f64 = 0.45;
/// Derivative gain on the range rate (1/s).
const KD: f64 = 1.2;

/// PD on the gap to the predecessor, radar first, V2V second.
struct PredecessorFollower {
    id: usize,
    gap: f64,
    control_dt: f64,
    own: Discrete,
    c: Matrix3<f64>,
    g: Matrix3<f64>,
    observer: OwnObserver,
    /// The newest packet of the predecessor.
    last_predecessor: Option<V2vMessage>,
}

impl PredecessorFollower {
    /// The law for follower `id` of `scn`, its observer started where the built-in one starts.
    fn new(scn: &Scenario, id: usize) -> Self {
        Self {
            id,
            gap: scn.gap,
            control_dt: scn.timing.control_dt,
            own: scn.control_discrete(id),
            c: scn.c,
            g: scn.g,
            observer: OwnObserver {
                predicted: scn.initial_state(id) + scn.initial_estimation_error,
            },
            last_predecessor: None,
        }
    }
}

impl Controller for PredecessorFollower {
    fn receive(&mut self, msg: V2vMessage) -> bool {
        if msg.sender + 1 != self.id {
            return false;
        }
        if self.last_predecessor.is_none_or(|p| msg.step > p.step) {
            self.last_predecessor = Some(msg);
        }
        true
    }

    fn step(&mut self, k: u64, reading: &SensorReading) -> FollowerOutput {
        let xhat = self
            .observer
            .correct(&reading.y, &self.c, &self.g, self.control_dt);
        let (gap, rate, degraded) = match (reading.radar, self.last_predecessor) {
            (Some([gap, rate]), _) => (gap, rate, false),
            (None, Some(p)) => {
                let age = k.saturating_sub(p.step) as f64 * self.control_dt;
                let ahead: Vector3<f64> = p.state;
                (
                    ahead[0] + ahead[1] * age - xhat[0],
                    ahead[1] - xhat[1],
                    true,
                )
            }
            (None, None) => (self.gap, 0.0, true),
        };
        let u = KP * (gap - self.gap) + KD * rate;
        self.observer.predict(&xhat, u, &self.own);
        FollowerOutput {
            u,
            degraded,
            packet: V2vMessage {
                sender: self.id,
                step: k,
                state: xhat,
                u,
            },
        }
    }
}

#[derive(Parser)]
#[command(about = "A predecessor-following law of one's own, offline and as an emulator seat")]
struct Cli {
    #[command(subcommand)]
    mode: Mode,
}

#[derive(Subcommand)]
enum Mode {
    /// Offline: follower ID runs this law, the others the scenario's built-in one.
    Sim {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Follower that runs this law (1..=N).
        #[arg(long, value_name = "I")]
        id: usize,
        /// Folder for trajectory.csv.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// As seat ID of a `platoon run --external ID`, with the arguments the launcher prints.
    Seat {
        #[command(flatten)]
        args: ProcessArgs,
        /// Follower id (1..=N).
        #[arg(long, value_name = "I")]
        id: usize,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().mode {
        Mode::Sim { scenario, id, out } => {
            let scn = platoon_emu::config::load_scenario(&scenario)?;
            anyhow::ensure!(
                (1..=scn.followers()).contains(&id),
                "--id {id}: the scenario has followers 1..={}",
                scn.followers()
            );
            let law = |i: usize| -> Box<dyn Controller> {
                if i == id {
                    Box::new(PredecessorFollower::new(&scn, i))
                } else {
                    Box::new(Follower::new(&scn, i))
                }
            };
            let run = platoon_emu::sim::simulate_controllers(&scn, law)?;
            std::fs::create_dir_all(&out).with_context(|| format!("{}", out.display()))?;
            let file = platoon_emu::output::write_trajectory(&out, &run.trajectory)?;
            // A closed stdout (`| head`) is not an error of the run.
            let _ = writeln!(
                std::io::stdout().lock(),
                "{}",
                serde_json::to_string_pretty(&run.metrics)?
            );
            eprintln!("trajectory: {}", file.display());
            Ok(())
        }
        Mode::Seat { args, id } => Ok(vehicle::run_seat(&args, id, |scn| {
            PredecessorFollower::new(scn, id)
        })?),
    }
}
