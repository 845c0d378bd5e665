"""Reading the seat file `seat-I.json` the launcher writes for `--external I`
(docs/formats.md#seat-file): the run, the timing, the services and the follower's model.

The model is kept as the parsed JSON (`SeatFile.model`, a dict): the examples read what they
need from it; the protocol part reads only typed fields.
"""

from __future__ import annotations

import glob
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

#: `format` and `version` this library reads.
SEAT_FORMAT = "platoon-emu seat"
SEAT_VERSION = 1


class SeatFileError(Exception):
    """The seat file is missing, malformed or of another version."""


@dataclass(frozen=True)
class PubSub:
    """One publish-subscribe service: name, payload type and exact limits."""

    name: str
    side: str
    payload: str
    payload_size: int
    payload_align: int
    publishers: int
    subscribers: int
    nodes: int
    buffer: int


@dataclass(frozen=True)
class Event:
    """One wake-up event service."""

    name: str
    side: str
    notifiers: int
    listeners: int
    nodes: int


@dataclass(frozen=True)
class Services:
    """Every service the seat opens."""

    sensor: PubSub
    command: PubSub
    v2v_up: PubSub
    v2v_down: PubSub
    control_down: PubSub
    control_up: PubSub
    wake: Event
    wake_plant: Event
    wake_gate: Event
    wake_launcher: Event


@dataclass(frozen=True)
class Timing:
    """The run's time grid."""

    duration: float
    plant_dt: float
    control_dt: float
    beacon_steps: int
    stale_after: int
    fresh_age: int
    steps: int


@dataclass(frozen=True)
class Liveness:
    """The liveness rule (seconds)."""

    peer_timeout: float
    heartbeat: float
    handshake_timeout: float
    start_timeout: float


@dataclass(frozen=True)
class SeatFile:
    """A parsed seat file."""

    path: Path
    run_id: str
    iceoryx2_prefix: str
    follower: int
    followers: int
    node_name: str
    run_dir: Path
    report: str
    lockstep: bool
    busy_poll: bool
    speed: float
    launcher_pid: Optional[int]
    timing: Timing
    liveness: Liveness
    process_ids: dict[str, int]
    control_kinds: dict[str, int]
    services: Services
    model: dict[str, Any]

    def is_beacon(self, step: int) -> bool:
        """Whether control step `step` sends a V2V packet."""
        return step % self.timing.beacon_steps == 0


def _pubsub(d: dict[str, Any]) -> PubSub:
    return PubSub(**{k: d[k] for k in PubSub.__dataclass_fields__})


def _event(d: dict[str, Any]) -> Event:
    return Event(**{k: d[k] for k in Event.__dataclass_fields__})


def load(path: os.PathLike[str] | str) -> SeatFile:
    """Reads and checks a seat file."""
    p = Path(path)
    try:
        raw = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise SeatFileError(f"{p}: {e}") from e
    if raw.get("format") != SEAT_FORMAT or raw.get("version") != SEAT_VERSION:
        raise SeatFileError(
            f"{p}: format {raw.get('format')!r} version {raw.get('version')!r}, "
            f"this library reads {SEAT_FORMAT!r} version {SEAT_VERSION}"
        )
    try:
        s = raw["services"]
        return SeatFile(
            path=p,
            run_id=raw["run_id"],
            iceoryx2_prefix=raw["iceoryx2_prefix"],
            follower=int(raw["follower"]),
            followers=int(raw["followers"]),
            node_name=raw["node_name"],
            # The seat file lies in the run folder: a relative `run_dir` is taken from there.
            run_dir=p.parent if not Path(raw["run_dir"]).is_absolute() else Path(raw["run_dir"]),
            report=raw["report"],
            lockstep=bool(raw["lockstep"]),
            busy_poll=bool(raw["busy_poll"]),
            speed=float(raw["speed"]),
            launcher_pid=raw["launcher_pid"],
            timing=Timing(**raw["timing"]),
            liveness=Liveness(**raw["liveness"]),
            process_ids=dict(raw["process_ids"]),
            control_kinds=dict(raw["control_kinds"]),
            services=Services(
                sensor=_pubsub(s["sensor"]),
                command=_pubsub(s["command"]),
                v2v_up=_pubsub(s["v2v_up"]),
                v2v_down=_pubsub(s["v2v_down"]),
                control_down=_pubsub(s["control_down"]),
                control_up=_pubsub(s["control_up"]),
                wake=_event(s["wake"]),
                wake_plant=_event(s["wake_plant"]),
                wake_gate=_event(s["wake_gate"]),
                wake_launcher=_event(s["wake_launcher"]),
            ),
            model=dict(raw["model"]),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise SeatFileError(f"{p}: malformed seat file: {e!r}") from e


def process_exists(pid: int) -> bool:
    """Whether process `pid` exists (a stopped one does: it is late, not gone)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def find(out: os.PathLike[str] | str, follower: int, wait_s: float = 60.0) -> Path:
    """The seat file of `follower` of the live run writing `out` (`platoon run --out OUT`):
    `OUT.partial-<pid>/processes/seat-<follower>.json` whose launcher `<pid>` is alive,
    waiting up to `wait_s` for it to appear."""
    pattern = f"{os.fspath(out)}.partial-*/processes/seat-{follower}.json"
    until = time.monotonic() + wait_s
    while True:
        live = []
        for candidate in glob.glob(pattern):
            pid_text = Path(candidate).parent.parent.name.rsplit("-", 1)[-1]
            if pid_text.isdigit() and process_exists(int(pid_text)):
                live.append(Path(candidate))
        if live:
            return max(live, key=lambda c: c.stat().st_mtime)
        if time.monotonic() >= until:
            raise SeatFileError(
                f"no seat file {pattern} of a live launcher within {wait_s} s "
                f"(is `platoon run ... --external {follower} --out {os.fspath(out)}` running?)"
            )
        time.sleep(0.05)
