"""The ``schemes`` study (issue 24 item 7): every scheme measured side by side and ranked.

A *scheme* is one component per dimension: ``numerics.source``, ``.laplacian``,
``.gradient``, ``.shifting``, ``.surface`` and ``.wall_boundary``. The grid is built
from the registries' names when the study is called, so a component registered
later joins without editing this module; a scheme's label names its components
(below), so it stays the same while its components do.

Pruning (the full factorial, 8 x 3 x 6 x shiftings x detectors x walls, is too big):

a. *paper*: every source with the paper's operators: SPH Laplacian, MPS gradient,
   no shifting, PND surface test (and the no-penetration walls);
b. *one factor at a time* around a *modern* base: for each dimension the first of
   its preferred names that is registered (source ecs, hs, kk, mixed; Laplacian hl;
   gradient mps-gc, gc, cmps-gc, cmps (the CMPS numerator as reconstructed has no
   gradient of a linear field inside the fluid: docs/operators.md); shifting
   optimized, fickian; surface
   asymmetry, neighbor-count; walls no-penetration), else any name that is not the
   paper's, else the paper's; then every other registered name of each dimension
   alone, the others kept at the base;
c. the dt_max ladder 1x, 2x, 4x of the paper's cap (0.01 s/m x l0) for every scheme,
   on the hydrostatic 12 mm tank.

Every scheme of the grid runs at the paper's dt cap, with Tanaka & Masunaga's fixed
gamma for ``mixed`` (:data:`GRID_SETTINGS`). Beside the grid, ``default`` is the
package's default configuration as it is when the study is called (its own scheme
and dt cap), on the same cases.

Labels: the source, then ``+<dimension>-<name>`` for each component that is not the
paper's (``lap``, ``grad``, ``shift``, ``surf``, ``wall``): ``ddaf`` is the paper's
DDAF, ``ecs+lap-hl+grad-mps-gc`` a modern one. A run is ``<scheme>@<case tag>``.

Cases, in the order they run (cheap and informative first; within a case the
modern base first, then the paper's, then the variants), each built from the
existing studies' spec helpers:

=========  ===================================================  =====================
tag        run                                                  from
=========  ===================================================  =====================
mm15       Martin & Moyce, L/l0 = 15, 0.3 s                     martin-moyce
hyd12-dt4  hydrostatic, l0 = 12 mm, 10 s, dt_max 4x             hydrostatic-*
hyd12-dt2  the same, dt_max 2x
hyd12-dt1  the same, the paper's dt_max
mm25       Martin & Moyce, L/l0 = 25
db5        ``dam-break`` (Hu & Kashiwagi), l0 = 5 mm, 1 s        dam-break-formulas
zhou20     ``zhou-1999``, l0 = 20 mm                            zhou-1999
mm40       Martin & Moyce, L/l0 = 40
hyd6       hydrostatic, l0 = 6 mm (5872 particles), 10 s
zhou10     ``zhou-1999``, l0 = 10 mm
=========  ===================================================  =====================

The reduced study (CI) runs the default and three schemes (modern base, paper DDAF and
BDAF) on the
hydrostatic tank at l0 = 30 mm for 0.3 s (tag hyd30), which stands in for hyd6 in
the ranking.

Metrics of a run (``run_row``; ``l0`` the run's spacing, statistics after 0.2 s):

* hydrostatic: mean error at P (% of rho g h), noise index of p_P (Pa), field noise
  (% of rho g H) as :func:`.hydrostatic.run_metrics` defines them; surface drift:
  change of the surface height (:func:`.metrics.surface_height`) from the first frame
  at or after 0.2 s to the last, in l0; fluid volume drift: change of the bulk volume
  over the same frames, 100 (n_first / n_last - 1) % with n the mean PND of the
  fluid particles more than 3 l0 below their column's top (:func:`.metrics.bulk_pnd`):
  a particle's volume is l0^d n0 / n, and these particles have full neighbourhoods,
  so the value measures compression, not the surface's deficit of neighbours;
* dam break: noise index of p_A, arrival (first sample above 0.1 rho g H), first
  peak (:func:`.dam_break.impact`), plateau (mean p_A / rho g H over
  ``dam_break.PLATEAU`` in t sqrt(g/H)), the front's arrival at the wall (the
  fluid's leading edge on the floor, :func:`.martin_moyce.leading_edge`, reaching l0
  from the wall, interpolated between frames) and the impact delay (arrival at A
  minus it);
* ``zhou-1999``: the row of :func:`.dam_break.zhou_row` plus the impact delay
  (arrival at the sensor minus the front gauge's first wet sample);
* Martin & Moyce: RMS relative front deviation (:func:`.dam_break.front_deviation`);
* every run: particles through walls (``summary.json`` ``particles_through_walls``,
  ever), particles held at walls (total), lost, the largest fraction of fluid
  particles flagged as surface more than 3 l0 below their column's top over the
  frames (:func:`.metrics.deep_surface_fraction`; in a tank at rest all are wrong,
  in a breaking flow an upper bound) and the cost per step, wall time / steps
  (noisy on a shared machine, and including the JIT compilation of kernels that the
  study's process had not used before; the ranking compares it on hyd12-dt1, whose
  83k steps come after runs that compiled every kernel of the scheme).

A run that failed (a health stop) or did not finish is a row with its reason in
``table_schemes_runs`` and shows as ``failed`` or ``pending`` in the ranking.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import io
from ..cases import zhou
from ..cases.dam_break import COLUMN_HEIGHT, TANK_WIDTH
from ..cases.hydrostatic import HEIGHT, PROBE_P, WIDTH
from ..cases.martin_moyce import leading_edge
from ..config import PAPER_SCHEME
from ..methods import (
    GRADIENTS,
    LAPLACIANS,
    SHIFTING_MODELS,
    SOURCE_TERMS,
    SURFACE_DETECTORS,
    WALL_BOUNDARIES,
)
from ..particles import FLUID
from ..registry import Registry
from . import dam_break, hydrostatic, metrics
from .runner import RunSpec, failure

#: Depth below the column top (in l0) beyond which a particle is "deep": past the PND
#: radius (2.1 l0), so with a full neighbourhood; the issue's free-surface target uses 3 l0.
DEEP: float = 3.0
#: Width of the x-bins of the column tops (in l0).
BIN: float = 2.0
#: Noise index of p_A of DDAF in ``dam-break`` at 5 mm before issue 24 (Pa); target: a quarter.
DDAF_DAM_BREAK_NOISE: float = 258.0
#: The paper's dt cap (s per metre of spacing): the grid's schemes run at it, the
#: hydrostatic ladder's dt_max are multiples of it.
PAPER_DT_CAP: float = PAPER_SCHEME["time.dt_max_per_spacing"]
#: Settings of every scheme of the grid beside its components: the paper's dt cap and
#: Tanaka & Masunaga's fixed gamma for ``mixed`` (the default scheme has neither).
GRID_SETTINGS: dict[str, Any] = {"time.dt_max_per_spacing": PAPER_DT_CAP,
                                 "numerics.mixed_relaxation_time": 0.0}
#: Label of the package's default configuration, run beside the grid at its own settings.
DEFAULT: str = "default"


@dataclass(frozen=True)
class Dimension:
    """One axis of the grid: a ``numerics`` key, its registry, label tag and choices."""

    key: str
    registry: Registry[Any]
    tag: str
    paper: str
    modern: tuple[str, ...]

    def base(self) -> str:
        """The modern base's choice: the first preferred name registered, else any not the
        paper's, else the paper's."""
        names = self.registry.names()
        preferred = [n for n in self.modern if n in names]
        others = [n for n in names if n != self.paper]
        return (preferred or others or [self.paper])[0]


DIMENSIONS: tuple[Dimension, ...] = (
    Dimension("source", SOURCE_TERMS, "", "ddaf", ("ecs", "hs", "kk", "mixed")),
    Dimension("laplacian", LAPLACIANS, "lap", "sph", ("hl",)),
    Dimension("gradient", GRADIENTS, "grad", "mps", ("mps-gc", "gc", "cmps-gc", "cmps")),
    Dimension("shifting", SHIFTING_MODELS, "shift", "none", ("optimized", "fickian")),
    Dimension("surface", SURFACE_DETECTORS, "surf", "pnd", ("asymmetry", "neighbor-count")),
    Dimension("wall_boundary", WALL_BOUNDARIES, "wall", "no-penetration", ("no-penetration",)),
)


def scheme_label(choice: dict[str, str]) -> str:
    """``<source>`` plus ``+<tag>-<name>`` for every non-paper component (module doc)."""
    return "+".join([choice["source"]] + [f"{d.tag}-{choice[d.key]}" for d in DIMENSIONS[1:]
                                          if choice[d.key] != d.paper])


def schemes(reduced: bool = False) -> dict[str, dict[str, str]]:
    """The pruned grid, label -> component per dimension: modern base, paper, variants;
    first the package's default configuration, :data:`DEFAULT`, which sets none."""
    modern = {d.key: d.base() for d in DIMENSIONS}
    paper = {d.key: d.paper for d in DIMENSIONS}
    if reduced:
        grid = [modern, {**paper, "source": "ddaf"}, {**paper, "source": "bdaf"}]
    else:
        grid = [modern, *({**paper, "source": s} for s in SOURCE_TERMS.names()),
                *({**modern, d.key: name} for d in DIMENSIONS for name in d.registry.names()
                  if name != modern[d.key])]
    out: dict[str, dict[str, str]] = {DEFAULT: {}}
    for choice in grid:
        out.setdefault(scheme_label(choice), choice)
    return out


