"""The run loop: a :class:`Simulation` owns the state and advances it to an end time.

Services (results writing, progress display) plug in as callbacks with four
optional hooks, ``start(sim)``, ``after_step(sim, info)``,
``finish(sim, result)`` and ``abort(sim, error, result)`` (a run stopped by a
health check or a hard interrupt); the loop itself does no I/O. The results writer
is one of them, given to :meth:`Simulation.run` as ``writer`` (or made there from
``out_dir``, :func:`mpsflow.output.results_writer`). A run returns a
:class:`RunResult` holding the probe series and a summary, so a notebook user
needs no files at all::

    sim = mpsflow.cases.dam_break(source="sdaf", spacing=0.01)
    result = sim.run(end_time=0.5)
    result.probes["A.pressure"]

The state of a run lives in its components, each with ``state()`` and
``load_state()`` (:class:`~mpsflow.stateful.Stateful`): the particles, the
:class:`Clock`, the neighbour list, the PPE solver, the probes, the health monitor,
the :class:`RunStats` and the :class:`PhaseTimes` (:meth:`Simulation.components`); a
checkpoint merges their states by name (:mod:`mpsflow.checkpoint`). Every step is
watched by a :class:`~mpsflow.health.HealthMonitor`; before each step the simulation
keeps a :class:`~mpsflow.checkpoint.Snapshot` of its components (``last_good``, arrays
held, not copied), which a results writer saves when a check stops the run.
:meth:`Simulation.request_stop` (called by the CLI's SIGINT/SIGTERM handlers)
ends a run cleanly after the current step; :meth:`Simulation.resume` continues
a run from the checkpoint in its results folder.
"""

from __future__ import annotations

import platform
import time as _time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from . import __version__, geometry
from . import checkpoint as _checkpoint
from .config import CaseConfig, ConfigError, apply_overrides, load_toml, to_dict, validate_config
from .health import DT_MIN_FRACTION, HealthMonitor, SimulationError
from .integrator import PHASES, PhaseTimer, StepInfo, advance
from .methods import Scheme, SolidFaces, build_scheme
from .neighbors import NeighborList, NonFinitePositionError
from .particles import ALL_KINDS, DUMMY, FLUID, WALL, ParticleState, max_speed
from .probes import HeightGauge, ProbeRecorder, Sensor
from .stateful import Entry, Stateful, entry
from .timestep import next_dt, stability_limit

#: Configuration keys that may change when a run is resumed (prefixes of dotted keys).
RESUMABLE_KEYS: tuple[str, ...] = ("time.end_time", "output.", "health.", "description")


class Callback(Protocol):
    """A run-time service attached to :meth:`Simulation.run` (all hooks optional)."""

    def start(self, sim: Simulation) -> None: ...
    def after_step(self, sim: Simulation, info: StepInfo) -> None: ...
    def finish(self, sim: Simulation, result: RunResult) -> None: ...
    def abort(self, sim: Simulation, error: BaseException, result: RunResult) -> None: ...


@dataclass
class RunResult:
    """What a run produced: probe series, summary numbers and the results folder (if any)."""

    summary: dict[str, Any]
    probes: dict[str, np.ndarray]
    state: ParticleState
    out_dir: Path | None = None
    #: "completed", "interrupted" (request_stop) or "stopped" (a health check failed).
    status: str = "completed"


def build_geometry(config: CaseConfig, l0: float) -> ParticleState:
    """Place the particles of ``config`` at spacing ``l0``."""
    fluids = [geometry.FluidBlock(f.lower, f.upper, f.velocity) for f in config.fluid]
    tank = None
    if config.tank is not None:
        t = config.tank
        tank = geometry.Tank(t.lower, t.upper, t.wall_layers, t.dummy_layers)
    obstacles = [geometry.Obstacle(o.lower, o.upper, o.wall_layers, o.dummy_layers)
                 for o in config.obstacles]
    return geometry.build_particles(l0, fluids, tank, obstacles)


