#!/usr/bin/env python3
"""A simple predecessor-following seat: a PD law on the radar's gap and range rate,

    u = KP (gap - d) + KD (v_{i-1} - v_i),

falling back on the predecessor's last V2V packet (dead-reckoned at constant speed) when
the radar has no reading, and on u = 0 when it has neither. It broadcasts its own-state
estimate from the seat file's observer (G, C, Phi, Gamma), so that its followers can use
its packets. No DoS strategy: it needs no V2V link as long as the radar sees.

    python3 python/examples/predecessor_seat.py --out OUT --id I
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Optional

import platoon_seat as ps

#: Gains (1/s², 1/s): well damped with the thesis's engine lag tau = 0.54 s.
KP = 0.45
KD = 1.2


def matvec(m: list[list[float]], x: Sequence[float]) -> list[float]:
    """`m x` for a 3x3 matrix."""
    return [r[0] * x[0] + r[1] * x[1] + r[2] * x[2] for r in m]


class PredecessorFollower:
    """PD on the gap to the predecessor, radar first, V2V second."""

    def __init__(self, seat: ps.SeatFile) -> None:
        m = seat.model
        self.pred = seat.follower - 1
        self.gap: float = m["gap"]
        self.t: float = m["control_dt"]
        self.g, self.c = m["g"], m["c"]
        self.phi, self.gamma = m["own"]["phi"], m["own"]["gamma"]
        self.predicted: list[float] = list(m["initial_prediction"])
        self.last_pred: Optional[ps.Packet] = None

    def control(self, sample: ps.Sample, packets: Sequence[ps.Packet]) -> ps.Action:
        """The PD command, and the observer's estimate for the V2V packet."""
        cp = matvec(self.c, self.predicted)
        gi = matvec(self.g, [sample.y[r] - cp[r] for r in range(3)])
        xhat = [self.predicted[r] + gi[r] * self.t for r in range(3)]
        for p in packets:
            if p.sender == self.pred and (self.last_pred is None or p.step > self.last_pred.step):
                self.last_pred = p
        degraded = False
        if sample.radar is not None:
            gap, rate = sample.radar
        elif self.last_pred is not None:
            age = (sample.step - self.last_pred.step) * self.t
            pos, v = self.last_pred.state[0], self.last_pred.state[1]
            gap, rate = pos + v * age - xhat[0], v - xhat[1]
            degraded = True
        else:
            gap, rate, degraded = self.gap, 0.0, True
        u = KP * (gap - self.gap) + KD * rate
        px = matvec(self.phi, xhat)
        self.predicted = [px[r] + self.gamma[r] * u for r in range(3)]
        return ps.Action(u=u, state=xhat, degraded=degraded)


if __name__ == "__main__":
    sys.exit(ps.main(PredecessorFollower, description=__doc__.splitlines()[0]))
