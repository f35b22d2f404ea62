"""Typed case configuration (TOML), validation and command-line overrides.

A case file composes the primitives of :mod:`mpsflow.geometry`: fluid blocks,
a tank, obstacles, probes, physical constants, numerics, time stepping, the
linear solver and the output schedule. Every option has a unit and a default
(equations.md section 15). Lengths in ``[numerics]`` are in units of the
particle spacing l0; all other lengths are in metres.

Invalid input raises :class:`ConfigError`, whose message is one line naming
the field, the value and what is allowed.
"""

from __future__ import annotations

import difflib
import functools
import re
import tomllib
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from . import memory
from .methods import (
    COLLISION_MODELS,
    DENSITY_MODELS,
    GRADIENTS,
    LAPLACIANS,
    PRECONDITIONERS,
    SHIFTING_MODELS,
    SOLVERS,
    SOURCE_TERMS,
    SURFACE_DETECTORS,
    WALL_BOUNDARIES,
    numerics_options,
)
from .registry import Option, Registry, UnknownComponentError
from .timestep import DtControl

#: Fewest particles a fluid block may have across its thinnest side.
MIN_PARTICLES_ACROSS: int = 3
#: Most fluid particles a case may create (a guard against a mistyped spacing).
MAX_FLUID_PARTICLES: int = 50_000_000


#: Largest magnitude of a coordinate or length (m): a case spans at most thousands of km.
MAX_LENGTH: float = 1e6
#: Largest magnitude of a velocity component (m/s), far beyond incompressible flow.
MAX_SPEED: float = 1e4
#: Largest magnitude of a gravity component (m/s^2), about 1000 g.
MAX_ACCELERATION: float = 1e4
#: Smallest non-zero output interval (s): a schedule finer than this would stall a step.
MIN_INTERVAL: float = 1e-6

#: The paper's scheme as dotted overrides (equations.md sections 6-10, 15): DDAF (a
#: study sets its own ``numerics.source``), the SPH Laplacian, the MPS gradient, the PND
#: surface test, no shifting, and the dt cap 0.01 s/m x l0. The paper's studies run
#: with it, so their numbers do not move with the default scheme.
PAPER_SCHEME: dict[str, Any] = {
    "numerics.source": "ddaf", "numerics.laplacian": "sph", "numerics.gradient": "mps",
    "numerics.surface": "pnd", "numerics.shifting": "none", "time.dt_max_per_spacing": 0.01}


class ConfigError(ValueError):
    """A configuration that cannot run; ``str(err)`` is a one-line explanation in the terms
    of the Python API, ``cli`` the same line in the command line's terms (its flags), which
    is ``str(err)`` where they do not differ."""

    def __init__(self, message: str, cli: str | None = None) -> None:
        super().__init__(message)
        self.cli = message if cli is None else cli


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_default=True, allow_inf_nan=False)


def _within(low: float, high: float, unit: str) -> AfterValidator:
    """A check that a number (or None) lies in the sensible range [low, high] (in ``unit``).

    It runs after the field's own bounds, whose messages it leaves as they are; the range
    keeps every derived quantity (particle counts, dt, the PPE's right-hand side) finite
    and representable.
    """
    def check(value: float | None) -> float | None:
        if value is not None and not low <= value <= high:
            raise ValueError(f"outside the sensible range {low:g} to {high:g} {unit}")
        return value

    return AfterValidator(check)


Vector = Annotated[list[Annotated[float, _within(-MAX_LENGTH, MAX_LENGTH, "m")]],
                   Field(min_length=2, max_length=3)]
Velocity = Annotated[list[Annotated[float, _within(-MAX_SPEED, MAX_SPEED, "m/s")]],
                     Field(min_length=2, max_length=3)]
Acceleration = Annotated[list[Annotated[float, _within(-MAX_ACCELERATION, MAX_ACCELERATION,
                                                         "m/s^2")]],
                         Field(min_length=2, max_length=3)]


class Physics(_Model):
    """Physical constants."""

    density: Annotated[float, _within(1e-3, 1e6, "kg/m^3")] = Field(
        1000.0, gt=0, description="reference density rho0 (kg/m^3)")
    gravity: Acceleration = Field([0.0, -9.81], description="gravity vector (m/s^2); "
                                  "default -9.81 along the last axis (y in 2D, z in 3D)")
    viscosity: Annotated[float, _within(0.0, 10.0, "m^2/s")] = Field(
        1.0e-6, ge=0, description="kinematic viscosity nu (m^2/s)")


