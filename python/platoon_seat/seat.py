"""The seat protocol of follower I (docs/seat-protocol.md), around a user's controller.

`run(seat, controller)` opens the ports, runs the handshake (counterparts, Ready, Start),
then answers every sample with the controller's command (and, at beacon steps, its V2V
packet), sends heartbeats, stops on Stop or on a Lost naming this follower, writes the
report `vehicle-I.json` and says Done. Every wait is bounded by the next heartbeat.
"""

from __future__ import annotations

import enum
import json
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any, Optional, Protocol

from .latency import LatencyHistogram
from .packets import Command, Control, SensorSample, V2vPacket
from .ports import SeatPortError, SeatPorts, monotonic_ns
from .seatfile import SeatFile, process_exists

#: Version of this library, noted in the report.
VERSION = "0.1.0"


@dataclass(frozen=True)
class Sample:
    """What the plant measured for this follower at control step `step`."""

    #: Control step k.
    step: int
    #: t_k (s).
    sim_time: float
    #: CLOCK_MONOTONIC ns at publication.
    sent_ns: int
    #: `y = C x + noise`, all three entries (rows beyond `y_len` are zero).
    y: tuple[float, float, float]
    #: Rows of C in use.
    y_len: int
    #: `[p_{i-1} - p_i, v_{i-1} - v_i] + noise`, None when the predecessor is out of range.
    radar: Optional[tuple[float, float]]


@dataclass(frozen=True)
class Packet:
    """A V2V packet forwarded by the gate (sent at `step`, usable from `step + 1` on)."""

    #: Vehicle j (0 = leader).
    sender: int
    #: Step at which `state` was valid.
    step: int
    #: The sender's estimate `xhat_j(step)` (the leader's true state).
    state: tuple[float, float, float]
    #: The sender's command (the leader's acceleration).
    u: float
    #: CLOCK_MONOTONIC ns at the original publication.
    sent_ns: int


@dataclass(frozen=True)
class Action:
    """The controller's answer to one sample."""

    #: Command u_i(k) (m/s²), already saturated as the controller wants it.
    u: float
    #: The state `[p, v, a]` to broadcast at beacon steps (the controller's `xhat_i(k)`).
    state: Sequence[float]
    #: Whether some V2V link was stale (the `mode` column of `trajectory.csv`).
    degraded: bool = False


class Controller(Protocol):
    """What a seat runs: one call per answered sample."""

    def control(self, sample: Sample, packets: Sequence[Packet]) -> Action:
        """The command for `sample`, given the V2V packets received since the previous
        call (from the follower's V2V neighbours, in arrival order)."""
        ...


class Ending(enum.Enum):
    """Why the seat stopped."""

    #: The launcher said Stop (the run is over).
    STOPPED = "stopped"
    #: The launcher declared this seat lost.
    LOST = "lost"
    #: The launcher no longer exists.
    LAUNCHER_GONE = "launcher gone"
    #: SIGINT or SIGTERM.
    SIGNAL = "signal"
    #: Stop, a signal or the launcher's end came before Start.
    NOT_STARTED = "not started"


class _Flags:
    """Termination signals seen (the handler only sets a flag; the loop looks after each
    bounded wait)."""

    def __init__(self) -> None:
        self.terminate = False
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Optional[FrameType]) -> None:
        self.terminate = True

    def install(self) -> None:
        """Catches SIGINT and SIGTERM."""
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handler)

    def restore(self) -> None:
        """Puts the previous handlers back."""
        for s, h in self._old.items():
            signal.signal(s, h)


