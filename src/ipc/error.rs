//! Every failure of the ipc module, one enum so callers match on what went wrong.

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
    /// A run id was empty, too long or contained characters other than `[A-Za-z0-9_-]`.
    #[error("invalid run id {0:?} (1..=47 characters of [A-Za-z0-9_-])")]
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
    /// A service of the run exists with other limits than this run's ports set: created by
    /// another program (or a process of another build), so it is refused rather than joined.
    #[error(
        "service {service} was created by someone else: it has {found}, this run needs {expected}"
    )]
    ForeignService {
        /// The service name.
        service: String,
        /// Its limits as found.
        found: String,
        /// The limits this run sets.
        expected: String,
    },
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
