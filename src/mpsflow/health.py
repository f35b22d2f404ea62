"""Run-time health checks of a simulation (the ``[health]`` options).

A :class:`HealthMonitor` looks at the state after every step (and at dt before
it) and either records a non-fatal :class:`HealthEvent` (a warning that goes
into the summary) or raises :class:`SimulationError`, whose message is one line
saying what happened, when (step, time) and where (particle ids, position).
The checks:

========================= ============================================================
event kind                 trigger
========================= ============================================================
``non_finite``             NaN or inf in a position, velocity or pressure (fatal)
``too_fast``               a fluid particle faster than ``health.max_speed`` (fatal)
``dt_collapse``            the adaptive dt below ``health.dt_min`` (fatal)
``fluid_lost``             more than ``health.max_lost_fraction`` of the initial fluid has
                           left the domain (fatal); the first loss is a warning
``ppe_unconverged``        the PPE solve hit ``solver.max_iterations``: a warning at the
                           start of each run of such steps; fatal after
                           ``health.max_unconverged_steps`` in a row when
                           ``health.ppe_unconverged = "stop"``
``wall_crossing``          a fluid particle beyond the centre line of the tank's first wall
                           layer (warning, first occurrence; counted in the summary)
``numerical_failure``      the step's arithmetic failed: a division by zero, an overflow,
                           a singular matrix (fatal)
========================= ============================================================

The monitor never writes files; :class:`~mpsflow.simulation.Simulation` keeps the
state before each step so that a results writer can save it when a check fails.
Invariants: the screen's flags, counts and maximum do not depend on the thread count
(fixed blocks), and a resumed monitor (its ``state``) reports what an uninterrupted one
would.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numba import njit, prange

from .compiled import PARALLEL
from .particles import FLUID, ParticleState
from .rows import row_components
from .stateful import Entry, StateError, entry

#: Most events of one kind kept in the list; later ones are only counted.
MAX_EVENTS_PER_KIND: int = 20
#: Default ``health.dt_min`` as a fraction of ``time.dt_max``.
DT_MIN_FRACTION: float = 1e-3

#: Bits of :attr:`StepScreen.flags`: a NaN or inf in the particle's pressure, position or
#: velocity; a fluid particle outside the domain (removed as lost); a fluid particle
#: beyond the tank's walls (see :meth:`HealthMonitor.screen`).
NON_FINITE: int = 1
OUTSIDE_DOMAIN: int = 2
BEYOND_WALLS: int = 4
#: Particles per block of :func:`_screen`'s parallel pass.
_SCREEN_BLOCK: int = 1024


class SimulationError(RuntimeError):
    """A run that cannot continue; ``str(err)`` says what happened, when and where.

    ``event`` is the :class:`HealthEvent` behind it (None for errors raised elsewhere).
    """

    def __init__(self, message: str, event: HealthEvent | None = None) -> None:
        super().__init__(message)
        self.event = event


@dataclass
class HealthEvent:
    """One health finding: what (``kind``), when (``step``, ``time``) and where."""

    kind: str
    step: int
    time: float
    message: str
    fatal: bool = False
    ids: list[int] = field(default_factory=list)
    position: list[float] | None = None
    value: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """Plain data for the summary JSON."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> HealthEvent:
        """Inverse of :meth:`as_dict`."""
        return cls(**data)


def _vec(x: np.ndarray) -> list[float]:
    return [float(f"{v:.6g}") for v in np.asarray(x, float).tolist()]


def _when(step: int, time: float) -> str:
    return f"step {step}, t = {time:.6g} s"


@dataclass(frozen=True)
class StepScreen:
    """What :meth:`HealthMonitor.screen` found in the state after a step, before the
    particles outside the domain are removed.

    ``flags`` holds one byte per particle of that state (:data:`NON_FINITE`,
    :data:`OUTSIDE_DOMAIN`, :data:`BEYOND_WALLS`), the counts how many carry each flag,
    and ``fluid_speed_max`` is the largest speed of the fluid particles inside the
    domain (those the step keeps). ``crossed_ids`` and ``crossed_positions`` are the
    ids and positions of the particles beyond the walls, those the step keeps first,
    then those it removes.
    """

    flags: np.ndarray
    non_finite: int
    outside: int
    beyond_walls: int
    fluid_speed_max: float
    crossed_ids: np.ndarray
    crossed_positions: np.ndarray

    def outside_mask(self) -> np.ndarray:
        """Mask of the fluid particles outside the domain (those a step removes)."""
        return (self.flags & OUTSIDE_DOMAIN) != 0

    @property
    def crossed_kept(self) -> int:
        """How many of the particles beyond the walls stay in the state."""
        if not self.beyond_walls:
            return 0
        both = BEYOND_WALLS | OUTSIDE_DOMAIN
        return int(np.count_nonzero((self.flags & both) == BEYOND_WALLS))


