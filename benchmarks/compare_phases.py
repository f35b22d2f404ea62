"""Per-phase cost of the dam-break step, best of several blocks: for A/B comparisons.

Builds the dam break at ``--size`` particles, runs ``--warmup`` steps, then
``--blocks`` blocks of ``--steps`` steps and prints, for every phase and for the
whole step, the fastest block's time per step (ms). The best of several blocks
is steadier than a mean on a shared machine. To compare two commits, interleave
runs of their source trees in fresh processes:

    git worktree add --detach /tmp/old HEAD~1
    for i in 1 2 3; do for src in /tmp/old/src src; do
        PYTHONPATH=$src NUMBA_NUM_THREADS=1 python benchmarks/compare_phases.py
    done; done
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import mpsflow
from mpsflow.cases import case_config
from mpsflow.config import PAPER_SCHEME
from mpsflow.integrator import PhaseTimer
from mpsflow.simulation import Simulation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=20000, help="particles (about)")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    parser.add_argument("--blocks", type=int, default=5, help="timed blocks")
    parser.add_argument("--steps", type=int, default=20, help="steps per block")
    parser.add_argument("--source", default=None,
                        help="a source term in the paper's scheme; default: the default scheme")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override, e.g. numerics.neighbor_skin=0.3")
    parser.add_argument("--checkpoint", default=None,
                        help="start from this checkpoint (e.g. a flowing state) instead of "
                        "the initial state; --size, --source and --set are then ignored")
    args = parser.parse_args()
    if args.checkpoint:
        sim = Simulation.from_checkpoint(args.checkpoint)
    else:
        overrides = {"particles.target_count": args.size}
        if args.source is not None:
            overrides.update({**PAPER_SCHEME, "numerics.source": args.source})
        overrides.update(item.split("=", 1) for item in args.overrides)
        sim = Simulation(case_config("dam-break", overrides))
    for _ in range(args.warmup):
        sim.step()
    best: dict[str, float] = {}
    rebuilds = 0
    for _ in range(args.blocks):
        sim.timer = PhaseTimer()
        start = time.perf_counter()
        for _ in range(args.steps):
            rebuilds += sim.step().rebuilt
        wall = time.perf_counter() - start
        for name, seconds in {**sim.timer.seconds, "step": wall}.items():
            best[name] = min(best.get(name, float("inf")), 1e3 * seconds / args.steps)
    tree = Path(mpsflow.__file__).resolve().parents[1]
    print(tree, " ".join(args.overrides), " ".join(f"{k} {v:.2f}" for k, v in best.items()),
          f"rebuilds {rebuilds}", flush=True)


if __name__ == "__main__":
    main()
