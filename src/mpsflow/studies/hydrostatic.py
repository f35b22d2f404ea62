"""The paper's hydrostatic studies (its Figures 2-6) and a sensitivity study.

* ``hydrostatic-formulas``: pnd, bdaf, ddaf, sdaf at the base resolution
  (l0 = 6 mm, 5872 particles): divergence and pressure at P against time
  (Figs 2-3), pressure-field snapshots (Fig 4), and a table per formula.
* ``hydrostatic-resolution``: particle counts from about 1000 to 16000,
  including the paper's 1132, 5872 and 12392 (Figs 5-6).
* ``hydrostatic-sensitivity``: the formulas under each density model, two
  kernel widths, three dt_max, and SDAF paired with the SPH symmetric pressure
  gradient (an alternative reading of the paper's "Newton's second law with two
  particles"), ranked by the same metrics.

Nothing here is tuned to make a formula win: every run uses the paper's scheme
(:data:`mpsflow.config.PAPER_SCHEME`, equations.md section 15) except the one
parameter a study varies.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .. import io
from ..cases.hydrostatic import HEIGHT, PROBE_P, WIDTH
from ..config import PAPER_SCHEME
from ..particles import FLUID, WALL
from . import metrics
from .runner import RunSpec, failure

SOURCES: tuple[str, ...] = ("pnd", "bdaf", "ddaf", "sdaf")
COLORS: dict[str, str] = {"pnd": "tab:gray", "bdaf": "tab:red", "ddaf": "tab:blue",
                          "sdaf": "tab:green"}
#: Statistics are taken after this settling time (s), equations.md section 15.
SETTLE: float = 0.2
GRAVITY: float = 9.81
DENSITY: float = 1000.0


def _scale(reduced: bool) -> dict[str, Any]:
    """Resolution and duration of the full study and of its reduced (CI) version."""
    if reduced:
        return {"spacing": 0.03, "end_time": 0.3, "frame_interval": 0.1,
                "counts": (300, 500), "snapshot_times": (0.1, 0.3)}
    return {"spacing": 0.006, "end_time": 1.0, "frame_interval": 0.05,
            "counts": (1132, 2000, 5872, 8192, 12392, 16000),
            "snapshot_times": (0.25, 0.5, 1.0)}


def _base(spacing_or_count: dict[str, Any], end_time: float, frame_interval: float,
          **extra: Any) -> dict[str, Any]:
    out = {"time.end_time": end_time, "output.frame_interval": frame_interval,
           "output.probe_interval": 0.001}
    out.update(spacing_or_count)
    out.update(extra)
    return out


def _paper(spacing_or_count: dict[str, Any], end_time: float, frame_interval: float,
           **extra: Any) -> dict[str, Any]:
    """:func:`_base` in the paper's scheme (:data:`mpsflow.config.PAPER_SCHEME`)."""
    return _base({**PAPER_SCHEME, **spacing_or_count}, end_time, frame_interval, **extra)


def formulas_specs(reduced: bool = False) -> list[RunSpec]:
    """Runs of hydrostatic-formulas: one per source term at the base resolution."""
    sc = _scale(reduced)
    return [RunSpec(src, "hydrostatic", _paper({"particles.spacing": sc["spacing"]},
                                               sc["end_time"], sc["frame_interval"],
                                               **{"numerics.source": src}))
            for src in SOURCES]


def resolution_specs(reduced: bool = False) -> list[RunSpec]:
    """Runs of hydrostatic-resolution: every source at every particle count."""
    sc = _scale(reduced)
    return [RunSpec(f"{src}-n{count}", "hydrostatic",
                    _paper({"particles.target_count": count}, sc["end_time"],
                           sc["end_time"] / 2, **{"numerics.source": src}))
            for count in sc["counts"] for src in SOURCES]


#: One-factor-at-a-time variations around the defaults (label -> overrides).
def _variants(spacing: float) -> dict[str, dict[str, Any]]:
    dt_default = PAPER_SCHEME["time.dt_max_per_spacing"] * spacing
    return {
        "default": {},
        "density-constant": {"numerics.density_model": "constant"},
        "density-pnd": {"numerics.density_model": "pnd"},
        "h1.6": {"numerics.smoothing_length": 1.6},
        "dt-x0.5": {"time.dt_max": 0.5 * dt_default},
        "dt-x4": {"time.dt_max": 4.0 * dt_default},
    }


