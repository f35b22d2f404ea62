"""Benchmark of the full semi-implicit step on the dam break (issue 5).

Prints, for each particle count and thread count: particle-steps per second
(all particles counted), the time per phase per step, PPE iterations and peak
memory. Compilation is excluded (warm-up steps run first); each size runs in a
fresh process (see :mod:`mpsflow.bench`), the same code as ``mpsflow bench``. With
``--repeat`` the runs go in rounds (every size and thread count once a round), and
the thread speed-up of each size is given from the fastest runs and as the median of
the rounds' paired ratios.

    python benchmarks/bench_step.py                                 # 5k, 20k, 100k; 1 thread
    python benchmarks/bench_step.py --sizes 10000 30000 100000 300000 1000000 --threads 1 2
    python benchmarks/bench_step.py --sizes 20000 --preconditioner jacobi --json out.json
    python benchmarks/bench_step.py --sizes 20000 --threads 1 2 --repeat 3    # best, median,
                                                          # paired thread speed-ups
    python benchmarks/bench_step.py --checkpoint results/dam-break/checkpoint.npz  # flowing

A run from rest flatters the step (the first steps of a dam break are a lattice at
rest); ``--checkpoint`` continues a saved run instead, e.g. the checkpoint of
``mpsflow run dam-break --set particles.target_count=20000 --set time.end_time=0.2``.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from mpsflow import bench
from mpsflow.io import atomic_path, atomic_write_text
from mpsflow.pressure import PRECONDITIONERS


def scaling_exponent(rows: list[dict[str, Any]]) -> float:
    """Least-squares slope b of log(time per step) = a + b log(particles) over ``rows``."""
    n = np.log([r["particles"] for r in rows])
    t = np.log([r["ms_per_step"] for r in rows])
    return float(np.polyfit(n, t, 1)[0]) if len(rows) >= 2 else float("nan")


def plot_scaling(rows: list[dict[str, Any]], path: Any) -> None:
    """Log-log plot of the time per step (total and PPE solve) against particles, per thread
    count, with the fitted exponent of each line, written as PNG to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    for threads in sorted({r["threads"] for r in rows}):
        sel = sorted((r for r in rows if r["threads"] == threads), key=lambda r: r["particles"])
        n = np.array([r["particles"] for r in sel])
        ax.loglog(n, [r["ms_per_step"] for r in sel], "o-",
                  label=f"step, {threads} thread(s): N^{scaling_exponent(sel):.2f}")
        ax.loglog(n, [r["phase_ms_per_step"]["solve"] for r in sel], "s--", ms=4,
                  label=f"PPE solve, {threads} thread(s)")
    n_ref = np.array([min(r["particles"] for r in rows), max(r["particles"] for r in rows)])
    t0 = min(r["ms_per_step"] for r in rows)
    ax.loglog(n_ref, t0 * n_ref / n_ref[0], ":", color="gray", label="N^1")
    ax.set_xlabel("particles N")
    ax.set_ylabel("time per step (ms)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(bench.DEFAULT_SIZES))
    parser.add_argument("--threads", type=int, nargs="+", default=[1])
    parser.add_argument("--steps", type=int, default=40, help="timed steps per size")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    parser.add_argument("--repeat", type=int, default=1,
                        help="rounds: runs per size and thread count (fresh processes, "
                        "interleaved); best and median")
    parser.add_argument("--source", default=None,
                        help="a source term in the paper's scheme; default: the default scheme")
    parser.add_argument("--preconditioner", default="amg", choices=PRECONDITIONERS)
    parser.add_argument("--sort-interval", type=int, default=100,
                        help="numerics.sort_interval (0: no Morton sorting)")
    parser.add_argument("--rtol", type=float, default=1e-8)
    parser.add_argument("--json", dest="json_path", default=None, help="write results as JSON")
    parser.add_argument("--plot", default=None, help="write the log-log scaling plot (PNG)")
    parser.add_argument("--checkpoint", default=None,
                        help="continue this checkpoint instead of starting from rest (--sizes, "
                        "--source and the solver options are then the checkpoint's)")
    args = parser.parse_args()
    if args.checkpoint:
        args.sizes = [0]
    overrides = {"solver.preconditioner": args.preconditioner, "solver.rtol": args.rtol,
                 "numerics.sort_interval": args.sort_interval}
    print(f"dam break, {args.source or 'default scheme'}, {args.preconditioner}, "
          f"rtol {args.rtol:g}; {bench.machine()}", flush=True)

    def report(r: dict) -> None:
        print(f"{r['particles']:>9} particles, {r['threads']} thread(s): {r['ms_per_step']:.2f} "
              f"ms/step, {r['particle_steps_per_second']:,.0f} particle-steps/s", flush=True)

    rows = bench.bench_rounds(args.sizes, args.threads, args.repeat, on_run=report,
                              steps=args.steps, warmup=args.warmup, source=args.source,
                              overrides=overrides, checkpoint=args.checkpoint)
    print(bench.markdown_table(rows))
    for line in bench.speedup_lines(rows):
        print(line)
    for threads in args.threads:
        sel = [r for r in rows if r["threads"] == threads]
        if len(sel) < 2:
            continue
        print(f"{threads} thread(s): time per step ~ N^{scaling_exponent(sel):.3f} "
              f"over N = {sel[0]['particles']}..{sel[-1]['particles']}")
    if args.plot:
        plot_scaling(rows, args.plot)
    if args.json_path:
        atomic_write_text(args.json_path, json.dumps(
            {"machine": bench.machine(), "settings": overrides, "rows": rows,
             "speedups": bench.thread_speedups(rows)}, indent=1))


if __name__ == "__main__":
    main()
