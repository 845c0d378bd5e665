"""The command line every example shares: find the seat file, run the seat, map the ending
to an exit code."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Callable, Optional

from .ports import SeatPortError
from .seat import Controller, Ending, run
from .seatfile import SeatFile, SeatFileError, find, load

#: Exit code per ending: 0 the run ended (Stop), 1 this seat stopped otherwise.
EXIT_CODES = {
    Ending.STOPPED: 0,
    Ending.LOST: 1,
    Ending.LAUNCHER_GONE: 1,
    Ending.SIGNAL: 1,
    Ending.NOT_STARTED: 1,
}
#: Exit code when the seat could not start (seat file, service, counterpart, no Start).
EXIT_NOT_STARTED = 3


def main(
    make: Callable[[SeatFile], Controller],
    argv: Optional[Sequence[str]] = None,
    description: str = "",
) -> int:
    """Parses `--seat FILE` or `--out OUT --id I`, runs `make(seat)` in the seat and returns
    the exit code (0 Stop; 1 lost, launcher gone or a signal; 2 usage; 3 could not start)."""
    ap = argparse.ArgumentParser(description=description)
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--seat", help="the seat file (processes/seat-I.json of the run)")
    where.add_argument(
        "--out",
        help="the --out of the running `platoon run`: its seat file "
        "is found in OUT.partial-<launcher pid>/processes/",
    )
    ap.add_argument("--id", type=int, help="the follower (with --out)")
    ap.add_argument(
        "--wait",
        type=float,
        default=60.0,
        help="with --out: seconds to wait for the seat file (default 60)",
    )
    args = ap.parse_args(argv)
    if args.out is not None and args.id is None:
        ap.error("--out needs --id")
    try:
        path = args.seat if args.seat is not None else find(args.out, args.id, args.wait)
        seat = load(path)
        ending = run(seat, make(seat))
    except (SeatFileError, SeatPortError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_NOT_STARTED
    print(f"{seat.node_name}: {ending.value}", file=sys.stderr)
    return EXIT_CODES[ending]