def sensitivity_specs(reduced: bool = False) -> list[RunSpec]:
    """Runs of hydrostatic-sensitivity: every source under every variant, plus SDAF + SPH grad."""
    sc = _scale(reduced)
    spacing = 0.03 if reduced else 0.012
    specs = []
    for name, extra in _variants(spacing).items():
        for src in SOURCES:
            specs.append(RunSpec(f"{src}-{name}", "hydrostatic",
                                 _paper({"particles.spacing": spacing},
                                        sc["end_time"], sc["end_time"] / 2,
                                        **{"numerics.source": src}, **extra)))
        specs.append(RunSpec(f"sdaf+sphgrad-{name}", "hydrostatic",
                             _paper({"particles.spacing": spacing},
                                    sc["end_time"], sc["end_time"] / 2,
                                    **{"numerics.source": "sdaf", "numerics.gradient": "sph"},
                                    **extra)))
    return specs


# ---------------------------------------------------------------------------
# analysis


def _frames(run_dir: Path) -> list[tuple[float, Path]]:
    import xml.etree.ElementTree as ET

    root = ET.parse(run_dir / "run.pvd").getroot()
    return [(float(d.get("timestep")), run_dir / d.get("file"))
            for d in root.iter("DataSet")]


def _frame_at(run_dir: Path, time: float) -> tuple[float, dict[str, np.ndarray]]:
    frames = _frames(run_dir)
    t, path = min(frames, key=lambda f: abs(f[0] - time))
    return t, io.read_frame(path)


def spacing_of(run_dir: Path) -> float:
    """Particle spacing l0 of a finished run, from its resolved configuration."""
    import tomllib

    return float(tomllib.loads((run_dir / "config.toml").read_text())["particles"]["spacing"])


def run_metrics(run_dir: Path) -> dict[str, Any]:
    """Table row of one hydrostatic run: pressure and divergence statistics at P and the field.

    A run that failed gets NaN metrics and its error message as ``status``.
    """
    import json

    error = failure(run_dir)
    if error is not None:
        row: dict[str, Any] = {k: float("nan") for k in TABLE_COLUMNS}
        row["spacing_mm"] = 1e3 * spacing_of(run_dir)
        row["status"] = "failed: " + error
        return row
    summary = json.loads((run_dir / "summary.json").read_text())
    l0 = spacing_of(run_dir)
    top = HEIGHT - 0.5 * l0
    exact = DENSITY * GRAVITY * (top - PROBE_P[1])
    probes = io.read_csv(run_dir / "probes.csv")
    t = probes["time"]
    settled = t > SETTLE
    p, div = probes["P.pressure"][settled], probes["P.divergence"][settled]
    heights, field_rms, through = [], [], 0
    for ft, path in _frames(run_dir):
        if ft <= SETTLE:
            continue
        frame = io.read_frame(path)
        fluid = frame["kind"] == FLUID
        x, y = frame["points"][fluid, 0], frame["points"][fluid, 1]
        heights.append(metrics.surface_height(x, y, 0.1 * WIDTH, 0.9 * WIDTH, 2 * l0))
        field_rms.append(metrics.field_noise(y, frame["pressure"][fluid], top, DENSITY, GRAVITY))
        through = int(np.sum((x < -0.5 * l0) | (x > WIDTH + 0.5 * l0) | (y < -0.5 * l0)))
    return {
        "particles": summary["particles_initial"]["fluid"] + summary["particles_initial"]["wall"]
        + summary["particles_initial"]["dummy"],
        "spacing_mm": 1e3 * l0,
        "mean_p": float(np.mean(p)),
        "std_p": float(np.std(p)),
        "exact_p": exact,
        "mean_error_pct": 100.0 * (float(np.mean(p)) - exact) / exact,
        "average_error_pct": 100.0 * metrics.average_error(p, exact),
        "noise_index_p": metrics.noise_index(t[settled], p),
        "rms_divergence": float(np.sqrt(np.mean(div**2))),
        "noise_index_div": metrics.noise_index(t[settled], div),
        "field_noise_pct": 100.0 * float(np.mean(field_rms)) / (DENSITY * GRAVITY * HEIGHT)
        if field_rms else float("nan"),
        "surface_rise_mm": 1e3 * (float(np.mean(heights)) - top) if heights else float("nan"),
        "lost": summary["particles_lost"],
        "through_wall": through,
        "wall_time_s": summary["wall_time"],
        "status": "ok",
    }