@dataclass(frozen=True)
class CaseRun:
    """A case of the study: ``tag``, the metrics ``kind`` and the built-in case with overrides."""

    tag: str
    kind: str
    case: str
    overrides: dict[str, Any]


def _ddaf_overrides(specs: Iterable[RunSpec]) -> dict[str, dict[str, Any]]:
    """The case settings of another study's DDAF runs, by label: their overrides without
    the paper's scheme (:data:`mpsflow.config.PAPER_SCHEME`)."""
    return {s.label: {k: v for k, v in s.overrides.items() if k not in PAPER_SCHEME}
            for s in specs if s.overrides.get("numerics.source", "ddaf") == "ddaf"}


def _hydrostatic(tag: str, spacing: float, end_time: float, frame_interval: float,
                 dt_factor: float | None = None) -> CaseRun:
    """The hydrostatic tank at ``spacing`` with the hydrostatic studies' run settings;
    with ``dt_factor``, dt_max = ``dt_factor`` x the paper's cap for every scheme."""
    dt = {} if dt_factor is None else {"time.dt_max": dt_factor * PAPER_DT_CAP * spacing}
    return CaseRun(tag, "hydrostatic", "hydrostatic", hydrostatic._base(
        {"particles.spacing": spacing}, end_time, frame_interval, **dt))


