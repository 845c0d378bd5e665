#!/usr/bin/env python3
"""The reference seat: the project's own follower law (src/core/follower.rs and
estimation.rs), re-implemented from the seat file's `model` alone.

Same step order as the Rust vehicle (docs/step-order.md, steps 2a-2f): correct the own
observer with y, bring every neighbour to step k (adopt the newest packet sent before k,
dead-reckon it), update the radar observer, apply the law or the DoS strategy, saturate,
predict the own observer. In `platoon run --lockstep` its `trajectory.csv` equals
`platoon sim`'s to round-off (a test checks 1e-9).

    python3 python/examples/reference_seat.py --out OUT --id I
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Optional

import platoon_seat as ps

Vec = list[float]
Mat = list[list[float]]

#: Packets kept per neighbour until usable, as `PENDING` in estimation.rs.
PENDING = 4


def matvec(m: Mat, x: Sequence[float]) -> Vec:
    """`m x`, each row summed left to right as nalgebra does."""
    return [r[0] * x[0] + r[1] * x[1] + r[2] * x[2] for r in m]


@dataclass
class Msg:
    """A V2V message `{sender, step, state, u}`."""

    sender: int
    step: int
    state: Vec
    u: float


class Neighbour:
    """Follower i's view of neighbour j: `NeighbourEstimate` of estimation.rs."""

    def __init__(self, d: dict[str, Any]) -> None:
        self.source: int = d["source"]
        self.weight: float = d["weight"]
        self.leader = d["propagation"] == "leader"
        self.phi: Mat = d["phi"]
        self.gamma: Vec = d["gamma"]
        p = d["initial_packet"]
        self.packet = Msg(self.source, p["step"], list(p["state"]), p["u"])
        self.estimate: Vec = list(p["state"])
        self.estimate_step: int = p["step"]
        self.pending: list[Optional[Msg]] = [None] * PENDING

    def propagate(self, x: Vec, u: float) -> Vec:
        """One control step: the leader at constant acceleration, a follower with its ZOH."""
        px = matvec(self.phi, x)
        if self.leader:
            return px
        return [px[r] + self.gamma[r] * u for r in range(3)]

    def offer(self, m: Msg) -> None:
        """Stores a packet; a full buffer overwrites its oldest entry."""
        if m.step < self.packet.step:
            return
        slot = next((n for n, p in enumerate(self.pending) if p is None), None)
        if slot is None:
            oldest = 0
            for n, p in enumerate(self.pending):
                o = self.pending[oldest]
                if p is not None and o is not None and p.step < o.step:
                    oldest = n
            slot = oldest
        self.pending[slot] = m

    def advance(self, k: int) -> None:
        """Adopts the newest packet sent before k, then dead-reckons to k."""
        newest: Optional[Msg] = None
        for n, m in enumerate(self.pending):
            if m is not None and m.step < k:
                if newest is None or m.step >= newest.step:
                    newest = m
                self.pending[n] = None
        if newest is not None and newest.step >= self.packet.step:
            self.packet = newest
            self.estimate = list(newest.state)
            self.estimate_step = newest.step
        while self.estimate_step < k:
            self.estimate = self.propagate(self.estimate, self.packet.u)
            self.estimate_step += 1

    def age(self, k: int) -> int:
        """Age in steps of the packet in use at step k."""
        return max(0, k - self.packet.step)


class RadarObserver:
    """The radar-fed predecessor observer: `PredecessorObserver` of estimation.rs."""

    def __init__(self, d: dict[str, Any]) -> None:
        self.phi: Mat = d["phi"]
        self.l1, self.l4, self.l6 = d["gain"]
        self.state: Vec = list(d["initial_state"])

    def update(
        self, k: int, fresh: Optional[Vec], radar: Optional[tuple[float, float]], own: Vec
    ) -> None:
        """Predict (not at step 0), then adopt the fresh packet or correct with the radar."""
        if k > 0:
            self.state = matvec(self.phi, self.state)
        if fresh is not None:
            self.state = list(fresh)
        elif radar is not None:
            ep = own[0] + radar[0] - self.state[0]
            ev = own[1] + radar[1] - self.state[1]
            self.state[0] += self.l1 * ep
            self.state[1] += self.l4 * ev
            self.state[2] += self.l6 * ev