class Particles(_Model):
    """Resolution: the spacing l0 directly, or a target total particle count."""

    spacing: Annotated[float | None, _within(1e-6, 100.0, "m")] = Field(
        None, gt=0, description="particle spacing l0 (m)")
    target_count: int | None = Field(
        None, gt=0, le=50_000_000,
        description="total particles (fluid + wall + dummy) from which l0 is derived")

    @model_validator(mode="after")
    def _one_of(self) -> Particles:
        if (self.spacing is None) == (self.target_count is None):
            raise ValueError("set exactly one of particles.spacing and particles.target_count")
        return self


class Fluid(_Model):
    """A rectangular block of fluid (box in 3D)."""

    lower: Vector = Field(description="lower corner (m)")
    upper: Vector = Field(description="upper corner (m)")
    velocity: Velocity | None = Field(None,
                                      description="initial velocity (m/s); default at rest")


class Tank(_Model):
    """An open-top tank; ``lower``/``upper`` bound its inside, walls rise to upper[-1]."""

    lower: Vector = Field(description="inner lower corner (m)")
    upper: Vector = Field(description="inner upper corner; upper[-1] is the wall height (m)")
    wall_layers: int = Field(2, ge=1, le=6, description="layers of wall particles (in the PPE)")
    dummy_layers: int = Field(2, ge=0, le=6, description="layers of dummy particles behind them")


class Obstacle(_Model):
    """A solid box inside the domain."""

    lower: Vector = Field(description="lower corner (m)")
    upper: Vector = Field(description="upper corner (m)")
    wall_layers: int = Field(2, ge=1, le=6, description="layers of wall particles")
    dummy_layers: int = Field(2, ge=0, le=6, description="layers of dummy particles inside")


class Probe(_Model):
    """A named measuring point; with ``sensor_size`` a wall pressure sensor (see mpsflow.probes)."""

    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]*$", description="probe name")
    position: Vector = Field(description="position (m); a sensor's centre on a wall's inner face")
    sensor_size: Annotated[float | None, _within(0.0, MAX_LENGTH, "m")] = Field(
        None, gt=0, description="sensor face size (m): average the wall-adjacent particles "
        "within sensor_size/2 of the position along the wall (a square face in 3D); "
        "default: kernel average")
    sensor_normal: Vector | None = Field(
        None, description="normal of the sensor's wall, pointing into the fluid (normalised)")

    @model_validator(mode="after")
    def _sensor(self) -> Probe:
        if (self.sensor_size is None) != (self.sensor_normal is None):
            raise ValueError("set both sensor_size and sensor_normal, or neither")
        if self.sensor_normal is not None and not np.any(self.sensor_normal):
            raise ValueError(f"sensor_normal = {self.sensor_normal}: must not be zero")
        return self


class HeightGauge(_Model):
    """A vertical line through ``position`` along which the free-surface elevation is recorded."""

    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]*$", description="gauge name")
    position: Vector = Field(description="base point of the gauge, on the floor (m)")
    width: Annotated[float | None, _within(0.0, MAX_LENGTH, "m")] = Field(
        None, gt=0, description="width of the strip (m); default 2 l0")


class Domain(_Model):
    """Fluid particles leaving this box are removed and counted; default: solids' box + margin."""

    lower: Vector | None = Field(None, description="lower corner (m)")
    upper: Vector | None = Field(None, description="upper corner (m)")
    margin: Annotated[float, _within(0.0, MAX_LENGTH, "m")] = Field(
        0.1, ge=0, description="margin added to the default box (m)")


def _choice(registry: Registry, default: str) -> Any:
    """A field naming a component of ``registry`` (validated against it, with "did you
    mean" in the error)."""
    return Field(default, description=f"{registry.kind}: {', '.join(registry.names())}")


def _registered(registry: Registry, value: Any) -> str:
    try:
        return registry.validate(value)
    except UnknownComponentError as exc:
        raise ConfigError(str(exc)) from None


