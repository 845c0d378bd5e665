//! Inter-process communication of the emulator on top of iceoryx2 0.10.
//!
//! Self-contained (std, iceoryx2, libc, thiserror only):
//! - [`packets`]: the fixed-size `#[repr(C)]` packets exchanged in shared memory;
//! - [`names`]: run ids, the file names of a run (`<id>.<rest>`) and its service names;
//! - [`lock`]: the lock a live run's launcher holds (`/dev/shm/<id>.run.lock`);
//! - [`ports`]: node creation (per-run iceoryx2 config, quiet logging, umask 077 while
//!   iceoryx2 creates files) and thin
//!   publisher/subscriber/notifier/listener wrappers with the QoS of each service;
//! - [`wait`]: the wait strategy (iceoryx2 `WaitSet` plus an absolute-deadline `timerfd`,
//!   or busy polling);
//! - [`cleanup`]: removal and listing of a run's files, dead-node clean-up, file modes;
//! - [`clock`]: `CLOCK_MONOTONIC` in nanoseconds and the one CPU-time reader;
//! - [`service`]: the base every port and clean-up stands on (iceoryx2 flavour, a run's
//!   config, quiet logging, the owner-only [`UmaskGuard`], the busy-poll trait);
//! - [`error`]: every failure of the module, one enum ([`IpcError`]).
//!
//! Imports run one way: `names`, `packets`, `clock`, `alloc`, `error` <- `lock`, `service` <-
//! `cleanup`, `ports` <- `wait`.
//!
//! Topology of one run with N followers (vehicle 0 is the leader, simulated by the plant):
//! plant -> vehicle i `sensor/i`; vehicle i -> plant `command/i`; sender j -> gate
//! `v2v_up/j` (j = 0 is published by the plant); gate -> receiver i `v2v_down/i`;
//! launcher -> all `control_down`; all -> launcher `control_up`. Wake-up events: `wake/vehicle/i`
//! (plant, gate, launcher notify), `wake/plant` (vehicles, launcher), `wake/gate` (V2V senders,
//! launcher), `wake/launcher` (every process). Each process waits on its one wake listener
//! (plus a timer), then drains every subscriber it owns.

pub mod alloc;
pub mod cleanup;
pub mod clock;
pub mod error;
pub mod lock;
pub mod names;
pub mod packets;
pub mod ports;
pub mod service;
pub mod wait;

#[cfg(test)]
mod tests;

pub use cleanup::{
    clean_stale_runs, cleanup_dead_nodes, list_prefix_files, prefixes_on_disk, remove_prefix_files,
    restrict_file_modes, run_files, CleanupGuard, DeadNodeReport, LiveRun, Liveness, RunFiles,
    StaleCleanup,
};
pub use clock::{children_cpu_ns, monotonic_ns, own_cpu_ns, own_cpu_us, process_cpu_ns};
pub use error::IpcError;
pub use lock::{lock_holder_pid, RunLock, TryLock};
pub use names::{
    unique_run_id, RunFile, RunPrefix, ServiceNames, WakeTarget, PROCESS_GATE, PROCESS_LAUNCHER,
    PROCESS_PLANT, SHM_DIR,
};
pub use packets::{Command, Control, ControlKind, SensorSample, V2vPacket};
pub use ports::{
    wait_until_count, Channel, Counterpart, EventLimits, PubSubLimits, Receiver, RunNode, Sender,
    WakeListener, WakeNotifier,
};
pub use service::{quiet_logging, run_config, Pollable, Svc, UmaskGuard};
pub use wait::{
    continued, new_waitset, note_continues, wakeups, EpollSet, TimerFd, WaitMode, Waiter, Wake,
};
