//! What only an emulated run records in `summary.json`: the measured latency paths, the
//! processes and their faults. The processes write these names and the launcher reads them
//! back, so both sides share one type and a misspelt path cannot be dropped silently.

use serde::{Deserialize, Serialize, Serializer};
use std::collections::BTreeMap;

/// A measured latency path of the emulator (each measured by one kind of process).
///
/// Declared in the alphabetical order of their names: maps keyed by a path then keep the
/// order they had as string keys (`summary.json`, `latency.csv`, the latency table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LatencyPath {
    /// Plant: sample published -> command published (the emulator's cycle).
    ControlLoop,
    /// Plant, real time: `control_loop` of the answers the machine did not hold (no stall
    /// in their step, their sample published in time, bit 1 unset): the emulator's own cycle.
    ControlLoopUnstalled,
    /// Gate: packet received -> forwarded to every receiver.
    GateForwarding,
    /// An outside seat (`--external`): packet sent by its sender -> picked up by the seat.
    OutsideV2vPickup,
    /// An outside seat: sample picked up -> command and packet sent.
    OutsideVehicleCompute,
    /// An outside seat: sample published -> seat awake with it.
    OutsideVehicleWakeup,
    /// Plant: lateness of each plant tick after its absolute deadline.
    PlantTickLateness,
    /// Gate: packet sent by its sender -> in every receiver's channel.
    V2v,
    /// Vehicle: packet sent by its sender -> picked up by the receiver.
    V2vPickup,
    /// Vehicle: sample picked up -> command and packet sent.
    VehicleCompute,
    /// Vehicle: sample published -> vehicle awake with it.
    VehicleWakeup,
}

impl LatencyPath {
    /// Every path, in name order.
    pub const ALL: [LatencyPath; 11] = [
        LatencyPath::ControlLoop,
        LatencyPath::ControlLoopUnstalled,
        LatencyPath::GateForwarding,
        LatencyPath::OutsideV2vPickup,
        LatencyPath::OutsideVehicleCompute,
        LatencyPath::OutsideVehicleWakeup,
        LatencyPath::PlantTickLateness,
        LatencyPath::V2v,
        LatencyPath::V2vPickup,
        LatencyPath::VehicleCompute,
        LatencyPath::VehicleWakeup,
    ];

    /// The name in reports, `summary.json` and `latency.csv`.
    pub fn name(self) -> &'static str {
        match self {
            LatencyPath::ControlLoop => "control_loop",
            LatencyPath::ControlLoopUnstalled => "control_loop_unstalled",
            LatencyPath::GateForwarding => "gate_forwarding",
            LatencyPath::PlantTickLateness => "plant_tick_lateness",
            LatencyPath::V2v => "v2v",
            LatencyPath::V2vPickup => "v2v_pickup",
            LatencyPath::VehicleCompute => "vehicle_compute",
            LatencyPath::VehicleWakeup => "vehicle_wakeup",
            LatencyPath::OutsideV2vPickup => "outside_v2v_pickup",
            LatencyPath::OutsideVehicleCompute => "outside_vehicle_compute",
            LatencyPath::OutsideVehicleWakeup => "outside_vehicle_wakeup",
        }
    }

    /// The path as measured by an outside seat: a vehicle's paths get their own rows, so an
    /// outside controller's latency is not mixed with the built-in ones'.
    pub fn outside(self) -> Self {
        match self {
            LatencyPath::V2vPickup => LatencyPath::OutsideV2vPickup,
            LatencyPath::VehicleCompute => LatencyPath::OutsideVehicleCompute,
            LatencyPath::VehicleWakeup => LatencyPath::OutsideVehicleWakeup,
            other => other,
        }
    }
}

impl std::fmt::Display for LatencyPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // `pad`, so that width and alignment apply (the latency table's column).
        f.pad(self.name())
    }
}

/// A process that died during a run, and what was done about it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fault {
    /// `plant`, `gate` or `vehicle-<i>`.
    pub process: String,
    /// Control step at which the loss was handled.
    pub step: u64,
    /// Simulated time of that step (s).
    pub time: f64,
    /// What was done: `brake`, `hold`, `abort`, `links stale`, `run stopped`.
    pub action: String,
}

/// One process as `summary.emulator.processes` lists it (fields in key order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessSummary {
    /// Counters of its report.
    pub counters: BTreeMap<String, u64>,
    /// CPU time (user + system), microseconds.
    pub cpu_us: u64,
    /// Notes of its report.
    pub notes: Vec<String>,
    /// OS process id.
    pub pid: u32,
    /// `plant`, `gate` or `vehicle-<i>`.
    pub process: String,
    /// Its wake-ups (`counters.wakeups`) per control period of the run (None: not reported,
    /// e.g. an outside seat).
    pub wakeups_per_period: Option<f64>,
}