class Numerics(_Model):
    """Discretisation choices (lengths in units of l0).

    The defaults are the default scheme, the best measured by the ``schemes`` study
    (docs/validation/schemes.md); :data:`PAPER_SCHEME` restores the paper's.
    Besides these fields, every option a registered component declares
    (:func:`mpsflow.methods.numerics_options`) is a key of this section, validated
    against its own bounds and filled with its default.
    """

    model_config = ConfigDict(extra="allow", validate_default=True, allow_inf_nan=False)

    source: str = _choice(SOURCE_TERMS, "mixed")
    laplacian: str = _choice(LAPLACIANS, "hl")
    density_model: str = _choice(DENSITY_MODELS, "summation")
    gradient: str = _choice(GRADIENTS, "mps-gc")
    smoothing_length: float = Field(1.3, ge=0.8, le=3.0, description="kernel h (l0)")
    pnd_radius: float = Field(2.1, ge=1.2, le=5.0, description="r_e of PND and gradient (l0)")
    laplacian_radius: float = Field(4.0, ge=1.2, le=6.0,
                                    description="r_e of MPS Laplacian (l0); 2.6 in 3D")
    sort_interval: int = Field(
        100, ge=0, description="steps between re-sorting the particles along the Z-curve of the "
        "neighbour search's cells (memory locality of neighbour loops); 0: never")
    surface_threshold: float = Field(0.97, gt=0, lt=1, description="beta: surface if n < beta n0")
    collision: bool | str = Field(
        True, description="collision model: true (the first of "
        f"{', '.join(COLLISION_MODELS.names())}), false (none) or a model's name")
    surface: str = _choice(SURFACE_DETECTORS, "asymmetry")
    shifting: str = _choice(SHIFTING_MODELS, "optimized")
    wall_boundary: str = _choice(WALL_BOUNDARIES, "no-penetration")
    compressibility: float = Field(0.45e-9, ge=0, le=1e-5, description="alpha_c (1/Pa)")
    clip_negative_pressure: bool = Field(True, description="set p < 0 to 0 after the solve")
    neighbor_skin: float = Field(0.5, ge=0, le=2, description="Verlet skin of the list (l0)")

    @field_validator("source", "laplacian", "density_model", "gradient", "collision",
                     "surface", "shifting", "wall_boundary")
    @classmethod
    def _known_component(cls, value: Any, info: Any) -> Any:
        registry = {"source": SOURCE_TERMS, "laplacian": LAPLACIANS,
                    "density_model": DENSITY_MODELS, "gradient": GRADIENTS,
                    "collision": COLLISION_MODELS, "surface": SURFACE_DETECTORS,
                    "shifting": SHIFTING_MODELS, "wall_boundary": WALL_BOUNDARIES
                    }[info.field_name]
        return value if isinstance(value, bool) else _registered(registry, value)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            options = numerics_options()
            for key in data:
                if key not in cls.model_fields and key not in options:
                    close = difflib.get_close_matches(
                        key, [*cls.model_fields, *options], n=1)
                    hint = (f"; did you mean 'numerics.{close[0]}'?" if close else
                            f"; allowed keys: {', '.join([*cls.model_fields, *options])}")
                    raise ConfigError(f"unknown key 'numerics.{key}'{hint}")
        return data

    @model_validator(mode="after")
    def _component_options(self) -> Numerics:
        extra = self.__pydantic_extra__
        assert extra is not None
        given = dict(extra)
        extra.clear()
        for key, (opt, _) in numerics_options().items():
            value = given.get(key, opt.default)
            try:
                extra[key] = _option_adapter(opt).validate_python(value)
            except ValidationError as exc:
                msg = exc.errors(include_url=False)[0]["msg"]
                raise ConfigError(f"numerics.{key} = {value!r}: {msg}") from None
        for key, (opt, _) in numerics_options().items():
            other = opt.superseded_by
            if other and given.get(key, opt.default) != opt.default and extra[other] > 0:
                raise ConfigError(
                    f"numerics.{key} = {given[key]!r} has no effect while numerics.{other} = "
                    f"{extra[other]!r} > 0; set numerics.{other} = 0 to use it")
        return self


@functools.cache
def _option_adapter(opt: Option) -> TypeAdapter:
    """The validator of a component's option: its type (or its Literal's strings), bounds,
    finite. A bool or a number is strict: text such as "0.1" is refused, not converted (a
    float option takes an integer)."""
    numeric = opt.annotation in (int, float)
    return TypeAdapter(Annotated[opt.annotation, Field(strict=True if numeric or
                                                       opt.annotation is bool else None,
                                                       allow_inf_nan=False if numeric else None,
                                                       **dict(opt.constraints))])


class Time(_Model):
    """Time stepping."""

    end_time: Annotated[float, _within(0.0, 1e6, "s")] = Field(
        1.0, gt=0, description="simulated end time (s); the run ends with "
        "the first step that reaches it (steps are not shortened)")
    courant: float = Field(0.2, gt=0, le=1, description="Courant number C: dt <= C l0 / u_max")
    dt_max: Annotated[float | None, _within(1e-9, 10.0, "s")] = Field(
        None, gt=0, description="largest dt (s); default dt_max_per_spacing x l0")
    dt_max_per_spacing: Annotated[float, _within(1e-6, 1.0, "s/m")] = Field(
        0.04, gt=0, description="dt_max when time.dt_max is not given, in s per metre of "
        "spacing (0.01: the paper's cap; 0.04: the default scheme's, docs/validation/schemes.md)")
    dt_fixed: Annotated[float | None, _within(1e-9, 10.0, "s")] = Field(
        None, gt=0, description="fixed dt (s), overrides adaptive dt")
    dt_control: DtControl = Field(
        "courant", description="adaptive dt: courant (the limit min(C l0 / u_max, dt_max)), "
        "smoothed (rises by at most dt_growth per step) or quantised (levels dt_max / 2^k)")
    dt_growth: float = Field(0.01, gt=0, le=1, description="smoothed: largest rise of dt per "
                             "step; quantised: margin before rising a level (fraction)")


