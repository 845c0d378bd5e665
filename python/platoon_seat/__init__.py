"""Take a follower's seat in a platoon-emu run from Python (docs/seat-protocol.md).

`platoon run SCENARIO --external I` starts no controller for follower I and writes the
seat file `processes/seat-I.json`; this library speaks the seat protocol over iceoryx2 and
calls your controller once per sample::

    import platoon_seat as ps

    class Mine:
        def __init__(self, seat: ps.SeatFile) -> None:
            self.gap = seat.model["gap"]

        def control(self, sample: ps.Sample, packets: list[ps.Packet]) -> ps.Action:
            gap_error = sample.radar[0] - self.gap if sample.radar else 0.0
            return ps.Action(u=0.5 * gap_error, state=(0.0, 0.0, 0.0))

    raise SystemExit(ps.main(Mine))

`run(seat, controller)` is the same without the command line.
"""

from .cli import EXIT_CODES, EXIT_NOT_STARTED, main
from .packets import TYPE_VERSION, Command, Control, SensorSample, V2vPacket
from .ports import SeatPortError, SeatPorts, monotonic_ns
from .seat import VERSION, Action, Controller, Ending, Packet, Sample, run
from .seatfile import SeatFile, SeatFileError, find, load

__version__ = VERSION

__all__ = [
    "EXIT_CODES",
    "EXIT_NOT_STARTED",
    "TYPE_VERSION",
    "VERSION",
    "Action",
    "Command",
    "Control",
    "Controller",
    "Ending",
    "Packet",
    "Sample",
    "SeatFile",
    "SeatFileError",
    "SeatPortError",
    "SeatPorts",
    "SensorSample",
    "V2vPacket",
    "find",
    "load",
    "main",
    "monotonic_ns",
    "run",
]