def case_runs(reduced: bool = False) -> list[CaseRun]:
    """The study's cases in run order (module doc)."""
    if reduced:
        sc = hydrostatic._scale(True)
        return [_hydrostatic("hyd30", sc["spacing"], sc["end_time"], sc["frame_interval"])]
    mm = _ddaf_overrides(dam_break.martin_moyce_specs(False))
    zh = _ddaf_overrides(dam_break.zhou_specs(False))
    db = {**dam_break._formulas_scale(False)["overrides"], "output.frame_interval": 0.01}
    hyd12 = [_hydrostatic(f"hyd12-dt{k}", 0.012, 10.0, 0.25, k) for k in (4, 2, 1)]
    return [CaseRun("mm15", "martin-moyce", "martin-moyce", mm["ddaf-L15"]), *hyd12,
            CaseRun("mm25", "martin-moyce", "martin-moyce", mm["ddaf-L25"]),
            CaseRun("db5", "dam-break", "dam-break", db),
            CaseRun("zhou20", "zhou", "zhou-1999", zh["ddaf-l20"]),
            CaseRun("mm40", "martin-moyce", "martin-moyce", mm["ddaf-L40"]),
            _hydrostatic("hyd6", 0.006, 10.0, 0.25),
            CaseRun("zhou10", "zhou", "zhou-1999", zh["ddaf-l10"])]


def schemes_specs(reduced: bool = False) -> list[RunSpec]:
    """Every scheme on every case, case by case in run order (module doc): a grid
    scheme with :data:`GRID_SETTINGS` and its components, the default with neither."""
    grid = schemes(reduced)
    return [RunSpec(f"{label}@{c.tag}", c.case,
                    {**c.overrides, **(GRID_SETTINGS if choice else {}),
                     **{f"numerics.{k}": v for k, v in choice.items()}})
            for c in case_runs(reduced) for label, choice in grid.items()]


def study_folders(out: str | Path, reduced: bool = False) -> dict[str, Path]:
    """Run folder of every spec of the study in ``out``, finished or not (for analysing a
    study that is still running: ``analyze_schemes(study_folders(out), out)``)."""
    return {s.label: Path(out) / "runs" / s.label for s in schemes_specs(reduced)}


# ---------------------------------------------------------------------------
# one run


