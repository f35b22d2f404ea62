"""Dam-break studies and validations.

* ``martin-moyce``: surge front of the collapsing column (Koshizuka & Oka 1996
  set-up, L = 0.146 m) for each source term at three resolutions, against the
  experiment of Martin & Moyce (1952): Z/L over t sqrt(2g/L), and the RMS
  relative deviation from the measured points before the front reaches the
  far wall (Z < 3.8 L).
* ``dam-break-formulas``: the paper's Figs 8-10 on the Hu & Kashiwagi dam break
  (equations.md section 12) for pnd, bdaf, ddaf, sdaf at the case's l0 = 5 mm
  over 1 s: pressure at A (the wall sensor of the ``dam-break`` case, section 15)
  against time, optionally with measured data (``experiment``: a CSV file with
  columns ``time`` in s and ``pressure`` in Pa); the source term at A; pressure
  snapshots, one row per formula; and a table per formula.
* ``zhou-1999``: the Zhou, De Kat & Buchner (1999) dam break at l0 = 20 mm and
  10 mm with DDAF (and the other sources at 20 mm): the wall sensor and the
  height gauges in the experiment's dimensionless form, their series as CSV,
  and a table of the front's arrival, the first impact peak and the pressure
  plateau. No measured data ship with mpsflow.

Impact metrics (both dam breaks, H the initial column height): the arrival at a
sensor is the first probe sample above ARRIVAL_FRACTION rho g H; the first
impact peak is the largest sample within IMPACT_WINDOW sqrt(H/g) after it
(raw probe samples, no smoothing). The noise index is that of the hydrostatic
study (:func:`.metrics.noise_index`), over the whole series. Every run uses the
paper's scheme (:data:`mpsflow.config.PAPER_SCHEME`) with its source term; the
default scheme is measured on the same cases by the ``schemes`` study.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import io
from ..cases import zhou
from ..cases.dam_break import COLUMN_HEIGHT, PROBE_A, SENSOR_A, TANK_WIDTH
from ..cases.martin_moyce import COLUMN_WIDTH, surge_front
from ..config import PAPER_SCHEME, ConfigError
from ..particles import FLUID
from . import metrics
from .hydrostatic import COLORS, SOURCES, _frames, _plt, plot_series, plot_snapshots, spacing_of
from .hydrostatic import write_table as _write_table
from .runner import RunSpec, failure

GRAVITY: float = 9.81
DENSITY: float = 1000.0
#: Arrival threshold at a sensor, as a fraction of rho g H.
ARRIVAL_FRACTION: float = 0.1
#: Window after the arrival in which the first impact peak is taken (units of sqrt(H/g)).
IMPACT_WINDOW: float = 0.5
#: Window of the Zhou pressure plateau, in t sqrt(g/H): after the first impact, before the
#: overturning wave returns.
PLATEAU: tuple[float, float] = (3.5, 5.5)
#: Fronts are compared while Z/L is below this (the tank's far wall is at Z/L = 4).
MAX_FRONT: float = 3.8


def experiment() -> dict[str, np.ndarray]:
    """Martin & Moyce (1952) surge-front points (n^2 = 2), both column sizes."""
    return io.read_shipped_csv("martin_moyce_1952_surge_front.csv")


def martin_moyce_specs(reduced: bool = False) -> list[RunSpec]:
    """Every source term at three resolutions (L/l0 = 15, 25, 40; reduced: 8 and 12)."""
    divisions = (8, 12) if reduced else (15, 25, 40)
    end = 0.18 if reduced else 0.3
    return [RunSpec(f"{src}-L{n}", "martin-moyce",
                    {**PAPER_SCHEME, "particles.spacing": COLUMN_WIDTH / n,
                     "numerics.source": src, "time.end_time": end})
            for n in divisions for src in SOURCES]


def front_history(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Dimensionless time t sqrt(2g/L) and front Z/L of a run, from its frames."""
    l0 = spacing_of(run_dir)
    times, fronts = [], []
    for t, path in _frames(run_dir):
        frame = io.read_frame(path)
        fluid = frame["kind"] == FLUID
        fronts.append(surge_front(frame["points"][fluid, 0], frame["points"][fluid, 1], l0))
        times.append(t)
    scale = np.sqrt(2.0 * GRAVITY / COLUMN_WIDTH)
    return np.asarray(times) * scale, np.asarray(fronts) / COLUMN_WIDTH