class HealthMonitor:
    """Applies the health checks of a resolved configuration to a running simulation.

    ``max_speed`` (m/s) and ``dt_min`` (s) are the resolved limits (None switches a
    check off); ``initial_fluid`` is the fluid count the lost fraction refers to;
    ``tank_bounds`` are the centre lines of the tank's first wall layers (lower,
    upper), except that the last upper component is the height of the walls' top
    (the top is open), or None without a tank; ``solid_bounds`` (k x 2 x d) are the
    centre lines of each obstacle's first layer (lower and upper corners), inside which
    a fluid particle has gone through the obstacle's wall.
    """

    def __init__(self, *, max_speed: float | None, dt_min: float | None,
                 max_lost_fraction: float, ppe_unconverged: str, max_unconverged_steps: int,
                 rtol: float, max_iterations: int, initial_fluid: int,
                 domain: tuple[np.ndarray, np.ndarray],
                 tank_bounds: tuple[np.ndarray, np.ndarray] | None,
                 solid_bounds: np.ndarray | None = None) -> None:
        self.max_speed = max_speed
        self.dt_min = dt_min
        self.max_lost_fraction = max_lost_fraction
        self.ppe_unconverged = ppe_unconverged
        self.max_unconverged_steps = max_unconverged_steps
        self.rtol = rtol
        self.max_iterations = max_iterations
        self.initial_fluid = initial_fluid
        self.domain = domain
        self.tank_bounds = tank_bounds
        d = len(domain[0])
        self.solid_bounds = (np.zeros((0, 2, d)) if solid_bounds is None
                             else np.ascontiguousarray(solid_bounds, dtype=float))
        # the boxes of :meth:`screen` (the domain stands in for absent walls)
        self._screen_boxes = tuple(np.asarray(b, dtype=float) for b in (
            *domain, *(tank_bounds if tank_bounds is not None else domain)))
        self.events: list[HealthEvent] = []
        self.suppressed: dict[str, int] = {}
        self.unconverged_streak = 0
        self.crossed_ids: set[int] = set()
        self.crossed_now = 0
        self._saved: dict[str, Entry] | None = None  # the latest state's text and ids

    # -- state for checkpoints ------------------------------------------------------
    def state(self) -> dict[str, Entry]:
        """Everything the monitor accumulated: the events and suppressed counts (JSON
        text), the unconverged streak, the ids ever beyond the walls (sorted) and the
        count beyond them now. The text and the ids are made again only after they
        changed (:meth:`_record`, :meth:`_check_walls`), so taking the state before
        every step costs little."""
        if self._saved is None:
            self._saved = {
                "events": json.dumps([e.as_dict() for e in self.events]),
                "suppressed": json.dumps(self.suppressed),
                "crossed_ids": np.array(sorted(self.crossed_ids), dtype=np.int64),
            }
        return {**self._saved, "unconverged_streak": self.unconverged_streak,
                "crossed_now": self.crossed_now}

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Take back what :meth:`state` returned (checked: event records, counts >= 0)."""
        self.events = _json_entry(state, "events",
                                  lambda data: [HealthEvent.from_dict(e) for e in data])
        self.suppressed = _json_entry(state, "suppressed", _counts)
        self.unconverged_streak = int(entry(state, "unconverged_streak", np.int64, low=0))
        self.crossed_ids = set(entry(state, "crossed_ids", np.int64, (None,), low=0).tolist())
        self.crossed_now = int(entry(state, "crossed_now", np.int64, low=0))
        self._saved = None

    # -- events -------------------------------------------------------------------------
    def _record(self, event: HealthEvent) -> HealthEvent:
        self._saved = None
        same = sum(1 for e in self.events if e.kind == event.kind)
        if event.fatal or same < MAX_EVENTS_PER_KIND:
            self.events.append(event)
        else:
            self.suppressed[event.kind] = self.suppressed.get(event.kind, 0) + 1
        return event

    def _fail(self, event: HealthEvent) -> None:
        self._record(event)
        raise SimulationError(event.message, event)

    def warnings(self) -> list[HealthEvent]:
        """The non-fatal events so far."""
        return [e for e in self.events if not e.fatal]

    # -- checks ---------------------------------------------------------------------------
    def check_dt(self, state: ParticleState, step: int, time: float, dt: float) -> None:
        """Before step ``step + 1`` (at ``time``): the adaptive ``dt`` must not fall below
        ``dt_min``."""
        if self.dt_min is None or dt >= self.dt_min:
            return
        speed = _speeds(state)
        k = int(np.argmax(speed)) if speed.size else -1
        where = ""
        ids: list[int] = []
        pos = None
        if k >= 0:
            ids, pos = [int(state.ids[k])], _vec(state.position[k])
            where = f" (fastest particle id {ids[0]} at {pos}, {speed[k]:.4g} m/s)"
        self._fail(HealthEvent(
            "dt_collapse", step + 1, time,
            f"{_when(step + 1, time)}: adaptive dt = {dt:.3g} s fell below health.dt_min = "
            f"{self.dt_min:.3g} s{where}", True, ids, pos, float(dt)))

    def screen(self, state: ParticleState, step: int, time: float) -> StepScreen:
        """The state after step ``step`` (at ``time``), in one compiled pass
        (:func:`_screen`): raises :class:`SimulationError` for a NaN or inf in a pressure,
        position or velocity; flags the fluid particles outside the domain and those
        beyond the walls (:meth:`check_step` reports them), and finds the largest speed
        of the fluid particles inside the domain (the speed check's)."""
        flags = np.empty(state.n, dtype=np.uint8)
        non_finite, outside, beyond, speed2 = _screen(
            state.pressure, state.position, state.velocity, state.kind, *self._screen_boxes,
            self.tank_bounds is not None, self.solid_bounds, flags)
        if non_finite:
            self.check_non_finite(state, step, time, np.flatnonzero(flags & NON_FINITE))
        crossed_ids, crossed_positions = state.ids[:0], state.position[:0]
        if beyond:  # those the step keeps first, then those it removes
            crossed = np.flatnonzero(flags & BEYOND_WALLS)
            crossed = crossed[np.argsort((flags[crossed] & OUTSIDE_DOMAIN) != 0, kind="stable")]
            crossed_ids, crossed_positions = state.ids[crossed], state.position[crossed]
        return StepScreen(flags, int(non_finite), int(outside), int(beyond),
                          float(np.sqrt(speed2)), crossed_ids, crossed_positions)

    def check_non_finite(self, state: ParticleState, step: int, time: float,
                         bad: np.ndarray, what: str = "pressure, position or "
                         "velocity") -> None:
        """Raises for the NaN or inf at the particles ``bad`` (indices) of ``state``."""
        bad = bad[np.argsort(state.ids[bad], kind="stable")]  # by id, whatever the order
        ids = state.ids[bad][:5].tolist()
        pos = _vec(state.position[bad[0]])
        self._fail(HealthEvent(
            "non_finite", step, time,
            f"{_when(step, time)}: non-finite {what} at {bad.size} particles "
            f"(ids {ids}, first at {pos})", True, [int(i) for i in ids], pos))

    def check_numerics(self, step: int, time: float, error: Exception) -> None:
        """Raises for the numerical failure ``error`` (a division by zero, an overflow, a
        singular matrix) met inside step ``step``, which would end at ``time``."""
        self._fail(HealthEvent(
            "numerical_failure", step, time,
            f"{_when(step, time)}: numerical failure inside the step "
            f"({type(error).__name__}: {str(error) or 'no details'}); a smaller time.courant "
            "or time.dt_max, or another solver.method, may avoid it", True))

    def check_step(self, state: ParticleState, step: int, time: float, converged: bool,
                   iterations: int, residual: float, lost: int,
                   removed_ids: np.ndarray, removed_positions: np.ndarray,
                   screen: StepScreen) -> None:
        """After a step whose particles outside the domain are removed: speed, PPE
        convergence, fluid loss, wall crossings (``screen``: the step's :meth:`screen`)."""
        self._check_speed(state, step, time, screen)
        self._check_ppe(step, time, converged, iterations, residual)
        self._check_lost(step, time, lost, removed_ids, removed_positions)
        self._check_walls(step, time, screen)

    def _check_speed(self, state: ParticleState, step: int, time: float,
                     screen: StepScreen) -> None:
        if self.max_speed is None or not screen.fluid_speed_max > self.max_speed:
            return
        speed = _speeds(state)
        fast = speed > self.max_speed
        if not fast.any():
            return
        order = np.flatnonzero(fast)[np.argsort(-speed[fast], kind="stable")]
        fluid_index = np.flatnonzero(state.kind == FLUID)
        top = fluid_index[order]
        ids = [int(i) for i in state.ids[top][:5]]
        pos = _vec(state.position[top[0]])
        self._fail(HealthEvent(
            "too_fast", step, time,
            f"{_when(step, time)}: fluid speed {speed[order[0]]:.4g} m/s exceeds "
            f"health.max_speed = {self.max_speed:.4g} m/s at {int(fast.sum())} particles "
            f"(ids {ids}, fastest at {pos})", True, ids, pos, float(speed[order[0]])))

    def _check_ppe(self, step: int, time: float, converged: bool, iterations: int,
                   residual: float) -> None:
        if converged:
            self.unconverged_streak = 0
            return
        self.unconverged_streak += 1
        detail = (f"{iterations} iterations (solver.max_iterations = {self.max_iterations}), "
                  f"residual {residual:.3g} > solver.rtol = {self.rtol:.3g}")
        if self.ppe_unconverged == "stop" and (
                self.unconverged_streak >= self.max_unconverged_steps):
            self._fail(HealthEvent(
                "ppe_unconverged", step, time,
                f"{_when(step, time)}: the PPE did not converge in "
                f"{self.unconverged_streak} consecutive steps (health.max_unconverged_steps = "
                f"{self.max_unconverged_steps}); last solve: {detail}", True,
                value=float(residual)))
        if self.unconverged_streak == 1:
            self._record(HealthEvent(
                "ppe_unconverged", step, time,
                f"{_when(step, time)}: the PPE did not converge: {detail}",
                value=float(residual)))

    def _check_lost(self, step: int, time: float, lost: int, removed_ids: np.ndarray,
                    removed_positions: np.ndarray) -> None:
        if removed_ids.size == 0:
            return
        lower, upper = self.domain
        box = f"{_vec(lower)}..{_vec(upper)}"
        ids = [int(i) for i in removed_ids[:5]]
        pos = _vec(removed_positions[0])
        fraction = lost / self.initial_fluid if self.initial_fluid else 0.0
        if fraction > self.max_lost_fraction:
            self._fail(HealthEvent(
                "fluid_lost", step, time,
                f"{_when(step, time)}: {lost} of {self.initial_fluid} fluid particles "
                f"({100 * fraction:.3g} %) have left the domain {box}; allowed: "
                f"health.max_lost_fraction = {self.max_lost_fraction:g} (last ids {ids}, "
                f"at {pos})", True, ids, pos, float(fraction)))
        if lost == removed_ids.size:  # the first loss of the run
            self._record(HealthEvent(
                "fluid_lost", step, time,
                f"{_when(step, time)}: {removed_ids.size} fluid particles left the domain "
                f"{box} (ids {ids}, first at {pos})", False, ids, pos, float(fraction)))

    def _check_walls(self, step: int, time: float, screen: StepScreen) -> None:
        """Wall crossings among the particles in the state and those just removed (a particle
        that went through a wall and left the domain in the same step still counts).

        A fluid particle is beyond the walls when it is below the walls' top and beyond
        the centre line of the tank's first wall layer. Water passing over the top of a
        wall is not inside a wall; once it falls outside the tank it would count, so a
        case in which water overtops the walls ends its domain within the walls'
        thickness (the dam-break cases do), which removes it as lost while it is still
        above them.
        """
        self.crossed_now = screen.crossed_kept
        ids = [int(i) for i in screen.crossed_ids]
        new = [i for i in ids if i not in self.crossed_ids]
        if not new:
            return
        first_run = not self.crossed_ids
        self.crossed_ids.update(new)
        self._saved = None
        if first_run:
            k = ids.index(new[0])
            self._record(HealthEvent(
                "wall_crossing", step, time,
                f"{_when(step, time)}: {len(new)} fluid particles passed the centre line of "
                f"the tank's first wall layer (ids {new[:5]}, first at "
                f"{_vec(screen.crossed_positions[k])})", False, new[:5],
                _vec(screen.crossed_positions[k])))

    def report(self) -> dict[str, Any]:
        """Summary entries: the event list, suppressed counts and wall crossings."""
        return {
            "health_events": [e.as_dict() for e in self.events],
            "health_events_suppressed": dict(self.suppressed),
            "particles_through_walls": {
                "now": self.crossed_now,
                "ever": len(self.crossed_ids),
                "ids": sorted(self.crossed_ids)[:20],
            },
        }


def _json_entry(state: Mapping[str, Any], key: str, read: Callable[[Any], Any]) -> Any:
    """``read`` applied to the JSON text of entry ``key``; StateError if it fails."""
    text = str(entry(state, key, str))
    try:
        return read(json.loads(text))
    except (AttributeError, TypeError, ValueError) as exc:
        raise StateError(key, f"unreadable ({type(exc).__name__}: {exc})") from None


def _counts(data: dict[str, Any]) -> dict[str, int]:
    """Counts by event kind (ValueError for a negative one)."""
    counts = {str(kind): int(n) for kind, n in data.items()}
    if min(counts.values(), default=0) < 0:
        raise ValueError("negative count")
    return counts


def _speeds(state: ParticleState) -> np.ndarray:
    """Speeds of the fluid particles (in fluid order)."""
    v = state.velocity[state.kind == FLUID]
    return np.sqrt(np.einsum("ij,ij->i", v, v))


@njit(cache=True, parallel=PARALLEL)
def _screen(pressure, position, velocity, kind, lower, upper, wall_lower, wall_upper,  # noqa: ANN001, ANN201
            walls, solids, flags):
    """One pass over the particles after a step: sets ``flags`` (:data:`NON_FINITE`,
    :data:`OUTSIDE_DOMAIN`, :data:`BEYOND_WALLS`) and returns how many particles carry
    each, and the largest squared speed of the fluid particles inside the domain.

    * non-finite: x - x is 0 for a finite x and NaN for NaN or inf (this kernel is
      compiled without fastmath, so it is not simplified away); a sum of them is
      non-zero exactly when one of them is;
    * outside the domain: a fluid particle outside the box [lower, upper]; a
      non-finite coordinate counts as outside;
    * beyond the walls: (only when ``walls``) a fluid particle below the walls' top
      ``wall_upper[-1]`` and outside the box [wall_lower, wall_upper] open at the top;
      or a fluid particle strictly inside a box of ``solids`` (k x 2 x d: the lower
      and upper corners of each obstacle's first layer's centre lines).

    Parallel over fixed blocks of :data:`_SCREEN_BLOCK` particles (the counts and the
    maximum do not depend on the thread count). The loop has no jumps, but its mix of
    reductions does not run in SIMD lanes.
    """
    n, d = position.shape
    last = d - 1
    nblocks = (n + _SCREEN_BLOCK - 1) // _SCREEN_BLOCK
    counts = np.zeros((nblocks, 3), dtype=np.int64)
    block_top = np.zeros(nblocks)
    for b in prange(nblocks):
        non_finite = outside = beyond = 0
        top = 0.0
        for i in range(b * _SCREEN_BLOCK, min(n, (b + 1) * _SCREEN_BLOCK)):
            x, y, _ = row_components(position, i)
            vx, vy, vz = row_components(velocity, i)
            z = position[i, last]
            s = (pressure[i] - pressure[i]) + (x - x) + (y - y) + (vx - vx) + (vy - vy)
            bad = s + (vz - vz) + (z - z) != 0.0
            fluid = kind[i] == FLUID
            inside = ((z >= lower[last]) & (z <= upper[last]) & (x >= lower[0])
                      & (x <= upper[0]))
            in_tank = (z >= wall_lower[last]) & (x >= wall_lower[0]) & (x <= wall_upper[0])
            if d > 2:
                inside &= (y >= lower[1]) & (y <= upper[1])
                in_tank &= (y >= wall_lower[1]) & (y <= wall_upper[1])
            out = fluid & (not inside)
            in_solid = False
            for k in range(solids.shape[0]):
                within = True
                for c in range(d):
                    x_c = position[i, c]
                    within &= (x_c > solids[k, 0, c]) & (x_c < solids[k, 1, c])
                in_solid |= within
            crossed = fluid & ((walls & (not in_tank) & (z < wall_upper[last])) | in_solid)
            flags[i] = np.uint8(bad) | (np.uint8(out) << 1) | (np.uint8(crossed) << 2)
            non_finite += bad
            outside += out
            beyond += crossed
            speed2 = vx * vx + vy * vy + vz * vz
            speed2 = speed2 if fluid & (not out) else 0.0
            top = speed2 if speed2 > top else top
        counts[b, 0], counts[b, 1], counts[b, 2] = non_finite, outside, beyond
        block_top[b] = top
    top = 0.0
    for b in range(nblocks):
        top = max(top, block_top[b])
    return counts[:, 0].sum(), counts[:, 1].sum(), counts[:, 2].sum(), top
