"""The seat's iceoryx2 node and ports, with the exact limits of the seat file.

Every publish-subscribe service of a run has exactly one publisher and limits the Rust ports
check exactly (src/ipc/ports.rs): opening an existing service treats the requested numbers
as minimums, so after `open_or_create` the port compares the service's static config with
the seat file and refuses one that differs (created by someone else). The seat requests the
same numbers, so a service it creates first is accepted by the Rust side too.
"""

from __future__ import annotations

import ctypes
import gc
import os
import time
from typing import Any, Callable, Generic, Optional, TypeVar

import iceoryx2 as iox2

from .packets import Command, Control, SensorSample, V2vPacket, copy_payload
from .seatfile import Event, PubSub, SeatFile

S = TypeVar("S", bound=ctypes.Structure)


class SeatPortError(Exception):
    """A service could not be opened, has foreign limits, or a counterpart never came."""


def monotonic_ns() -> int:
    """CLOCK_MONOTONIC in ns: the clock of every `*_ns` field (the Rust processes' clock)."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class _Umask:
    """Umask 077 while iceoryx2 creates files, as the Rust processes do (owner-only run)."""

    def __enter__(self) -> None:
        self._old = os.umask(0o077)

    def __exit__(self, *_: object) -> None:
        os.umask(self._old)


def _wait_until(what: str, timeout_s: float, count: Callable[[], int]) -> None:
    """Polls `count` every millisecond until it is at least 1, at most `timeout_s`."""
    until = time.monotonic() + timeout_s
    while count() < 1:
        if time.monotonic() >= until:
            raise SeatPortError(f"handshake: no counterpart on {what} within {timeout_s} s")
        time.sleep(0.001)


class SeatPorts:
    """Node and every port of follower I's seat; `close()` releases them (and with them the
    node's files) explicitly, since Python does not promise to drop objects at exit."""

    def __init__(self, seat: SeatFile) -> None:
        self.seat = seat
        iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
        config = iox2.config.default()
        # The run's files are `<run id>.<rest>` (docs/protocols.md, run ids).
        config.global_cfg.prefix = iox2.FileName.new(seat.iceoryx2_prefix)
        self._services: list[Any] = []
        with _Umask():
            # Signals are the library's (a flag checked after each bounded wait).
            self.node: Any = (
                iox2.NodeBuilder.new()
                .name(iox2.NodeName.new(seat.node_name))
                .config(config)
                .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
                .create(iox2.ServiceType.Ipc)
            )
            s = seat.services
            self.ctrl_down = self._subscriber(s.control_down, Control)
            self.ctrl_up = self._publisher(s.control_up, Control)
            self.wake_launcher = self._notifier(s.wake_launcher)
            self.wake = self._listener(s.wake)
            self.sensor = self._subscriber(s.sensor, SensorSample)
            self.v2v_in = self._subscriber(s.v2v_down, V2vPacket)
            self.command = self._publisher(s.command, Command)
            self.v2v_out = self._publisher(s.v2v_up, V2vPacket)
            self.wake_plant = self._notifier(s.wake_plant)
            self.wake_gate = self._notifier(s.wake_gate)

    def _pubsub(self, spec: PubSub, payload: type[ctypes.Structure]) -> Any:
        # The binding reads the same static method (iceoryx2/type_name.py).
        name = str(getattr(payload, "type_name")())
        if ctypes.sizeof(payload) != spec.payload_size or name != spec.payload:
            raise SeatPortError(
                f"{spec.name}: the seat file wants {spec.payload} of {spec.payload_size} bytes, "
                f"this library has {name} of {ctypes.sizeof(payload)}"
            )
        try:
            service = (
                self.node.service_builder(iox2.ServiceName.new(spec.name))
                .publish_subscribe(payload)
                .history_size(0)
                .enable_safe_overflow(True)
                .subscriber_max_buffer_size(spec.buffer)
                .max_publishers(spec.publishers)
                .max_subscribers(spec.subscribers)
                .max_nodes(spec.nodes)
                .open_or_create()
            )
        except Exception as e:  # the binding's errors share no base class
            raise SeatPortError(f"{spec.name}: {type(e).__name__} {e}") from e
        c = service.static_config
        got = (
            c.max_publishers,
            c.max_subscribers,
            c.max_nodes,
            c.subscriber_max_buffer_size,
            c.history_size,
            c.has_safe_overflow,
        )
        want = (spec.publishers, spec.subscribers, spec.nodes, spec.buffer, 0, True)
        if got != want:
            raise SeatPortError(
                f"{spec.name}: created by someone else: publishers/subscribers/nodes/buffer/"
                f"history/safe overflow {got}, expected {want}"
            )
        self._services.append(service)
        return service

    def _publisher(self, spec: PubSub, payload: type[ctypes.Structure]) -> Sender:
        service = self._pubsub(spec, payload)
        try:
            port = service.publisher_builder().create()
        except Exception as e:
            raise SeatPortError(f"{spec.name}: {type(e).__name__} {e}") from e
        return Sender(spec.name, service, port)

    def _subscriber(self, spec: PubSub, payload: type[S]) -> Receiver[S]:
        service = self._pubsub(spec, payload)
        try:
            port = service.subscriber_builder().buffer_size(spec.buffer).create()
        except Exception as e:
            raise SeatPortError(f"{spec.name}: {type(e).__name__} {e}") from e
        return Receiver(spec.name, service, port, payload)

    def _event(self, spec: Event) -> Any:
        try:
            service = (
                self.node.service_builder(iox2.ServiceName.new(spec.name))
                .event()
                .max_notifiers(spec.notifiers)
                .max_listeners(spec.listeners)
                .max_nodes(spec.nodes)
                .open_or_create()
            )
        except Exception as e:
            raise SeatPortError(f"{spec.name}: {type(e).__name__} {e}") from e
        self._services.append(service)
        return service

    def _notifier(self, spec: Event) -> Notifier:
        service = self._event(spec)
        try:
            return Notifier(spec.name, service, service.notifier_builder().create())
        except Exception as e:
            raise SeatPortError(f"{spec.name}: {type(e).__name__} {e}") from e

    def _listener(self, spec: Event) -> Listener:
        service = self._event(spec)
        try:
            return Listener(spec.name, service, service.listener_builder().create())
        except Exception as e:
            raise SeatPortError(f"{spec.name}: {type(e).__name__} {e}") from e

    def wait_for_counterparts(self) -> None:
        """Handshake step 1, as the Rust vehicle does it: the plant's sensor publisher, the
        gate's downlink publisher, the plant's and gate's subscribers and listeners."""
        t = self.seat.liveness.handshake_timeout
        _wait_until(
            self.sensor.name, t, lambda: self.sensor.service.dynamic_config.number_of_publishers
        )
        _wait_until(
            self.v2v_in.name, t, lambda: self.v2v_in.service.dynamic_config.number_of_publishers
        )
        _wait_until(
            self.command.name, t, lambda: self.command.service.dynamic_config.number_of_subscribers
        )
        _wait_until(
            self.v2v_out.name, t, lambda: self.v2v_out.service.dynamic_config.number_of_subscribers
        )
        _wait_until(
            self.wake_plant.name,
            t,
            lambda: self.wake_plant.service.dynamic_config.number_of_listeners,
        )
        _wait_until(
            self.wake_gate.name,
            t,
            lambda: self.wake_gate.service.dynamic_config.number_of_listeners,
        )

    def close(self) -> None:
        """Releases every port, then the services and the node (removing the node's files)."""
        for p in (
            self.ctrl_down,
            self.ctrl_up,
            self.wake_launcher,
            self.wake,
            self.sensor,
            self.v2v_in,
            self.command,
            self.v2v_out,
            self.wake_plant,
            self.wake_gate,
        ):
            p.delete()
        self._services.clear()
        del self.node
        gc.collect()