class Solver(_Model):
    """Linear solver of the PPE."""

    method: str = _choice(SOLVERS, "cg")
    preconditioner: str = _choice(PRECONDITIONERS, "amg")
    rtol: Annotated[float, _within(1e-15, 1.0, "(below it the residual is round-off)")] = Field(
        1e-8, gt=0, lt=1, description="relative residual tolerance")
    max_iterations: Annotated[int, _within(1, 1e6, "iterations")] = Field(
        2000, gt=0, description="iteration limit")

    @field_validator("method", "preconditioner")
    @classmethod
    def _known_component(cls, value: Any, info: Any) -> str:
        return _registered(SOLVERS if info.field_name == "method" else PRECONDITIONERS, value)


class Output(_Model):
    """What is written, and how often."""

    frame_interval: float = Field(0.02, ge=0, description="VTU frame interval (s); 0: none")
    probe_interval: float = Field(0.001, ge=0, description="probe interval (s); 0: every step")
    checkpoint_interval: float = Field(
        0.1, ge=0, description="checkpoint interval (s of simulated time); 0: only at the end")

    @field_validator("frame_interval", "probe_interval", "checkpoint_interval")
    @classmethod
    def _interval(cls, value: float) -> float:
        if 0.0 < value < MIN_INTERVAL:
            raise ValueError(f"allowed: 0 or at least {MIN_INTERVAL:g} s")
        return value


class Health(_Model):
    """Run-time health checks; a failed check stops the run with a checkpoint of its last good
    state (see :mod:`mpsflow.simulation`)."""

    max_speed: float | None = Field(
        None, gt=0, description="largest allowed fluid particle speed (m/s); default "
        "speed_factor x sqrt(|u0|^2 + 2 |g| H), H the height span of fluid and tank floor")
    speed_factor: float = Field(
        5.0, gt=0, description="multiple of the expected largest speed used for max_speed")
    dt_min: float | None = Field(
        None, gt=0, description="smallest allowed adaptive dt (s); default dt_max / 1000")
    max_lost_fraction: float = Field(
        0.1, gt=0, le=1, description="stop when more than this fraction of the initial fluid "
        "has left the domain; 1 never stops")
    ppe_unconverged: Literal["stop", "warn"] = Field(
        "stop", description="on PPE steps that hit solver.max_iterations: stop after "
        "max_unconverged_steps in a row, or only warn")
    max_unconverged_steps: int = Field(
        10, ge=1, description="consecutive unconverged PPE steps that stop the run")


#: Defaults that depend on the dimension, by (section, key): gravity along the last axis;
#: the MPS Laplacian's r_e (the viscous term's) 4 l0 in 2D as in the paper, and 2.6 l0 =
#: 2h in 3D, where 4 l0 would take some 270 neighbours and was less accurate
#: (docs/performance.md, "3D radii").
DIMENSION_DEFAULTS: dict[tuple[str, str], dict[int, Any]] = {
    ("physics", "gravity"): {2: [0.0, -9.81], 3: [0.0, 0.0, -9.81]},
    ("numerics", "laplacian_radius"): {2: 4.0, 3: 2.6},
}