RUN_COLUMNS: dict[str, str] = {
    "scheme": "scheme",
    "case": "case",
    "status": "status",
    "mean_error_pct": "mean error at P (% rho g h)",
    "noise_index_p": "noise index p_P (Pa)",
    "field_noise_pct": "field noise (% rho g H)",
    "surface_drift_l0": "surface drift (l0)",
    "volume_drift_pct": "volume drift (%)",
    "noise_index_wall": "noise index wall p (Pa)",
    "arrival_s": "impact starts (s)",
    "front_at_wall_s": "front at wall (s)",
    "impact_delay_s": "impact delay (s)",
    "peak_rgh": "first peak / rho g H",
    "plateau_rgh": "plateau / rho g H",
    "rms_front_pct": "RMS front deviation (%)",
    "through_wall": "through walls",
    "held_at_walls": "held at walls",
    "lost": "lost",
    "deep_flagged_pct": "deep surface flags (%)",
    "cost_ms_per_step": "ms per step (noisy)",
}

NUMERIC = [k for k in RUN_COLUMNS if k not in ("scheme", "case", "status")]


def _frames(run_dir: Path) -> Iterable[tuple[float, np.ndarray, dict[str, np.ndarray]]]:
    """(time, fluid mask, frame) of every frame of a run."""
    for t, path in hydrostatic._frames(run_dir):
        frame = io.read_frame(path)
        yield t, frame["kind"] == FLUID, frame


def _deep_flagged(run_dir: Path, l0: float) -> float:
    """Largest deep-surface fraction of the fluid over the frames, in % (module doc)."""
    worst = 0.0
    for _, fluid, frame in _frames(run_dir):
        x, y = frame["points"][fluid, 0], frame["points"][fluid, 1]
        worst = max(worst, metrics.deep_surface_fraction(x, y, frame["surface"][fluid],
                                                         DEEP * l0, BIN * l0))
    return 100.0 * worst


def _hydrostatic_row(run_dir: Path, l0: float) -> dict[str, Any]:
    base = hydrostatic.run_metrics(run_dir)
    frames = [f for f in _frames(run_dir) if f[0] >= hydrostatic.SETTLE]
    ends = []
    for _, fluid, frame in (frames[0], frames[-1]):
        x, y = frame["points"][fluid, 0], frame["points"][fluid, 1]
        ends.append((metrics.surface_height(x, y, 0.1 * WIDTH, 0.9 * WIDTH, BIN * l0),
                     metrics.bulk_pnd(x, y, frame["pnd"][fluid], DEEP * l0, BIN * l0)))
    (h0, n0), (h1, n1) = ends
    return {k: base[k] for k in ("mean_error_pct", "noise_index_p", "field_noise_pct")} | {
        "surface_drift_l0": (h1 - h0) / l0, "volume_drift_pct": 100.0 * (n0 / n1 - 1.0)}


def _dam_break_row(run_dir: Path, l0: float) -> dict[str, Any]:
    row = dam_break.formulas_row(run_dir)
    probes = io.read_csv(run_dir / "probes.csv")
    t, p = probes["time"], probes["A.pressure"]
    window = (t * np.sqrt(dam_break.GRAVITY / COLUMN_HEIGHT) >= dam_break.PLATEAU[0]) & (
        t * np.sqrt(dam_break.GRAVITY / COLUMN_HEIGHT) <= dam_break.PLATEAU[1])
    rgh = dam_break.DENSITY * dam_break.GRAVITY * COLUMN_HEIGHT
    times, fronts = [], []
    for ft, fluid, frame in _frames(run_dir):
        times.append(ft)
        fronts.append(leading_edge(frame["points"][fluid, 0], frame["points"][fluid, 1], l0))
    front = metrics.crossing_time(np.asarray(times), np.asarray(fronts), TANK_WIDTH - l0)
    return {"noise_index_wall": row["noise_index_p"], "arrival_s": row["arrival_s"],
            "front_at_wall_s": front, "impact_delay_s": row["arrival_s"] - front,
            "peak_rgh": row["peak_rgh"],
            "plateau_rgh": float(np.mean(p[window])) / rgh if window.any() else float("nan")}


def _zhou_row(run_dir: Path, l0: float) -> dict[str, Any]:
    row = dam_break.zhou_row(run_dir)
    probes = io.read_csv(run_dir / "probes.csv")
    t, p = probes["time"], probes["P.pressure"]
    arrival = dam_break.impact(t, p, zhou.COLUMN_HEIGHT)["arrival_s"]
    return {"noise_index_wall": metrics.noise_index(t, p), "arrival_s": arrival,
            "front_at_wall_s": row["front_arrival_s"],
            "impact_delay_s": arrival - row["front_arrival_s"], "peak_rgh": row["peak_rgh"],
            "plateau_rgh": row["plateau_rgh"]}


