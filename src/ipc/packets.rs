//! Fixed-size `#[repr(C)]` packets exchanged in shared memory.
//!
//! All fields are native-endian (little-endian on x86-64/aarch64), naturally aligned, no
//! implicit padding (explicit `_pad` fields are zero). The type names recorded by iceoryx2 are
//! pinned with `#[type_name]`, so a C/C++ peer must open the services with the same names and
//! byte layouts; the offsets are checked at compile time at the end of this file.

use iceoryx2::prelude::ZeroCopySend;

/// Plant -> vehicle i: one measurement sample, 80 bytes, align 8.
///
/// | offset | size | field |
/// |---|---|---|
/// | 0 | 8 | `step: u64` control step k of the sample |
/// | 8 | 8 | `sim_time: f64` simulated time t_k, seconds |
/// | 16 | 8 | `sent_ns: u64` CLOCK_MONOTONIC ns at publication |
/// | 24 | 4 | `vehicle: u32` receiving follower index i (1..=N) |
/// | 28 | 4 | `radar_valid: u32` 1 if `radar` holds a measurement (predecessor in range), else 0 |
/// | 32 | 24 | `y: [f64; 3]` output y_i = C x_i + noise, first `y_len` entries valid |
/// | 56 | 4 | `y_len: u32` number of valid entries of `y` (0..=3) |
/// | 60 | 4 | `_pad: u32` zero |
/// | 64 | 16 | `radar: [f64; 2]` r_i = [p_{i-1} - p_i, v_{i-1} - v_i] + noise |
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("platoon_emu::SensorSample.v1")]
pub struct SensorSample {
    /// Control step k.
    pub step: u64,
    /// Simulated time in seconds.
    pub sim_time: f64,
    /// CLOCK_MONOTONIC ns at publication.
    pub sent_ns: u64,
    /// Receiving follower index (1..=N).
    pub vehicle: u32,
    /// 1 if `radar` is valid, else 0.
    pub radar_valid: u32,
    /// Output measurement; the first `y_len` entries are valid.
    pub y: [f64; 3],
    /// Number of valid entries in `y`.
    pub y_len: u32,
    /// Zero padding.
    pub _pad: u32,
    /// Onboard radar: gap and relative speed to the predecessor.
    pub radar: [f64; 2],
}

/// Vehicle i -> plant: control input answering one sample, 40 bytes, align 8.
///
/// | offset | size | field |
/// |---|---|---|
/// | 0 | 4 | `vehicle: u32` sending follower index i |
/// | 4 | 4 | `degraded: u32` flags: bit 0 ([`Command::DEGRADED`]) some V2V link was stale (the DoS strategy acted); bit 1 ([`Command::WOKE_LATE`], optional) the machine held the seat: between the moment it could have run (the later of the first unanswered sample's publication and the end of its previous answer) and its answer it was off the CPU (not woken yet, or descheduled) for more than a quarter control period, and was not stopped meanwhile; other bits 0 |
/// | 8 | 8 | `step: u64` step of the sample this command answers |
/// | 16 | 8 | `u: f64` control input (acceleration command) |
/// | 24 | 8 | `sample_sent_ns: u64` `sent_ns` of the answered sample (latency measurement) |
/// | 32 | 8 | `sent_ns: u64` CLOCK_MONOTONIC ns at publication |
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("platoon_emu::Command.v1")]
pub struct Command {
    /// Sending follower index (1..=N).
    pub vehicle: u32,
    /// Flags: [`Command::DEGRADED`] (some V2V link was stale when the command was
    /// computed), [`Command::WOKE_LATE`].
    pub degraded: u32,
    /// Step of the answered sample.
    pub step: u64,
    /// Control input.
    pub u: f64,
    /// `sent_ns` of the answered sample.
    pub sample_sent_ns: u64,
    /// CLOCK_MONOTONIC ns at publication.
    pub sent_ns: u64,
}

impl Command {
    /// `degraded` bit 0: some V2V link was stale (the `mode` column).
    pub const DEGRADED: u32 = 1;
    /// `degraded` bit 1: the machine held the seat: between the moment it could have run (the
    /// later of the first unanswered sample's publication and the end of its previous answer)
    /// and its answer it spent more than a quarter period off the CPU (wall time minus its CPU
    /// time: not woken yet, or descheduled), and was not stopped meanwhile (SIGSTOP): if the
    /// answer is late, it is a
    /// stall, not the seat's. A seat that does not set it has its late answers counted as its
    /// own.
    pub const WOKE_LATE: u32 = 2;
}