class _Seat:
    """One seat's state: ports, counters, the heartbeat clock."""

    def __init__(self, seat: SeatFile, ports: SeatPorts, flags: _Flags) -> None:
        self.seat, self.ports, self.flags = seat, ports, flags
        self.kinds = seat.control_kinds
        self.heartbeat_ns = int(seat.liveness.heartbeat * 1e9)
        self.heartbeat_due = 0
        self.launcher_gone = False
        self.notify = not seat.busy_poll
        self.neighbours = {int(n["source"]) for n in seat.model.get("neighbours", [])}
        self.last_step: Optional[int] = None
        self.pending: list[Packet] = []
        self.max_pending = 4 * max(1, len(self.neighbours))
        self.counters = {
            "steps": 0,
            "skipped_samples": 0,
            "invalid_packets": 0,
            "unknown_senders": 0,
            "future_packets": 0,
        }
        self.notes = [f"python seat (platoon_seat {VERSION})"]
        # The built-in vehicle's paths, measured the same way (the launcher labels them
        # as an outside seat's).
        self.latency = {
            "v2v_pickup": LatencyHistogram(),
            "vehicle_compute": LatencyHistogram(),
            "vehicle_wakeup": LatencyHistogram(),
        }

    # --- talking to the launcher -------------------------------------------------------

    def tell_launcher(self, kind: str, step: int, wake: bool) -> None:
        """Sends `kind` (a key of `control_kinds`) on `control_up/vehicle/I`."""
        self.ports.ctrl_up.send(Control(self.kinds[kind], self.seat.follower, step, monotonic_ns()))
        if wake:
            self.ports.wake_launcher.notify()

    def keep_alive(self) -> int:
        """Sends the heartbeat if one is due and looks for the launcher; returns now (ns)."""
        now = monotonic_ns()
        if now >= self.heartbeat_due:
            self.tell_launcher("heartbeat", self.counters["steps"], False)
            self.heartbeat_due = now + self.heartbeat_ns
            pid = self.seat.launcher_pid
            if pid is not None and not process_exists(pid):
                print(f"{self.seat.node_name}: the launcher is gone, stopping", file=sys.stderr)
                self.launcher_gone = True
        return now

    def wait(self, deadline_ns: Optional[int] = None) -> None:
        """Waits for a wake-up, at most until `deadline_ns` and never past the next heartbeat
        (which it then sends)."""
        due = self.heartbeat_due if deadline_ns is None else min(deadline_ns, self.heartbeat_due)
        timeout_s = max(0, due - monotonic_ns()) / 1e9
        if self.notify:
            self.ports.wake.wait(timeout_s)
        else:
            # --busy-poll: nobody notifies; poll every 100 µs, bounded by the same deadline.
            until = time.monotonic() + timeout_s
            p = self.ports
            while (
                not (p.sensor.has_samples() or p.ctrl_down.has_samples() or self.flags.terminate)
                and time.monotonic() < until
            ):
                time.sleep(0.0001)
        self.keep_alive()

    def read_control(self) -> Optional[Ending]:
        """Drains `control_down`: Stop, or a Lost naming this follower, end the seat."""
        me = self.seat.follower
        while (c := self.ports.ctrl_down.receive()) is not None:
            if c.kind == self.kinds["stop"]:
                return Ending.STOPPED
            if c.kind == self.kinds["lost"] and c.process == me:
                self.notes.append(f"declared lost by the launcher at step {c.step}: stopping")
                print(f"{self.seat.node_name}: declared lost, stopping", file=sys.stderr)
                return Ending.LOST
        return None

    def handshake(self) -> Optional[Ending]:
        """Counterparts, Ready, then Start (heartbeats meanwhile); an Ending if it never came."""
        self.ports.wait_for_counterparts()
        self.tell_launcher("ready", 0, True)
        give_up = monotonic_ns() + int(self.seat.liveness.start_timeout * 1e9)
        while True:
            self.wait(give_up)
            if self.flags.terminate or self.launcher_gone:
                return Ending.NOT_STARTED
            while (c := self.ports.ctrl_down.receive()) is not None:
                if c.kind == self.kinds["start"]:
                    return None
                if c.kind == self.kinds["stop"]:
                    return Ending.NOT_STARTED
            if monotonic_ns() >= give_up:
                raise SeatPortError(f"no Start within {self.seat.liveness.start_timeout} s")

    # --- the control loop --------------------------------------------------------------

    def take_packets(self, current: int) -> None:
        """Keeps every forwarded packet for the next sample, except those from beyond one
        beacon period past `current` and those of no V2V neighbour."""
        n = self.seat.followers
        period = self.seat.timing.beacon_steps
        while (p := self.ports.v2v_in.receive()) is not None:
            if p.step > current + period:
                self.counters["invalid_packets"] += 1
                self.counters["future_packets"] += 1
            elif p.sender > n:
                self.counters["invalid_packets"] += 1
            elif p.sender not in self.neighbours:
                self.counters["unknown_senders"] += 1
            else:
                self.latency["v2v_pickup"].record_ns(monotonic_ns() - p.sent_ns)
                self.pending.append(
                    Packet(p.sender, p.step, (p.state[0], p.state[1], p.state[2]), p.u, p.sent_ns)
                )
                # Bounded while no sample comes (the core keeps 4 per neighbour): oldest go.
                if len(self.pending) > self.max_pending:
                    del self.pending[0]

    def answer(self, controller: Controller) -> None:
        """Answers the newest sample, if any (a seat that fell behind answers the present)."""
        newest: Optional[SensorSample] = None
        while (s := self.ports.sensor.receive()) is not None:
            if newest is not None:
                self.counters["skipped_samples"] += 1
            newest = s
        current = newest.step if newest is not None else (self.last_step or 0)
        # Packets visible before the sample are usable at its step (lockstep relies on it).
        self.take_packets(current)
        if newest is None:
            return
        woke = monotonic_ns()
        self.latency["vehicle_wakeup"].record_ns(woke - newest.sent_ns)
        if newest.vehicle != self.seat.follower or (
            self.last_step is not None and newest.step <= self.last_step
        ):
            self.counters["invalid_packets"] += 1
            return
        self.last_step = newest.step
        sample = Sample(
            step=newest.step,
            sim_time=newest.sim_time,
            sent_ns=newest.sent_ns,
            y=(newest.y[0], newest.y[1], newest.y[2]),
            y_len=newest.y_len,
            radar=(newest.radar[0], newest.radar[1]) if newest.radar_valid else None,
        )
        packets, self.pending = self.pending, []
        action = controller.control(sample, packets)
        u = float(action.u)
        state = [float(x) for x in action.state]
        if len(state) != 3:
            raise ValueError(f"Action.state has {len(state)} entries, expected 3")
        self.counters["steps"] += 1
        sent = monotonic_ns()
        # Lockstep: the packet goes out before the command, so a seat stopped between the
        # two leaves the plant without its command (the seat is named lost), never the gate
        # without its packet while the plant has everything (the gate would be blamed). In
        # real time the command goes first: it is the control loop's latency.
        if self.seat.lockstep:
            self._send_packet(sample.step, u, state, sent)
        self.ports.command.send(
            Command(
                self.seat.follower, int(bool(action.degraded)), sample.step, u, sample.sent_ns, sent
            )
        )
        if self.notify and self.seat.lockstep:
            self.ports.wake_plant.notify()
        if not self.seat.lockstep:
            self._send_packet(sample.step, u, state, sent)
        self.latency["vehicle_compute"].record_ns(monotonic_ns() - woke)
        if sample.step >= self.seat.timing.steps:
            # The last step, its command sent (writing the file takes milliseconds, a whole
            # period's budget): the report is in place early; the launcher also waits a
            # little for this seat's Done, which follows the final report.
            self.write_report()

    def loop(self, controller: Controller) -> Ending:
        """From Start until Stop, a Lost naming this seat, a signal or the launcher's end."""
        while True:
            self.wait()
            if self.flags.terminate:
                return Ending.SIGNAL
            if self.launcher_gone:
                return Ending.LAUNCHER_GONE
            ending = self.read_control()
            if ending is not None:
                return ending
            self.answer(controller)

    # --- the end -----------------------------------------------------------------------

    def _send_packet(self, step: int, u: float, state: list[float], sent: int) -> None:
        """Sends this step's V2V packet to the gate (beacon steps only) and wakes it."""
        if not self.seat.is_beacon(step):
            return
        pkt = V2vPacket()
        pkt.sender, pkt.step, pkt.u, pkt.sent_ns = self.seat.follower, step, u, sent
        pkt.state[0], pkt.state[1], pkt.state[2] = state
        self.ports.v2v_out.send(pkt)
        if self.notify:
            self.ports.wake_gate.notify()

    def write_report(self) -> None:
        """`vehicle-I.json` in the launcher's `ProcessReport` format, written whole
        (renamed into place); skipped when the run folder is gone."""
        report = {
            "process": self.seat.node_name,
            "pid": os.getpid(),
            "histograms": {p: h.to_hex() for p, h in self.latency.items() if h.samples},
            "counters": dict(self.counters),
            "notes": list(self.notes),
            "cpu_us": time.process_time_ns() // 1000,
            "faults": [],
        }
        path = self.seat.run_dir / self.seat.report
        tmp = self.seat.run_dir / f".{self.seat.report}.tmp"
        try:
            tmp.write_text(json.dumps(report, indent=2) + "\n")
            os.replace(tmp, path)
        except FileNotFoundError:
            # The launcher has finished and put the run folder in place meanwhile; the
            # report of the last step is already in it.
            pass


def run(seat: SeatFile, controller: Controller) -> Ending:
    """Takes follower `seat.follower`'s seat with `controller` until the run ends; raises
    `SeatPortError` when the seat cannot start (a service, a counterpart, no Start)."""
    flags = _Flags()
    flags.install()
    ports = SeatPorts(seat)
    try:
        s = _Seat(seat, ports, flags)
        ending = s.handshake()
        if ending is None:
            ending = s.loop(controller)
        s.write_report()
        try:
            s.tell_launcher("done", s.counters["steps"], True)
        except Exception as e:  # noqa: BLE001 - the binding's errors share no base class
            # The launcher may have finished and removed the run's services meanwhile: it
            # does not wait for an outside seat's Done.
            print(f"{seat.node_name}: Done not delivered ({e!r})", file=sys.stderr)
        return ending
    finally:
        ports.close()
        flags.restore()