class CaseConfig(_Model):
    """A complete, runnable case."""

    name: str = Field("case", pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", description="case name")
    description: str = Field("", description="one-line description")
    dimension: Literal[2, 3] = Field(2, description="number of space dimensions")
    physics: Physics = Field(default_factory=Physics)
    particles: Particles
    fluid: list[Fluid] = Field(min_length=1, description="fluid blocks")
    tank: Tank | None = None
    obstacles: list[Obstacle] = Field(default_factory=list)
    domain: Domain = Field(default_factory=Domain)
    probes: list[Probe] = Field(default_factory=list)
    height_gauges: list[HeightGauge] = Field(default_factory=list)
    numerics: Numerics = Field(default_factory=Numerics)
    time: Time = Field(default_factory=Time)
    solver: Solver = Field(default_factory=Solver)
    output: Output = Field(default_factory=Output)
    health: Health = Field(default_factory=Health)

    @model_validator(mode="before")
    @classmethod
    def _numbers_are_numbers(cls, data: Any) -> Any:
        found = _number_as_text(cls, data, ())
        if found is not None:
            where, value = found
            what = "a boolean" if isinstance(value, bool) else "text"
            raise ConfigError(f"{_format_loc(where)} = {value!r}: expected a number, got "
                              f"{what}" + ("" if isinstance(value, bool) else
                                           " (write it without quotes)"))
        return data

    @model_validator(mode="before")
    @classmethod
    def _defaults_of_the_dimension(cls, data: Any) -> Any:
        """The keys of :data:`DIMENSION_DEFAULTS` not given take their dimension's value."""
        if not isinstance(data, dict) or data.get("dimension", 2) not in (2, 3):
            return data  # the field's own check names a wrong dimension
        d = int(data.get("dimension", 2))
        for (section, key), values in DIMENSION_DEFAULTS.items():
            table = data.get(section, {})
            if isinstance(table, dict) and key not in table:
                data = {**data, section: {**table, key: values[d]}}
        return data

    @model_validator(mode="after")
    def _geometry(self) -> CaseConfig:
        d = self.dimension
        vectors: list[tuple[str, list[float] | None]] = [("physics.gravity", self.physics.gravity)]
        for i, f in enumerate(self.fluid):
            vectors += [(f"fluid.{i}.lower", f.lower), (f"fluid.{i}.upper", f.upper),
                        (f"fluid.{i}.velocity", f.velocity)]
        boxes: list[tuple[str, Any]] = [(f"fluid.{i}", f) for i, f in enumerate(self.fluid)]
        if self.tank is not None:
            boxes.append(("tank", self.tank))
        boxes += [(f"obstacles.{i}", o) for i, o in enumerate(self.obstacles)]
        for name, box in boxes:
            vectors += [(f"{name}.lower", box.lower), (f"{name}.upper", box.upper)]
        for i, p in enumerate(self.probes):
            vectors += [(f"probes.{i}.position", p.position),
                        (f"probes.{i}.sensor_normal", p.sensor_normal)]
        vectors += [(f"height_gauges.{i}.position", g.position)
                    for i, g in enumerate(self.height_gauges)]
        vectors += [("domain.lower", self.domain.lower), ("domain.upper", self.domain.upper)]
        for name, vec in vectors:
            if vec is not None and len(vec) != d:
                raise ConfigError(f"{name} = {vec}: needs {d} components (dimension = {d})")
        for i, p in enumerate(self.probes):
            if d == 3 and p.sensor_normal is not None and np.count_nonzero(p.sensor_normal) != 1:
                raise ConfigError(f"probes.{i}.sensor_normal = {p.sensor_normal}: a 3D sensor's "
                                  "face is square with sides along the coordinate axes, so its "
                                  "normal must lie along one axis (e.g. [-1, 0, 0])")
        for name, box in boxes:
            if any(lo >= hi for lo, hi in zip(box.lower, box.upper, strict=True)):
                raise ConfigError(f"{name}: lower {box.lower} must be below upper {box.upper} "
                                  "in every component")
        if self.tank is not None:
            t = self.tank
            for i, f in enumerate(self.fluid):
                if any(lo < tl - 1e-12 or hi > th + 1e-12 for lo, hi, tl, th in
                       zip(f.lower, f.upper, t.lower, t.upper, strict=True)):
                    raise ConfigError(
                        f"fluid.{i} = {f.lower}..{f.upper}: fluid block lies outside the tank "
                        f"interior {t.lower}..{t.upper}")
        for i, f in enumerate(self.fluid):
            for k, o in enumerate(self.obstacles):
                if all(ol <= fl and fh <= oh for fl, fh, ol, oh in
                       zip(f.lower, f.upper, o.lower, o.upper, strict=True)):
                    raise ConfigError(f"fluid.{i} lies entirely inside obstacles.{k}")
        for group, items, what in (("fluid", self.fluid, "particles"),
                                   ("obstacles", self.obstacles, "wall particles")):
            for j, b in enumerate(items):
                for i, a in enumerate(items[:j]):
                    if _overlap(a, b):
                        raise ConfigError(
                            f"{group}.{j} = {b.lower}..{b.upper}: overlaps {group}.{i} = "
                            f"{a.lower}..{a.upper}; their {what} would coincide (make the "
                            "boxes touch at most)")
        if self.tank is not None:
            t = self.tank
            for k, o in enumerate(self.obstacles):
                inside = all(tl - 1e-12 <= lo and hi <= th + 1e-12 for lo, hi, tl, th in
                             zip(o.lower, o.upper, t.lower, t.upper, strict=True))
                if _overlap(o, t) and not inside:
                    raise ConfigError(
                        f"obstacles.{k} = {o.lower}..{o.upper}: reaches through the tank "
                        f"interior's faces {t.lower}..{t.upper} into its walls (their wall "
                        "particles would coincide)")
        if self.particles.spacing is not None:
            self.check_spacing(self.particles.spacing)
        lower, upper = self.domain_box()
        if any(lo >= hi for lo, hi in zip(lower, upper, strict=True)):
            raise ConfigError(f"domain = {lower.tolist()}..{upper.tolist()}: lower must be below "
                              "upper in every component")
        for i, f in enumerate(self.fluid):
            if any(lo < dl or hi > dh for lo, hi, dl, dh in
                   zip(f.lower, f.upper, lower, upper, strict=True)):
                raise ConfigError(f"fluid.{i} = {f.lower}..{f.upper}: outside the domain "
                                  f"{lower.tolist()}..{upper.tolist()} (fluid outside it is "
                                  "removed at once)")
        h, t = self.health, self.time
        if h.dt_min is not None:
            for name, dt in (("time.dt_max", t.dt_max), ("time.dt_fixed", t.dt_fixed)):
                if dt is not None and h.dt_min > dt:
                    raise ConfigError(f"health.dt_min = {h.dt_min:g}: above {name} = {dt:g}; "
                                      "every step would stop the run")
        points = [(f"probes.{i}", p) for i, p in enumerate(self.probes)]
        points += [(f"height_gauges.{i}", g) for i, g in enumerate(self.height_gauges)]
        for where, p in points:
            if any(x < lo or x > hi for x, lo, hi in zip(p.position, lower, upper, strict=True)):
                raise ConfigError(f"{where}.position = {p.position}: outside the domain "
                                  f"{lower.tolist()}..{upper.tolist()}")
        names = [p.name for _, p in points]
        if len(set(names)) != len(names):
            raise ConfigError(f"probes, height_gauges: names must be unique, got {names}")
        return self

    def check_spacing(self, l0: float) -> None:
        """Raise ConfigError if spacing ``l0`` gives too few particles across or too many in all."""
        count = self.fluid_particle_estimate(l0)
        if count > MAX_FLUID_PARTICLES:
            volume = sum(float(np.prod(np.subtract(f.upper, f.lower))) for f in self.fluid)
            raise ConfigError(
                f"particles.spacing = {l0:g}: would create about "
                f"{count:.3g} fluid particles; allowed: at most "
                f"{MAX_FLUID_PARTICLES:,} (spacing >= "
                f"{(volume / MAX_FLUID_PARTICLES) ** (1 / self.dimension):.3g} m)")
        for i, f in enumerate(self.fluid):
            thinnest = min(hi - lo for lo, hi in zip(f.lower, f.upper, strict=True))
            if thinnest / l0 < MIN_PARTICLES_ACROSS - 0.5:
                raise ConfigError(
                    f"particles.spacing = {l0:g}: too coarse for fluid.{i} "
                    f"({thinnest:g} m thin); allowed: at most "
                    f"{thinnest / MIN_PARTICLES_ACROSS:g} m "
                    f"({MIN_PARTICLES_ACROSS} particles across)")

    def check_memory(self, available: float | None = None) -> None:
        """Raise ConfigError if the case's particles would need more memory than
        ``available`` bytes (default: the machine's physical memory), estimated from the
        target count or the fluid blocks' volume / l0^d before any particle is placed
        (:func:`mpsflow.memory.peak_bytes`)."""
        if self.particles.spacing is not None:
            key, value = "particles.spacing", self.particles.spacing
            count = self.fluid_particle_estimate(value)
        else:
            key, value = "particles.target_count", self.particles.target_count or 0
            count = float(value)
        have = memory.physical_memory() if available is None else available
        needed = memory.peak_bytes(count, self.dimension)
        if have is not None and needed > have:
            raise ConfigError(
                f"{key} = {value}: about {count:.3g} particles would need about "
                f"{needed / 1e9:.3g} GB of memory "
                f"({memory.BYTES_PER_PARTICLE[self.dimension]:,} bytes each), more than "
                f"the {have / 1e9:.3g} GB of this machine; use fewer particles")

    def fluid_particle_estimate(self, l0: float) -> float:
        """About how many fluid particles spacing ``l0`` gives: the blocks' volume / l0^d
        (inf where that exceeds a float, never an overflow or a division by zero)."""
        volume = sum(float(np.prod(np.subtract(f.upper, f.lower))) for f in self.fluid)
        with np.errstate(over="ignore", under="ignore", divide="ignore"):
            return float(np.float64(volume) / np.float64(l0) ** self.dimension)

    def reference_speed(self) -> float:
        """Expected largest fluid speed sqrt(|u0|_max^2 + 2 |g| H) (m/s).

        H is the height span, along gravity, from the highest fluid point down to the lowest
        fluid point or tank floor: a particle falling that far from rest reaches sqrt(2 |g| H).
        Zero when the case has neither gravity nor an initial velocity.
        """
        g = np.asarray(self.physics.gravity, float)
        g_norm = float(np.linalg.norm(g))
        u0 = max((float(np.linalg.norm(f.velocity)) for f in self.fluid if f.velocity),
                 default=0.0)
        height = 0.0
        if g_norm > 0.0:
            down = g / g_norm

            def heights(lower: list[float], upper: list[float]) -> np.ndarray:
                corners = np.array(np.meshgrid(*zip(lower, upper, strict=True)))
                return -(corners.reshape(len(lower), -1).T @ down)

            fluid = np.concatenate([heights(f.lower, f.upper) for f in self.fluid])
            lowest = float(fluid.min())
            if self.tank is not None:
                lowest = min(lowest, float(heights(self.tank.lower, self.tank.upper).min()))
            height = float(fluid.max()) - lowest
        return float(np.sqrt(u0 * u0 + 2.0 * g_norm * height))

    def domain_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The box outside which fluid particles are removed (m)."""
        boxes = [(f.lower, f.upper) for f in self.fluid] + [(o.lower, o.upper)
                                                            for o in self.obstacles]
        if self.tank is not None:
            boxes.append((self.tank.lower, self.tank.upper))
        lower = np.min([b[0] for b in boxes], axis=0) - self.domain.margin
        upper = np.max([b[1] for b in boxes], axis=0) + self.domain.margin
        if self.domain.lower is not None:
            lower = np.asarray(self.domain.lower, float)
        if self.domain.upper is not None:
            upper = np.asarray(self.domain.upper, float)
        return lower, upper


# ---------------------------------------------------------------------------
# parsing, overrides and error messages


def _model_at(model: type[BaseModel], loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The model class reached by following ``loc`` (field names and list indices)."""
    current: Any = model
    for part in loc:
        if isinstance(part, int):
            continue
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return None
        field = current.model_fields.get(part)
        if field is None:
            return None
        current = _unwrap(field.annotation)
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def _unwrap(annotation: Any) -> Any:
    """The BaseModel inside Optional[...] / list[...] annotations, else the annotation."""
    args = getattr(annotation, "__args__", None)
    if args:
        for arg in args:
            inner = _unwrap(arg)
            if isinstance(inner, type) and issubclass(inner, BaseModel):
                return inner
    return annotation


def _format_loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc)


