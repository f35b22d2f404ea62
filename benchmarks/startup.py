"""Start-up time of ``mpsflow run dam-break``: warm (numba cache filled) and cold (empty cache).

Each measurement is the wall time of the command line running the default case
for two time steps (import, configuration, particles, neighbour search, the
first PPE with its AMG hierarchy, the first frame written), in a fresh process.
The cold run points ``NUMBA_CACHE_DIR`` at an empty folder, so every kernel is
compiled, as on the first run after installation.

    python benchmarks/startup.py            # 1 cold + 3 warm runs
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time


def run_once(out: str, cache_dir: str | None) -> float:
    """Wall seconds of one two-step ``mpsflow run dam-break`` into ``out``."""
    env = dict(os.environ)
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
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cold = run_once(os.path.join(tmp, "cold"), os.path.join(tmp, "numba-cache"))
        warm = [run_once(os.path.join(tmp, f"warm{k}"), None) for k in range(args.warm_runs)]
    print(f"cold start (empty numba cache): {cold:.1f} s")
    print(f"warm start: {min(warm):.2f} s (best of {len(warm)}; all: "
          + ", ".join(f"{w:.2f}" for w in warm) + ")")


if __name__ == "__main__":
    main()