/// V2V broadcast of one vehicle (sender -> gate, gate -> receivers), 56 bytes, align 8.
///
/// | offset | size | field |
/// |---|---|---|
/// | 0 | 4 | `sender: u32` vehicle index j (0 = leader, published by the plant) |
/// | 4 | 4 | `_pad: u32` zero |
/// | 8 | 8 | `step: u64` step at which the state was valid |
/// | 16 | 24 | `state: [f64; 3]` (estimated) state [p, v, a] of the sender |
/// | 40 | 8 | `u: f64` sender's current input |
/// | 48 | 8 | `sent_ns: u64` CLOCK_MONOTONIC ns at the original publication (the gate keeps it) |
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("platoon_emu::V2vPacket.v1")]
pub struct V2vPacket {
    /// Sender index (0 = leader).
    pub sender: u32,
    /// Zero padding.
    pub _pad: u32,
    /// Step at which `state` was valid.
    pub step: u64,
    /// State [p, v, a].
    pub state: [f64; 3],
    /// Sender's input.
    pub u: f64,
    /// CLOCK_MONOTONIC ns at the original publication.
    pub sent_ns: u64,
}

/// Kind of a [`Control`] message (stored as `u32`).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControlKind {
    /// Process -> launcher: all ports created and connected.
    Ready = 1,
    /// Launcher -> processes: begin at step 0.
    Start = 2,
    /// Launcher -> processes: stop now.
    Stop = 3,
    /// Either way: liveness sign.
    Heartbeat = 4,
    /// Process -> launcher: finished the last step.
    Done = 5,
    /// Launcher -> all: the process named by `Control::process` is gone (crashed or killed).
    Lost = 6,
}

impl ControlKind {
    /// Decodes the `u32` wire value; `None` for unknown values.
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            1 => Some(Self::Ready),
            2 => Some(Self::Start),
            3 => Some(Self::Stop),
            4 => Some(Self::Heartbeat),
            5 => Some(Self::Done),
            6 => Some(Self::Lost),
            _ => None,
        }
    }
}

/// Launcher <-> processes control message, 24 bytes, align 8.
///
/// | offset | size | field |
/// |---|---|---|
/// | 0 | 4 | `kind: u32` [`ControlKind`] (1 Ready, 2 Start, 3 Stop, 4 Heartbeat, 5 Done) |
/// | 4 | 4 | `process: u32` sender (to launcher) or addressee (from launcher) |
/// | 8 | 8 | `step: u64` step concerned (Start: first step; Done: last step) |
/// | 16 | 8 | `sent_ns: u64` CLOCK_MONOTONIC ns at publication |
///
/// `process` is the follower index 1..=N, or [`PROCESS_PLANT`](super::PROCESS_PLANT),
/// [`PROCESS_GATE`](super::PROCESS_GATE), [`PROCESS_LAUNCHER`](super::PROCESS_LAUNCHER);
/// from the launcher, `PROCESS_LAUNCHER` addresses everyone.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("platoon_emu::Control.v1")]
pub struct Control {
    /// [`ControlKind`] as `u32`.
    pub kind: u32,
    /// Sending or addressed process.
    pub process: u32,
    /// Step concerned.
    pub step: u64,
    /// CLOCK_MONOTONIC ns at publication.
    pub sent_ns: u64,
}

impl Control {
    /// Builds a control message.
    pub fn new(kind: ControlKind, process: u32, step: u64, sent_ns: u64) -> Self {
        Self {
            kind: kind as u32,
            process,
            step,
            sent_ns,
        }
    }

    /// The decoded kind, `None` if the wire value is unknown.
    pub fn kind(&self) -> Option<ControlKind> {
        ControlKind::from_u32(self.kind)
    }
}

const _: () = {
    use core::mem::{align_of, offset_of, size_of};
    assert!(size_of::<SensorSample>() == 80 && align_of::<SensorSample>() == 8);
    assert!(offset_of!(SensorSample, step) == 0);
    assert!(offset_of!(SensorSample, sim_time) == 8);
    assert!(offset_of!(SensorSample, sent_ns) == 16);
    assert!(offset_of!(SensorSample, vehicle) == 24);
    assert!(offset_of!(SensorSample, radar_valid) == 28);
    assert!(offset_of!(SensorSample, y) == 32);
    assert!(offset_of!(SensorSample, y_len) == 56);
    assert!(offset_of!(SensorSample, radar) == 64);
    assert!(size_of::<Command>() == 40 && align_of::<Command>() == 8);
    assert!(offset_of!(Command, vehicle) == 0);
    assert!(offset_of!(Command, step) == 8);
    assert!(offset_of!(Command, u) == 16);
    assert!(offset_of!(Command, sample_sent_ns) == 24);
    assert!(offset_of!(Command, sent_ns) == 32);
    assert!(size_of::<V2vPacket>() == 56 && align_of::<V2vPacket>() == 8);
    assert!(offset_of!(V2vPacket, sender) == 0);
    assert!(offset_of!(V2vPacket, step) == 8);
    assert!(offset_of!(V2vPacket, state) == 16);
    assert!(offset_of!(V2vPacket, u) == 40);
    assert!(offset_of!(V2vPacket, sent_ns) == 48);
    assert!(size_of::<Control>() == 24 && align_of::<Control>() == 8);
    assert!(offset_of!(Control, kind) == 0);
    assert!(offset_of!(Control, process) == 4);
    assert!(offset_of!(Control, step) == 8);
    assert!(offset_of!(Control, sent_ns) == 16);
};
