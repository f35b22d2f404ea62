"""``spheric-test2``: the MARIN 3D dam break against its measurements (issue 25, items 3-4).

The ``spheric-test2`` case (:mod:`mpsflow.cases.spheric_test2`: a 0.55 m column in a
3.22 x 1 x 1 m tank flowing onto a box obstacle) in the default scheme, to 6 s at
l0 = 40, 30 and 20 mm (labels ``l40``, ``l30``, ``l20``; the reduced CI version: one run
at 80 mm to 0.6 s), compared with the MARIN series that ship with the package
(:func:`experiment`; provenance and caveats in ``shared/data/spheric_test2_README.md``:
5 ms rows, so the measured impact peaks are under-sampled, no offsets removed, time
from the gate's release). The same definitions apply to simulation and experiment:

* Arrival at H1-H3 (the first wave): the first time the height reaches RISE_LEVEL
  = 0.01 m (:func:`.metrics.crossing_time`, linear between samples). A simulated
  gauge reads 0 or at least l0 (its water column's top particle plus l0/2), so there
  the arrival is the first fluid particle on the floor in the gauge's strip.
* Arrival at H4 (inside the reservoir, the fall): the first time the height falls
  FALL_FRACTION H = 0.055 m (H = COLUMN_HEIGHT) below its initial level, the series'
  median over t < INITIAL_WINDOW = 0.1 s (the measured gauge swings between 0.540 and
  0.551 m there). Referring the fall to the series' own level takes out the column's
  lattice rounding (0.54-0.56 m against 0.55 m) and the gauge's offset, either of
  which would shift the crossing of a fixed level by about 0.04 s (the level falls at
  about 0.25 m/s).
* RMS height difference: over the measured samples with t in [0, min(6 s, the run's
  end)], the simulated series interpolated linearly to the measured times; as % of
  the measured peak height at that gauge over 0-6 s.
* Impact at P1-P4 (:func:`.dam_break.impact`): the start is the first sample above
  ARRIVAL_FRACTION rho g H = 540 Pa (the data README orders P1-P4 at 500 Pa); the
  first impact peak is the largest sample within IMPACT_WINDOW sqrt(H/g) = 0.118 s
  after the start, with its time. Raw samples (1 ms or one per step simulated, 5 ms
  measured).
* RMS pressure difference at P1-P8 (Pa): as for the heights, in Pa.
* Differences are simulation minus experiment. Counts from ``summary.json``: the
  particles that ever went through a wall (the obstacle's included), lost (left the
  domain), the particles and fluid particles at the start, wall time per step.

Targets (issue 25), judged on the finest completed run: arrival within 0.05 s of the
experiment's at H1-H4; RMS height difference <= 15 % of the measured peak at each
gauge; the impact start at P1 within 0.02 s of the experiment's; no particle through a
wall or the obstacle. A timing target whose measured event comes later than the run's
end minus its tolerance is not judged (n/a); one the simulation never reaches is missed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .. import io
from ..cases.spheric_test2 import COLUMN_HEIGHT, END_TIME, GAUGES, SENSOR_Y, SENSORS
from ..plotting import plot_snapshots
from . import metrics
from .dam_break import impact, plot_panels
from .hydrostatic import spacing_of, write_table
from .runner import RunSpec, failure

#: Particle spacings (m) of the full study (coarsest first) and of the reduced one.
SPACINGS: tuple[float, ...] = (0.04, 0.03, 0.02)
REDUCED_SPACING: float = 0.08
REDUCED_END: float = 0.6
#: A height gauge's first wave arrives when the height reaches this (m).
RISE_LEVEL: float = 0.01
#: Gauges inside the reservoir, whose arrival is the fall of the height.
FALLING: tuple[str, ...] = ("H4",)
#: The fall that marks a reservoir gauge's arrival, as a fraction of COLUMN_HEIGHT.
FALL_FRACTION: float = 0.1
#: The initial level of a falling gauge is its median over t < INITIAL_WINDOW (s).
INITIAL_WINDOW: float = 0.1
#: Sensors with impact metrics (the obstacle's front face).
FRONT_SENSORS: tuple[str, ...] = ("P1", "P2", "P3", "P4")
#: Times (s) of the finest run's snapshots (the nearest frames, duplicates dropped).
SNAPSHOT_TIMES: tuple[float, ...] = (0.4, 0.6, 1.0, 2.0)
#: Targets: arrival (s), RMS height (% of the measured peak), impact start at P1 (s).
ARRIVAL_TOLERANCE: float = 0.05
HEIGHT_RMS_TARGET_PCT: float = 15.0
IMPACT_TOLERANCE: float = 0.02

COLUMNS: dict[str, str] = {
    "spacing_mm": "l0 (mm)", "particles": "particles", "fluid": "fluid",
    "end_s": "simulated to (s)",
    **{k: v for g in GAUGES for k, v in (
        (f"{g}_arrival_s", f"{g} arrival (s)"), (f"{g}_arrival_diff_s", f"{g} arrival - exp (s)"),
        (f"{g}_rms_pct", f"{g} RMS h - exp (% of exp peak)"))},
    **{k: v for s in FRONT_SENSORS for k, v in (
        (f"{s}_start_s", f"{s} impact start (s)"), (f"{s}_start_diff_s", f"{s} start - exp (s)"),
        (f"{s}_peak_pa", f"{s} first peak (Pa)"), (f"{s}_peak_time_s", f"{s} first peak at (s)"))},
    **{f"{s}_rms_pa": f"{s} RMS p - exp (Pa)" for s in SENSORS},
    "through_wall": "through walls", "lost": "lost", "ms_per_step": "ms per step",
    "status": "status",
}


def experiment() -> dict[str, dict[str, np.ndarray]]:
    """The MARIN series: ``heights`` (time in s, H1-H4 in m), ``pressures`` (time, P1-P8 in Pa)."""
    return {kind: io.read_shipped_csv(f"spheric_test2_marin_{kind}.csv")
            for kind in ("heights", "pressures")}


def specs(reduced: bool = False) -> list[RunSpec]:
    """One run per spacing to 6 s, labelled ``l<mm>``; reduced: 80 mm to 0.6 s, frames 0.1 s."""
    if reduced:
        return [RunSpec(f"l{round(1e3 * REDUCED_SPACING)}", "spheric-test2",
                        {"particles.spacing": REDUCED_SPACING, "time.end_time": REDUCED_END,
                         "output.frame_interval": 0.1})]
    return [RunSpec(f"l{round(1e3 * s)}", "spheric-test2",
                    {"particles.spacing": s, "time.end_time": END_TIME}) for s in SPACINGS]


def arrival(gauge: str, time: np.ndarray, height: np.ndarray) -> float:
    """Arrival at ``gauge`` (s): the rise to RISE_LEVEL, or for a FALLING gauge the fall of
    FALL_FRACTION COLUMN_HEIGHT below its initial level (module docstring); NaN if never."""
    if gauge not in FALLING:
        return metrics.crossing_time(time, height, RISE_LEVEL)
    initial = float(np.median(height[time < INITIAL_WINDOW]))
    return metrics.crossing_time(time, -height, FALL_FRACTION * COLUMN_HEIGHT - initial)


def rms_difference(time: np.ndarray, series: np.ndarray, measured_time: np.ndarray,
                   measured: np.ndarray) -> float:
    """RMS of ``series`` (interpolated to the measured times) minus ``measured``, over the
    measured times in [0, min(END_TIME, time[-1])]; NaN when there are none."""
    keep = (measured_time >= 0.0) & (measured_time <= min(END_TIME, float(time[-1])))
    if not keep.any():
        return float("nan")
    diff = np.interp(measured_time[keep], time, series) - measured[keep]
    return float(np.sqrt(np.mean(diff**2)))


def events(heights: dict[str, np.ndarray], pressures: dict[str, np.ndarray]
           ) -> dict[str, float]:
    """Arrivals at H1-H4 and impact start, peak and peak time at P1-P4 of one set of series."""
    out = {f"{g}_arrival_s": arrival(g, heights["time"], heights[g]) for g in GAUGES}
    for s in FRONT_SENSORS:
        hit = impact(pressures["time"], pressures[s], COLUMN_HEIGHT)
        out.update({f"{s}_start_s": hit["arrival_s"], f"{s}_peak_pa": hit["peak_pa"],
                    f"{s}_peak_time_s": hit["peak_time_s"]})
    return out


def experiment_row(data: dict[str, dict[str, np.ndarray]]) -> dict[str, Any]:
    """The measured events as a table row (COLUMNS; no differences, RMS or counts)."""
    return {**{k: float("nan") for k in COLUMNS},
            **events(data["heights"], data["pressures"]), "status": "measured (MARIN)"}


def _run_status(run_dir: Path) -> tuple[str, dict[str, Any] | None]:
    """(status, summary or None): ``ok`` for a completed run, ``failed: <error>``,
    ``pending`` (nothing recorded yet), or the summary's status (``interrupted``) or
    ``running`` for a run with probes but not completed."""
    error = failure(run_dir)
    if error is not None:
        return "failed: " + error, None
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    if not (run_dir / "probes.csv").exists():
        return "pending", summary
    if summary is None:
        return "running", None
    status = str(summary.get("status", "completed"))
    return ("ok" if status == "completed" else status), summary


def run_row(run_dir: Path, data: dict[str, dict[str, np.ndarray]],
            measured: dict[str, Any]) -> dict[str, Any]:
    """Table row of one run (COLUMNS) against the experiment (``data``, its events
    ``measured``). A failed or pending run has NaNs and its status; a run not completed
    (interrupted, running) is measured over the probes it recorded (``end_s``)."""
    row: dict[str, Any] = {k: float("nan") for k in COLUMNS}
    if (run_dir / "config.toml").exists():
        row["spacing_mm"] = 1e3 * spacing_of(run_dir)
    status, summary = _run_status(run_dir)
    row["status"] = status
    if status.startswith("failed") or status == "pending":
        return row
    probes = io.read_csv(run_dir / "probes.csv")
    t = probes["time"]
    heights = {"time": t, **{g: probes[f"{g}.height"] for g in GAUGES}}
    pressures = {"time": t, **{s: probes[f"{s}.pressure"] for s in SENSORS}}
    row.update(events(heights, pressures), end_s=float(t[-1]))
    if status != "ok":
        row["status"] = f"{status} at t = {t[-1]:.3g} s"
    for g in GAUGES:
        row[f"{g}_arrival_diff_s"] = row[f"{g}_arrival_s"] - measured[f"{g}_arrival_s"]
        mt, mh = data["heights"]["time"], data["heights"][g]
        peak = float(np.max(mh[mt <= END_TIME]))
        row[f"{g}_rms_pct"] = 100.0 * rms_difference(t, heights[g], mt, mh) / peak
    for s in FRONT_SENSORS:
        row[f"{s}_start_diff_s"] = row[f"{s}_start_s"] - measured[f"{s}_start_s"]
    for s in SENSORS:
        row[f"{s}_rms_pa"] = rms_difference(t, pressures[s], data["pressures"]["time"],
                                            data["pressures"][s])
    if summary is not None:
        counts = summary["particles_initial"]
        row.update(particles=counts["fluid"] + counts["wall"] + counts["dummy"],
                   fluid=counts["fluid"], through_wall=summary["particles_through_walls"]["ever"],
                   lost=summary["particles_lost"],
                   ms_per_step=1e3 * summary["wall_time"] / max(summary["steps"], 1))
    return row


def targets(row: dict[str, Any], measured: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The issue's targets for one run's row: target -> value, bound and ``met``,
    ``missed`` or ``n/a`` (a measured event after the run's end minus the tolerance)."""
    checks = [(f"{g} arrival - exp (s)", f"{g}_arrival_diff_s", ARRIVAL_TOLERANCE,
               measured[f"{g}_arrival_s"]) for g in GAUGES]
    checks += [(f"{g} RMS h - exp (% of exp peak)", f"{g}_rms_pct", HEIGHT_RMS_TARGET_PCT, None)
               for g in GAUGES]
    checks += [("P1 impact start - exp (s)", "P1_start_diff_s", IMPACT_TOLERANCE,
                measured["P1_start_s"]),
               ("particles through walls", "through_wall", 0, None)]
    out = {}
    for name, key, bound, event in checks:
        value = row[key]
        if event is not None and event > row["end_s"] - bound:
            result = "n/a"
        else:
            result = "met" if abs(value) <= bound else "missed"  # NaN: never reached
        out[name] = {"value": value, "bound": bound, "result": result}
    return out


