"""Named measuring points (probes).

At every probe interval a probe records, for the pressure, the PPE source
term b_i, the velocity divergence D_i used in the PPE and the PND:

* the value at the nearest fluid or wall particle (``<name>.<field>_nearest``);
* a kernel-weighted (Shepard) average over the fluid and wall particles within
  the quadratic kernel's support 2h of the point (``<name>.<field>``):
  f(P) = sum_j W(|r_j - P|) f_j / sum_j W(|r_j - P|). A probe can fall
  between particles; the average also smooths single-particle noise. It is
  NaN when no particle is within 2h (a dry probe).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

from .kernels import quadratic_w
from .particles import DUMMY, ParticleState

#: Fields recorded by every probe, in column order.
PROBE_FIELDS: tuple[str, ...] = ("pressure", "source", "divergence", "pnd")


@njit(cache=True)
def _sample(position, kind, fields, point, h, alpha):
    n, d = position.shape
    m = fields.shape[0]
    best = -1
    best_r2 = np.inf
    wsum = 0.0
    acc = np.zeros(m)
    for i in range(n):
        if kind[i] == DUMMY:
            continue
        r2 = 0.0
        for k in range(d):
            dx = position[i, k] - point[k]
            r2 += dx * dx
        if r2 < best_r2:
            best_r2 = r2
            best = i
        w = quadratic_w(np.sqrt(r2), h, alpha)
        if w > 0.0:
            wsum += w
            for q in range(m):
                acc[q] += w * fields[q, i]
    return best, acc, wsum


class ProbeRecorder:
    """Collects probe time series in memory; :meth:`columns` gives them as arrays."""

    def __init__(self, names: Sequence[str], positions: Sequence[Sequence[float]],
                 h: float, alpha: float) -> None:
        self.names = list(names)
        self.positions = [np.asarray(p, dtype=np.float64) for p in positions]
        self.h = h
        self.alpha = alpha
        self._rows: list[list[float]] = []

    @property
    def column_names(self) -> list[str]:
        """CSV column names: time, step, then per probe the averaged and nearest fields."""
        cols = ["time", "step"]
        for name in self.names:
            cols += [f"{name}.{f}" for f in PROBE_FIELDS]
            cols += [f"{name}.{f}_nearest" for f in PROBE_FIELDS]
        return cols

    def sample(self, state: ParticleState, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(kernel average, nearest-particle value) of every probe field at ``point``."""
        fields = np.stack([state.pressure, state.source, state.divergence, state.pnd])
        best, acc, wsum = _sample(state.position, state.kind, fields, point, self.h, self.alpha)
        average = acc / wsum if wsum > 0.0 else np.full(len(PROBE_FIELDS), np.nan)
        nearest = fields[:, best] if best >= 0 else np.full(len(PROBE_FIELDS), np.nan)
        return average, nearest

    def record(self, time: float, step: int, state: ParticleState) -> None:
        """Append one row of every probe's fields at simulated time ``time``."""
        row = [time, float(step)]
        for point in self.positions:
            average, nearest = self.sample(state, point)
            row += list(average) + list(nearest)
        self._rows.append(row)

    def columns(self) -> dict[str, np.ndarray]:
        """The recorded series as named columns."""
        data = np.asarray(self._rows, dtype=float).reshape(-1, len(self.column_names))
        columns = {name: data[:, k] for k, name in enumerate(self.column_names)}
        columns["step"] = columns["step"].astype(np.int64)
        return columns

    def load(self, columns: dict[str, np.ndarray]) -> None:
        """Replace the recorded rows by previously saved columns (for resuming a run)."""
        self._rows = np.column_stack([columns[c] for c in self.column_names]).tolist()

    def __len__(self) -> int:
        return len(self._rows)
