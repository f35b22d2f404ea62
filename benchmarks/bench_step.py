"""Benchmark of the full semi-implicit step on the dam break.

Prints, for each particle count: particle-steps per second (all particles
counted), the time per phase per step, PPE iterations and peak memory.
Compilation is excluded (warm-up steps run first).

    python benchmarks/bench_step.py                      # 5k, 20k, 100k particles
    python benchmarks/bench_step.py --sizes 5000 --threads 1 --json out.json
    python benchmarks/bench_step.py --preconditioner amg --source ddaf
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import time

import numba

from mpsflow.cases import dam_break
from mpsflow.integrator import PHASES, PhaseTimer


def bench(size: int, steps: int, warmup: int, source: str, preconditioner: str,
          rtol: float) -> dict:
    """Time ``steps`` dam-break steps at about ``size`` particles after ``warmup`` steps."""
    sim = dam_break(source=source, particles__target_count=size,
                    solver__preconditioner=preconditioner, solver__rtol=rtol)
    for _ in range(warmup):
        sim.step()
    sim.timer = PhaseTimer()
    iterations = 0
    start = time.perf_counter()
    for _ in range(steps):
        iterations += sim.step().iterations
    wall = time.perf_counter() - start
    per_step = {name: 1e3 * sim.timer.seconds.get(name, 0.0) / steps for name in PHASES}
    return {
        "particles": sim.state.n,
        "fluid": sim.state.count(0),
        "spacing": sim.spacing,
        "steps": steps,
        "ms_per_step": 1e3 * wall / steps,
        "particle_steps_per_second": sim.state.n * steps / wall,
        "phase_ms_per_step": per_step,
        "ppe_iterations_mean": iterations / steps,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5000, 20000, 100000])
    parser.add_argument("--steps", type=int, default=20, help="timed steps per size")
    parser.add_argument("--warmup", type=int, default=3, help="untimed steps (compilation)")
    parser.add_argument("--threads", type=int, default=numba.config.NUMBA_NUM_THREADS)
    parser.add_argument("--source", default="sdaf")
    parser.add_argument("--preconditioner", default="jacobi", choices=["jacobi", "amg", "none"])
    parser.add_argument("--rtol", type=float, default=1e-8)
    parser.add_argument("--json", dest="json_path", default=None, help="write results as JSON")
    args = parser.parse_args()
    numba.set_num_threads(args.threads)
    rows = [bench(n, args.steps, args.warmup, args.source, args.preconditioner, args.rtol)
            for n in args.sizes]
    head = f"{'particles':>10} {'ms/step':>9} {'p-steps/s':>11} {'PPE it':>7} " + " ".join(
        f"{p[:10]:>10}" for p in PHASES) + f" {'RSS MB':>7}"
    print(f"dam break, source {args.source}, {args.preconditioner}, rtol {args.rtol:g}, "
          f"{args.threads} thread(s), {platform.processor() or platform.machine()}")
    print("phase columns: ms per step")
    print(head)
    for r in rows:
        print(f"{r['particles']:>10} {r['ms_per_step']:>9.2f} "
              f"{r['particle_steps_per_second']:>11,.0f} {r['ppe_iterations_mean']:>7.1f} "
              + " ".join(f"{r['phase_ms_per_step'][p]:>10.2f}" for p in PHASES)
              + f" {r['peak_rss_mb']:>7.0f}")
    if args.json_path:
        meta = {"threads": args.threads, "source": args.source,
                "preconditioner": args.preconditioner, "rtol": args.rtol}
        with open(args.json_path, "w") as fh:
            json.dump({"meta": meta, "results": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
