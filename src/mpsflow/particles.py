"""Particle state as a structure of arrays, and the particle kinds.

Every array is indexed by particle. ``position`` and ``velocity`` have shape
``(N, d)`` with ``d`` = 2 or 3. Kinds follow equations.md section 7:

* ``FLUID``: moves, has a PPE row and a pressure.
* ``WALL``: fixed (u = 0), has a PPE row (its own source) and a pressure.
* ``DUMMY``: fixed, counts in the particle number density (and so in the
  free-surface test) but in nothing else.

Invariants: every array has N rows in the same particle order; ``ids`` are unique and
survive reordering and the removal of other particles.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from .rows import row_components
from .stateful import entry

FLUID: int = 0
WALL: int = 1
DUMMY: int = 2
KIND_NAMES: dict[int, str] = {FLUID: "fluid", WALL: "wall", DUMMY: "dummy"}


#: ``max_speed``'s ``only_kind`` for every particle kind.
ALL_KINDS: int = -1


@njit(cache=True)
def max_speed(velocity, kind, only_kind):  # noqa: ANN001, ANN201
    """Largest |u_i| over the particles of kind ``only_kind`` (:data:`ALL_KINDS`: all), in
    one compiled pass; NaN if one of those velocities is NaN, 0 if there are none.

    The loop has no jumps (the kind test and the NaN flag are selects), so it runs in
    SIMD lanes. Serial: a parallel pass was no faster on two threads and compiled more
    slowly.
    """
    top = 0.0
    nan = False
    for i in range(velocity.shape[0]):
        vx, vy, vz = row_components(velocity, i)
        s = vx * vx + vy * vy + vz * vz
        s = s if (only_kind == ALL_KINDS) | (kind[i] == only_kind) else 0.0
        nan |= s != s
        top = s if s > top else top
    return np.nan if nan else np.sqrt(top)


@dataclass
class ParticleState:
    """Positions, velocities, pressures and per-step diagnostics of all particles.

    ``ids`` are stable particle identifiers (they survive removal of other
    particles). The diagnostic fields (``pnd``, ``density``, ``divergence``,
    ``source``, ``surface``) hold the values of the last completed step.
    """

    position: np.ndarray
    velocity: np.ndarray
    kind: np.ndarray
    pressure: np.ndarray = field(default=None)  # type: ignore[assignment]
    ids: np.ndarray = field(default=None)  # type: ignore[assignment]
    pnd: np.ndarray = field(default=None)  # type: ignore[assignment]
    density: np.ndarray = field(default=None)  # type: ignore[assignment]
    divergence: np.ndarray = field(default=None)  # type: ignore[assignment]
    source: np.ndarray = field(default=None)  # type: ignore[assignment]
    surface: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.position = np.ascontiguousarray(self.position, dtype=np.float64)
        n, d = self.position.shape
        if d not in (2, 3):
            raise ValueError(f"positions must have 2 or 3 columns, got {d}")
        self.velocity = np.ascontiguousarray(self.velocity, dtype=np.float64).reshape(n, d)
        self.kind = np.ascontiguousarray(self.kind, dtype=np.int8).reshape(n)
        zeros = np.zeros(n)
        for name in ("pressure", "pnd", "density", "divergence", "source"):
            value = getattr(self, name)
            setattr(self, name, zeros.copy() if value is None else np.asarray(value, float))
        if self.ids is None:
            self.ids = np.arange(n, dtype=np.int64)
        if self.surface is None:
            self.surface = np.zeros(n, dtype=np.bool_)

    @property
    def n(self) -> int:
        """Number of particles."""
        return self.position.shape[0]

    @property
    def dim(self) -> int:
        """Number of space dimensions d."""
        return self.position.shape[1]

    def count(self, kind: int) -> int:
        """Number of particles of one kind."""
        return int(np.count_nonzero(self.kind == kind))

    def arrays(self) -> dict[str, np.ndarray]:
        """All per-particle arrays by name (used for checkpoints and output)."""
        return {
            "position": self.position,
            "velocity": self.velocity,
            "kind": self.kind,
            "pressure": self.pressure,
            "ids": self.ids,
            "pnd": self.pnd,
            "density": self.density,
            "divergence": self.divergence,
            "source": self.source,
            "surface": self.surface,
        }

    def state(self) -> dict[str, np.ndarray]:
        """The arrays themselves, :meth:`arrays` (a step puts new arrays in their place)."""
        return self.arrays()

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Take the arrays of :meth:`state`, checked: one particle count, this state's
        dimension, the stored dtypes, known kinds, finite motion and pressure."""
        n = entry(state, "position", np.float64, (None, self.dim)).shape[0]
        rows, vector = (n,), (n, self.dim)
        checked = {
            "position": entry(state, "position", np.float64, vector, finite=True),
            "velocity": entry(state, "velocity", np.float64, vector, finite=True),
            "kind": entry(state, "kind", np.int8, rows, low=min(KIND_NAMES),
                          high=max(KIND_NAMES)),
            "pressure": entry(state, "pressure", np.float64, rows, finite=True),
            "ids": entry(state, "ids", np.int64, rows, low=0),
            "surface": entry(state, "surface", np.bool_, rows),
        }
        for name in ("pnd", "density", "divergence", "source"):
            checked[name] = entry(state, name, np.float64, rows)
        for name, value in checked.items():
            setattr(self, name, np.ascontiguousarray(value))

    def keep(self, selection: np.ndarray) -> None:
        """Keep the particles picked by ``selection``, in place.

        ``selection`` is a boolean mask or an index array (which also reorders).
        """
        for name, value in self.arrays().items():
            setattr(self, name, np.ascontiguousarray(value[selection]))
