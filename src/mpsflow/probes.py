"""Named measuring points (probes), wall pressure sensors and water-height gauges.

At every probe interval a probe records, for the pressure, the PPE source
term b_i, the velocity divergence D_i used in the PPE and the PND:

* the value at the nearest fluid or wall particle (``<name>.<field>_nearest``);
* an average (``<name>.<field>``), which is one of:

  - for a point probe, a kernel-weighted (Shepard) average over the fluid and
    wall particles within the quadratic kernel's support 2h of the point:
    f(P) = sum_j W(|r_j - P|) f_j / sum_j W(|r_j - P|). A probe can fall
    between particles; the average also smooths single-particle noise. It is
    NaN when no particle is within 2h (a dry probe).
  - for a wall pressure sensor (a :class:`Sensor`: face size s and unit normal
    n pointing from the wall into the fluid, centred at a point c on the
    wall's inner face), the average over the sensor face, as an experimental
    gauge integrates the pressure over its face. With the normal coordinate
    z_j = (r_j - c).n and the tangential offset t_j = r_j - c - z_j n:

    1. the *footprints* are the wall particles k of the first wall layer
       (-l0 < z_k < 0; the layer's centres sit l0/2 behind the face) with
       |t_k| < s/2 + l0/2. Each covers l0 of the face; its weight
       w_k = clip((s/2 - |t_k|)/l0 + 1/2, 0, 1) is the fraction of its width
       inside the sensor, so sum_k w_k l0 = s on a flat wall whatever the
       spacing. In 3D the face is the square s x s with sides along the two
       coordinate axes in the wall (a 3D sensor's normal is a coordinate axis),
       each footprint a square l0 x l0 weighted by the product of its two
       fractions, so sum_k w_k l0^2 = s^2;
    2. every fluid particle with |z_j| < l0 (the fluid layer touching the
       face) is assigned to the footprint with the nearest tangential position,
       if that is within l0/2 (l0/sqrt(2) in 3D);
    3. the face value of footprint k is the mean of f over the wall particle k
       and its m_k fluid particles, F_k = (f_k + sum_j f_j)/(1 + m_k): for a
       wetted face the midpoint of the two layers on either side of it, for a
       dry one the wall particle's value (p = 0: a dry wall particle is a
       free-surface particle, equations.md section 15);
    4. the sensor value is sum_k w_k F_k / sum_k w_k, the area-weighted mean.

    For a pressure field linear in space on the initial lattice this is the
    field's value at c, exactly (tested). A partly wetted face gives the wetted
    fraction times the mean face pressure, as a gauge does.

A :class:`HeightGauge` records the free-surface elevation ``<name>.height``
(m above its base point) on a vertical line (vertical = the last coordinate
axis, as for the tank's walls): the fluid particles whose horizontal distance
from the line is at most half the strip width (default 2 l0) are sorted by
height above the base; the water column is the run of them that starts within
2 l0 of the base and has no vertical gap wider than 2 l0, and the height is its
top particle's centre plus l0/2 (the top of that particle). Droplets above the
column and a jet that does not touch the floor do not count; no fluid at the
floor gives 0.

Everything runs in numba-compiled loops over the particles.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from .kernels import quadratic_w
from .particles import DUMMY, FLUID, WALL, ParticleState
from .stateful import StateError, entry

#: Fields recorded by every probe, in column order.
PROBE_FIELDS: tuple[str, ...] = ("pressure", "source", "divergence", "pnd")
#: Footprint weights below this are zero (round-off at a footprint just outside the face).
WEIGHT_FLOOR: float = 1e-9
#: Largest vertical gap (in l0) inside the water column of a height gauge.
GAUGE_GAP: float = 2.0


@dataclass(frozen=True)
class Sensor:
    """A wall pressure sensor: face ``size`` (m) and ``normal`` from the wall into the fluid."""

    size: float
    normal: Sequence[float]


@dataclass(frozen=True)
class HeightGauge:
    """A water-height gauge: the vertical line through ``position``, strip ``width`` (m)."""

    name: str
    position: Sequence[float]
    width: float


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


@njit(cache=True)
def _normal_coordinate(position, i, centre, normal):
    """z = (r_i - c).n of particle i relative to the sensor centre c."""
    z = 0.0
    for k in range(position.shape[1]):
        z += (position[i, k] - centre[k]) * normal[k]
    return z


@njit(cache=True, inline="always")
def _tangential(position, i, centre, normal, z, out, row):
    """Write the tangential offset t = r_i - c - z n of particle i into ``out[row]``;
    return |t|^2 (scalar loops: array expressions here pull numba's shape-check helpers
    into the compilation)."""
    t2 = 0.0
    for k in range(position.shape[1]):
        out[row, k] = position[i, k] - centre[k] - z * normal[k]
        t2 += out[row, k] * out[row, k]
    return t2


@njit(cache=True)
def _sensor(position, kind, fields, centre, normal, size, l0):
    """Face average of every field over a wall sensor (module docstring) and sum of weights."""
    n, d = position.shape
    m = fields.shape[0]
    half = 0.5 * size
    feet = np.empty(n, dtype=np.int64)
    weight = np.empty(n)
    tang = np.empty((n, d))  # rows 0..count-1: accepted feet; row count: the candidate
    count = 0
    for i in range(n):
        if kind[i] != WALL:
            continue
        z = _normal_coordinate(position, i, centre, normal)
        if not (-l0 < z < 0.0):
            continue
        t2 = _tangential(position, i, centre, normal, z, tang, count)
        if d == 3:  # the square face: a fraction per tangential axis
            w = 1.0
            for c in range(d):
                if normal[c] == 0.0:
                    w *= min(max((half - abs(tang[count, c])) / l0 + 0.5, 0.0), 1.0)
        else:
            w = min(max((half - np.sqrt(t2)) / l0 + 0.5, 0.0), 1.0)
        if w > WEIGHT_FLOOR:
            feet[count] = i
            weight[count] = w
            count += 1
    face = np.zeros((count, m))
    members = np.ones(count)
    for k in range(count):
        for q in range(m):
            face[k, q] = fields[q, feet[k]]
    reach2 = 0.25 * l0 * l0 * (d - 1)
    t = np.empty((1, d))
    for i in range(n):
        if kind[i] != FLUID:
            continue
        z = _normal_coordinate(position, i, centre, normal)
        if abs(z) >= l0:
            continue
        _tangential(position, i, centre, normal, z, t, 0)
        nearest = -1
        nearest2 = reach2
        for k in range(count):
            r2 = 0.0
            for c in range(d):
                r2 += (t[0, c] - tang[k, c]) ** 2
            if r2 <= nearest2:
                nearest2 = r2
                nearest = k
        if nearest >= 0:
            members[nearest] += 1.0
            for q in range(m):
                face[nearest, q] += fields[q, i]
    acc = np.zeros(m)
    wsum = 0.0
    for k in range(count):
        wsum += weight[k]
        for q in range(m):
            acc[q] += weight[k] * face[k, q] / members[k]
    return acc, wsum


@njit(cache=True)
def _height(position, kind, base, half_width, l0, gap):
    """Free-surface elevation above ``base`` on the vertical line through it (module docstring)."""
    n, d = position.shape
    up = d - 1
    heights = np.empty(n)
    count = 0
    for i in range(n):
        if kind[i] != FLUID:
            continue
        r2 = 0.0
        for k in range(up):
            dx = position[i, k] - base[k]
            r2 += dx * dx
        if r2 <= half_width * half_width:
            heights[count] = position[i, up] - base[up]
            count += 1
    z = np.sort(heights[:count])
    top = -np.inf
    level = 0.0
    for k in range(count):
        if z[k] - level > gap:
            break
        top = z[k]
        level = z[k]
    return top + 0.5 * l0 if top > -np.inf else 0.0


class ProbeRecorder:
    """Collects probe and height-gauge time series in memory; :meth:`columns` gives them.

    ``sensors`` holds, per probe, a :class:`Sensor` or None (a point probe);
    ``spacing`` (l0) is needed by sensors and gauges. The rows recorded so far are the
    first rows of a table that grows by doubling; a row once written is never written
    again, so :meth:`state` hands them out without copying.
    """

    def __init__(self, names: Sequence[str], positions: Sequence[Sequence[float]],
                 h: float, alpha: float, spacing: float = 0.0,
                 sensors: Sequence[Sensor | None] | None = None,
                 gauges: Sequence[HeightGauge] = ()) -> None:
        self.names = list(names)
        self.positions = [np.asarray(p, dtype=np.float64) for p in positions]
        self.h = h
        self.alpha = alpha
        self.spacing = spacing
        self.sensors = list(sensors) if sensors is not None else [None] * len(self.names)
        self._normals = [None if s is None else
                         np.asarray(s.normal, float) / np.linalg.norm(s.normal)
                         for s in self.sensors]
        self.gauges = list(gauges)
        self._table = np.empty((0, len(self.column_names)))
        self._count = 0

    @property
    def active(self) -> bool:
        """True when there is anything to record (a probe or a gauge)."""
        return bool(self.names or self.gauges)

    @property
    def column_names(self) -> list[str]:
        """CSV column names: time, step, per probe the averaged and nearest fields, heights."""
        cols = ["time", "step"]
        for name in self.names:
            cols += [f"{name}.{f}" for f in PROBE_FIELDS]
            cols += [f"{name}.{f}_nearest" for f in PROBE_FIELDS]
        cols += [f"{g.name}.height" for g in self.gauges]
        return cols

    @staticmethod
    def _fields(state: ParticleState) -> np.ndarray:
        return np.stack([state.pressure, state.source, state.divergence, state.pnd])

    def sample(self, state: ParticleState, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(kernel average, nearest-particle value) of every probe field at ``point``."""
        fields = self._fields(state)
        best, acc, wsum = _sample(state.position, state.kind, fields, point, self.h, self.alpha)
        average = acc / wsum if wsum > 0.0 else np.full(len(PROBE_FIELDS), np.nan)
        nearest = fields[:, best] if best >= 0 else np.full(len(PROBE_FIELDS), np.nan)
        return average, nearest

    def sensor_average(self, state: ParticleState, k: int) -> tuple[np.ndarray, float]:
        """(face average of every probe field, total footprint weight) of probe ``k``'s sensor.

        The average is NaN when the sensor covers no first-layer wall particle.
        """
        sensor, normal = self.sensors[k], self._normals[k]
        assert sensor is not None and normal is not None
        acc, wsum = _sensor(state.position, state.kind, self._fields(state), self.positions[k],
                            normal, sensor.size, self.spacing)
        average = acc / wsum if wsum > 0.0 else np.full(len(PROBE_FIELDS), np.nan)
        return average, float(wsum)

    def uncovered_sensors(self, state: ParticleState) -> list[int]:
        """Indices of the sensor probes whose face covers no first-layer wall particle."""
        return [k for k, s in enumerate(self.sensors)
                if s is not None and self.sensor_average(state, k)[1] == 0.0]

    def height(self, state: ParticleState, gauge: HeightGauge) -> float:
        """Free-surface elevation (m) above the gauge's base point."""
        return float(_height(state.position, state.kind, np.asarray(gauge.position, float),
                             0.5 * gauge.width, self.spacing, GAUGE_GAP * self.spacing))

    def record(self, time: float, step: int, state: ParticleState) -> None:
        """Append one row of every probe's fields and every gauge's height at ``time``."""
        row = [time, float(step)]
        for k, point in enumerate(self.positions):
            average, nearest = self.sample(state, point)
            if self.sensors[k] is not None:
                average = self.sensor_average(state, k)[0]
            row += list(average) + list(nearest)
        row += [self.height(state, g) for g in self.gauges]
        if self._count == len(self._table):  # a new table: the rows handed out stay as they are
            grown = np.empty((max(16, 2 * self._count), self._table.shape[1]))
            grown[:self._count] = self._table[:self._count]
            self._table = grown
        self._table[self._count] = row
        self._count += 1

    def columns(self) -> dict[str, np.ndarray]:
        """The recorded series as named columns (copies)."""
        data = self._table[:self._count]
        columns = {name: data[:, k].copy() for k, name in enumerate(self.column_names)}
        columns["step"] = columns["step"].astype(np.int64)
        return columns

    def state(self) -> dict[str, np.ndarray]:
        """The rows recorded so far (rows x :attr:`column_names`, the step as a float), a
        view of the table: later rows are written after them."""
        return {"rows": self._table[:self._count]}

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Take the rows of :meth:`state` (checked: one column per name, finite time >= 0,
        whole steps >= 0); the next row starts a new table, so the given array is never
        written."""
        rows = entry(state, "rows", np.float64, (None, len(self.column_names)))
        if not np.all(np.isfinite(rows[:, :2])):
            raise StateError("rows", "holds a NaN or infinite time or step")
        time, step = rows[:, 0], rows[:, 1]
        if np.any(time < 0.0) or np.any(step < 0.0) or np.any(step > 2.0**53) or np.any(
                step != np.round(step)):
            raise StateError("rows", "holds a negative time or a step that is no count")
        self._table = rows
        self._count = len(rows)

    def __len__(self) -> int:
        return self._count