def write_targets(label: str | None, rows: dict[str, dict[str, Any]],
                  measured: dict[str, Any], out: Path) -> list[Path]:
    """``targets_spheric_test2.md`` and ``.csv`` for run ``label`` of ``rows`` (None: no run
    completed, no target judged)."""
    checks: dict[str, dict[str, Any]] = {}
    lines = ["No run of the study has completed; no target is judged."]
    if label is not None:
        row = rows[label]
        checks = targets(row, measured)
        lines = [f"Targets of issue 25 for run {label} (l0 = {row['spacing_mm']:g} mm, "
                 f"to t = {row['end_s']:.3g} s), the finest completed run:", "",
                 "| target | value | bound on the value's size | result |", "|---|---|---|---|"]
        lines += [f"| {name} | {c['value']:.3g} | {c['bound']:g} | {c['result']} |"
                  for name, c in checks.items()]
    md, csv = out / "targets_spheric_test2.md", out / "targets_spheric_test2.csv"
    io.atomic_write_text(md, "\n".join(lines) + "\n")
    io.write_csv(csv, {"target": np.array(list(checks), dtype=str),
                       "run": np.array([label or ""] * len(checks), dtype=str),
                       **{k: np.array([c[k] for c in checks.values()])
                          for k in ("value", "bound", "result")}})
    return [md, csv]


