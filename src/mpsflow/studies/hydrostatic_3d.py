"""``hydrostatic-3d``: the 3D tank at rest at two resolutions (issue 25, item 2).

The ``hydrostatic-3d`` case (water 0.36 x 0.36 x 0.48 m, the 2D tank on a square base)
in the default scheme, to 2 s at l0 = 20 and 12 mm (the reduced CI version: 40 mm,
0.3 s). Per run it measures the pressure at P (on the vertical centre line, 0.1 H above
the floor) against rho g (H_top - z_P), H_top = H - l0/2 as in 2D (equations.md
section 15), over SETTLE-end: the error of the mean, the standard deviation and the
noise index (:func:`.metrics.noise_index`); the particles that ever went through a
wall (``summary.json``); the kinetic energy of the fluid at the end (from the last
frame), and the cost per step. Target: |error of the mean| <= 1 % and no particle
through a wall.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .. import io
from ..cases.hydrostatic import HEIGHT, PROBE_P_3D
from ..particles import FLUID
from . import metrics
from .hydrostatic import DENSITY, GRAVITY, SETTLE, _frames, _plt, spacing_of, write_table
from .runner import RunSpec, failure

#: Particle spacings (m) of the full study and of the reduced one.
SPACINGS: tuple[float, ...] = (0.02, 0.012)
REDUCED_SPACINGS: tuple[float, ...] = (0.04,)
#: The target: |error of the mean pressure at P| (%).
ERROR_TARGET_PCT: float = 1.0

COLUMNS: dict[str, str] = {
    "particles": "particles", "fluid": "fluid", "spacing_mm": "l0 (mm)",
    "mean_p": "mean p_P (Pa)", "exact_p": "exact (Pa)", "mean_error_pct": "error of mean (%)",
    "std_p": "std p_P (Pa)", "noise_index_p": "noise index p_P (Pa)",
    "kinetic_energy_j": "fluid kinetic energy at end (J)", "through_wall": "through walls",
    "lost": "lost", "ms_per_step": "ms per step", "status": "status",
}


def specs(reduced: bool = False) -> list[RunSpec]:
    """One run per spacing, labelled ``l<mm>``."""
    end = 0.3 if reduced else 2.0
    return [RunSpec(f"l{round(1e3 * s)}", "hydrostatic-3d",
                    {"particles.spacing": s, "time.end_time": end,
                     "output.frame_interval": 0.1, "output.probe_interval": 0.001})
            for s in (REDUCED_SPACINGS if reduced else SPACINGS)]


def exact_at_probe(spacing: float) -> float:
    """rho g (H - l0/2 - z_P) (Pa)."""
    return DENSITY * GRAVITY * (HEIGHT - 0.5 * spacing - PROBE_P_3D[2])


def run_row(run_dir: Path) -> dict[str, Any]:
    """Table row of one run (:data:`COLUMNS`); a failed run has NaNs and its error."""
    l0 = spacing_of(run_dir)
    error = failure(run_dir)
    if error is not None:
        return {**{k: float("nan") for k in COLUMNS}, "spacing_mm": 1e3 * l0,
                "status": "failed: " + error}
    summary = json.loads((run_dir / "summary.json").read_text())
    probes = io.read_csv(run_dir / "probes.csv")
    settled = probes["time"] > SETTLE
    t, p = probes["time"][settled], probes["P.pressure"][settled]
    exact = exact_at_probe(l0)
    last = io.read_frame(_frames(run_dir)[-1][1])
    fluid = last["kind"] == FLUID
    mass = DENSITY * l0**3
    speed2 = np.sum(last["velocity"][fluid] ** 2, axis=1)
    counts = summary["particles_initial"]
    return {
        "particles": counts["fluid"] + counts["wall"] + counts["dummy"],
        "fluid": counts["fluid"], "spacing_mm": 1e3 * l0,
        "mean_p": float(np.mean(p)), "exact_p": exact,
        "mean_error_pct": 100.0 * (float(np.mean(p)) - exact) / exact,
        "std_p": float(np.std(p)), "noise_index_p": metrics.noise_index(t, p),
        "kinetic_energy_j": float(0.5 * mass * np.sum(speed2)),
        "through_wall": summary["particles_through_walls"]["ever"],
        "lost": summary["particles_lost"],
        "ms_per_step": 1e3 * summary["wall_time"] / max(summary["steps"], 1),
        "status": "ok",
    }


def plot_pressure(folders: dict[str, Path], out: Path) -> Path:
    """p_P / rho g (H_top - z_P) against time, one line per resolution."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for run_dir in folders.values():
        if failure(run_dir) is not None:
            continue
        probes = io.read_csv(run_dir / "probes.csv")
        ax.plot(probes["time"], probes["P.pressure"] / exact_at_probe(spacing_of(run_dir)),
                lw=0.7, label=f"l0 = {1e3 * spacing_of(run_dir):.0f} mm")
    for bound in (1 - ERROR_TARGET_PCT / 100, 1 + ERROR_TARGET_PCT / 100):
        ax.axhline(bound, color="k", ls=":", lw=0.7)
    ax.axvline(SETTLE, color="0.6", lw=0.7)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("p_P / rho g (H_top - z_P)")
    ax.set_title("hydrostatic-3d: pressure at P (dotted: the +-1 % target)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "hydrostatic_3d_pressure.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def analyze(folders: dict[str, Path], out: Path, reduced: bool = False) -> list[Path]:
    """The table ``table_hydrostatic_3d`` (.md, .csv) and the pressure figure."""
    rows = {label: run_row(run_dir) for label, run_dir in folders.items()}
    return [*write_table(rows, out, "table_hydrostatic_3d", COLUMNS),
            plot_pressure(folders, out)]
