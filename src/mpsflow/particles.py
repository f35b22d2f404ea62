"""Particle state as a structure of arrays, and the particle kinds.

Every array is indexed by particle. ``position`` and ``velocity`` have shape
``(N, d)`` with ``d`` = 2 or 3. Kinds follow equations.md section 7:

* ``FLUID``: moves, has a PPE row and a pressure.
* ``WALL``: fixed (u = 0), has a PPE row (its own source) and a pressure.
* ``DUMMY``: fixed, counts in the particle number density (and so in the
  free-surface test) but in nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from .compiled import PARALLEL

FLUID: int = 0
WALL: int = 1
DUMMY: int = 2
KIND_NAMES: dict[int, str] = {FLUID: "fluid", WALL: "wall", DUMMY: "dummy"}


#: ``max_speed``'s ``only_kind`` for every particle kind.
ALL_KINDS: int = -1

#: Particles per block of :func:`max_speed`'s parallel pass.
_SPEED_BLOCK: int = 1024


@njit(cache=True, parallel=PARALLEL)
def max_speed(velocity, kind, only_kind):  # noqa: ANN001, ANN201
    """Largest |u_i| over the particles of kind ``only_kind`` (:data:`ALL_KINDS`: all), in
    one compiled pass parallel over fixed blocks; NaN if one of those velocities is NaN,
    0 if there are none."""
    n, d = velocity.shape
    nblocks = (n + _SPEED_BLOCK - 1) // _SPEED_BLOCK
    block_max = np.zeros(nblocks)
    for b in prange(nblocks):
        top = 0.0
        for i in range(b * _SPEED_BLOCK, min(n, (b + 1) * _SPEED_BLOCK)):
            if only_kind != ALL_KINDS and kind[i] != only_kind:
                continue
            s = 0.0
            for k in range(d):
                s += velocity[i, k] * velocity[i, k]
            if s != s:
                top = s
                break
            top = max(top, s)
        block_max[b] = top
    top = 0.0
    for b in range(nblocks):
        if block_max[b] != block_max[b]:
            return block_max[b]
        top = max(top, block_max[b])
    return np.sqrt(top)


@njit(cache=True, parallel=PARALLEL)
def fluid_outside_box(position, kind, lower, upper, open_top):  # noqa: ANN001, ANN201
    """Mask of the fluid particles outside the box [lower, upper] (one compiled pass).

    A non-finite coordinate counts as outside. With ``open_top`` the last coordinate
    has no upper bound and only particles below ``upper[-1]`` are reported (a particle
    beyond a side wall but above the walls' top is not inside a wall).
    """
    n, d = position.shape
    out = np.zeros(n, dtype=np.bool_)
    for i in prange(n):
        if kind[i] != FLUID:
            continue
        inside = True
        for k in range(d):
            x = position[i, k]
            above = not (open_top and k == d - 1) and not x <= upper[k]
            if above or not x >= lower[k]:
                inside = False
        if open_top:
            out[i] = not inside and position[i, d - 1] < upper[d - 1]
        else:
            out[i] = not inside
    return out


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

    def keep(self, selection: np.ndarray) -> None:
        """Keep the particles picked by ``selection``, in place.

        ``selection`` is a boolean mask or an index array (which also reorders).
        """
        for name, value in self.arrays().items():
            setattr(self, name, np.ascontiguousarray(value[selection]))