class ReferenceFollower:
    """The built-in follower controller (`core::Follower`) from the seat file."""

    def __init__(self, seat: ps.SeatFile) -> None:
        m = seat.model
        self.id: int = m["id"]
        self.t: float = m["control_dt"]
        self.fresh_age: int = m["fresh_age"]
        self.gap: float = m["gap"]
        self.strategy: str = m["strategy"]
        self.reweight: bool = m["reweight"]
        inf = float("inf")
        self.u_min: float = -inf if m["u_min"] is None else m["u_min"]
        self.u_max: float = inf if m["u_max"] is None else m["u_max"]
        self.k: Vec = m["k"]
        self.g: Mat = m["g"]
        self.c: Mat = m["c"]
        self.phi: Mat = m["own"]["phi"]
        self.gamma: Vec = m["own"]["gamma"]
        self.predicted: Vec = list(m["initial_prediction"])
        self.neighbours = [Neighbour(n) for n in m["neighbours"]]
        self.by_source = {n.source: n for n in self.neighbours}
        self.pred_slot: Optional[int] = m["predecessor_slot"]
        ro = m["radar_observer"]
        self.radar = RadarObserver(ro) if ro is not None else None
        self.last_u = 0.0

    def offset(self, j: int) -> Vec:
        """`D_ij = [-(i-j) d, 0, 0]`."""
        return [-(float(self.id) - float(j)) * self.gap, 0.0, 0.0]

    def consensus(self, xhat: Vec, k: int, use_radar: bool) -> float:
        """Law (3.7); with `use_radar` the attack-time topology of the observer strategy."""
        s = [0.0, 0.0, 0.0]
        pred = self.id - 1
        pred_weight = 0.0
        for n in self.neighbours:
            if use_radar and n.source == pred:
                pred_weight += n.weight
            elif use_radar and n.age(k) > self.fresh_age:
                if self.reweight:
                    pred_weight += n.weight
            else:
                off = self.offset(n.source)
                for r in range(3):
                    s[r] += (xhat[r] - n.estimate[r] - off[r]) * n.weight
        if use_radar and pred_weight != 0.0 and self.radar is not None:
            off = self.offset(pred)
            for r in range(3):
                s[r] += (xhat[r] - self.radar.state[r] - off[r]) * pred_weight
        return self.k[0] * s[0] + self.k[1] * s[1] + self.k[2] * s[2]

    def control(self, sample: ps.Sample, packets: Sequence[ps.Packet]) -> ps.Action:
        """One control step of `core::Follower::step`."""
        for p in packets:
            n = self.by_source.get(p.sender)
            if n is not None:
                n.offer(Msg(p.sender, p.step, list(p.state), p.u))
        k = sample.step
        # 2a: corrector xhat = pred + G (y - C pred) T
        cp = matvec(self.c, self.predicted)
        innov = [sample.y[r] - cp[r] for r in range(3)]
        gi = matvec(self.g, innov)
        xhat = [self.predicted[r] + gi[r] * self.t for r in range(3)]
        # 2b: neighbours to step k
        for n in self.neighbours:
            n.advance(k)
        degraded = any(n.age(k) > self.fresh_age for n in self.neighbours)
        # 2c: radar observer
        if self.radar is not None:
            fresh = None
            if self.pred_slot is not None:
                pn = self.neighbours[self.pred_slot]
                if pn.age(k) <= self.fresh_age:
                    fresh = pn.estimate
            self.radar.update(k, fresh, sample.radar, xhat)
        # 2d: law or strategy, then saturation
        if not degraded or self.strategy == "predict":
            raw = self.consensus(xhat, k, False)
        elif self.strategy == "zero":
            raw = 0.0
        elif self.strategy == "hold":
            raw = self.last_u
        else:
            raw = self.consensus(xhat, k, True)
        # f64::clamp: NaN stays NaN (the plant then reports the divergence).
        u = raw if math.isnan(raw) else min(max(raw, self.u_min), self.u_max)
        self.last_u = u
        # 2e: predictor
        px = matvec(self.phi, xhat)
        self.predicted = [px[r] + self.gamma[r] * u for r in range(3)]
        # 2f: the command and the packet {i, k, xhat, u}
        return ps.Action(u=u, state=xhat, degraded=degraded)


if __name__ == "__main__":
    sys.exit(ps.main(ReferenceFollower, description=__doc__.splitlines()[1]))