def front_deviation(t_star: np.ndarray, z: np.ndarray, max_t_star: float | None = None
                    ) -> tuple[float, int]:
    """RMS relative deviation of the simulated front from the experiment, and points used.

    The simulated Z/L is interpolated to the measured t*; points beyond the
    simulated time, beyond ``max_t_star`` or with Z/L >= MAX_FRONT are left out.
    """
    data = experiment()
    te, ze = data["t_star"], data["z_over_a"]
    keep = (te <= t_star.max()) & (ze < MAX_FRONT)
    if max_t_star is not None:
        keep &= te <= max_t_star
    if not keep.any():
        return float("nan"), 0
    zs = np.interp(te[keep], t_star, z)
    return float(np.sqrt(np.mean(((zs - ze[keep]) / ze[keep]) ** 2))), int(keep.sum())


def analyze_martin_moyce(folders: dict[str, Path], out: Path, reduced: bool = False
                         ) -> list[Path]:
    """Front plot against the experiment and the deviation table per source and resolution."""
    plt = _plt()
    data = experiment()
    rows: dict[str, dict[str, Any]] = {}
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for series, marker in (("a1.125", "o"), ("a2.25", "s")):
        sel = data["series"] == series
        ax.plot(data["t_star"][sel], data["z_over_a"][sel], marker, mfc="none", color="k",
                label=f"Martin & Moyce 1952, a = {series[1:]} in")
    styles = {}
    for label, run_dir in folders.items():
        src, res = label.split("-")
        t_star, z = front_history(run_dir)
        dev, used = front_deviation(t_star, z)
        dev2, used2 = front_deviation(t_star, z, max_t_star=2.0)
        rows[label] = {"source": src, "L_over_l0": int(res[1:]), "rms_deviation_pct": 100 * dev,
                       "points": used, "rms_deviation_to_t2_pct": 100 * dev2,
                       "points_to_t2": used2}
        styles.setdefault(res, ["-", "--", ":"][len(styles) % 3])
        ax.plot(t_star, z, styles[res], color=COLORS[src], lw=1.0, label=f"{src}, L/l0 = {res[1:]}")
    ax.set_xlabel("t sqrt(2g/L)")
    ax.set_ylabel("Z/L")
    ax.set_xlim(0, 4.0)
    ax.set_ylim(1, 4.2)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig_path = out / "martin_moyce_front.png"
    fig.savefig(fig_path, dpi=110)
    plt.close(fig)
    lines = ["| run | source | L/l0 | RMS deviation (%) | points | RMS deviation, t* <= 2 (%) "
             "| points |", "|---|---|---|---|---|---|---|"]
    for label, r in rows.items():
        lines.append(f"| {label} | {r['source']} | {r['L_over_l0']} | "
                     f"{r['rms_deviation_pct']:.1f} | {r['points']} | "
                     f"{r['rms_deviation_to_t2_pct']:.1f} | {r['points_to_t2']} |")
    md = out / "table_martin_moyce.md"
    io.atomic_write_text(md, "\n".join(lines) + "\n")
    csv = out / "table_martin_moyce.csv"
    keys = list(next(iter(rows.values())))
    io.write_csv(csv, {"run": np.array(list(rows)),
                       **{k: np.array([r[k] for r in rows.values()]) for k in keys}})
    return [fig_path, md, csv]


# ---------------------------------------------------------------------------
# shared by dam-break-formulas and zhou-1999


def read_pressure_experiment(path: str | Path) -> dict[str, np.ndarray]:
    """Measured pressure series from a CSV file with columns ``time`` (s), ``pressure`` (Pa).

    Raises ConfigError (one line) for a missing or unreadable file, missing or
    non-numeric columns, or fewer than two rows.
    """
    where = f"--experiment {str(path)!r}"
    try:
        data = io.read_csv(path)
    except FileNotFoundError:
        raise ConfigError(f"{where}: file not found") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{where}: unreadable CSV ({exc})") from None
    missing = [c for c in ("time", "pressure") if c not in data]
    if missing:
        raise ConfigError(f"{where}: needs columns time (s) and pressure (Pa); found "
                          f"{', '.join(data) or 'none'}")
    out = {}
    for c in ("time", "pressure"):
        if data[c].dtype.kind not in "if":
            raise ConfigError(f"{where}: column {c} is not numeric")
        out[c] = data[c].astype(float)
    if out["time"].size < 2:
        raise ConfigError(f"{where}: needs at least two rows")
    return out