def spacing_for_count(config: CaseConfig, target: int) -> float:
    """The spacing l0 whose particle count (all kinds) is closest to ``target``.

    The count falls monotonically (in steps) with l0, so a bisection on log l0
    brackets the target; the closer of the two bracketing spacings is returned.
    """
    sizes = [hi - lo for f in config.fluid for lo, hi in zip(f.lower, f.upper, strict=True)]
    hi_l0 = min(sizes) / 2.0
    lo_l0 = hi_l0 / 2.0
    count = build_geometry(config, lo_l0).n
    while count < target:
        lo_l0 /= 2.0
        count = build_geometry(config, lo_l0).n
    for _ in range(40):
        mid = np.sqrt(lo_l0 * hi_l0)
        if build_geometry(config, mid).n >= target:
            lo_l0 = mid
        else:
            hi_l0 = mid
        if hi_l0 / lo_l0 < 1 + 1e-6:
            break
    n_lo, n_hi = build_geometry(config, lo_l0).n, build_geometry(config, hi_l0).n
    return float(lo_l0 if abs(n_lo - target) <= abs(n_hi - target) else hi_l0)


def solid_faces(config: CaseConfig, l0: float) -> SolidFaces:
    """The faces of the solids of ``config`` as built at spacing ``l0``."""
    tank, thickness = None, 0.0
    if config.tank is not None:
        t = config.tank
        tank = geometry.Tank(t.lower, t.upper).inner_box(l0)
        thickness = (t.wall_layers + t.dummy_layers) * l0
    obstacles = tuple(geometry.Obstacle(o.lower, o.upper).box(l0) for o in config.obstacles)
    return SolidFaces(tank, obstacles, thickness)


def make_scheme(config: CaseConfig, l0: float) -> Scheme:
    """The scheme (components and derived constants) of ``config`` at spacing ``l0``."""
    return build_scheme(config.dimension, l0, config.physics.model_dump(),
                        config.numerics.model_dump(), config.solver.model_dump(),
                        solid_faces(config, l0))


def resolve_config(config: CaseConfig) -> CaseConfig:
    """The configuration with every derived default made explicit (spacing, dt_max).

    Running the resolved configuration reproduces the run exactly.
    """
    if config.particles.spacing is not None:
        l0 = config.particles.spacing
    else:
        l0 = spacing_for_count(config, config.particles.target_count or 0)
        config.check_spacing(l0)
    data = to_dict(config)
    data["particles"] = {"spacing": l0}
    if config.time.dt_max is None:
        data["time"]["dt_max"] = config.time.dt_max_per_spacing * l0
    return validate_config(data)


