//! Per-run prefixes and the service names of one run.

use super::error::IpcError;
use iceoryx2::prelude::ServiceName;
use std::sync::atomic::{AtomicU32, Ordering};

/// `Control::process` of the launcher (from the launcher: "addressed to everyone").
pub const PROCESS_LAUNCHER: u32 = u32::MAX;
/// `Control::process` of the plant.
pub const PROCESS_PLANT: u32 = u32::MAX - 1;
/// `Control::process` of the attack gate.
pub const PROCESS_GATE: u32 = u32::MAX - 2;

/// A unique run id: process id, CLOCK_REALTIME ns and a per-process counter, in hex.
pub fn unique_run_id() -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    format!("{:x}x{:x}x{:x}", std::process::id(), t, n)
}

/// Directory of POSIX shared memory objects on Linux: iceoryx2's segments and the run lock.
pub const SHM_DIR: &str = "/dev/shm";

/// The suffixes (after the last `.`) of iceoryx2 0.10's files of a run, as named in its
/// `Config` defaults (`.event_mgmt` and the monitor's `_context`/`_owner_lock` are derived).
const ICEORYX2_SUFFIXES: &[&str] = &[
    "data",
    "dynamic",
    "connection",
    "event_mgmt",
    "service",
    "event",
    "port_tag",
    "service_tag",
    "node_monitor",
    "node_monitor_context",
    "node_monitor_owner_lock",
    "blackboard_mgmt",
    "blackboard_data",
    "type_definition",
];

/// What a file named `<id>.<rest>` is to the run `<id>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunFile {
    /// One of iceoryx2's files (a segment, a service, a node's record, an event socket).
    Iceoryx2,
    /// The run's lock file (`<id>.run.lock` in `/dev/shm`).
    Lock,
    /// A similar name that neither iceoryx2 nor the project gives: never removed.
    Other,
}