def _summary(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "summary.json").read_text())


def impact(time: np.ndarray, pressure: np.ndarray, height: float) -> dict[str, float]:
    """Arrival, first impact peak (time, Pa, p / rho g H) of a pressure series (module doc)."""
    arrival, t_peak, p_peak = metrics.first_peak(
        time, pressure, ARRIVAL_FRACTION * DENSITY * GRAVITY * height,
        IMPACT_WINDOW * np.sqrt(height / GRAVITY))
    return {"arrival_s": arrival, "peak_time_s": t_peak, "peak_pa": p_peak,
            "peak_rgh": p_peak / (DENSITY * GRAVITY * height)}


def _run_row(run_dir: Path, columns: dict[str, str]) -> dict[str, Any] | None:
    """The row of NaNs and the error of a run that failed; None when it completed."""
    error = failure(run_dir)
    if error is None:
        return None
    row: dict[str, Any] = {k: float("nan") for k in columns}
    row["status"] = "failed: " + error
    return row


def _counts(run_dir: Path) -> dict[str, Any]:
    """Particles lost (left the domain, e.g. over a wall), through walls, wall time."""
    summary = _summary(run_dir)
    return {"lost": summary["particles_lost"],
            "through_wall": summary["particles_through_walls"]["ever"],
            "wall_time_s": summary["wall_time"], "status": "ok"}


