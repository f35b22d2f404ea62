"""A/B of :func:`mpsflow.memory.keep_freed_memory` (glibc's malloc keeps freed memory).

Each run is a fresh process (the setting is process-wide and cannot be undone) that
builds the dam break at about ``--size`` particles, runs ``--warmup`` untimed steps and
times ``--steps`` steps on ``--threads`` threads: wall time per step (best and median),
system time and minor page faults per step, and the process's peak resident memory.
Runs with and without the setting alternate, so that a drift of the machine's speed
falls on both; the table shows the best of ``--repeat`` runs of each.

    python benchmarks/keep_freed_memory.py --size 20000 --repeat 5
    python benchmarks/keep_freed_memory.py --size 1000000 --steps 4 --warmup 2 --repeat 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

_CHILD = """
import json, resource, statistics, sys, time
import numba
keep, size, steps, warmup, threads = sys.argv[1] == "1", *map(int, sys.argv[2:6])
numba.set_num_threads(threads)
from mpsflow.memory import keep_freed_memory
applied = keep_freed_memory() if keep else False
from mpsflow.cases import case_config
from mpsflow.simulation import Simulation
sim = Simulation(case_config("dam-break", {"particles.target_count": size}))
for _ in range(warmup):
    sim.step()
before = resource.getrusage(resource.RUSAGE_SELF)
times = []
for _ in range(steps):
    start = time.perf_counter()
    sim.step()
    times.append(time.perf_counter() - start)
after = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"applied": applied, "particles": sim.state.n,
                  "best_ms": 1e3 * min(times), "median_ms": 1e3 * statistics.median(times),
                  "sys_ms_per_step": 1e3 * (after.ru_stime - before.ru_stime) / steps,
                  "faults_per_step": (after.ru_minflt - before.ru_minflt) / steps,
                  "peak_rss_mb": after.ru_maxrss / 1024.0}))
"""


def run(keep: bool, args: argparse.Namespace) -> dict:
    """One child process's measurements (the setting on or off)."""
    env = dict(os.environ, MPSFLOW_KEEP_FREED_MEMORY="1" if keep else "0",
               MPSFLOW_COMPILE_WORKER="0")
    out = subprocess.run([sys.executable, "-c", _CHILD, "1" if keep else "0", str(args.size),
                          str(args.steps), str(args.warmup), str(args.threads)],
                         capture_output=True, text=True, env=env, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=20000)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    results: dict[bool, list[dict]] = {True: [], False: []}
    for k in range(args.repeat):
        for keep in ((True, False) if k % 2 == 0 else (False, True)):
            r = run(keep, args)
            results[keep].append(r)
            print(f"keep={keep!s:5} {r['particles']} particles: best {r['best_ms']:.1f} ms, "
                  f"median {r['median_ms']:.1f} ms, sys {r['sys_ms_per_step']:.1f} ms/step, "
                  f"{r['faults_per_step']:.0f} faults/step, peak {r['peak_rss_mb']:.0f} MB",
                  flush=True)
    for keep in (True, False):
        rs = results[keep]
        print(f"best of {len(rs)}, keep={keep}: step {min(r['best_ms'] for r in rs):.1f} ms "
              f"(median of medians {sorted(r['median_ms'] for r in rs)[len(rs) // 2]:.1f}), "
              f"sys {min(r['sys_ms_per_step'] for r in rs):.1f} ms/step, "
              f"peak {min(r['peak_rss_mb'] for r in rs):.0f} MB")
    ratio = (min(r["best_ms"] for r in results[True])
             / min(r["best_ms"] for r in results[False]))
    print(f"step time with/without: {ratio:.3f}")


if __name__ == "__main__":
    main()