TABLE_COLUMNS: dict[str, str] = {
    "particles": "particles",
    "spacing_mm": "l0 (mm)",
    "mean_p": "mean p_P (Pa)",
    "std_p": "std p_P (Pa)",
    "exact_p": "exact (Pa)",
    "mean_error_pct": "error of mean (%)",
    "average_error_pct": "average error (%)",
    "noise_index_p": "noise index p_P (Pa)",
    "rms_divergence": "RMS div_P (1/s)",
    "noise_index_div": "noise index div_P (1/s)",
    "field_noise_pct": "field noise (% rho g H)",
    "surface_rise_mm": "surface rise (mm)",
    "lost": "lost",
    "through_wall": "through wall",
    "wall_time_s": "wall time (s)",
    "status": "status",
}


def write_table(rows: dict[str, dict[str, Any]], out: Path, stem: str,
                columns: dict[str, str] = TABLE_COLUMNS) -> list[Path]:
    """Write ``rows`` (label -> metrics) as Markdown and CSV tables of ``columns`` (key -> head)."""
    keys = list(columns)
    lines = ["| run | " + " | ".join(columns[k] for k in keys) + " |",
             "|---" * (len(keys) + 1) + "|"]
    for label, row in rows.items():
        cells = []
        for k in keys:
            v = row[k]
            cells.append(f"{v:.0f}" if isinstance(v, float) and abs(v) >= 100
                         else f"{v:.3g}" if isinstance(v, float) else str(v))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    md, csv = out / f"{stem}.md", out / f"{stem}.csv"
    io.atomic_write_text(md, "\n".join(lines) + "\n")
    io.write_csv(csv, {"run": np.array(list(rows)),
                       **{k: np.array([r[k] for r in rows.values()]) for k in keys}})
    return [md, csv]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_series(folders: dict[str, Path], column: str, ylabel: str, out: Path,
                exact: float | None = None) -> Path:
    """Time series of one probe column, one panel per run, shared time axis (paper Figs 2, 3).

    Separate panels keep a noisy run (the pnd source) from flattening the others.
    """
    plt = _plt()
    fig, axes = plt.subplots(len(folders), 1, figsize=(7, 1.6 * len(folders) + 0.8),
                             sharex=True, squeeze=False)
    for ax, (label, run_dir) in zip(axes[:, 0], folders.items(), strict=True):
        probes = io.read_csv(run_dir / "probes.csv")
        ax.plot(probes["time"], probes[column], lw=0.7, label=label,
                color=COLORS.get(label.split("-")[0]))
        if exact is not None:
            ax.axhline(exact, color="k", ls="--", lw=0.8, label="rho g (H_top - y_P)")
        ax.set_ylabel(ylabel, fontsize=7)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_snapshots(grid: list[list[tuple[str, Path, float]]], out: Path, vmax: float,
                   title: str, width: float = WIDTH, top: float = 0.6,
                   panel: tuple[float, float] = (2.2, 2.9), surface: bool = True) -> Path:
    """Particles coloured by pressure, one colour scale for all panels (paper Figs 4, 6, 10).

    ``grid`` holds rows of panels (label, run folder, time); each panel shows the frame
    nearest that time in x from 0 to ``width`` and y up to ``top`` (m, plus 4 l0 of wall),
    wall particles in grey and, with ``surface``, the surface height as a red line.
    ``panel`` is the size of one panel (inches).
    """
    plt = _plt()
    nrow, ncol = len(grid), max(len(r) for r in grid)
    fig, axes = plt.subplots(nrow, ncol, figsize=(panel[0] * ncol + 1.0, panel[1] * nrow),
                             squeeze=False)
    scatter = None
    for r, row in enumerate(grid):
        for c, (label, run_dir, time) in enumerate(row):
            ax = axes[r][c]
            t, frame = _frame_at(run_dir, time)
            pts, kind = frame["points"], frame["kind"]
            fluid = kind == FLUID
            l0 = spacing_of(run_dir)
            ax.set_xlim(-4 * l0, width + 4 * l0)
            ax.set_ylim(-4 * l0, top)
            ax.set_aspect("equal")
            fig.canvas.draw()
            width_pt = ax.get_window_extent().width * 72.0 / fig.dpi
            size = (0.9 * width_pt * l0 / (width + 8 * l0)) ** 2  # one particle diameter
            ax.scatter(pts[kind == WALL, 0], pts[kind == WALL, 1], s=size, c="0.6", marker="s",
                       lw=0)
            scatter = ax.scatter(pts[fluid, 0], pts[fluid, 1], s=size, c=frame["pressure"][fluid],
                                 cmap="viridis", vmin=0.0, vmax=vmax, lw=0)
            if surface:
                height = metrics.surface_height(pts[fluid, 0], pts[fluid, 1], 0.1 * WIDTH,
                                                0.9 * WIDTH, 2 * l0)
                ax.axhline(height, color="r", lw=0.6)
                ax.set_title(f"{label}, t = {t:.2f} s\nsurface {1e3 * height:.1f} mm",
                             fontsize=7)
            else:
                ax.set_title(f"{label}, t = {t:.2f} s", fontsize=7)
            ax.set_xticks([])
            ax.set_yticks([])
        for c in range(len(row), ncol):
            axes[r][c].set_visible(False)
    fig.suptitle(title, fontsize=9)
    if scatter is not None:
        fig.colorbar(scatter, ax=axes, shrink=0.7, label="pressure (Pa)")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def analyze_formulas(folders: dict[str, Path], out: Path, reduced: bool = False) -> list[Path]:
    """Figures 2-4 and the per-formula table of hydrostatic-formulas."""
    sc = _scale(reduced)
    l0 = spacing_of(next(iter(folders.values())))
    exact = DENSITY * GRAVITY * (HEIGHT - 0.5 * l0 - PROBE_P[1])
    files = [
        plot_series(folders, "P.divergence", "divergence at P (1/s)",
                    out / "fig2_divergence_at_P.png"),
        plot_series(folders, "P.pressure", "pressure at P (Pa)", out / "fig3_pressure_at_P.png",
                    exact=exact),
        plot_snapshots([[(label, d, time) for label, d in folders.items()]
                        for time in sc["snapshot_times"]], out / "fig4_pressure_fields.png",
                       DENSITY * GRAVITY * HEIGHT,
                       f"hydrostatic tank, l0 = {1e3 * l0:g} mm; red line: surface height"),
    ]
    files += write_table({label: run_metrics(d) for label, d in folders.items()}, out,
                         "table_formulas")
    return files


