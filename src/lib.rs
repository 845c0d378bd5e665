//! platoon-emu: observer-based secure control of vehicle platoons under DoS.
//!
//! `core` is the pure math (no IPC, no clock); `sim` loops over it offline; `config` reads
//! scenario files; `output` writes the run folder; `linalg` and `lmi` are the domain-free
//! numerics under `analysis`, which synthesises gains and certifies DoS tolerance; `ipc` and
//! `emulator` run the same core as separate real-time processes.

pub mod analysis;
pub mod bench;
pub mod campaign;
pub mod config;
pub mod core;
pub mod emulator;
pub mod ipc;
pub mod linalg;
pub mod lmi;
pub mod output;
pub mod sim;