class Simulation:
    """A configured case: particles, scheme, probes, clock and the step loop."""

    def __init__(self, config: CaseConfig) -> None:
        config.check_memory()  # before any particle is placed
        #: The fully resolved configuration (explicit spacing and dt_max).
        self.config: CaseConfig = resolve_config(config)
        l0 = self.config.particles.spacing
        assert l0 is not None
        self.spacing = l0
        self.scheme = make_scheme(self.config, l0)
        self.state = build_geometry(self.config, l0)
        if self.state.count(FLUID) == 0:
            raise ConfigError("fluid: the fluid blocks hold no particles at this spacing")
        self.domain_lower, self.domain_upper = self.config.domain_box()
        probes = self.config.probes
        self.probes = ProbeRecorder(
            [p.name for p in probes], [p.position for p in probes], self.scheme.lattice.h,
            self.scheme.lattice.alpha, l0,
            [None if p.sensor_size is None or p.sensor_normal is None
             else Sensor(p.sensor_size, p.sensor_normal)
             for p in probes],
            [HeightGauge(g.name, g.position, g.width or 2.0 * l0)
             for g in self.config.height_gauges])
        for k in self.probes.uncovered_sensors(self.state):
            p = probes[k]
            raise ConfigError(
                f"probes.{k}: the sensor at {p.position} (sensor_normal {p.sensor_normal}) "
                "covers no particle of a first wall layer; put the position on a wall's inner "
                "face with sensor_normal pointing into the fluid")
        #: Simulated time, steps, fluid particles lost, next probe time.
        self.clock = Clock()
        #: Run statistics.
        self.stats = RunStats()
        #: The wall time per phase of the step.
        self.phases = PhaseTimes()
        margin = self.scheme.radius + self.scheme.skin
        self.nlist = NeighborList.build(self.state.position, self.scheme.radius,
                                        self.scheme.skin,
                                        (self.domain_lower - margin, self.domain_upper + margin),
                                        self.scheme.sub_radii)
        #: The PPE solver, which keeps its AMG hierarchy from step to step.
        self.solver = self.scheme.solver.build()
        self.initial_counts = {
            "fluid": self.state.count(FLUID), "wall": self.state.count(WALL),
            "dummy": self.state.count(DUMMY),
        }
        health = self.config.health
        dt_min = health.dt_min
        if dt_min is None and self.config.time.dt_fixed is None:
            dt_min = DT_MIN_FRACTION * (self.config.time.dt_max
                                        or self.config.time.dt_max_per_spacing * l0)
        max_speed = health.max_speed
        if max_speed is None and self.config.reference_speed() > 0.0:
            max_speed = health.speed_factor * self.config.reference_speed()
        tank_bounds = None
        if self.config.tank is not None:
            upper = np.asarray(self.config.tank.upper) + 0.5 * l0
            upper[-1] = self.config.tank.upper[-1]  # the wall top
            tank_bounds = (np.asarray(self.config.tank.lower) - 0.5 * l0, upper)
        solid_bounds = np.array([
            [lo + 0.5 * l0, hi - 0.5 * l0] for lo, hi in
            (geometry.Obstacle(o.lower, o.upper).box(l0) for o in self.config.obstacles)]).reshape(
                -1, 2, self.config.dimension)
        #: The run-time health checks with their resolved limits.
        self.health = HealthMonitor(
            max_speed=max_speed, dt_min=dt_min, max_lost_fraction=health.max_lost_fraction,
            ppe_unconverged=health.ppe_unconverged,
            max_unconverged_steps=health.max_unconverged_steps, rtol=self.config.solver.rtol,
            max_iterations=self.config.solver.max_iterations,
            initial_fluid=self.initial_counts["fluid"],
            domain=(self.domain_lower, self.domain_upper), tank_bounds=tank_bounds,
            solid_bounds=solid_bounds)
        #: The state before the step in progress (or before the last one): what a
        #: checkpoint saves when a health check stops the run.
        self.last_good: _checkpoint.Snapshot | None = None
        #: The results folder this simulation was resumed from (see :meth:`resume`).
        self.resume_dir: Path | None = None
        #: The results writer's entries of the checkpoint it was resumed from.
        self.resume_writer_state: dict[str, np.ndarray] = {}
        self._stop_reason: str | None = None

    # -- construction helpers -------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any], overrides: list[str] | dict[str, Any] | None = None
                  ) -> Simulation:
        """Validate a configuration mapping (with optional dotted-key overrides) and build."""
        if overrides:
            data = apply_overrides(data, overrides)
        return cls(validate_config(data))

    @classmethod
    def from_file(cls, path: str | Path, overrides: list[str] | dict[str, Any] | None = None
                  ) -> Simulation:
        """Read a TOML case file (with optional overrides) and build."""
        return cls.from_dict(load_toml(path), overrides)

    @classmethod
    def from_checkpoint(cls, path: str | Path,
                        overrides: list[str] | dict[str, Any] | None = None,
                        config: dict[str, Any] | None = None) -> Simulation:
        """Rebuild a simulation from a checkpoint file, ready to continue the run.

        The configuration stored in the checkpoint is used unless ``config`` (plain
        data) is given; either may differ from it only in :data:`RESUMABLE_KEYS`
        (``time.end_time``, ``output.*``, ``health.*``), also through ``overrides``.
        Raises ConfigError for a missing or unreadable checkpoint or a changed
        configuration.
        """
        from .io import read_checkpoint  # I/O stays out of the physics modules

        path = Path(path)
        try:
            data = read_checkpoint(path)
            stored = _checkpoint.checkpoint_config(data)
        except FileNotFoundError:
            raise ConfigError(f"checkpoint {str(path)!r} not found") from None
        except (ValueError, KeyError) as exc:
            raise ConfigError(f"checkpoint {str(path)!r}: {exc}") from None
        wanted = stored if config is None else config
        if overrides:
            keys = (list(overrides) if isinstance(overrides, dict)
                    else [o.split("=", 1)[0].strip() for o in overrides])
            for key in keys:
                if not key.startswith(RESUMABLE_KEYS):
                    raise ConfigError(
                        f"--set {key}: cannot change when resuming; allowed: time.end_time, "
                        "output.*, health.*")
            wanted = apply_overrides(wanted, overrides)
        resolved = validate_config(wanted)
        changed = _changed_key(to_dict(resolved), to_dict(validate_config(stored)))
        if changed is not None:
            raise ConfigError(
                f"{changed}: differs from the checkpoint's configuration; only time.end_time, "
                "output.* and health.* may change when resuming")
        sim = cls(resolved)
        try:
            data = _checkpoint.upgrade(data)
            _checkpoint.restore(sim.components(), data)
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"checkpoint {str(path)!r}: incomplete or damaged, cannot "
                              f"restore it ({type(exc).__name__}: {exc})") from None
        sim.resume_writer_state = dict(_checkpoint.Entries("writer", data))
        return sim

    @classmethod
    def resume(cls, run_dir: str | Path, overrides: list[str] | dict[str, Any] | None = None
               ) -> Simulation:
        """Continue the run in results folder ``run_dir`` from its latest checkpoint.

        Reads ``run_dir/config.toml`` and ``run_dir/checkpoint.npz``; :meth:`run`
        then appends to that folder (frames, PVD, probes.csv, steps.csv) unless
        another ``out_dir`` is given. ``overrides`` may change ``time.end_time``,
        ``output.*`` and ``health.*``, e.g. ``["time.end_time=2.0"]``.
        """
        run_dir = Path(run_dir)
        if not (run_dir / _checkpoint.CHECKPOINT_NAME).exists():
            why = (f"no {_checkpoint.CHECKPOINT_NAME} in this folder (not a results folder, "
                   "or the run wrote no checkpoint yet)")
            raise ConfigError(f"run_dir {str(run_dir)!r}: {why}",
                              cli=f"--resume {str(run_dir)!r}: {why}")
        config = load_toml(run_dir / "config.toml")
        sim = cls.from_checkpoint(run_dir / _checkpoint.CHECKPOINT_NAME, overrides, config)
        sim.resume_dir = run_dir
        return sim

    # -- state and checkpoints ------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return self.clock.time

    @property
    def step_count(self) -> int:
        """Steps taken."""
        return self.clock.step

    @property
    def lost(self) -> int:
        """Fluid particles removed so far (they left the domain)."""
        return self.clock.lost

    @property
    def timer(self) -> PhaseTimer:
        """The wall time per phase of the step (that of :attr:`phases`)."""
        return self.phases.timer

    @timer.setter
    def timer(self, timer: PhaseTimer) -> None:
        self.phases.timer = timer

    def components(self) -> dict[str, Stateful]:
        """The components whose states make the state of the run, by the names of their
        checkpoint entries (:mod:`mpsflow.checkpoint`)."""
        return {"state": self.state, "clock": self.clock, "nlist": self.nlist,
                "solver": self.solver, "probes": self.probes, "health": self.health,
                "stats": self.stats, "phases": self.phases}

    def snapshot(self) -> _checkpoint.Snapshot:
        """The state of every component now (arrays held, not copied)."""
        return _checkpoint.Snapshot.capture(self.components(), self.clock.step,
                                            self.clock.time)

    def checkpoint_arrays(self, snapshot: _checkpoint.Snapshot | None = None,
                          extra: Mapping[str, Mapping[str, Entry]] | None = None
                          ) -> dict[str, np.ndarray]:
        """The checkpoint mapping of the current state (or of ``snapshot``), with the
        states of the services in ``extra`` (by component name, e.g. ``writer``)."""
        snap = snapshot if snapshot is not None else self.snapshot()
        return _checkpoint.to_arrays(snap, to_dict(self.config), extra)

    def save_checkpoint(self, path: str | Path) -> None:
        """Write a checkpoint of the current state to ``path`` (NPZ, atomically)."""
        from .io import write_checkpoint  # I/O stays out of the physics modules

        write_checkpoint(path, self.checkpoint_arrays())

    # -- stopping -------------------------------------------------------------------
    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask a running :meth:`run` to stop after the current step (safe in signal handlers)."""
        self._stop_reason = reason

    @property
    def stop_requested(self) -> str | None:
        """The reason given to :meth:`request_stop`, or None."""
        return self._stop_reason

    # -- stepping -----------------------------------------------------------------
    def time_step(self) -> float:
        """dt: fixed, or ``time.dt_control`` applied to min(C l0 / u_max, dt_max)
        (section 10; :mod:`.timestep`)."""
        t = self.config.time
        if t.dt_fixed is not None:
            return t.dt_fixed
        dt_max = t.dt_max if t.dt_max is not None else t.dt_max_per_spacing * self.spacing
        u_max = float(max_speed(self.state.velocity, self.state.kind, ALL_KINDS))
        limit = stability_limit(u_max, self.spacing, t.courant, dt_max)
        return next_dt(t.dt_control, limit, self.clock.dt, dt_max, t.dt_growth)

    def step(self, dt: float | None = None) -> StepInfo:
        """Advance one time step; remove particles that left the domain; check health.

        Without ``dt`` the adaptive step is used and checked against
        ``health.dt_min``; a given ``dt`` must be a finite number of seconds > 0
        (ValueError). Raises :class:`SimulationError` when a health check fails or the
        step's arithmetic does; ``last_good`` then holds the state before this step.
        """
        if dt is None:
            dt = self.time_step()
            return self._step(dt, dt)
        return self._step(_positive_seconds("step(): dt", dt), None)

    def sort_particles(self) -> None:
        """Reorder the particles along the Z-curve of the neighbour search's cells (as a
        neighbour loop walks the particles, it then touches nearby memory, and the search
        emits sorted rows); the pair lists are searched again."""
        with self.timer.phase("neighbours"):
            self.state.keep(self.nlist.search_order(self.state.position))
            self.nlist.rebuild(self.state.position)
            self.solver.reset()

    def _step(self, dt: float, dt_auto: float | None) -> StepInfo:
        interval = self.config.numerics.sort_interval
        if interval and self.step_count % interval == 0:
            self.sort_particles()
        self.last_good = self.snapshot()
        health = self.health
        if dt_auto is not None:
            health.check_dt(self.state, self.step_count, self.time, dt_auto)
        try:
            info = advance(self.state, self.nlist, self.scheme, dt, self.timer, self.solver)
        except NonFinitePositionError as exc:
            # the step's intermediate positions became NaN/inf; state is still the old one
            health.check_non_finite(self.state, self.step_count + 1, self.time + dt,
                                    exc.indices, "position during the step (last finite "
                                    "position given)")
            raise
        except (ArithmeticError, np.linalg.LinAlgError) as exc:
            # a division by zero, an overflow or a singular matrix: state is still the old one
            health.check_numerics(self.step_count + 1, self.time + dt, exc)
            raise
        # before removing particles outside the domain, which would take NaN positions too
        screen = health.screen(self.state, self.step_count + 1, self.time + dt)
        removed_ids, removed_pos = self.state.ids[:0], self.state.position[:0]
        if screen.outside:
            removed = screen.outside_mask()
            removed_ids, removed_pos = self.state.ids[removed], self.state.position[removed]
            self.state.keep(~removed)
            self.clock.lost += int(removed_ids.size)
        self.clock.time += dt
        self.clock.step += 1
        self.clock.dt = dt
        self.stats.add(info, self.state.n)
        health.check_step(self.state, self.step_count, self.time, info.converged,
                          info.iterations, info.residual, self.lost, removed_ids, removed_pos,
                          screen)
        return info

    def run(self, end_time: float | None = None, out_dir: str | Path | None = None,
            callbacks: list[Any] | None = None, overwrite: bool = False,
            writer: Callback | None = None) -> RunResult:
        """Advance to ``end_time`` (default: the configured one; a finite number of seconds
        > 0, else ValueError) and return the result.

        Steps keep their size: the run ends with the first step that reaches ``end_time``
        (so the final time exceeds it by less than one step).

        ``writer`` is the service that writes the results (a
        :class:`~mpsflow.output.ResultsWriter` or any callback), called before the
        others. Without it, ``out_dir`` asks for a results writer into that folder
        (configuration, VTU frames + PVD, probe CSV, steps CSV, run log, checkpoint,
        summary JSON; :func:`mpsflow.output.results_writer`, ``overwrite`` passed on), and
        a simulation made by :meth:`resume` continues writing into its folder when
        ``out_dir`` is not given.

        After :meth:`request_stop` the run ends after the current step with
        ``result.status == "interrupted"`` (outputs and a checkpoint written). A
        failed health check calls every service's ``abort`` hook (the results writer
        saves the last good state) and raises :class:`SimulationError`; so does a
        KeyboardInterrupt, which is re-raised.
        """
        end = (self.config.time.end_time if end_time is None
               else _positive_seconds("run(): end_time", end_time))
        if writer is not None and out_dir is not None:
            raise ValueError("give run() a writer or an out_dir, not both")
        if writer is None and (out_dir is not None or self.resume_dir is not None):
            from .output import results_writer  # I/O stays out of the physics modules

            writer = results_writer(self, out_dir, overwrite)
        services = list(callbacks or []) if writer is None else [writer, *(callbacks or [])]
        target = getattr(writer, "out_dir", None)
        self._stop_reason = None
        for s in services:
            getattr(s, "start", lambda sim: None)(self)
        probe_dt = self.config.output.probe_interval
        clock = self.clock
        if clock.next_probe is None:
            clock.next_probe = (_next_multiple(clock.time, probe_dt) if self.probes.active
                                else np.inf)
        wall_last = _time.perf_counter()
        eps = 1e-9 * max(end, 1.0)
        status = "completed"
        try:
            while self.time < end - eps:
                if self._stop_reason is not None:
                    status = "interrupted"
                    break
                # the last step is not shortened to land on ``end``: the pressure of a
                # projection step scales with 1/dt (its source is rho/dt div u*), so a
                # short last step would leave an unrepresentative final pressure field
                dt_auto = self.time_step()
                info = self._step(dt_auto, dt_auto if self.config.time.dt_fixed is None else None)
                if clock.time >= clock.next_probe - eps:
                    self.probes.record(clock.time, clock.step, self.state)
                    clock.next_probe = _next_multiple(clock.time, probe_dt)
                now = _time.perf_counter()
                self.stats.wall += now - wall_last
                wall_last = now
                for s in services:
                    getattr(s, "after_step", lambda sim, info: None)(self, info)
        except (SimulationError, KeyboardInterrupt) as exc:
            self.stats.wall += _time.perf_counter() - wall_last
            stopped = "stopped" if isinstance(exc, SimulationError) else "interrupted"
            result = RunResult(self.summary(stopped), self.probes.columns(), self.state,
                               target, stopped)
            for s in services:
                getattr(s, "abort", lambda sim, error, result: None)(self, exc, result)
            raise
        self.stats.wall += _time.perf_counter() - wall_last
        result = RunResult(self.summary(status), self.probes.columns(), self.state,
                           target, status)
        for s in services:
            getattr(s, "finish", lambda sim, result: None)(self, result)
        return result

    def summary(self, status: str = "completed") -> dict[str, Any]:
        """Run summary: counts, steps, wall time, throughput, phase times, solver statistics,
        health limits and events, particles through walls, and the run ``status``."""
        st = self.stats
        phases = {name: self.timer.seconds.get(name, 0.0) for name in PHASES}
        return {
            "status": status,
            "case": self.config.name,
            "mpsflow_version": __version__,
            "python": platform.python_version(),
            "source": self.scheme.source.name,
            "scheme": self.scheme.names(),
            "spacing": self.spacing,
            "dimension": self.scheme.lattice.dim,
            "particles_initial": self.initial_counts,
            "particles_final": {"fluid": self.state.count(FLUID), "total": self.state.n},
            "particles_lost": self.lost,
            "steps": self.step_count,
            "simulated_time": self.time,
            "wall_time": st.wall,
            "particle_steps_per_second": st.particle_steps / st.wall if st.wall > 0 else 0.0,
            "phase_seconds": phases,
            "dt_min": st.dt_min if st.steps else None,
            "dt_max": st.dt_max if st.steps else None,
            "ppe_iterations_mean": st.iterations / st.steps if st.steps else 0.0,
            "ppe_iterations_max": st.iterations_max,
            "ppe_residual_max": st.residual_max,
            "ppe_unconverged_steps": st.unconverged,
            "isolated_unknowns_max": st.isolated_max,
            "particles_held_at_walls": {"total": st.held_at_walls,
                                        "max_per_step": st.held_at_walls_max},
            "neighbour_builds": self.nlist.builds,
            "health_limits": {
                "max_speed": self.health.max_speed, "dt_min": self.health.dt_min,
                "max_lost_fraction": self.health.max_lost_fraction,
                "ppe_unconverged": self.health.ppe_unconverged,
                "max_unconverged_steps": self.health.max_unconverged_steps,
            },
            **self.health.report(),
        }


def _changed_key(new: Any, old: Any, prefix: str = "") -> str | None:
    """The first dotted key outside RESUMABLE_KEYS where ``new`` and ``old`` differ."""
    if prefix and prefix.startswith(RESUMABLE_KEYS):
        return None
    if isinstance(new, dict) and isinstance(old, dict):
        for key in sorted(set(new) | set(old)):
            found = _changed_key(new.get(key), old.get(key), f"{prefix}{key}.")
            if found is not None:
                return found
        return None
    if isinstance(new, list) and isinstance(old, list) and len(new) == len(old):
        for k, (a, b) in enumerate(zip(new, old, strict=True)):
            found = _changed_key(a, b, f"{prefix}{k}.")
            if found is not None:
                return found
        return None
    return None if new == old else prefix.rstrip(".")


def _positive_seconds(name: str, value: Any) -> float:
    """``value`` as a float, which must be a finite number of seconds > 0 (ValueError
    naming ``name`` otherwise: a text or a boolean is no number)."""
    try:
        seconds = float(value)
    except (TypeError, ValueError):
        seconds = np.nan
    if isinstance(value, bool | str) or not (np.isfinite(seconds) and seconds > 0.0):
        raise ValueError(f"{name} = {value!r}: must be a finite number of seconds > 0")
    return seconds


def _next_multiple(t: float, interval: float) -> float:
    """The first multiple of ``interval`` after ``t`` (``t`` itself when interval is 0)."""
    if interval <= 0.0:
        return t
    return (np.floor(t / interval + 1e-9) + 1.0) * interval


@dataclass
class Clock:
    """Simulated time (s), steps taken, fluid particles lost (removed outside the domain)
    and the next time the probes record (None: from the current time on)."""

    time: float = 0.0
    step: int = 0
    lost: int = 0
    next_probe: float | None = None
    #: dt of the last step (None before the first), which ``time.dt_control`` follows.
    dt: float | None = None

    def state(self) -> dict[str, Entry]:
        """The five numbers (NaN for a next probe time or last dt of None)."""
        return {"time": self.time, "step": self.step, "lost": self.lost,
                "next_probe": np.nan if self.next_probe is None else self.next_probe,
                "dt": np.nan if self.dt is None else self.dt}

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Take back what :meth:`state` returned (checked: finite time, counts >= 0)."""
        self.time = float(entry(state, "time", np.float64, low=0.0, finite=True))
        self.step = int(entry(state, "step", np.int64, low=0))
        self.lost = int(entry(state, "lost", np.int64, low=0))
        next_probe = float(entry(state, "next_probe", np.float64, low=0.0))
        self.next_probe = None if np.isnan(next_probe) else next_probe
        # absent from checkpoints written before the dt controls, whose runs followed the
        # limit alone; the first step after such a resume starts the control afresh
        dt = float(entry(state, "dt", np.float64, low=0.0)) if "dt" in state else np.nan
        self.dt = None if np.isnan(dt) else dt