def _overlap(a: Any, b: Any) -> bool:
    """Whether the boxes ``a`` and ``b`` (``lower``, ``upper``) share a volume (not only a
    face; a tolerance of 1e-12 m)."""
    return all(min(ah, bh) - max(al, bl) > 1e-12 for al, ah, bl, bh in
               zip(a.lower, a.upper, b.lower, b.upper, strict=True))


def _numeric_kind(annotation: Any) -> str | None:
    """"number" for a float or int field (optional or not), "numbers" for a list of them,
    else None."""
    if get_origin(annotation) in (Union, UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) != 1:
            return None
        annotation = args[0]
    if get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    if annotation in (float, int):
        return "number"
    if get_origin(annotation) is list and _numeric_kind(get_args(annotation)[0]) == "number":
        return "numbers"
    return None


def _number_as_text(model: type[BaseModel], data: Any, loc: tuple[Any, ...]
                    ) -> tuple[tuple[Any, ...], Any] | None:
    """The first place in the raw mapping ``data`` of ``model`` where a number is expected
    but a boolean or a text that reads as a number is given (pydantic would convert both
    silently), as (location, value); None if there is none. Other text is left to
    pydantic's own message. ``[numerics]`` is left to its components' validators."""
    if not isinstance(data, dict) or model is Numerics:
        return None
    for name, field in model.model_fields.items():
        if name not in data:
            continue
        value, where = data[name], (*loc, name)
        kind = _numeric_kind(field.annotation)
        items: list[tuple[tuple[Any, ...], Any]] = []
        if kind == "number":
            items = [(where, value)]
        elif kind == "numbers" and isinstance(value, list):
            items = [((*where, k), v) for k, v in enumerate(value)]
        for at, v in items:
            if isinstance(v, bool) or (isinstance(v, str) and _reads_as_number(v)):
                return at, v
        inner = _unwrap(field.annotation)
        if isinstance(inner, type) and issubclass(inner, BaseModel):
            values = list(enumerate(value)) if isinstance(value, list) else [(None, value)]
            for k, v in values:
                found = _number_as_text(inner, v, where if k is None else (*where, k))
                if found is not None:
                    return found
    return None


