"""Dam-break validation studies.

* ``martin-moyce``: surge front of the collapsing column (Koshizuka & Oka 1996
  set-up, L = 0.146 m) for each source term at three resolutions, against the
  experiment of Martin & Moyce (1952): Z/L over t sqrt(2g/L), and the RMS
  relative deviation from the measured points before the front reaches the
  far wall (Z < 3.8 L).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .. import io
from ..cases.martin_moyce import COLUMN_WIDTH, surge_front
from ..particles import FLUID
from .hydrostatic import COLORS, SOURCES, _frames, _plt, spacing_of
from .runner import RunSpec

GRAVITY: float = 9.81
#: Fronts are compared while Z/L is below this (the tank's far wall is at Z/L = 4).
MAX_FRONT: float = 3.8


def experiment() -> dict[str, np.ndarray]:
    """Martin & Moyce (1952) surge-front points (n^2 = 2), both column sizes."""
    path = resources.files("mpsflow") / "data" / "martin_moyce_1952_surge_front.csv"
    with resources.as_file(path) as p:
        return io.read_csv(p)


def martin_moyce_specs(reduced: bool = False) -> list[RunSpec]:
    """Every source term at three resolutions (L/l0 = 15, 25, 40; reduced: 8 and 12)."""
    divisions = (8, 12) if reduced else (15, 25, 40)
    end = 0.18 if reduced else 0.3
    return [RunSpec(f"{src}-L{n}", "martin-moyce",
                    {"particles.spacing": COLUMN_WIDTH / n, "numerics.source": src,
                     "time.end_time": end})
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