class Sender:
    """A publisher of one service."""

    def __init__(self, name: str, service: Any, port: Any) -> None:
        self.name, self.service, self.port = name, service, port

    def send(self, value: ctypes.Structure) -> None:
        """Publishes a copy of `value`."""
        self.port.send_copy(value)

    def delete(self) -> None:
        """Releases the port."""
        self.port.delete()


class Receiver(Generic[S]):
    """A subscriber of one service, handing out copies of the payload."""

    def __init__(self, name: str, service: Any, port: Any, payload: type[S]) -> None:
        self.name, self.service, self.port, self.payload = name, service, port, payload

    def receive(self) -> Optional[S]:
        """The oldest buffered payload (a copy; the sample is released at once), or None."""
        sample = self.port.receive()
        if sample is None:
            return None
        value = copy_payload(self.payload, sample.payload_ptr)
        sample.delete()
        return value

    def has_samples(self) -> bool:
        """Whether a receive would return something."""
        return bool(self.port.has_samples())

    def delete(self) -> None:
        """Releases the port."""
        self.port.delete()


class Notifier(Sender):
    """A notifier of one wake-up event."""

    def notify(self) -> None:
        """Wakes the event's listener."""
        self.port.notify()


class Listener(Sender):
    """The seat's wake-up listener."""

    def wait(self, timeout_s: float) -> None:
        """Waits for a wake-up at most `timeout_s`, consuming every pending one; a signal
        ends the wait early (the caller looks at its flags afterwards)."""
        try:
            self.port.timed_wait(iox2.Duration.from_nanos(max(0, int(timeout_s * 1e9))))
        except iox2.ListenerWaitError:
            # InterruptSignal: a signal arrived; the handler's flag is read by the caller.
            pass