def _martin_moyce_row(run_dir: Path, l0: float) -> dict[str, Any]:
    deviation, _ = dam_break.front_deviation(*dam_break.front_history(run_dir))
    return {"rms_front_pct": 100.0 * deviation}


ROWS: dict[str, Callable[[Path, float], dict[str, Any]]] = {
    "hydrostatic": _hydrostatic_row, "dam-break": _dam_break_row, "zhou": _zhou_row,
    "martin-moyce": _martin_moyce_row}


def _kinds(reduced: bool) -> dict[str, str]:
    return {c.tag: c.kind for c in case_runs(reduced)}


def run_row(label: str, run_dir: Path, kind: str) -> dict[str, Any]:
    """Row of RUN_COLUMNS for run ``label`` (``<scheme>@<tag>``) of metrics ``kind``.

    Status ``ok``; ``failed: <message>`` (a SimulationError, e.g. a health stop);
    ``interrupted`` (a summary of a run cut off); ``pending`` (no summary yet). The
    metrics of a run that is not ``ok`` are NaN.
    """
    scheme, tag = label.rsplit("@", 1)
    row: dict[str, Any] = {k: float("nan") for k in NUMERIC}
    row.update(scheme=scheme, case=tag)
    error = failure(run_dir)
    summary_path = run_dir / "summary.json"
    if error is not None:
        return row | {"status": f"failed: {error}"}
    if not summary_path.exists():
        return row | {"status": "pending"}
    summary = json.loads(summary_path.read_text())
    if summary.get("status", "completed") != "completed":
        return row | {"status": str(summary.get("status"))}
    l0 = hydrostatic.spacing_of(run_dir)
    row.update(ROWS[kind](run_dir, l0))
    return row | {"status": "ok", "through_wall": summary["particles_through_walls"]["ever"],
                  "held_at_walls": summary.get("particles_held_at_walls", {}).get(
                      "total", float("nan")),  # not recorded before the wall components
                  "lost": summary["particles_lost"], "deep_flagged_pct": _deep_flagged(run_dir, l0),
                  "cost_ms_per_step": 1e3 * summary["wall_time"] / max(summary["steps"], 1)}


# ---------------------------------------------------------------------------
# ranking


@dataclass(frozen=True)
class Target:
    """One column of the ranking: a value from a scheme's runs, and whether it meets the target.

    ``evaluate(runs)`` gets the scheme's rows by case tag (only tags of the study) and
    returns (value, met), met None where the target is informative only.
    """

    key: str
    head: str
    tags: tuple[str, ...]
    evaluate: Callable[[dict[str, dict[str, Any]]], tuple[float, bool | None]]