def _reads_as_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def format_validation_error(exc: ValidationError, model: type[BaseModel] = CaseConfig) -> str:
    """One line describing the first error of a pydantic ValidationError."""
    err = exc.errors(include_url=False)[0]
    loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
    where = _format_loc(loc)
    if err["type"] == "extra_forbidden":
        parent = _model_at(model, loc[:-1])
        key = str(loc[-1])
        hint = ""
        if parent is not None:
            close = difflib.get_close_matches(key, list(parent.model_fields), n=1)
            if close:
                hint = f"; did you mean '{_format_loc((*loc[:-1], close[0]))}'?"
            else:
                hint = f"; allowed keys: {', '.join(parent.model_fields)}"
        return f"unknown key '{where}'{hint}"
    msg = err["msg"]
    ctx = err.get("ctx") or {}
    inner = ctx.get("error")
    if isinstance(inner, ConfigError):
        return str(inner)
    msg = re.sub(r"^(Value error|Assertion failed), ", "", msg)
    value = err.get("input")
    if err["type"] == "missing":
        return f"{where}: required field is missing"
    shown = repr(value) if not isinstance(value, dict) else "{...}"
    return f"{where} = {shown}: {msg}" if where else msg


def validate_config(data: dict[str, Any]) -> CaseConfig:
    """Validate a configuration mapping; raise ConfigError with a one-line message."""
    try:
        return CaseConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc)) from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``key.path=value``; the value is read as a TOML value, else kept as a string."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected key=value, e.g. numerics.source=ddaf")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.([A-Za-z_][A-Za-z0-9_]*|\d+))*", key):
        raise ConfigError(f"--set {text!r}: {key!r} is not a dotted key such as time.end_time")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def apply_overrides(data: dict[str, Any], overrides: list[str] | dict[str, Any]) -> dict[str, Any]:
    """Return a copy of ``data`` with dotted-key overrides applied (lists indexed by integers).

    Setting ``particles.spacing`` clears ``particles.target_count`` and vice versa.
    """
    import copy

    out = copy.deepcopy(data)
    items = (
        [parse_override(o) for o in overrides]
        if isinstance(overrides, list)
        else [(k.split("."), v) for k, v in overrides.items()]
    )
    for path, value in items:
        node: Any = out
        for depth, part in enumerate(path[:-1]):
            where = ".".join(path[: depth + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ConfigError(f"--set {'.'.join(path)}: no item {part} in {where}")
                node = node[int(part)]
            else:
                if part not in node or node[part] is None:
                    node[part] = {}
                node = node[part]
        last = path[-1]
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise ConfigError(f"--set {'.'.join(path)}: no item {last} in the list")
            node[int(last)] = value
        elif isinstance(node, dict):
            node[last] = value
            if path[:-1] == ["particles"] and last in ("spacing", "target_count"):
                node.pop("target_count" if last == "spacing" else "spacing", None)
        else:
            raise ConfigError(f"--set {'.'.join(path)}: {'.'.join(path[:-1])} is not a table")
    return out


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML case file into a mapping; raise ConfigError on unreadable or invalid TOML."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"case file {str(p)!r} not found") from None
    except OSError as exc:  # a folder, no permission, a read error
        raise ConfigError(f"{exc.filename or p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a TOML text file (not UTF-8: byte {exc.start} is "
                          f"{exc.object[exc.start:exc.start + 1]!r})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from None


def to_dict(config: CaseConfig) -> dict[str, Any]:
    """The configuration as plain data (None values dropped; TOML has no null)."""
    return _drop_none(config.model_dump(mode="json"))


def _drop_none(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [_drop_none(v) for v in obj]
    return obj


def option_reference(model: type[BaseModel] = CaseConfig, prefix: str = ""
                     ) -> list[tuple[str, Any, str]]:
    """Every configuration key (dotted, ``[]`` for list items) with its default and description."""
    rows: list[tuple[str, Any, str]] = []
    for name, field in model.model_fields.items():
        inner = _unwrap(field.annotation)
        key = prefix + name
        if isinstance(inner, type) and issubclass(inner, BaseModel):
            is_list = "list[" in str(field.annotation)
            rows += option_reference(inner, key + ("[]." if is_list else "."))
        else:
            default = None if field.is_required() else field.default
            rows.append((key, default, field.description or ""))
    if model is Numerics:
        rows += [(prefix + key, opt.default, f"{opt.description} ({opt.unit}; {users})")
                 for key, (opt, users) in numerics_options().items()]
    return rows
