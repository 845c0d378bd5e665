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

/// The per-run prefix, used both as iceoryx2 `config.global.prefix` (file names) and as the
/// first component of every service name, so that concurrent runs never see each other.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunPrefix(String);

impl RunPrefix {
    /// Maximum prefix length in bytes.
    pub const MAX_LEN: usize = 64;

    /// Validates a prefix: 1..=64 characters of `[A-Za-z0-9_-]` (e.g. `pe_<runid>_`).
    pub fn new(prefix: &str) -> Result<Self, IpcError> {
        let ok = !prefix.is_empty()
            && prefix.len() <= Self::MAX_LEN
            && prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(prefix.to_owned()))
        } else {
            Err(IpcError::InvalidPrefix(prefix.to_owned()))
        }
    }

    /// A fresh prefix `pe_<unique_run_id>_`.
    pub fn unique() -> Self {
        Self(format!("pe_{}_", unique_run_id()))
    }

    /// The prefix text.
    pub fn as_str(&self) -> &str {
        &self.0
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