/// `summary.emulator.misses` (real time): the deadline misses by cause, the rule in
/// docs/benchmarks.md (fields in key order).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MissCauses {
    /// Missed commands in control steps 0..100 (every cause): the start-up.
    pub first_100_steps: u64,
    /// Of those, stalls.
    pub first_100_steps_stall: u64,
    /// The first control step with a miss of any cause (`null`: none).
    pub first_miss_step: Option<u64>,
    /// V2V packets in their receivers' channels more than a control period after their
    /// step began (counted by the gate; not part of `deadline_misses`).
    pub gate_late: u64,
    /// The plant's longest stall (ms; 0 without a stall).
    pub longest_stall_ms: f64,
    /// The control step at which it woke from it.
    pub longest_stall_step: Option<u64>,
    /// Missed commands without either cause.
    pub other: u64,
    /// Missed commands in a step the plant woke more than a control period late.
    pub stall: u64,
    /// Missed commands the vehicle answered after the period's end.
    pub vehicle_late: u64,
}

/// A process the launcher started (fields in key order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpawnedProcess {
    /// OS process id.
    pub pid: u32,
    /// `plant`, `gate` or `vehicle-<i>`.
    pub process: String,
}

/// `summary.emulator`. Its fields (and those of its parts) are declared in alphabetical
/// order, the key order `summary.json` has always had.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmulatorSummary {
    /// Every control step was recorded.
    pub complete: bool,
    /// CPU time of every process over wall time, in percent of one core.
    pub cpu_percent_of_one_core: f64,
    /// CPU time of every process, microseconds.
    pub cpu_us_total: u64,
    /// Why the run ended before its last step (`null` when it did not): interrupted, timed
    /// out, or its plant lost.
    pub ended_early: Option<String>,
    /// Processes lost during the run.
    #[serde(serialize_with = "faults_in_key_order")]
    pub faults: Vec<Fault>,
    /// The run was stopped by a signal.
    pub interrupted: bool,
    /// Packets dropped by validation, every process together.
    pub invalid_packets: u64,
    /// Commands applied after their period's first tick.
    pub late_commands: u64,
    /// Real time: the deadline misses by cause.
    #[serde(default)]
    pub misses: Option<MissCauses>,
    /// Processes that left no report (killed during the run).
    pub missing_reports: Vec<String>,
    /// Every process's report.
    pub processes: Vec<ProcessSummary>,
    /// Run id (prefix of every service).
    pub run_id: String,
    /// The processes the launcher started.
    pub spawned: Vec<SpawnedProcess>,
    /// Wall time from the start signal to the last process stopped, seconds.
    pub wall_time_s: f64,
}

/// Writes faults with their keys in alphabetical order, as `summary.json` has them (the
/// plant's own report keeps the declaration order of [`Fault`]).
fn faults_in_key_order<S: Serializer>(faults: &[Fault], s: S) -> Result<S::Ok, S::Error> {
    #[derive(Serialize)]
    struct Sorted<'a> {
        action: &'a str,
        process: &'a str,
        step: u64,
        time: f64,
    }
    s.collect_seq(faults.iter().map(|f| Sorted {
        action: &f.action,
        process: &f.process,
        step: f.step,
        time: f.time,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_names_are_the_serde_names_in_order() {
        let mut names: Vec<&str> = LatencyPath::ALL.iter().map(|p| p.name()).collect();
        for (p, n) in LatencyPath::ALL.iter().zip(&names) {
            assert_eq!(serde_json::to_value(p).ok(), Some(serde_json::json!(n)));
        }
        assert_eq!(format!("{:<6}|", LatencyPath::V2v), "v2v   |");
        let declared = names.clone();
        names.sort_unstable();
        assert_eq!(names, declared, "declaration order = name order");
    }

    #[test]
    fn summary_keys_are_in_alphabetical_order_at_every_level() {
        let s = EmulatorSummary {
            complete: true,
            cpu_percent_of_one_core: 12.5,
            cpu_us_total: 7,
            ended_early: Some("timed out".into()),
            faults: vec![Fault {
                process: "vehicle-2".into(),
                step: 3,
                time: 0.3,
                action: "brake".into(),
            }],
            interrupted: false,
            invalid_packets: 0,
            late_commands: 1,
            misses: Some(MissCauses {
                longest_stall_step: Some(3),
                ..MissCauses::default()
            }),
            missing_reports: vec!["gate".into()],
            processes: vec![ProcessSummary {
                counters: BTreeMap::from([("steps".to_string(), 4)]),
                cpu_us: 2,
                notes: vec!["n".into()],
                pid: 9,
                process: "plant".into(),
                wakeups_per_period: Some(1.5),
            }],
            run_id: "pe_x_".into(),
            spawned: vec![SpawnedProcess {
                pid: 9,
                process: "plant".into(),
            }],
            wall_time_s: 2.0,
        };
        // A serde_json::Value sorts its keys: the typed summary writes the same bytes.
        let typed = serde_json::to_string_pretty(&s).unwrap_or_default();
        let value = serde_json::to_value(&s)
            .and_then(|v| serde_json::to_string_pretty(&v))
            .unwrap_or_default();
        assert!(!typed.is_empty());
        assert_eq!(typed, value);
    }
}
