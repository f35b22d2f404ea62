"""The run loop: a :class:`Simulation` owns the state and advances it to an end time.

Services (results writing, progress display) plug in as callbacks with three
optional hooks, ``start(sim)``, ``after_step(sim, info)`` and
``finish(sim, result)``; the loop itself does no I/O. A run returns a
:class:`RunResult` holding the probe series and a summary, so a notebook user
needs no files at all::

    sim = mpsflow.cases.dam_break(source="sdaf", spacing=0.01)
    result = sim.run(end_time=0.5)
    result.probes["A.pressure"]
"""

from __future__ import annotations

import platform
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from . import __version__, geometry
from .config import CaseConfig, ConfigError, apply_overrides, load_toml, to_dict, validate_config
from .integrator import PHASES, PhaseTimer, Scheme, StepInfo, advance, remove_outside
from .neighbors import NeighborList
from .particles import DUMMY, FLUID, WALL, ParticleState
from .probes import ProbeRecorder

#: dt_max default per metre of spacing (equations.md section 15): 0.01 s/m x l0.
DT_MAX_PER_SPACING: float = 0.01


class SimulationError(RuntimeError):
    """A run that cannot continue (e.g. non-finite values); the message says when and where."""


class Callback(Protocol):
    """A run-time service attached to :meth:`Simulation.run` (all hooks optional)."""

    def start(self, sim: Simulation) -> None: ...
    def after_step(self, sim: Simulation, info: StepInfo) -> None: ...
    def finish(self, sim: Simulation, result: RunResult) -> None: ...


@dataclass
class RunResult:
    """What a run produced: probe series, summary numbers and the results folder (if any)."""

    summary: dict[str, Any]
    probes: dict[str, np.ndarray]
    state: ParticleState
    out_dir: Path | None = None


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


def make_scheme(config: CaseConfig, l0: float) -> Scheme:
    """Derived constants of a step from the configuration at spacing ``l0``."""
    num, sol = config.numerics, config.solver
    h = num.smoothing_length * l0
    return Scheme(
        dim=config.dimension, l0=l0, rho0=config.physics.density,
        gravity=tuple(config.physics.gravity), viscosity=config.physics.viscosity,
        source=num.source, laplacian=num.laplacian, density_model=num.density_model,
        gradient=num.gradient, h=h, eta=num.eta * h, re_pnd=num.pnd_radius * l0,
        re_lap=num.laplacian_radius * l0, beta=num.surface_threshold, collision=num.collision,
        collision_distance=num.collision_distance * l0, restitution=num.restitution,
        compressibility=num.compressibility, relaxation=num.pnd_relaxation,
        clip_negative_pressure=num.clip_negative_pressure, skin=num.neighbor_skin * l0,
        solver=sol.method, preconditioner=sol.preconditioner, rtol=sol.rtol,
        max_iterations=sol.max_iterations,
    )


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
        data["time"]["dt_max"] = DT_MAX_PER_SPACING * l0
    return validate_config(data)


