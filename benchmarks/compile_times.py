"""Where a cold start's compile time goes: numba's compile events of two dam-break steps.

Run it with an empty cache folder so that every kernel is compiled:

    NUMBA_CACHE_DIR=$(mktemp -d) python benchmarks/compile_times.py

Prints the compile time of each function numba compiled (seconds, longest first;
nested compilations are included in their caller's time) and the total wall time.
"""

from __future__ import annotations

import argparse
import time

from numba.core import event


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--top", type=int, default=30, help="functions listed")
    args = parser.parse_args()
    start = time.perf_counter()
    with event.install_recorder("numba:compile") as recorder:
        from mpsflow.cases import case_config
        from mpsflow.simulation import Simulation

        sim = Simulation(case_config("dam-break", {}))
        for _ in range(2):
            sim.step()
    wall = time.perf_counter() - start
    opened: dict[tuple[int, str], float] = {}
    times: list[tuple[float, str]] = []
    for stamp, ev in recorder.buffer:
        dispatcher = ev.data["dispatcher"]
        key = (id(dispatcher), str(ev.data["args"]))
        if ev.is_start:
            opened[key] = stamp
        else:
            func = dispatcher.py_func
            times.append((stamp - opened.pop(key), f"{func.__module__}.{func.__qualname__}"))
    for seconds, name in sorted(times, reverse=True)[: args.top]:
        print(f"{seconds:6.2f} s  {name}")
    print(f"{len(times)} compilations; wall time of import, set-up and two steps: {wall:.1f} s")


if __name__ == "__main__":
    main()