def _at_most(tag: str, key: str, bound: float) -> Callable[[dict[str, dict[str, Any]]],
                                                             tuple[float, bool | None]]:
    def evaluate(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
        value = float(runs[tag][key])
        return value, bool(abs(value) <= bound)
    return evaluate


def _value(tag: str, key: str) -> Callable[[dict[str, dict[str, Any]]],
                                            tuple[float, bool | None]]:
    def evaluate(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
        return float(runs[tag][key]), None
    return evaluate


#: The issue's hydrostatic targets: (key, bound, head).
HYDROSTATIC_TARGETS: tuple[tuple[str, float, str], ...] = (
    ("mean_error_pct", 0.5, "abs mean error P <= 0.5 %"),
    ("noise_index_p", 20.0, "noise p_P <= 20 Pa"),
    ("field_noise_pct", 1.0, "field noise <= 1 %"),
    ("surface_drift_l0", 0.25, "abs surface drift <= 0.25 l0"),
    ("volume_drift_pct", 0.1, "abs volume drift <= 0.1 %"),
)


def _hydrostatic_count(tag: str) -> Callable[[dict[str, dict[str, Any]]],
                                             tuple[float, bool | None]]:
    def evaluate(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
        met = sum(abs(runs[tag][k]) <= bound for k, bound, _ in HYDROSTATIC_TARGETS)
        return float(met), met == len(HYDROSTATIC_TARGETS)
    return evaluate


def _converges(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
    coarse, fine = runs["hyd12-dt1"], runs["hyd6"]
    falls = (abs(fine["mean_error_pct"]) < abs(coarse["mean_error_pct"])
             and fine["field_noise_pct"] < coarse["field_noise_pct"])
    return float(fine["mean_error_pct"]), bool(falls)


MM_TAGS: tuple[str, ...] = ("mm15", "mm25", "mm40")


def _front_worst(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
    worst = max(runs[t]["rms_front_pct"] for t in MM_TAGS)
    return worst, bool(worst <= 6.0)


def _front_growth(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
    devs = [runs[t]["rms_front_pct"] for t in MM_TAGS]
    growth = max(b - a for a, b in zip(devs, devs[1:], strict=False))
    return growth, bool(growth <= 1.0)


def _leak_free(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
    through = sum(r["through_wall"] for r in runs.values() if r["status"] == "ok")
    return float(through), through == 0


def _surface_at_rest(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
    worst = max(r["deep_flagged_pct"] for tag, r in runs.items()
                if tag.startswith("hyd") and r["status"] == "ok")
    return worst, worst == 0.0


def _surface_in_dam_breaks(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
    return max(runs[t]["deep_flagged_pct"] for t in ("db5", "zhou20")), None


def targets(reduced: bool, reference: dict[str, dict[str, Any]] | None) -> list[Target]:
    """The ranking's columns: every target of issue 24 the study measures, then informative ones.

    The hydrostatic targets are taken on hyd6 (5872 particles; reduced: hyd30).
    ``reference`` holds the paper DDAF's rows by tag, for the relative cost.
    """
    hyd = "hyd30" if reduced else "hyd6"
    out = [Target(k, f"{head} ({hyd})", (hyd,), _at_most(hyd, k, bound))
           for k, bound, head in HYDROSTATIC_TARGETS]
    out += [
        Target("converges", "12 -> 6 mm: error and field noise fall (error at 6 mm)",
               ("hyd12-dt1", "hyd6"), _converges),
        Target("dt2", "2x dt_max: hydrostatic targets met (of 5, hyd12)", ("hyd12-dt2",),
               _hydrostatic_count("hyd12-dt2")),
        Target("dt4", "4x dt_max: abs mean error P <= 1.5 % (hyd12)", ("hyd12-dt4",),
               _at_most("hyd12-dt4", "mean_error_pct", 1.5)),
        Target("front", "M&M: max RMS front deviation <= 6 % (L/l0 15, 25, 40)", MM_TAGS,
               _front_worst),
        Target("front_growth", "M&M: growth with refinement <= 1 point", MM_TAGS,
               _front_growth),
        Target("leak_free", "particles through walls = 0 (finished runs)", (), _leak_free),
        Target("surface_rest", "deep surface flags = 0 (hydrostatic, % of fluid)", (hyd,),
               _surface_at_rest),
        Target("db_noise", f"dam break: noise p_A <= {DDAF_DAM_BREAK_NOISE / 4:g} Pa", ("db5",),
               _at_most("db5", "noise_index_wall", DDAF_DAM_BREAK_NOISE / 4)),
        Target("db_delay", "dam break: abs(impact - front arrival) <= 0.01 s", ("db5",),
               _at_most("db5", "impact_delay_s", 0.01)),
        Target("surface_flow", "dam breaks: deep surface flags (%, upper bound)",
               ("db5", "zhou20"), _surface_in_dam_breaks),
    ]
    if reference is not None:
        cost_tag = "hyd30" if reduced else "hyd12-dt1"

        def relative_cost(runs: dict[str, dict[str, Any]]) -> tuple[float, bool | None]:
            base = reference.get(cost_tag, {}).get("cost_ms_per_step", float("nan"))
            ratio = runs[cost_tag]["cost_ms_per_step"] / base
            return float(ratio), bool(ratio <= 1.3)

        out.append(Target("cost", f"cost per step / DDAF's <= 1.3 ({cost_tag}, noisy)",
                          (cost_tag, ), relative_cost))
    out += [Target(f"rms_front_{tag}", f"M&M L/l0 = {tag.removeprefix('mm')}: RMS front "
                   "deviation (%)", (tag,), _value(tag, "rms_front_pct")) for tag in MM_TAGS]
    out += [Target(f"{tag}_{key}", f"{tag}: {name} / rho g H", (tag,), _value(tag, key))
            for tag in ("zhou20", "zhou10")
            for key, name in (("peak_rgh", "first peak"), ("plateau_rgh", "plateau"))]
    return out


def _cell(target: Target, runs: dict[str, dict[str, Any]]) -> tuple[str, float, bool | None]:
    """(Markdown cell, value, met) of one target for one scheme's runs (by tag).

    ``—``: a case the study does not run; ``failed (<tag>)``, ``pending``: a run it
    needs did not finish; ``n/a``: the metric is undefined (e.g. no impact).
    """
    if any(t not in runs for t in target.tags):
        return "—", float("nan"), None
    failed = [t for t in target.tags if runs[t]["status"].startswith("failed")]
    if failed:
        return f"failed ({', '.join(failed)})", float("nan"), None
    statuses = [runs[t]["status"] for t in target.tags] or [
        "ok" if any(r["status"] == "ok" for r in runs.values()) else "pending"]
    if any(s != "ok" for s in statuses):
        return "pending", float("nan"), None
    value, met = target.evaluate(runs)
    if not np.isfinite(value):
        return "n/a", value, None
    text = f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"
    return (text if met is None else f"{'✓' if met else '✗'} {text}"), value, met


def ranking(rows: dict[str, dict[str, Any]], reduced: bool
            ) -> tuple[list[Target], list[tuple[str, dict[str, tuple[str, float, bool | None]]]]]:
    """Targets and the schemes ranked: most targets met first, then fewer failed runs, then
    the smaller |mean error at P| on the reference hydrostatic run."""
    by_scheme: dict[str, dict[str, dict[str, Any]]] = {}
    for row in rows.values():
        by_scheme.setdefault(row["scheme"], {})[row["case"]] = row
    columns = targets(reduced, by_scheme.get("ddaf"))
    hyd = "hyd30" if reduced else "hyd6"
    cells = {scheme: {t.key: _cell(t, runs) for t in columns}
             for scheme, runs in by_scheme.items()}

    def order(scheme: str) -> tuple[int, int, float]:
        runs = by_scheme[scheme]
        met = sum(bool(c[2]) for c in cells[scheme].values())
        failed = sum(r["status"].startswith("failed") for r in runs.values())
        error = abs(runs[hyd]["mean_error_pct"]) if hyd in runs else float("nan")
        return -met, failed, error if np.isfinite(error) else float("inf")

    return columns, [(s, cells[s]) for s in sorted(cells, key=order)]


def write_ranking(rows: dict[str, dict[str, Any]], out: Path, reduced: bool) -> list[Path]:
    """``ranking_schemes.md`` (one row per scheme, one column per target) and its CSV
    (the value and ``<target>_met`` of every cell)."""
    columns, ranked = ranking(rows, reduced)
    runs = {}
    for row in rows.values():
        runs.setdefault(row["scheme"], []).append(row)
    lines = ["| rank | scheme | targets met | " + " | ".join(t.head for t in columns)
             + " | runs not ok |", "|---" * (len(columns) + 4) + "|"]
    for rank, (scheme, cells) in enumerate(ranked, start=1):
        met = sum(bool(c[2]) for c in cells.values())
        judged = sum(c[2] is not None for c in cells.values())
        bad = [f"{r['case']}: {r['status']}" for r in runs[scheme]
               if r["status"] not in ("ok", "pending")]
        pending = sum(r["status"] == "pending" for r in runs[scheme])
        bad += [f"{pending} pending"] if pending else []
        lines.append(f"| {rank} | {scheme} | {met}/{judged} | "
                     + " | ".join(cells[t.key][0] for t in columns)
                     + f" | {'; '.join(bad).replace('|', '/') or '—'} |")
    md, csv = out / "ranking_schemes.md", out / "ranking_schemes.csv"
    io.atomic_write_text(md, "\n".join(lines) + "\n")
    data: dict[str, np.ndarray] = {"scheme": np.array([s for s, _ in ranked])}
    for t in columns:
        data[t.key] = np.array([c[t.key][1] for _, c in ranked])
        data[f"{t.key}_met"] = np.array(["" if c[t.key][2] is None else str(c[t.key][2])
                                         for _, c in ranked])
    io.write_csv(csv, data)
    return [md, csv]


# ---------------------------------------------------------------------------
# figures


def _plot_error_vs_dt(rows: dict[str, dict[str, Any]], out: Path) -> Path | None:
    """|mean error at P| against dt_max / the paper's cap (hyd12), one line per scheme."""
    lines: dict[str, list[tuple[int, float]]] = {}
    for row in rows.values():
        if row["case"].startswith("hyd12-dt") and row["status"] == "ok":
            lines.setdefault(row["scheme"], []).append(
                (int(row["case"].removeprefix("hyd12-dt")), abs(row["mean_error_pct"])))
    if not lines:
        return None
    plt = hydrostatic._plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for scheme, points in sorted(lines.items()):
        ax.plot(*zip(*sorted(points), strict=True), "o-", lw=0.9, ms=3, label=scheme)
    ax.axhline(0.5, color="k", ls="--", lw=0.8, label="target at 1x, 2x: 0.5 %")
    ax.axhline(1.5, color="k", ls=":", lw=0.8, label="target at 4x: 1.5 %")
    ax.set_xscale("log", base=2)
    ax.set_xticks([1, 2, 4], ["1x", "2x", "4x"])
    ax.set_xlabel("dt_max / the paper's cap (0.01 s/m x l0)")
    ax.set_ylabel("|mean error at P| (% of rho g h)")
    ax.set_title("hydrostatic tank, l0 = 12 mm, 0.2-10 s", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    path = out / "schemes_error_vs_dt.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _top(ranked: list[tuple[str, Any]], folders: dict[str, Path], rows: dict[str, dict[str, Any]],
         tag: str, count: int = 4) -> dict[str, Path]:
    """Run folders of ``tag`` of the best ranked schemes whose run there is ok."""
    ok = [s for s, _ in ranked if rows.get(f"{s}@{tag}", {}).get("status") == "ok"]
    return {s: folders[f"{s}@{tag}"] for s in ok[:count]}


def _plot_pressure(ranked: list[tuple[str, Any]], folders: dict[str, Path],
                   rows: dict[str, dict[str, Any]], out: Path) -> Path | None:
    """p_P against time of the top schemes on the finest finished hydrostatic case."""
    for tag in ("hyd6", "hyd12-dt1", "hyd30"):
        top = _top(ranked, folders, rows, tag)
        if top:
            l0 = hydrostatic.spacing_of(next(iter(top.values())))
            exact = hydrostatic.DENSITY * hydrostatic.GRAVITY * (HEIGHT - 0.5 * l0 - PROBE_P[1])
            return hydrostatic.plot_series(top, "P.pressure", f"p_P (Pa), {tag}",
                                           out / "schemes_pressure_top.png", exact=exact)
    return None


def _plot_fronts(ranked: list[tuple[str, Any]], folders: dict[str, Path],
                 rows: dict[str, dict[str, Any]], out: Path) -> Path | None:
    """Surge front of the top schemes at each finished L/l0 against Martin & Moyce (1952)."""
    panels = {tag: _top(ranked, folders, rows, tag) for tag in MM_TAGS}
    panels = {tag: top for tag, top in panels.items() if top}
    if not panels:
        return None
    data = dam_break.experiment()
    plt = hydrostatic._plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8), squeeze=False)
    for ax, (tag, top) in zip(axes[0], panels.items(), strict=True):
        ax.plot(data["t_star"], data["z_over_a"], "o", mfc="none", color="k", ms=4,
                label="Martin & Moyce 1952")
        for scheme, run_dir in top.items():
            ax.plot(*dam_break.front_history(run_dir), lw=1.0,
                    label=f"{scheme} ({rows[f'{scheme}@{tag}']['rms_front_pct']:.1f} %)")
        ax.set_title(f"L/l0 = {tag.removeprefix('mm')}", fontsize=9)
        ax.set_xlabel("t sqrt(2g/L)")
        ax.set_ylabel("Z/L")
        ax.set_xlim(0, 4.0)
        ax.set_ylim(1, 4.2)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    path = out / "schemes_front_martin_moyce.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def analyze_schemes(folders: dict[str, Path], out: Path, reduced: bool = False) -> list[Path]:
    """The table of every run, the ranking against the targets and the figures (module doc).

    ``folders`` maps run labels (``<scheme>@<tag>``) to run folders, finished or not;
    a label of a case the study does not have is an error.
    """
    kinds = _kinds(reduced)
    rows = {label: run_row(label, path, kinds[label.rsplit("@", 1)[1]])
            for label, path in folders.items()}
    files = hydrostatic.write_table(rows, out, "table_schemes_runs", RUN_COLUMNS)
    files += write_ranking(rows, out, reduced)
    _, ranked = ranking(rows, reduced)
    figures = (_plot_error_vs_dt(rows, out), _plot_pressure(ranked, folders, rows, out),
               _plot_fronts(ranked, folders, rows, out))
    return files + [f for f in figures if f is not None]
