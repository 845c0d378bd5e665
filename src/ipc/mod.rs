//! Inter-process communication of the emulator on top of iceoryx2 0.10.
//!
//! Self-contained (std, iceoryx2, libc, thiserror only):
//! - [`packets`]: the fixed-size `#[repr(C)]` packets exchanged in shared memory;
//! - [`names`]: per-run prefixes and the service names of one run;
//! - [`ports`]: node creation (per-run iceoryx2 config, quiet logging, umask 077) and thin
//!   publisher/subscriber/notifier/listener wrappers with the QoS of each service;
//! - [`wait`]: the wait strategy (iceoryx2 `WaitSet` plus an absolute-deadline `timerfd`,
//!   or busy polling);
//! - [`cleanup`]: removal and listing of a run's files, dead-node clean-up, file modes;
//! - [`clock`]: `CLOCK_MONOTONIC` in nanoseconds;
//! - [`pingpong`]: a two-process V2V round-trip benchmark (also the multi-process test).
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
pub mod names;
pub mod packets;

pub mod pingpong;
pub mod ports;
pub mod wait;

#[cfg(test)]
mod tests;

pub use cleanup::{
    clean_stale_runs, cleanup_dead_nodes, list_prefix_files, prefixes_on_disk, remove_prefix_files,
    restrict_file_modes, CleanupGuard, DeadNodeReport, StaleCleanup, SHM_DIR,
};
pub use clock::{monotonic_ns, own_cpu_ns, process_cpu_ns};
pub use names::{
    unique_run_id, RunPrefix, ServiceNames, WakeTarget, PROCESS_GATE, PROCESS_LAUNCHER,
    PROCESS_PLANT,
};
pub use packets::{Command, Control, ControlKind, SensorSample, V2vPacket};
pub use ports::{
    quiet_logging, run_config, wait_until_count, Receiver, RunNode, Sender, Svc, WakeListener,
    WakeNotifier,
};
pub use wait::{new_waitset, Pollable, TimerFd, WaitMode, Waiter, Wake};

use iceoryx2::node::{NodeCreationFailure, NodeListFailure};
use iceoryx2::port::listener::{ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::SemanticStringError;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::service_name::ServiceNameError;
use iceoryx2::waitset::{WaitSetAttachmentError, WaitSetCreateError, WaitSetRunError};

/// Every failure of this module.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// A run prefix was empty, too long or contained characters other than `[A-Za-z0-9_-]`.
    #[error("invalid run prefix {0:?} (1..=64 chars of [A-Za-z0-9_-])")]
    InvalidPrefix(String),
    /// A service, node or file name was rejected by iceoryx2.
    #[error("invalid iceoryx2 name {name:?}: {source:?}")]
    InvalidName {
        /// The rejected name.
        name: String,
        /// The iceoryx2 reason.
        source: SemanticStringError,
    },
    /// A service name was rejected by iceoryx2.
    #[error("invalid service name {name:?}: {source:?}")]
    InvalidServiceName {
        /// The rejected name.
        name: String,
        /// The iceoryx2 reason.
        source: ServiceNameError,
    },
    /// A vehicle/sender index outside the run's range.
    #[error("index {index} of {what} out of range (followers = {followers})")]
    IndexOutOfRange {
        /// Which channel was asked for.
        what: &'static str,
        /// The index asked for.
        index: u32,
        /// The run's number of followers.
        followers: u32,
    },
    /// Node creation failed.
    #[error("node creation failed: {0:?}")]
    Node(#[from] NodeCreationFailure),
    /// Listing nodes failed.
    #[error("node listing failed: {0:?}")]
    NodeList(#[from] NodeListFailure),
    /// Opening/creating a publish-subscribe service failed (e.g. incompatible type or QoS).
    #[error("publish-subscribe service {service}: {source:?}")]
    PubSubService {
        /// Service name.
        service: String,
        /// The iceoryx2 error.
        source: PublishSubscribeOpenOrCreateError,
    },
    /// Opening/creating an event service failed.
    #[error("event service {service}: {source:?}")]
    EventService {
        /// Service name.
        service: String,
        /// The iceoryx2 error.
        source: EventOpenOrCreateError,
    },
    /// Publisher creation failed (e.g. too many publishers).
    #[error("publisher creation failed: {0:?}")]
    PublisherCreate(#[from] PublisherCreateError),
    /// Subscriber creation failed.
    #[error("subscriber creation failed: {0:?}")]
    SubscriberCreate(#[from] SubscriberCreateError),
    /// Notifier creation failed.
    #[error("notifier creation failed: {0:?}")]
    NotifierCreate(#[from] NotifierCreateError),
    /// Listener creation failed.
    #[error("listener creation failed: {0:?}")]
    ListenerCreate(#[from] ListenerCreateError),
    /// Loaning a sample failed.
    #[error("loan failed: {0:?}")]
    Loan(#[from] LoanError),
    /// Sending a sample failed.
    #[error("send failed: {0:?}")]
    Send(#[from] SendError),
    /// Receiving a sample failed.
    #[error("receive failed: {0:?}")]
    Receive(#[from] ReceiveError),
    /// Notifying failed.
    #[error("notify failed: {0:?}")]
    Notify(#[from] NotifierNotifyError),
    /// Draining a listener failed.
    #[error("listener wait failed: {0:?}")]
    ListenerWait(#[from] ListenerWaitError),
    /// WaitSet creation failed.
    #[error("waitset creation failed: {0:?}")]
    WaitSetCreate(#[from] WaitSetCreateError),
    /// Attaching to a WaitSet failed.
    #[error("waitset attach failed: {0:?}")]
    WaitSetAttach(#[from] WaitSetAttachmentError),
    /// Waiting on a WaitSet failed.
    #[error("waitset wait failed: {0:?}")]
    WaitSetRun(#[from] WaitSetRunError),
    /// A busy-poll waiter has neither a pollable nor a deadline, so it would spin forever.
    #[error("nothing to wait on (no pollable, no deadline)")]
    NothingToWaitOn,
    /// The start-up handshake did not reach the expected count in time.
    #[error("handshake timeout: {what} reached {got} of {expected}")]
    HandshakeTimeout {
        /// What was counted.
        what: String,
        /// The count required.
        expected: usize,
        /// The count reached.
        got: usize,
    },
    /// A system call failed.
    #[error("{call} failed: {source}")]
    Sys {
        /// The call.
        call: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// A file-system operation on the run's files failed.
    #[error("{path}: {source}")]
    Io {
        /// The path concerned.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The ping-pong benchmark failed (child process or protocol).
    #[error("ping-pong: {0}")]
    PingPong(String),
}

impl IpcError {
    /// Wraps the current `errno` of a failed system call.
    pub(crate) fn last_os(call: &'static str) -> Self {
        IpcError::Sys {
            call,
            source: std::io::Error::last_os_error(),
        }
    }
}