def plot_comparison(finished: dict[str, Path], data: dict[str, dict[str, np.ndarray]],
                    out: Path) -> list[Path]:
    """Heights H1-H4 and pressures P1-P8 against time, one panel per gauge or sensor, every
    finished run against the experiment (shown to the longest run's end)."""
    probes = {label: io.read_csv(d / "probes.csv") for label, d in finished.items()}
    end = max(float(p["time"][-1]) for p in probes.values())
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
    styles = {label: {"color": colors[k % len(colors)]} for k, label in enumerate(finished)}
    runs = ", ".join(f"{label}: l0 = {1e3 * spacing_of(d):g} mm" for label, d in finished.items())
    files = []
    for kind, channels, field, unit in (("heights", GAUGES, "height", "m"),
                                        ("pressures", SENSORS, "pressure", "Pa")):
        mt = data[kind]["time"]
        shown = mt <= end
        panels = [(f"{n} {field} ({unit})",
                   {label: (p["time"], p[f"{n}.{field}"]) for label, p in probes.items()})
                  for n in channels]
        measured = {k: ("MARIN", mt[shown], data[kind][n][shown]) for k, n in enumerate(channels)}
        files.append(plot_panels(panels, "t (s)", out / f"spheric_test2_{kind}.png", styles,
                                 f"SPHERIC Test 2 (MARIN dam break), {field}: {runs}", measured))
    return files


def analyze(folders: dict[str, Path], out: Path, reduced: bool = False) -> list[Path]:
    """``table_spheric_test2`` (.md, .csv: the experiment's events and one row per run),
    ``targets_spheric_test2`` (finest completed run), the height and pressure figures of
    the completed runs and the finest one's snapshots (pressure; an oblique view and the
    slice y = SENSOR_Y through the sensors per time)."""
    data = experiment()
    measured = experiment_row(data)
    rows = {label: run_row(d, data, measured) for label, d in folders.items()}
    finished = {label: folders[label] for label, r in rows.items() if r["status"] == "ok"}
    finest = min(finished, key=lambda label: rows[label]["spacing_mm"], default=None)
    files = [*write_table({"experiment": measured, **rows}, out, "table_spheric_test2", COLUMNS),
             *write_targets(finest, rows, measured, out)]
    if finest is None:
        return files
    files += plot_comparison(finished, data, out)
    files += plot_snapshots(finished[finest], "pressure", times=SNAPSHOT_TIMES, out_dir=out,
                            slice_y=SENSOR_Y)
    return files

