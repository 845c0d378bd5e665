//! Node creation and thin port wrappers carrying the QoS of each service.
//!
//! QoS (N = followers). Publish-subscribe: history 0, safe overflow on (the oldest sample is
//! dropped, so the newest is never lost). Every publish-subscribe service has exactly one
//! publisher, its one legitimate sender: a second publisher (another process forging states
//! or control messages) is refused by iceoryx2. Opening an existing service would treat the
//! numbers as minimum requirements, so every port checks that the service it opened has
//! exactly these numbers ([`IpcError::ForeignService`] otherwise): a service created first by
//! someone else with room for more publishers is refused, not joined.
//!
//! | service | publishers | subscribers | nodes | subscriber buffer |
//! |---|---|---|---|---|
//! | `sensor/i`, `command/i` | 1 | 2 | 3 | 4 |
//! | `v2v_up/j` | 1 | 2 | 3 | 8 |
//! | `v2v_down/i` | 1 | 2 | 3 | max(8, 2(N+1)) |
//! | `control_down` | 1 | N+4 | N+5 | 16 |
//! | `gate_status` | 1 | 2 | 3 | 16 |
//! | `control_up/<process>` | 1 | 2 | 3 | 16 |
//!
//! Events (one listener each, one spare): `wake/vehicle/i` 4 notifiers (plant, gate,
//! launcher, spare), `wake/plant` N+3, `wake/gate` N+4, `wake/launcher` N+5; nodes =
//! notifiers + listeners. A forged wake-up costs a spurious wake, nothing else: receivers
//! always check what they drain.
//!
//! Files: the node and every service and port are created under a [`UmaskGuard`] (owner-only,
//! the process's umask restored afterwards, so the run folder follows the user's umask). The
//! publisher-subscriber connections iceoryx2 opens later, in `send`/`receive`, get mode 0600
//! from iceoryx2 itself; the WaitSet is an epoll instance and creates no file.

use super::alloc::in_ipc;
use super::error::IpcError;
use super::names::{ServiceNames, WakeTarget};
use super::packets::{Command, Control, SensorSample, V2vPacket};
use super::service::{quiet_logging, run_config, Pollable, Svc, UmaskGuard};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{NodeBuilder, NodeName, PortFactory as _, ServiceName, ZeroCopySend};
use iceoryx2::service::port_factory::{event, publish_subscribe};
use std::fmt::Debug;
use std::time::{Duration, Instant};