def plot_panels(panels: Sequence[tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]],
                xlabel: str, out: Path, styles: dict[str, dict[str, Any]], title: str,
                measured: dict[int, tuple[str, np.ndarray, np.ndarray]] | None = None) -> Path:
    """Stacked panels sharing the x axis, one line per run in each (paper Fig 8 style).

    ``panels`` holds (y label, label -> (x, y)); ``measured`` maps a panel index to
    (label, x, y) drawn in black underneath.
    """
    plt = _plt()
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 2.6 * len(panels) + 0.6),
                             sharex=True, squeeze=False)
    for k, (ax, (ylabel, curves)) in enumerate(zip(axes[:, 0], panels, strict=True)):
        if measured and k in measured:
            label, x, y = measured[k]
            ax.plot(x, y, color="k", lw=1.2, label=label, zorder=1)
        for label, (x, y) in curves.items():
            ax.plot(x, y, lw=0.8, label=label, zorder=2, **styles.get(label, {}))
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="upper left")
    axes[-1, 0].set_xlabel(xlabel)
    axes[0, 0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# ---------------------------------------------------------------------------
# dam-break-formulas (paper Figs 8-10)


def _formulas_scale(reduced: bool) -> dict[str, Any]:
    """The case's l0 = 5 mm over 1 s; reduced (CI): l0 = 20 mm over 0.5 s (one impact)."""
    if reduced:
        return {"overrides": {"particles.spacing": 0.02, "time.end_time": 0.5,
                              "output.frame_interval": 0.05, "output.probe_interval": 0.001},
                "snapshot_times": (0.25, 0.5)}
    return {"overrides": {}, "snapshot_times": (0.3, 0.4, 0.6, 1.0)}


def formulas_specs(reduced: bool = False) -> list[RunSpec]:
    """Runs of dam-break-formulas: the ``dam-break`` case once per source term."""
    extra = _formulas_scale(reduced)["overrides"]
    return [RunSpec(src, "dam-break", {**PAPER_SCHEME, **extra, "numerics.source": src})
            for src in SOURCES]


FORMULAS_COLUMNS: dict[str, str] = {
    "noise_index_p": "noise index p_A (Pa)",
    "noise_index_source": "noise index b_A (Pa/m^2)",
    "arrival_s": "arrival at A (s)",
    "peak_time_s": "first peak at (s)",
    "peak_pa": "first peak p_A (Pa)",
    "peak_rgh": "first peak p_A / rho g H",
    "rms_vs_experiment_pa": "RMS p_A - measured (Pa)",
    "lost": "lost (left the domain)",
    "through_wall": "through wall",
    "wall_time_s": "wall time (s)",
    "status": "status",
}


def formulas_row(run_dir: Path, experiment: dict[str, np.ndarray] | None = None
                 ) -> dict[str, Any]:
    """Table row of one dam-break-formulas run (FORMULAS_COLUMNS).

    With measured data, the RMS difference of p_A from it over the measured times
    within the run.
    """
    failed = _run_row(run_dir, FORMULAS_COLUMNS)
    if failed is not None:
        return failed
    probes = io.read_csv(run_dir / "probes.csv")
    t, p = probes["time"], probes["A.pressure"]
    rms = float("nan")
    if experiment is not None:
        keep = (experiment["time"] >= t[0]) & (experiment["time"] <= t[-1])
        if keep.any():
            diff = np.interp(experiment["time"][keep], t, p) - experiment["pressure"][keep]
            rms = float(np.sqrt(np.mean(diff**2)))
    return {"noise_index_p": metrics.noise_index(t, p),
            "noise_index_source": metrics.noise_index(t, probes["A.source"]),
            **impact(t, p, COLUMN_HEIGHT), "rms_vs_experiment_pa": rms, **_counts(run_dir)}


def analyze_formulas(folders: dict[str, Path], out: Path, reduced: bool = False,
                     experiment: dict[str, np.ndarray] | None = None) -> list[Path]:
    """Figs 8 (with measured data if given), 9, 10 and the per-formula table."""
    rows = {label: formulas_row(d, experiment) for label, d in folders.items()}
    if experiment is not None:
        rows["measured"] = {k: float("nan") for k in FORMULAS_COLUMNS}
        rows["measured"].update(impact(experiment["time"], experiment["pressure"],
                                       COLUMN_HEIGHT), status="measured")
    table = _write_table(rows, out, "table_formulas", FORMULAS_COLUMNS)
    ok = {label: d for label, d in folders.items() if failure(d) is None}
    if not ok:
        return table
    l0 = spacing_of(next(iter(folders.values())))
    curves = {}
    for label, run_dir in ok.items():
        probes = io.read_csv(run_dir / "probes.csv")
        curves[label] = (probes["time"], probes["A.pressure"])
    styles = {label: {"color": COLORS[label]} for label in folders}
    measured = ({0: ("measured", experiment["time"], experiment["pressure"])}
                if experiment is not None else None)
    where = (f"A = ({PROBE_A[0]:g}, {PROBE_A[1]:g}) m, sensor {1e3 * SENSOR_A:g} mm, "
             f"l0 = {1e3 * l0:g} mm")
    files = [
        plot_panels([("pressure at A (Pa)", curves)], "t (s)", out / "fig8_pressure_at_A.png",
                    styles, f"Hu & Kashiwagi dam break: pressure at {where}", measured),
        plot_series(ok, "A.source", "source b at A (Pa/m^2)", out / "fig9_source_at_A.png"),
        plot_snapshots([[(label, d, t) for t in _formulas_scale(reduced)["snapshot_times"]]
                        for label, d in ok.items()], out / "fig10_pressure_fields.png",
                       2.0 * DENSITY * GRAVITY * COLUMN_HEIGHT,
                       f"dam break, l0 = {1e3 * l0:g} mm; colour: pressure, 0 to 2 rho g H",
                       width=TANK_WIDTH, top=0.3, panel=(3.6, 1.3), surface=False),
    ]
    return files + table


# ---------------------------------------------------------------------------
# zhou-1999


def zhou_specs(reduced: bool = False) -> list[RunSpec]:
    """DDAF at l0 = 20 mm and 10 mm, the other sources at 20 mm; reduced: DDAF, 20 mm, 0.8 s."""
    if reduced:
        return [RunSpec("ddaf-l20", "zhou-1999",
                        {**PAPER_SCHEME, "time.end_time": 0.8, "output.frame_interval": 0.1})]
    others = [RunSpec(f"{src}-l20", "zhou-1999", {**PAPER_SCHEME, "numerics.source": src})
              for src in SOURCES if src != "ddaf"]
    return [RunSpec("ddaf-l20", "zhou-1999", dict(PAPER_SCHEME)),
            RunSpec("ddaf-l10", "zhou-1999", {**PAPER_SCHEME, "particles.spacing": 0.01}),
            *others]


ZHOU_COLUMNS: dict[str, str] = {
    "spacing_mm": "l0 (mm)",
    "front_arrival_s": "front at wall (s)",
    "front_arrival_tstar": "front at wall, t*",
    "peak_time_s": "first peak at (s)",
    "peak_tstar": "first peak at, t*",
    "peak_pa": "first peak p (Pa)",
    "peak_rgh": "first peak p / rho g H",
    "plateau_rgh": f"plateau p / rho g H, t* in [{PLATEAU[0]:g}, {PLATEAU[1]:g}]",
    "lost": "lost (left the domain)",
    "through_wall": "through wall",
    "wall_time_s": "wall time (s)",
    "status": "status",
}


def zhou_row(run_dir: Path) -> dict[str, Any]:
    """Table row of one zhou-1999 run (ZHOU_COLUMNS); t* = t sqrt(g/H).

    The front reaches the wall when the ``front`` gauge (0.02 m from the wall) first
    reads a non-zero height; the plateau is the mean of p / rho g H over PLATEAU
    (NaN when the run ends before it).
    """
    failed = _run_row(run_dir, ZHOU_COLUMNS)
    if failed is not None:
        failed["spacing_mm"] = 1e3 * spacing_of(run_dir)
        return failed
    probes = io.read_csv(run_dir / "probes.csv")
    t, p = probes["time"], probes["P.pressure"]
    scale = np.sqrt(GRAVITY / zhou.COLUMN_HEIGHT)
    wet = np.flatnonzero(probes[f"{zhou.FRONT_GAUGE[0]}.height"] > 0.0)
    front = float(t[wet[0]]) if wet.size else float("nan")
    hit = impact(t, p, zhou.COLUMN_HEIGHT)
    window = (t * scale >= PLATEAU[0]) & (t * scale <= PLATEAU[1])
    rgh = DENSITY * GRAVITY * zhou.COLUMN_HEIGHT
    return {"spacing_mm": 1e3 * spacing_of(run_dir), "front_arrival_s": front,
            "front_arrival_tstar": front * scale, "peak_time_s": hit["peak_time_s"],
            "peak_tstar": hit["peak_time_s"] * scale, "peak_pa": hit["peak_pa"],
            "peak_rgh": hit["peak_rgh"],
            "plateau_rgh": float(np.mean(p[window])) / rgh if window.any() else float("nan"),
            **_counts(run_dir)}


def analyze_zhou(folders: dict[str, Path], out: Path, reduced: bool = False) -> list[Path]:
    """Series CSVs, dimensionless pressure and height plots, and the table of zhou-1999."""
    table = _write_table({label: zhou_row(d) for label, d in folders.items()}, out,
                         "table_zhou", ZHOU_COLUMNS)
    ok = {label: d for label, d in folders.items() if failure(d) is None}
    if not ok:
        return table
    scale = np.sqrt(GRAVITY / zhou.COLUMN_HEIGHT)
    rgh = DENSITY * GRAVITY * zhou.COLUMN_HEIGHT
    files: list[Path] = []
    pressure, heights = {}, {name: {} for name in zhou.GAUGES}
    for label, run_dir in ok.items():
        probes = io.read_csv(run_dir / "probes.csv")
        t = probes["time"]
        series = {"time": t, "pressure": probes["P.pressure"],
                  **{name: probes[f"{name}.height"] for name in zhou.GAUGES}}
        path = out / f"series_{label}.csv"
        io.write_csv(path, series, header_comment=(
            "time (s); pressure (Pa) on the right wall, 0.09 m sensor centred 0.16 m above "
            "the floor; H495, H992: water height (m) at 0.495 m and 0.992 m from the wall"))
        files.append(path)
        pressure[label] = (t * scale, series["pressure"] / rgh)
        for name in zhou.GAUGES:
            heights[name][label] = (t * scale, series[name] / zhou.COLUMN_HEIGHT)
    styles = {label: {"color": COLORS[label.split("-")[0]],
                      "ls": "-" if label.endswith("l10") else "--"} for label in folders}
    title = "Zhou et al. (1999) dam break, H = 0.6 m"
    files += [
        plot_panels([("p / rho g H at the sensor", pressure)], "t sqrt(g/H)",
                    out / "zhou_pressure.png", styles, title + ": wall sensor 0.16 m"),
        plot_panels([(f"h/H, {d:g} m from the wall", heights[name])
                     for name, d in zhou.GAUGES.items()], "t sqrt(g/H)",
                    out / "zhou_heights.png", styles, title + ": height gauges"),
    ]
    return files + table