def analyze_resolution(folders: dict[str, Path], out: Path, reduced: bool = False) -> list[Path]:
    """Figure 5 (average pressure error against particle number), Figure 6 and the table."""
    rows = {label: run_metrics(d) for label, d in folders.items()}
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for src in SOURCES:
        pts = sorted((r["particles"], r["average_error_pct"]) for label, r in rows.items()
                     if label.split("-")[0] == src)
        ax.plot(*zip(*pts, strict=True), "o-", label=src, color=COLORS[src])
    ax.set_xlabel("particles (fluid + wall + dummy)")
    ax.set_ylabel("average pressure error at P (%)")
    ax.set_xscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig5 = out / "fig5_error_vs_particles.png"
    fig.savefig(fig5, dpi=110)
    plt.close(fig)
    sc = _scale(reduced)
    shown = [c for c in sc["counts"] if c in (1132, 5872, 12392)] or list(sc["counts"])
    grid = [[(f"{src}, n={n}", folders[f"{src}-n{n}"], sc["end_time"]) for src in SOURCES]
            for n in shown]
    fig6 = plot_snapshots(grid, out / "fig6_fields_by_resolution.png",
                          DENSITY * GRAVITY * HEIGHT, "pressure fields at the end time")
    return [fig5, fig6, *write_table(rows, out, "table_resolution")]


def analyze_sensitivity(folders: dict[str, Path], out: Path, reduced: bool = False
                        ) -> list[Path]:
    """Table of every variant and a ranking (by average error and by noise) per variant."""
    rows = {label: run_metrics(d) for label, d in folders.items()}
    files = write_table(rows, out, "table_sensitivity")
    variants: dict[str, dict[str, dict[str, Any]]] = {}
    for label, row in rows.items():
        source, variant = label.split("-", 1)
        variants.setdefault(variant, {})[source] = row
    failed_note = {v: [s for s, r in by.items() if r["status"] != "ok"]
                   for v, by in variants.items()}
    lines = ["| variant | ranking by average error (best first) | ranking by noise index "
             "of p_P | paper's ranking (sdaf < ddaf < bdaf) reproduced? |", "|---|---|---|---|"]
    for variant, by_source in variants.items():
        ok = {s: r for s, r in by_source.items() if r["status"] == "ok"}
        by_err = sorted(ok, key=lambda s: ok[s]["average_error_pct"])
        by_noise = sorted(ok, key=lambda s: ok[s]["noise_index_p"])
        paper = [s for s in by_err if s in ("bdaf", "ddaf", "sdaf")] == ["sdaf", "ddaf", "bdaf"]
        failed = f" (failed: {', '.join(failed_note[variant])})" if failed_note[variant] else ""
        lines.append(f"| {variant}{failed} | {' < '.join(by_err)} | {' < '.join(by_noise)} | "
                     f"{'yes' if paper else 'no'} |")
    ranking = out / "ranking_sensitivity.md"
    io.atomic_write_text(ranking, "\n".join(lines) + "\n")
    return [*files, ranking]