/// Polls `count` every millisecond until it is at least `expected` or `timeout` has passed.
pub fn wait_until_count(
    what: &str,
    expected: usize,
    timeout: Duration,
    mut count: impl FnMut() -> usize,
) -> Result<(), IpcError> {
    let start = Instant::now();
    loop {
        let got = count();
        if got >= expected {
            return Ok(());
        }
        if start.elapsed() >= timeout {
            return Err(IpcError::HandshakeTimeout {
                what: what.to_owned(),
                expected,
                got,
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// A port whose other side the start-up handshake waits for (every process of a run attaches
/// its ports first, then waits until each has its counterpart).
pub trait Counterpart {
    /// Waits until at least one port is attached on the other side.
    fn wait_for_counterpart(&self, timeout: Duration) -> Result<(), IpcError>;
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Counterpart for Sender<T> {
    fn wait_for_counterpart(&self, timeout: Duration) -> Result<(), IpcError> {
        self.wait_for_subscribers(1, timeout)
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Counterpart for Receiver<T> {
    fn wait_for_counterpart(&self, timeout: Duration) -> Result<(), IpcError> {
        self.wait_for_publishers(1, timeout)
    }
}

impl Counterpart for WakeNotifier {
    fn wait_for_counterpart(&self, timeout: Duration) -> Result<(), IpcError> {
        self.wait_for_listeners(1, timeout)
    }
}

impl Counterpart for WakeListener {
    fn wait_for_counterpart(&self, timeout: Duration) -> Result<(), IpcError> {
        self.wait_for_notifiers(1, timeout)
    }
}

/// The limits of a publish-subscribe service (every one: history 0, safe overflow).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubLimits {
    /// Publishers: always 1, the channel's one legitimate sender.
    pub publishers: usize,
    /// Subscribers.
    pub subscribers: usize,
    /// Nodes.
    pub nodes: usize,
    /// Subscriber buffer (samples).
    pub buffer: usize,
}

/// The limits of a wake-up event service (one listener plus a spare; nodes = notifiers +
/// listeners).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventLimits {
    /// Notifiers.
    pub notifiers: usize,
    /// Listeners.
    pub listeners: usize,
}

impl EventLimits {
    /// Nodes the service admits.
    pub fn nodes(&self) -> usize {
        self.notifiers + self.listeners
    }
}

/// The publish-subscribe channels of a run, by kind (the index, if any, is the service name's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// `sensor/i`.
    Sensor,
    /// `command/i`.
    Command,
    /// `v2v_up/j`.
    V2vUp,
    /// `v2v_down/i`.
    V2vDown,
    /// `control_down`.
    ControlDown,
    /// `control_up/<process>`.
    ControlUp,
    /// `gate_status`.
    GateStatus,
}

impl Channel {
    /// The exact limits of this channel in a run with `followers` followers: the one
    /// definition both the ports and the seat file (docs/formats.md) use.
    pub fn limits(self, followers: usize) -> PubSubLimits {
        let point = |buffer| PubSubLimits {
            publishers: 1,
            subscribers: 2,
            nodes: 3,
            buffer,
        };
        match self {
            Channel::Sensor | Channel::Command => point(4),
            Channel::V2vUp => point(8),
            Channel::V2vDown => point(8.max(2 * (followers + 1))),
            Channel::ControlUp | Channel::GateStatus => point(16),
            Channel::ControlDown => PubSubLimits {
                publishers: 1,
                subscribers: followers + 4,
                nodes: followers + 5,
                buffer: 16,
            },
        }
    }
}

impl WakeTarget {
    /// The limits of this wake-up event in a run with `followers` followers.
    pub fn limits(self, followers: usize) -> EventLimits {
        let notifiers = match self {
            WakeTarget::Vehicle(_) => 4,
            WakeTarget::Plant => followers + 3,
            WakeTarget::Gate => followers + 4,
            WakeTarget::Launcher => followers + 5,
        };
        EventLimits {
            notifiers,
            listeners: 2,
        }
    }
}

/// The largest event id of a wake event: every notifier sends the default id 0. iceoryx2's
/// default (255) makes each listener drain swap 256 counters in shared memory.
pub const WAKE_EVENT_ID_MAX: usize = 0;

/// An iceoryx2 node of one run plus the run's service names; creates every port.
#[derive(Debug)]
pub struct RunNode {
    node: Node<Svc>,
    names: ServiceNames,
}

impl RunNode {
    /// Creates a node named `name` for the run: quiet logging, umask 077 while it is created
    /// (so iceoryx2's files are owner-only), per-run config prefix.
    pub fn new(names: ServiceNames, name: &str) -> Result<Self, IpcError> {
        quiet_logging();
        let _umask = UmaskGuard::owner_only();
        let config = run_config(names.prefix())?;
        let node_name = NodeName::new(name).map_err(|source| IpcError::InvalidName {
            name: name.to_owned(),
            source,
        })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .create::<Svc>()?;
        Ok(Self { node, names })
    }

    /// The underlying iceoryx2 node.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// The run's service names.
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    fn n(&self) -> usize {
        self.names.followers() as usize
    }

    fn pubsub<T: Debug + Copy + ZeroCopySend>(
        &self,
        name: &ServiceName,
        q: PubSubLimits,
    ) -> Result<publish_subscribe::PortFactory<Svc, T, ()>, IpcError> {
        self.node
            .service_builder(name)
            .publish_subscribe::<T>()
            .history_size(0)
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(q.buffer)
            .max_publishers(q.publishers)
            .max_subscribers(q.subscribers)
            .max_nodes(q.nodes)
            .open_or_create()
            .map_err(|source| IpcError::PubSubService {
                service: name.to_string(),
                source,
            })
            .and_then(|service| {
                let c = service.static_config();
                let got = [
                    c.max_publishers(),
                    c.max_subscribers(),
                    c.max_nodes(),
                    c.subscriber_max_buffer_size(),
                    c.history_size(),
                ];
                let want = [q.publishers, q.subscribers, q.nodes, q.buffer, 0];
                if got == want && c.has_safe_overflow() {
                    Ok(service)
                } else {
                    Err(IpcError::ForeignService {
                        service: name.to_string(),
                        found: format!(
                            "publishers/subscribers/nodes/buffer/history {got:?}, safe overflow {}",
                            c.has_safe_overflow()
                        ),
                        expected: format!("{want:?}, safe overflow true"),
                    })
                }
            })
    }

    fn sender<T: Debug + Copy + ZeroCopySend>(
        &self,
        name: ServiceName,
        q: PubSubLimits,
    ) -> Result<Sender<T>, IpcError> {
        let _umask = UmaskGuard::owner_only();
        let service = self.pubsub::<T>(&name, q)?;
        let port = service.publisher_builder().create()?;
        Ok(Sender { service, port })
    }

    fn receiver<T: Debug + Copy + ZeroCopySend>(
        &self,
        name: ServiceName,
        q: PubSubLimits,
    ) -> Result<Receiver<T>, IpcError> {
        let _umask = UmaskGuard::owner_only();
        let service = self.pubsub::<T>(&name, q)?;
        let port = service
            .subscriber_builder()
            .buffer_size(q.buffer)
            .create()?;
        Ok(Receiver { service, port })
    }

    fn limits(&self, channel: Channel) -> PubSubLimits {
        channel.limits(self.n())
    }

    /// Gate side of `gate_status`.
    pub fn gate_status_sender(&self) -> Result<Sender<Control>, IpcError> {
        self.sender(self.names.gate_status()?, self.limits(Channel::GateStatus))
    }

    /// Plant side of `gate_status`.
    pub fn gate_status_receiver(&self) -> Result<Receiver<Control>, IpcError> {
        self.receiver(self.names.gate_status()?, self.limits(Channel::GateStatus))
    }

    /// Plant side of `sensor/i`.
    pub fn sensor_sender(&self, i: u32) -> Result<Sender<SensorSample>, IpcError> {
        self.sender(self.names.sensor(i)?, self.limits(Channel::Sensor))
    }

    /// Vehicle side of `sensor/i`.
    pub fn sensor_receiver(&self, i: u32) -> Result<Receiver<SensorSample>, IpcError> {
        self.receiver(self.names.sensor(i)?, self.limits(Channel::Sensor))
    }

    /// Vehicle side of `command/i`.
    pub fn command_sender(&self, i: u32) -> Result<Sender<Command>, IpcError> {
        self.sender(self.names.command(i)?, self.limits(Channel::Command))
    }

    /// Plant side of `command/i`.
    pub fn command_receiver(&self, i: u32) -> Result<Receiver<Command>, IpcError> {
        self.receiver(self.names.command(i)?, self.limits(Channel::Command))
    }

    /// Sender j's side of `v2v_up/j` (the plant for j = 0).
    pub fn v2v_up_sender(&self, j: u32) -> Result<Sender<V2vPacket>, IpcError> {
        self.sender(self.names.v2v_up(j)?, self.limits(Channel::V2vUp))
    }

    /// Gate side of `v2v_up/j`.
    pub fn v2v_up_receiver(&self, j: u32) -> Result<Receiver<V2vPacket>, IpcError> {
        self.receiver(self.names.v2v_up(j)?, self.limits(Channel::V2vUp))
    }

    /// Gate side of `v2v_down/i`.
    pub fn v2v_down_sender(&self, i: u32) -> Result<Sender<V2vPacket>, IpcError> {
        self.sender(self.names.v2v_down(i)?, self.limits(Channel::V2vDown))
    }

    /// Receiver i's side of `v2v_down/i`.
    pub fn v2v_down_receiver(&self, i: u32) -> Result<Receiver<V2vPacket>, IpcError> {
        self.receiver(self.names.v2v_down(i)?, self.limits(Channel::V2vDown))
    }

    /// Launcher side of `control_down`.
    pub fn control_down_sender(&self) -> Result<Sender<Control>, IpcError> {
        self.sender(
            self.names.control_down()?,
            self.limits(Channel::ControlDown),
        )
    }

    /// Process side of `control_down`.
    pub fn control_down_receiver(&self) -> Result<Receiver<Control>, IpcError> {
        self.receiver(
            self.names.control_down()?,
            self.limits(Channel::ControlDown),
        )
    }

    /// Process side of `control_up/<process>` (`process` as in `Control::process`).
    pub fn control_up_sender(&self, process: u32) -> Result<Sender<Control>, IpcError> {
        self.sender(
            self.names.control_up(process)?,
            self.limits(Channel::ControlUp),
        )
    }

    /// Launcher side of `control_up/<process>`.
    pub fn control_up_receiver(&self, process: u32) -> Result<Receiver<Control>, IpcError> {
        self.receiver(
            self.names.control_up(process)?,
            self.limits(Channel::ControlUp),
        )
    }

    fn event(&self, target: WakeTarget) -> Result<event::PortFactory<Svc>, IpcError> {
        let name = self.names.wake(target)?;
        let q = target.limits(self.n());
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(q.notifiers)
            .max_listeners(q.listeners)
            .max_nodes(q.nodes())
            .event_id_max_value(WAKE_EVENT_ID_MAX)
            .open_or_create()
            .map_err(|source| IpcError::EventService {
                service: name.to_string(),
                source,
            })
    }

    /// A notifier on `target`'s wake event.
    pub fn wake_notifier(&self, target: WakeTarget) -> Result<WakeNotifier, IpcError> {
        let _umask = UmaskGuard::owner_only();
        let service = self.event(target)?;
        let port = service.notifier_builder().create()?;
        Ok(WakeNotifier { service, port })
    }

    /// The listener of `target`'s wake event (the process `target` itself).
    pub fn wake_listener(&self, target: WakeTarget) -> Result<WakeListener, IpcError> {
        let _umask = UmaskGuard::owner_only();
        let service = self.event(target)?;
        let port = service.listener_builder().create()?;
        Ok(WakeListener { service, port })
    }
}

/// A publisher plus its service (for the handshake count).
#[derive(Debug)]
pub struct Sender<T: Debug + Copy + ZeroCopySend + 'static> {
    service: publish_subscribe::PortFactory<Svc, T, ()>,
    port: Publisher<Svc, T, ()>,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Sender<T> {
    /// Publishes a copy of `value` (zero-copy loan + write); returns the number of receivers.
    pub fn send(&self, value: T) -> Result<usize, IpcError> {
        in_ipc(|| Ok(self.port.loan_uninit()?.write_payload(value).send()?))
    }

    /// Number of subscribers currently attached to the service.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Handshake: waits until at least `n` subscribers are attached.
    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> Result<(), IpcError> {
        let what = format!("subscribers of {}", self.service.name());
        wait_until_count(&what, n, timeout, || self.subscribers())
    }

    /// The raw iceoryx2 publisher.
    pub fn port(&self) -> &Publisher<Svc, T, ()> {
        &self.port
    }
}

/// A subscriber plus its service (for the handshake count).
#[derive(Debug)]
pub struct Receiver<T: Debug + Copy + ZeroCopySend + 'static> {
    service: publish_subscribe::PortFactory<Svc, T, ()>,
    port: Subscriber<Svc, T, ()>,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Receiver<T> {
    /// Takes the oldest buffered sample (a copy), `None` if empty.
    pub fn receive(&self) -> Result<Option<T>, IpcError> {
        in_ipc(|| Ok(self.port.receive()?.map(|s| *s.payload())))
    }

    /// Receives until `None`, calling `f` on each sample in order; returns how many.
    pub fn drain(&self, mut f: impl FnMut(T)) -> Result<usize, IpcError> {
        let mut n = 0;
        while let Some(v) = self.receive()? {
            f(v);
            n += 1;
        }
        Ok(n)
    }

    /// Receives until `None` and returns only the newest sample.
    pub fn latest(&self) -> Result<Option<T>, IpcError> {
        let mut last = None;
        self.drain(|v| last = Some(v))?;
        Ok(last)
    }

    /// Number of publishers currently attached to the service.
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// Handshake: waits until at least `n` publishers are attached.
    pub fn wait_for_publishers(&self, n: usize, timeout: Duration) -> Result<(), IpcError> {
        let what = format!("publishers of {}", self.service.name());
        wait_until_count(&what, n, timeout, || self.publishers())
    }

    /// The raw iceoryx2 subscriber.
    pub fn port(&self) -> &Subscriber<Svc, T, ()> {
        &self.port
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Pollable for Receiver<T> {
    fn has_pending(&self) -> bool {
        self.port.has_samples().unwrap_or(true)
    }
}

/// A notifier plus its event service (for the handshake count).
#[derive(Debug)]
pub struct WakeNotifier {
    service: event::PortFactory<Svc>,
    port: Notifier<Svc>,
}

impl WakeNotifier {
    /// Wakes the listener(s); returns how many were notified.
    pub fn notify(&self) -> Result<usize, IpcError> {
        in_ipc(|| Ok(self.port.notify()?))
    }

    /// Number of listeners attached to the event.
    pub fn listeners(&self) -> usize {
        self.service.dynamic_config().number_of_listeners()
    }

    /// Handshake: waits until at least `n` listeners are attached.
    pub fn wait_for_listeners(&self, n: usize, timeout: Duration) -> Result<(), IpcError> {
        let what = format!("listeners of {}", self.service.name());
        wait_until_count(&what, n, timeout, || self.listeners())
    }

    /// The raw iceoryx2 notifier.
    pub fn port(&self) -> &Notifier<Svc> {
        &self.port
    }
}

/// A listener plus its event service (for the handshake count).
#[derive(Debug)]
pub struct WakeListener {
    service: event::PortFactory<Svc>,
    port: Listener<Svc>,
}

impl WakeListener {
    /// Consumes every pending notification without blocking; returns how many.
    pub fn drain(&self) -> Result<u64, IpcError> {
        in_ipc(|| Ok(self.port.try_wait(|_| {})?))
    }

    /// Number of notifiers attached to the event.
    pub fn notifiers(&self) -> usize {
        self.service.dynamic_config().number_of_notifiers()
    }

    /// Handshake: waits until at least `n` notifiers are attached.
    pub fn wait_for_notifiers(&self, n: usize, timeout: Duration) -> Result<(), IpcError> {
        let what = format!("notifiers of {}", self.service.name());
        wait_until_count(&what, n, timeout, || self.notifiers())
    }

    /// The raw iceoryx2 listener (attachable to a `WaitSet`).
    pub fn port(&self) -> &Listener<Svc> {
        &self.port
    }
}