/// A hash, a number or a type hash of iceoryx2: `[A-Za-z0-9_-]+`.
fn is_token(s: &str) -> bool {
    !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// True if `rest` (what follows `<id>.`) is how iceoryx2 names a file: `<token>.<suffix>`,
/// `node.details`, or the global management segment `<token>_node.<version>.global_mgmt`.
fn is_iceoryx2_rest(rest: &str) -> bool {
    if rest == "node.details" {
        return true;
    }
    if let Some(body) = rest.strip_suffix(".global_mgmt") {
        return body.rsplit_once('.').is_some_and(|(head, version)| {
            is_token(head)
                && head.ends_with("_node")
                && !version.is_empty()
                && version.bytes().all(|b| b.is_ascii_digit() || b == b'_')
        });
    }
    rest.rsplit_once('.')
        .is_some_and(|(body, suffix)| is_token(body) && ICEORYX2_SUFFIXES.contains(&suffix))
}

fn kind_of(rest: &str) -> RunFile {
    if rest == RunPrefix::LOCK_NAME {
        RunFile::Lock
    } else if is_iceoryx2_rest(rest) {
        RunFile::Iceoryx2
    } else {
        RunFile::Other
    }
}

/// A run id (1..=47 characters of `[A-Za-z0-9_-]`): the first component of every service name
/// of the run, and, with [`RunPrefix::SEPARATOR`], the start of every file name of the run
/// (iceoryx2's `config.global.prefix`), so that concurrent runs never see each other.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunPrefix(String);

impl RunPrefix {
    /// Maximum id length in bytes: iceoryx2 names a listener's socket
    /// `/tmp/iceoryx2/<id>.<u128>.event` and a socket path holds at most 107 bytes
    /// (14 + 47 + 1 + 39 + 6); a longer id fails when the first listener is created.
    pub const MAX_LEN: usize = 47;
    /// Ends the id in every file name of the run; it cannot occur in an id, so one id names
    /// exactly one set of files (`X.` is never a prefix of `X1.`).
    pub const SEPARATOR: char = '.';
    /// File name of the run's lock after `<id>.`.
    pub const LOCK_NAME: &'static str = "run.lock";

    /// Validates an id: 1..=47 characters of `[A-Za-z0-9_-]` (e.g. `pe_<unique run id>`).
    pub fn new(id: &str) -> Result<Self, IpcError> {
        if is_token(id) && id.len() <= Self::MAX_LEN {
            Ok(Self(id.to_owned()))
        } else {
            Err(IpcError::InvalidPrefix(id.to_owned()))
        }
    }

    /// A fresh id `pe_<unique_run_id>`.
    pub fn unique() -> Self {
        Self(format!("pe_{}", unique_run_id()))
    }

    /// The id.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// `<id>.`: iceoryx2's `config.global.prefix`, the start of every file name of the run.
    pub fn file_prefix(&self) -> String {
        format!("{}{}", self.0, Self::SEPARATOR)
    }

    /// `/dev/shm/<id>.run.lock`: the file a live run's launcher holds locked.
    pub fn lock_path(&self) -> std::path::PathBuf {
        std::path::Path::new(SHM_DIR).join(format!("{}{}", self.file_prefix(), Self::LOCK_NAME))
    }

    /// What the file `name` is to this run; `None` if it does not start with `<id>.`.
    pub fn classify(&self, name: &str) -> Option<RunFile> {
        let rest = name
            .strip_prefix(self.0.as_str())?
            .strip_prefix(Self::SEPARATOR)?;
        Some(kind_of(rest))
    }

    /// The run a file `name` belongs to and what it is: the id ends at the first separator.
    pub fn of_file_name(name: &str) -> Option<(Self, RunFile)> {
        let (id, rest) = name.split_once(Self::SEPARATOR)?;
        let prefix = Self::new(id).ok()?;
        Some((prefix, kind_of(rest)))
    }
}

impl std::fmt::Display for RunPrefix {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Whose wake-up event (each process waits on exactly one).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WakeTarget {
    /// Follower i (1..=N): notified by the plant (new sample), the gate (forwarded packet)
    /// and the launcher (control).
    Vehicle(u32),
    /// The plant: notified by every vehicle (command) and the launcher.
    Plant,
    /// The gate: notified by every V2V sender (plant for the leader, vehicles) and the launcher.
    Gate,
    /// The launcher: notified by every process (control messages).
    Launcher,
}

/// Service names of one run with `followers` = N followers (vehicles 1..=N, leader 0).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: RunPrefix,
    followers: u32,
}

impl ServiceNames {
    /// Names for a run with the given prefix and number of followers.
    pub fn new(prefix: RunPrefix, followers: u32) -> Self {
        Self { prefix, followers }
    }

    /// The run prefix.
    pub fn prefix(&self) -> &RunPrefix {
        &self.prefix
    }

    /// Number of followers N.
    pub fn followers(&self) -> u32 {
        self.followers
    }

    fn name(&self, rest: &str) -> Result<ServiceName, IpcError> {
        let full = format!("{}/{}", self.prefix, rest);
        ServiceName::new(&full)
            .map_err(|source| IpcError::InvalidServiceName { name: full, source })
    }

    fn follower(&self, what: &'static str, i: u32) -> Result<u32, IpcError> {
        if (1..=self.followers).contains(&i) {
            Ok(i)
        } else {
            Err(IpcError::IndexOutOfRange {
                what,
                index: i,
                followers: self.followers,
            })
        }
    }

    /// Plant -> follower i sensor channel ([`SensorSample`](super::SensorSample)).
    pub fn sensor(&self, i: u32) -> Result<ServiceName, IpcError> {
        let i = self.follower("sensor", i)?;
        self.name(&format!("sensor/{i}"))
    }

    /// Follower i -> plant command channel ([`Command`](super::Command)).
    pub fn command(&self, i: u32) -> Result<ServiceName, IpcError> {
        let i = self.follower("command", i)?;
        self.name(&format!("command/{i}"))
    }

    /// Sender j -> gate V2V uplink, j = 0..=N (0: leader, published by the plant).
    pub fn v2v_up(&self, j: u32) -> Result<ServiceName, IpcError> {
        if j > self.followers {
            return Err(IpcError::IndexOutOfRange {
                what: "v2v_up",
                index: j,
                followers: self.followers,
            });
        }
        self.name(&format!("v2v_up/{j}"))
    }

    /// Gate -> receiver i V2V downlink (all senders' forwarded packets), i = 1..=N.
    pub fn v2v_down(&self, i: u32) -> Result<ServiceName, IpcError> {
        let i = self.follower("v2v_down", i)?;
        self.name(&format!("v2v_down/{i}"))
    }

    /// Launcher -> all processes control channel ([`Control`](super::Control)).
    pub fn control_down(&self) -> Result<ServiceName, IpcError> {
        self.name("control_down")
    }

    /// Process -> launcher control channel ([`Control`](super::Control)), one per process
    /// (`process` as in `Control::process`), so that the service names its one publisher.
    pub fn control_up(&self, process: u32) -> Result<ServiceName, IpcError> {
        match process {
            PROCESS_PLANT => self.name("control_up/plant"),
            PROCESS_GATE => self.name("control_up/gate"),
            i => {
                let i = self.follower("control_up", i)?;
                self.name(&format!("control_up/vehicle/{i}"))
            }
        }
    }

    /// Gate -> plant: "every packet of step k is through" (lockstep only).
    pub fn gate_status(&self) -> Result<ServiceName, IpcError> {
        self.name("gate_status")
    }

    /// Event service of a wake-up target.
    pub fn wake(&self, target: WakeTarget) -> Result<ServiceName, IpcError> {
        match target {
            WakeTarget::Vehicle(i) => {
                let i = self.follower("wake", i)?;
                self.name(&format!("wake/vehicle/{i}"))
            }
            WakeTarget::Plant => self.name("wake/plant"),
            WakeTarget::Gate => self.name("wake/gate"),
            WakeTarget::Launcher => self.name("wake/launcher"),
        }
    }
}
