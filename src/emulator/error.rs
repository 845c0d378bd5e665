//! Every failure of the emulator's processes and of the launcher, one enum so that a caller
//! can tell a diverged closed loop (a result of the run) from a broken run.

use super::report::ReportError;
use crate::config::ConfigError;
use crate::core::{Divergence, Trajectory};
use crate::ipc::IpcError;
use crate::output::OutputError;
use std::path::PathBuf;
use thiserror::Error;

/// Why an emulator process or `platoon run` failed.
#[derive(Debug, Error)]
pub enum EmulatorError {
    /// A follower's state became NaN or infinite: the closed loop diverged. This is a result
    /// of the run, not a failure of the emulator (the simulator's `SimError::Diverged`); the
    /// rows the plant streamed up to the divergence come with it.
    #[error("{divergence}")]
    Diverged {
        /// Where and when (the statement shared with the simulator).
        divergence: Divergence,
        /// The trajectory up to the divergence.
        trajectory: Box<Trajectory>,
    },
    /// The scenario or a command-line override is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A process could not read the effective scenario the launcher wrote.
    #[error("reading the run's scenario")]
    RunScenario(#[source] ConfigError),
    /// The effective scenario could not be encoded for the processes.
    #[error("encoding the effective scenario")]
    EncodeScenario(#[source] toml::ser::Error),
    /// The `--run-id` is not a valid service prefix.
    #[error("--run-id {run_id:?}")]
    RunId {
        /// The id given.
        run_id: String,
        /// Why it was refused.
        source: IpcError,
    },
    /// A live run with the same id holds its lock: this run could not start.
    #[error(
        "run id {run_id:?} is in use by a live run (pid {}); wait for it to end or choose another --run-id",
        .pid.map_or_else(|| "unknown".to_string(), |p| p.to_string())
    )]
    RunIdInUse {
        /// The id given.
        run_id: String,
        /// The lock holder's PID, as written in its lock file.
        pid: Option<u32>,
    },
    /// Processes of an earlier run with the same id are still alive: this run could not start.
    #[error(
        "run id {run_id:?} has {alive} live iceoryx2 node(s) of an earlier run; stop them or choose another --run-id"
    )]
    RunIdNodesAlive {
        /// The id given.
        run_id: String,
        /// Live nodes found.
        alive: usize,
    },
    /// Shared memory, a port or a wait failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The run's iceoryx2 files could not be removed after the run.
    #[error("removing the run's iceoryx2 files")]
    Cleanup(#[source] IpcError),
    /// A file of the run folder could not be written or read.
    #[error("{what}")]
    Io {
        /// What was being done, with the path.
        what: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A process report could not be written.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// The run folder could not be written.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// A process binary is missing next to `platoon`.
    #[error("{} not found: build every binary first (`cargo build --release`)", .0.display())]
    MissingBinary(PathBuf),
    /// A process exited with an error during the start-up handshake.
    #[error("process {name} (pid {pid}) exited with {status}:\n{log_tail}")]
    ProcessFailed {
        /// `plant`, `gate` or `vehicle-<i>`.
        name: String,
        /// Its OS process id.
        pid: u32,
        /// Its exit status.
        status: std::process::ExitStatus,
        /// The last lines of its log.
        log_tail: String,
    },
    /// An outside seat attached to the run and left again before it said `Ready`.
    #[error("{seat} (external) left before it was ready: its control_up publisher is gone")]
    SeatLeft {
        /// The seat, e.g. `vehicle-2`.
        seat: String,
    },
    /// Not every process became ready in time.
    #[error(
        "start-up handshake timed out after {limit_s} s: {ready} of {expected} processes ready (missing: {missing})"
    )]
    HandshakeTimeout {
        /// The limit (s).
        limit_s: u64,
        /// Processes ready.
        ready: usize,
        /// Processes expected.
        expected: usize,
        /// The seats that never said `Ready`.
        missing: String,
    },
    /// The run could not start: shared memory, permissions, a process or a seat that did
    /// not come up (`platoon run` exits 3).
    #[error("could not start the run")]
    NotStarted(#[source] Box<EmulatorError>),
    /// The run was ended on purpose before it could finish (`--timeout` during start-up).
    #[error("{reason}")]
    EndedEarly {
        /// Why, in one line.
        reason: String,
    },
    /// The launcher was interrupted before the run started.
    #[error("interrupted during start-up")]
    InterruptedAtStart,
    /// A process was stopped before the start signal.
    #[error("stopped before the start signal")]
    StoppedBeforeStart,
    /// A ready process never got the start signal (its launcher is gone).
    #[error("no start signal within {waited_s} s")]
    NoStartSignal {
        /// The limit (s).
        waited_s: u64,
    },
    /// A vehicle process was given an id outside the scenario's followers.
    #[error("vehicle id {id} is not a follower of this scenario (1..={followers})")]
    NotAFollower {
        /// The id given.
        id: usize,
        /// Followers of the scenario.
        followers: usize,
    },
}

impl EmulatorError {
    /// A failed file operation on `path`; `what` is the verb (`creating`, `reading`...).
    pub(crate) fn io(what: &str, path: &std::path::Path, source: std::io::Error) -> Self {
        EmulatorError::Io {
            what: format!("{what} {}", path.display()),
            source,
        }
    }
}
