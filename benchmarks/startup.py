"""Start-up time of ``mpsflow run dam-break``: warm (numba cache filled) and cold (empty cache).

Each measurement is the wall time of the command line running the default case
for two time steps (import, configuration, particles, neighbour search, the
first PPE with its AMG hierarchy, the first frame written), in a fresh process.
A cold run points ``NUMBA_CACHE_DIR`` at an empty folder, so every kernel is
compiled, as on the first run after installation. Cold runs are made with the
background compile of :mod:`mpsflow.warmup` (the default) and without it
(``MPSFLOW_COMPILE_WORKER=0``), alternated.

    python benchmarks/startup.py                   # 1 cold pair + 3 warm runs
    python benchmarks/startup.py --cold-runs 2     # 2 cold pairs
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time


def run_once(out: str, cache_dir: str | None, worker: bool = True) -> float:
    """Wall seconds of one two-step ``mpsflow run dam-break`` into ``out``.

    ``cache_dir``: numba's cache folder (None: the default one); ``worker``: whether
    the background compile may start.
    """
    env = dict(os.environ, MPSFLOW_COMPILE_WORKER="1" if worker else "0")
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    cmd = [sys.executable, "-m", "mpsflow.cli", "run", "dam-break", "--set",
           "time.end_time=1e-4", "--out", out, "--overwrite", "--quiet"]
    start = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm-runs", type=int, default=3)
    parser.add_argument("--cold-runs", type=int, default=1,
                        help="cold runs with and without the background compile, alternated")
    args = parser.parse_args()
    cold: dict[bool, list[float]] = {True: [], False: []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.cold_runs):
            for worker in (True, False):
                cache = os.path.join(tmp, f"numba-cache-{k}-{worker}")
                cold[worker].append(run_once(os.path.join(tmp, "cold"), cache, worker))
        warm = [run_once(os.path.join(tmp, f"warm{k}"), None) for k in range(args.warm_runs)]
    for worker, label in ((True, "with"), (False, "without")):
        print(f"cold start (empty numba cache), {label} the background compile: "
              + ", ".join(f"{c:.1f}" for c in cold[worker]) + " s")
    print(f"warm start: {min(warm):.2f} s (best of {len(warm)}; all: "
          + ", ".join(f"{w:.2f}" for w in warm) + ")")


if __name__ == "__main__":
    main()
