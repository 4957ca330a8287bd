"""An independent reference of the env's latency: the per-step Python schedule the single env used before every env
stepped through the compiled step (kept here only to test that step against it, bit for bit).

An input computed at the start of period k (sub-step k * nsub) with latency L applies from sub-step position
k * nsub + d + f, (d, f) = ``latency_substeps(L, h)``: the sub-step it falls in is integrated as two RK4 steps of
f * h and (1 - f) * h. Pending inputs are kept as a list; an input that a later-computed one has replaced when it
becomes due is never applied.
"""

from __future__ import annotations

import numpy as np

from nmpc_gym.dynamics import Model

LATENCY_ZERO = 1e-9
ON_GRID = 1e-9


def latency_substeps(latency: float, h: float) -> tuple[int, float]:
    """A latency [s] as (whole sub-steps, fraction of a sub-step); within 1e-9 (relative) of a whole number: that
    number; up to 1e-9 s: none."""
    if latency <= LATENCY_ZERO:
        return 0, 0.0
    pos = latency / h
    whole = round(pos)
    if abs(pos - whole) <= ON_GRID * pos:
        return int(whole), 0.0
    d = int(np.floor(pos))
    return d, pos - d


class LatencySchedule:
    """The plant's state under per-period inputs and latencies, stepped with the compiled model's RK4 pieces."""

    def __init__(self, plant, params, dt: float, substeps: int, x0: np.ndarray) -> None:
        self.plant, self.params, self.substeps = plant, params, substeps
        self.h = dt / substeps
        self.x = np.array(x0, dtype=np.float64)
        self.k, self.seq = 0, 0
        self.pending: list[tuple[int, float, int, np.ndarray]] = []
        self.applied = np.zeros(plant.nu)
        self.pieces: dict[float, Model] = {}

    def advance(self, x: np.ndarray, u: np.ndarray, h: float | None) -> np.ndarray:
        h = self.h if h is None else h
        if h not in self.pieces:
            self.pieces[h] = Model(self.plant, self.params, h, 1)
        return self.pieces[h].step(x, u)

    def step(self, u: np.ndarray, latency: float, offset: np.ndarray | float = 0.0) -> np.ndarray:
        """One period with input u (already saturated) applied ``latency`` [s] after the period's start."""
        start = self.k * self.substeps
        d, f = latency_substeps(latency, self.h)
        self.pending.append((start + d, f, self.seq, np.array(u, dtype=np.float64)))
        self.seq += 1
        x = self.x
        for s in range(start, start + self.substeps):
            t = 0.0
            while True:
                due = [p for p in self.pending if (p[0], p[1]) <= (s, t)]
                if due:
                    latest = max(due, key=lambda p: p[2])
                    self.applied = latest[3]
                    self.pending = [p for p in self.pending if (p[0], p[1]) > (s, t) and p[2] > latest[2]]
                switch = min((p[1] for p in self.pending if p[0] == s), default=1.0)
                x = self.advance(x, self.applied + offset, (switch - t) * self.h if t or switch < 1.0 else None)
                if switch == 1.0:
                    break
                t = switch
        self.x, self.k = x, self.k + 1
        return x
