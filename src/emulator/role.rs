//! Which emulator process a seat is: its name, process id, wake event and binary, the same
//! for the launcher, the processes and their reports.

use crate::ipc::{WakeTarget, PROCESS_GATE, PROCESS_PLANT};

/// Which emulator process this is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    /// The plant (true dynamics, sensors, the leader's beacon).
    Plant,
    /// The attack gate (V2V forwarding under DoS).
    Gate,
    /// Follower i's controller (1..=N).
    Vehicle(usize),
}

impl Role {
    /// Process name: `plant`, `gate`, `vehicle-<i>` (report, log and binary names follow it).
    pub fn name(self) -> String {
        match self {
            Role::Plant => "plant".into(),
            Role::Gate => "gate".into(),
            Role::Vehicle(i) => format!("vehicle-{i}"),
        }
    }

    /// Name of its binary next to `platoon`.
    pub fn binary(self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Gate => "gate",
            Role::Vehicle(_) => "vehicle",
        }
    }

    /// `Control::process` of this process.
    pub fn process_id(self) -> u32 {
        match self {
            Role::Plant => PROCESS_PLANT,
            Role::Gate => PROCESS_GATE,
            Role::Vehicle(i) => i as u32,
        }
    }

    /// The wake-up event this process waits on.
    pub fn wake(self) -> WakeTarget {
        match self {
            Role::Plant => WakeTarget::Plant,
            Role::Gate => WakeTarget::Gate,
            Role::Vehicle(i) => WakeTarget::Vehicle(i as u32),
        }
    }
}