@dataclass
class RunStats:
    """Statistics of the steps taken: counts, PPE iterations and residuals, dt range,
    wall time."""

    steps: int = 0
    particle_steps: int = 0
    iterations: int = 0
    iterations_max: int = 0
    residual_max: float = 0.0
    unconverged: int = 0
    isolated_max: int = 0
    held_at_walls: int = 0
    held_at_walls_max: int = 0
    dt_min: float = np.inf
    dt_max: float = 0.0
    wall: float = 0.0

    def state(self) -> dict[str, Entry]:
        """The numbers above, by field name."""
        return dict(vars(self))

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Take back what :meth:`state` returned (checked: numbers >= 0). A checkpoint
        written before the wall boundary existed has no wall counts: none were held."""
        for name in _COUNTS:
            if name in _WALL_COUNTS and name not in state:
                setattr(self, name, 0)
                continue
            setattr(self, name, int(entry(state, name, np.int64, low=0)))
        for name in ("residual_max", "dt_min", "dt_max", "wall"):
            setattr(self, name, float(entry(state, name, np.float64, low=0.0)))

    def add(self, info: StepInfo, n: int) -> None:
        """Count the step ``info`` over ``n`` particles."""
        self.steps += 1
        self.particle_steps += n
        self.iterations += info.iterations
        self.iterations_max = max(self.iterations_max, info.iterations)
        self.residual_max = max(self.residual_max, info.residual)
        self.unconverged += 0 if info.converged else 1
        self.isolated_max = max(self.isolated_max, info.isolated)
        self.held_at_walls += info.held_at_walls
        self.held_at_walls_max = max(self.held_at_walls_max, info.held_at_walls)
        self.dt_min = min(self.dt_min, info.dt)
        self.dt_max = max(self.dt_max, info.dt)


@dataclass
class PhaseTimes:
    """The wall time per phase of the step, as the step's :class:`PhaseTimer` adds it up."""

    timer: PhaseTimer = field(default_factory=PhaseTimer)

    def state(self) -> dict[str, Entry]:
        """Seconds by phase name."""
        return dict(self.timer.seconds)

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Take back what :meth:`state` returned (checked: finite, >= 0)."""
        seconds = {name: float(entry(state, name, np.float64, low=0.0, finite=True))
                   for name in state}
        self.timer.seconds.clear()
        self.timer.seconds.update(seconds)


#: The integer fields of :class:`RunStats` (the others are floats).
_COUNTS: tuple[str, ...] = ("steps", "particle_steps", "iterations", "iterations_max",
                            "unconverged", "isolated_max", "held_at_walls",
                            "held_at_walls_max")
#: The counts of the wall boundary (absent from checkpoints written before it).
_WALL_COUNTS: frozenset[str] = frozenset({"held_at_walls", "held_at_walls_max"})
