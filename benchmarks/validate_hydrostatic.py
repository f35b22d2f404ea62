"""Hydrostatic tank: pressure at probe P per source term against rho g (H_top - y_P).

    python benchmarks/validate_hydrostatic.py --spacing 0.012 --end-time 1.0

Prints, per source term (in the paper's scheme), the time mean and standard deviation
of the kernel-averaged pressure at P after the settling time, the error of the mean, the
time mean of the relative error |p - exact| / exact (the "average pressure error" of
equations.md section 15), the free-surface height change, and particles lost or through a
wall.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import mpsflow.cases as cases
from mpsflow.cases.hydrostatic import HEIGHT, PROBE_P, exact_pressure
from mpsflow.config import PAPER_SCHEME
from mpsflow.particles import FLUID


def measure(source: str, spacing: float, end_time: float, settle: float,
            overrides: dict) -> dict:
    """Run the tank with one source term and return the statistics at P."""
    sim = cases.hydrostatic(spacing=spacing, end_time=end_time,
                            **{**PAPER_SCHEME, "numerics.source": source}, **overrides)
    start = time.perf_counter()
    result = sim.run()
    wall = time.perf_counter() - start
    t, p = result.probes["time"], result.probes["P.pressure"]
    settled = t > settle
    exact = exact_pressure(PROBE_P[1], spacing)
    fluid = sim.state.position[sim.state.kind == FLUID]
    top_row = np.sort(fluid[:, 1])[-int(round(0.36 / spacing)):]
    tank = sim.config.tank
    outside = ((fluid < np.asarray(tank.lower) - 0.5 * spacing).any(axis=1)
               | (fluid[:, 0] > tank.upper[0] + 0.5 * spacing))
    return {
        "source": source,
        "mean": float(p[settled].mean()),
        "std": float(p[settled].std()),
        "exact": exact,
        "mean_error": float((p[settled].mean() - exact) / exact),
        "average_error": float(np.mean(np.abs(p[settled] - exact)) / exact),
        "surface_change": float(top_row.mean() - (HEIGHT - 0.5 * spacing)),
        "lost": sim.lost,
        "through_wall": int(outside.sum()),
        "wall": wall,
        "pps": result.summary["particle_steps_per_second"],
        "iterations": result.summary["ppe_iterations_mean"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacing", type=float, default=0.012)
    parser.add_argument("--end-time", type=float, default=1.0)
    parser.add_argument("--settle", type=float, default=0.2, help="statistics after this (s)")
    parser.add_argument("--sources", nargs="+", default=["pnd", "bdaf", "ddaf", "sdaf"])
    parser.add_argument("--set", dest="settings", nargs="*", default=[],
                        help="extra overrides KEY=VALUE (e.g. time.dt_max=4.8e-4)")
    args = parser.parse_args()
    overrides = {}
    for item in args.settings:
        key, value = item.split("=", 1)
        overrides[key.replace(".", "__")] = float(value) if value[0].isdigit() else value
    print(f"hydrostatic tank, l0 = {args.spacing} m, t = {args.settle}-{args.end_time} s, "
          f"overrides {args.settings or 'none'}")
    print("| source | mean p_P (Pa) | std (Pa) | exact (Pa) | error of mean | average error "
          "| surface change (mm) | lost | through wall | wall time (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for source in args.sources:
        r = measure(source, args.spacing, args.end_time, args.settle, overrides)
        print(f"| {source} | {r['mean']:.0f} | {r['std']:.0f} | {r['exact']:.0f} | "
              f"{100 * r['mean_error']:+.2f} % | {100 * r['average_error']:.2f} % | "
              f"{1e3 * r['surface_change']:+.1f} | {r['lost']} | {r['through_wall']} | "
              f"{r['wall']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