class Simulation:
    """A configured case: particles, scheme, probes, clock and the step loop."""

    def __init__(self, config: CaseConfig) -> None:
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
        self.probes = ProbeRecorder([p.name for p in self.config.probes],
                                    [p.position for p in self.config.probes],
                                    self.scheme.h, self.scheme.alpha)
        self.time = 0.0
        self.step_count = 0
        self.lost = 0
        self.timer = PhaseTimer()
        margin = self.scheme.radius + self.scheme.skin
        self.nlist = NeighborList.build(self.state.position, self.scheme.radius,
                                        self.scheme.skin,
                                        (self.domain_lower - margin, self.domain_upper + margin))
        self.initial_counts = {
            "fluid": self.state.count(FLUID), "wall": self.state.count(WALL),
            "dummy": self.state.count(DUMMY),
        }
        self._stats = _RunStats()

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

    # -- stepping -----------------------------------------------------------------
    def time_step(self) -> float:
        """dt: fixed, or min(C l0 / u_max, dt_max) (section 10)."""
        t = self.config.time
        if t.dt_fixed is not None:
            return t.dt_fixed
        dt_max = t.dt_max if t.dt_max is not None else DT_MAX_PER_SPACING * self.spacing
        vel = self.state.velocity
        u_max = float(np.sqrt(np.einsum("ij,ij->i", vel, vel).max(initial=0.0)))
        if u_max > 0.0:
            return min(dt_max, t.courant * self.spacing / u_max)
        return dt_max

    def step(self, dt: float | None = None) -> StepInfo:
        """Advance one time step; remove particles that left the domain."""
        dt = self.time_step() if dt is None else dt
        info = advance(self.state, self.nlist, self.scheme, dt, self.timer)
        self.lost += remove_outside(self.state, self.domain_lower, self.domain_upper)
        self.time += dt
        self.step_count += 1
        self._check_finite()
        self._stats.add(info, self.state.n)
        return info

    def _check_finite(self) -> None:
        bad = ~(np.isfinite(self.state.pressure) & np.isfinite(self.state.position).all(axis=1)
                & np.isfinite(self.state.velocity).all(axis=1))
        if bad.any():
            ids = self.state.ids[bad][:5].tolist()
            where = self.state.position[np.flatnonzero(bad)[0]].tolist()
            raise SimulationError(
                f"step {self.step_count}, t = {self.time:.6g} s: non-finite pressure, position or "
                f"velocity at {int(bad.sum())} particles (ids {ids}, first at {where})")

    def run(self, end_time: float | None = None, out_dir: str | Path | None = None,
            callbacks: list[Any] | None = None, overwrite: bool = False) -> RunResult:
        """Advance to ``end_time`` (default: the configured one) and return the result.

        With ``out_dir``, results (configuration, VTU frames + PVD, probe CSV,
        summary JSON) are written there.
        """
        end = self.config.time.end_time if end_time is None else end_time
        services = list(callbacks or [])
        if out_dir is not None:
            from .output import ResultsWriter  # I/O stays out of the physics modules

            services.insert(0, ResultsWriter(out_dir, overwrite=overwrite))
        for s in services:
            getattr(s, "start", lambda sim: None)(self)
        probe_dt = self.config.output.probe_interval
        next_probe = _next_multiple(self.time, probe_dt) if self.probes.names else np.inf
        wall_start = _time.perf_counter()
        eps = 1e-9 * max(end, 1.0)
        while self.time < end - eps:
            dt = min(self.time_step(), end - self.time)
            info = self.step(dt)
            if self.time >= next_probe - eps:
                self.probes.record(self.time, self.step_count, self.state)
                next_probe = _next_multiple(self.time, probe_dt)
            for s in services:
                getattr(s, "after_step", lambda sim, info: None)(self, info)
        self._stats.wall += _time.perf_counter() - wall_start
        result = RunResult(self.summary(), self.probes.columns(), self.state,
                           Path(out_dir) if out_dir is not None else None)
        for s in services:
            getattr(s, "finish", lambda sim, result: None)(self, result)
        return result

    def summary(self) -> dict[str, Any]:
        """Run summary: counts, steps, wall time, throughput, phase times, solver statistics."""
        st = self._stats
        phases = {name: self.timer.seconds.get(name, 0.0) for name in PHASES}
        return {
            "case": self.config.name,
            "mpsflow_version": __version__,
            "python": platform.python_version(),
            "source": self.scheme.source,
            "spacing": self.spacing,
            "dimension": self.scheme.dim,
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
            "neighbour_builds": self.nlist.builds,
        }


def _next_multiple(t: float, interval: float) -> float:
    """The first multiple of ``interval`` after ``t`` (``t`` itself when interval is 0)."""
    if interval <= 0.0:
        return t
    return (np.floor(t / interval + 1e-9) + 1.0) * interval


@dataclass
class _RunStats:
    steps: int = 0
    particle_steps: int = 0
    iterations: int = 0
    iterations_max: int = 0
    residual_max: float = 0.0
    unconverged: int = 0
    isolated_max: int = 0
    dt_min: float = np.inf
    dt_max: float = 0.0
    wall: float = 0.0

    def add(self, info: StepInfo, n: int) -> None:
        self.steps += 1
        self.particle_steps += n
        self.iterations += info.iterations
        self.iterations_max = max(self.iterations_max, info.iterations)
        self.residual_max = max(self.residual_max, info.residual)
        self.unconverged += 0 if info.converged else 1
        self.isolated_max = max(self.isolated_max, info.isolated)
        self.dt_min = min(self.dt_min, info.dt)
        self.dt_max = max(self.dt_max, info.dt)
