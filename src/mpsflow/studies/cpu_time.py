"""The paper's Table 1: CPU time of 10 time steps per source term and particle count.

The paper times 10 steps of each formula on one core of a Xeon E5-2680 v2
(equations.md section 15; its numbers were not recovered). Here every source
term runs the Hu & Kashiwagi dam break at each particle count with one numba
thread and with all cores; each measurement is :func:`mpsflow.bench.bench_step`
in a fresh process (compilation and the first AMG hierarchy excluded by warm-up
steps). The time of 10 steps is the mean over ``steps`` timed steps times 10,
so whatever AMG and neighbour-list rebuilds fall into the timed steps count at their
rate (the first steps from rest have few or none: ``docs/performance.md``, "Two
states"). A finished measurement is kept as JSON in ``rows/`` and not
repeated when the study is run again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .. import io
from ..bench import bench_isolated, machine
from ..integrator import PHASES
from .hydrostatic import SOURCES
from .runner import ProgressHook


def _plan(reduced: bool) -> dict[str, Any]:
    cores = os.cpu_count() or 1
    if reduced:
        return {"sizes": (500,), "threads": (1,), "steps": 10, "warmup": 2}
    return {"sizes": (5000, 12000, 20000, 50000), "threads": tuple(sorted({1, cores})),
            "steps": 40, "warmup": 5}


def run_cpu_time(out: Path, reduced: bool = False, workers: int | None = None,
                 progress: ProgressHook | None = None) -> list[Path]:
    """Measure every (threads, size, source) of the plan, then write the tables.

    ``workers`` is ignored: measurements run one at a time so that they do not
    compete for the cores they time.
    """
    plan = _plan(reduced)
    rows_dir = out / "rows"
    rows_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(t, n, s) for t in plan["threads"] for n in plan["sizes"] for s in SOURCES]
    rows = []
    for done, (threads, size, source) in enumerate(jobs):
        label = f"{source}-n{size}-t{threads}"
        path = rows_dir / f"{label}.json"
        settings = {"steps": plan["steps"], "warmup": plan["warmup"]}
        row = json.loads(path.read_text()) if path.exists() else None
        if row is None or row.get("settings") != settings:
            row = bench_isolated(size, threads, source=source, **settings)
            row["settings"] = settings
            io.atomic_write_text(path, json.dumps(row, indent=1))
        rows.append(row)
        if progress is not None:
            progress(done + 1, len(jobs), label)
    return write_tables(rows, out)


def write_tables(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """Table 1 as Markdown (seconds per 10 steps) and CSV (with every phase)."""
    lines = [f"CPU time of 10 dam-break steps (s); {machine()}.", "",
             "| particles | threads | " + " | ".join(SOURCES) + " | wall, " + " | wall, ".join(
                 SOURCES) + " |", "|" + "---|" * (2 + 2 * len(SOURCES))]
    keyed = {(r["threads"], r["particles"], r["source"]): r for r in rows}
    for threads, particles in sorted({(r["threads"], r["particles"]) for r in rows}):
        cpu = [keyed.get((threads, particles, s)) for s in SOURCES]
        cells = [f"{10e-3 * r['cpu_ms_per_step']:.3f}" if r else "" for r in cpu]
        cells += [f"{10e-3 * r['ms_per_step']:.3f}" if r else "" for r in cpu]
        lines.append(f"| {particles} | {threads} | " + " | ".join(cells) + " |")
    lines += ["", "Time per phase (ms per step):", ""]
    lines += ["| particles | threads | source | " + " | ".join(PHASES) + " | other | PPE it |",
              "|" + "---|" * (5 + len(PHASES))]
    for r in rows:
        lines.append(f"| {r['particles']} | {r['threads']} | {r['source']} | "
                     + " | ".join(f"{r['phase_ms_per_step'][p]:.2f}" for p in PHASES)
                     + f" | {r['other_ms_per_step']:.2f} | {r['ppe_iterations_mean']:.1f} |")
    md = out / "table_cpu_time.md"
    io.atomic_write_text(md, "\n".join(lines) + "\n")
    columns: dict[str, np.ndarray] = {
        key: np.array([r[key] for r in rows])
        for key in ("particles", "threads", "source", "ms_per_step", "cpu_ms_per_step",
                    "particle_steps_per_second", "ppe_iterations_mean", "peak_rss_mb")}
    columns["cpu_s_per_10_steps"] = np.array([10e-3 * r["cpu_ms_per_step"] for r in rows])
    columns["wall_s_per_10_steps"] = np.array([10e-3 * r["ms_per_step"] for r in rows])
    for p in PHASES:
        columns[f"{p}_ms"] = np.array([r["phase_ms_per_step"][p] for r in rows])
    csv = out / "table_cpu_time.csv"
    io.write_csv(csv, columns)
    return [md, csv]
