"""Same-process A/B of the dam-break step: a baseline source tree against this one, step by step.

The shared machines drift in speed by up to 2x within minutes (docs/performance.md), so
runs in separate processes, even alternated, compare time windows as much as code. This
script imports the baseline's package under another name (``mpsflow_baseline``) beside
``mpsflow`` in one process, builds the same case in both and alternates single steps
(baseline then this tree, then the other way round, and so on). Each step of one runs
next to a step of the other, so the drift cancels in the paired per-step ratios. It
prints, for the whole step and each phase, the median time of both and the median of
the paired ratios with a bootstrap 95 % interval, and how far the two pressure fields
are apart at the end.

    git worktree add --detach /tmp/base <rev>
    python benchmarks/ab_step.py /tmp/base/src --size 20000 --threads 1
    python benchmarks/ab_step.py /tmp/base/src --threads 2 --json ab.json
    python benchmarks/ab_step.py /tmp/base/src --checkpoint flow/checkpoint.npz --steps 100
    python benchmarks/ab_step.py --threads 2 --baseline-threads 1   # this tree, thread speed-up
    python benchmarks/ab_step.py --baseline-set numerics.source=ddaf ... --warmup-time 0.3

Without a baseline tree both simulations run this tree's code; with
``--baseline-threads`` the baseline steps run on that many threads (numba's thread count
is set before each step), which measures the thread speed-up the same way. ``--set`` and
``--baseline-set`` give each side its own configuration overrides (KEY=VALUE, repeatable),
which compares two schemes of one tree; ``--warmup-time`` steps each into the flowing
phase first (to the same simulated time, whatever their dt).

The baseline copy (imports renamed) is kept in a folder of the system's temporary
directory named after the baseline's path, so that numba's cache of its kernels
survives between invocations; only files whose text changed are rewritten, and the
cached kernels of either package are cleared when its sources changed
(:func:`mpsflow.compiled.clear_stale_cache`, as the command line does). Both run with
:func:`mpsflow.memory.keep_freed_memory`, as under the command line.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np

BASELINE = "mpsflow_baseline"


def baseline_copy(src: Path) -> Path:
    """Copy ``src``/mpsflow to a package named :data:`BASELINE`; return the folder holding it."""
    package = src / "mpsflow"
    if not (package / "__init__.py").exists():
        raise SystemExit(f"error: {src} holds no mpsflow package (give a tree's src folder)")
    tag = hashlib.sha256(str(package.resolve()).encode()).hexdigest()[:12]
    root = Path(tempfile.gettempdir()) / f"mpsflow-ab-{tag}"
    rename = re.compile(r"\b(from|import) mpsflow\b")
    for path in package.rglob("*"):
        if "__pycache__" in path.parts or not path.is_file():
            continue
        target = root / BASELINE / path.relative_to(package)
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".py":
            text = rename.sub(rf"\1 {BASELINE}", path.read_text())
            if not target.exists() or target.read_text() != text:
                target.write_text(text)
        elif not target.exists() or target.read_bytes() != path.read_bytes():
            target.write_bytes(path.read_bytes())
    return root


def make_simulation(package: str, size: int, checkpoint: str | None, warmup: int,
                    overrides: list[str], warmup_time: float = 0.0) -> Any:
    """The dam break at ``size`` particles with ``overrides`` (or the checkpoint's state) in
    ``package``, warmed up by ``warmup`` steps and at least to ``warmup_time``."""
    simulation = importlib.import_module(f"{package}.simulation")
    if checkpoint is not None:
        sim = simulation.Simulation.from_checkpoint(checkpoint)
    else:
        cases = importlib.import_module(f"{package}.cases")
        sim = simulation.Simulation(cases.case_config(
            "dam-break", [f"particles.target_count={size}", *overrides]))
    for _ in range(warmup):
        sim.step()
    while sim.time < warmup_time:
        sim.step()
    return sim


def timed_step(sim: Any) -> dict[str, float]:
    """One step of ``sim``: wall time, the time of each phase and the rest ("other"), in ms."""
    before = dict(sim.timer.seconds)
    start = time.perf_counter()
    sim.step()
    wall = time.perf_counter() - start
    times = {name: 1e3 * (value - before.get(name, 0.0))
             for name, value in sim.timer.seconds.items()}
    times["step"] = 1e3 * wall
    times["other"] = times["step"] - sum(v for k, v in times.items() if k != "step")
    return times


def paired_ratios(old: np.ndarray, new: np.ndarray, rng: np.random.Generator,
                  draws: int = 2000) -> dict[str, Any]:
    """The median of the per-step ratios new/old and the ratio of the totals, each with a
    bootstrap 95 % interval (the steps resampled in pairs). The median is the steadier
    figure; the totals count the rare expensive steps (a neighbour-list rebuild, an AMG
    build) at their rate."""
    ratios = new / old
    picks = rng.integers(0, ratios.size, size=(draws, ratios.size))
    medians = np.median(ratios[picks], axis=1)
    totals = new[picks].sum(axis=1) / old[picks].sum(axis=1)
    return {"median": float(np.median(ratios)),
            "median_95": [float(np.percentile(medians, 2.5)),
                          float(np.percentile(medians, 97.5))],
            "total": float(new.sum() / old.sum()),
            "total_95": [float(np.percentile(totals, 2.5)), float(np.percentile(totals, 97.5))]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("baseline_src", type=Path, nargs="?", default=None,
                        help="the baseline tree's src folder (default: this tree)")
    parser.add_argument("--size", type=int, default=20000, help="particles (about)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--baseline-threads", type=int, default=None,
                        help="threads of the baseline's steps (default: --threads)")
    parser.add_argument("--steps", type=int, default=40, help="timed steps of each")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps of each first")
    parser.add_argument("--warmup-time", type=float, default=0.0,
                        help="untimed steps of each until this simulated time (s) first")
    parser.add_argument("--checkpoint", default=None,
                        help="start both from this checkpoint instead (e.g. a flowing state)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="this tree's configuration override")
    parser.add_argument("--baseline-set", dest="baseline_overrides", action="append",
                        default=[], metavar="KEY=VALUE", help="the baseline's override")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args()
    if args.checkpoint and (args.overrides or args.baseline_overrides):
        raise SystemExit("error: --set/--baseline-set start from the case; drop --checkpoint")
    if args.baseline_src is None:
        args.baseline_src = Path(__file__).resolve().parents[1] / "src"
    from mpsflow.compiled import clear_stale_cache
    from mpsflow.memory import keep_freed_memory

    root = baseline_copy(args.baseline_src)
    clear_stale_cache()
    clear_stale_cache(root / BASELINE)
    keep_freed_memory()
    sys.path.insert(0, str(root))
    packages = (BASELINE, "mpsflow")
    threads = {BASELINE: args.baseline_threads or args.threads, "mpsflow": args.threads}
    overrides = {BASELINE: args.baseline_overrides, "mpsflow": args.overrides}
    sims = {}
    for p in packages:
        numba.set_num_threads(threads[p])
        sims[p] = make_simulation(p, args.size, args.checkpoint, args.warmup, overrides[p],
                                  args.warmup_time)
    rows: dict[str, list[dict[str, float]]] = {p: [] for p in packages}
    for k in range(args.steps):
        for p in (packages if k % 2 == 0 else packages[::-1]):
            numba.set_num_threads(threads[p])
            rows[p].append(timed_step(sims[p]))
    rng = np.random.default_rng(0)
    names = ["step"] + [n for n in rows["mpsflow"][0] if n != "step"]
    result: dict[str, Any] = {"particles": sims["mpsflow"].state.n, "threads": args.threads,
                              "baseline_threads": threads[BASELINE], "steps": args.steps,
                              "baseline": str(args.baseline_src),
                              "checkpoint": args.checkpoint, "overrides": args.overrides,
                              "baseline_overrides": args.baseline_overrides, "phases": {}}
    print(f"{result['particles']} particles, {args.steps} steps each, alternated; baseline "
          f"{args.baseline_src} on {threads[BASELINE]} thread(s), this tree on "
          f"{args.threads}")
    print(f"{'medians, ms':14s} {'baseline':>9s} {'this':>9s}   this/baseline: median of the "
          "per-step ratios (95 %); ratio of the means (95 %)")
    for name in names:
        old = np.array([r.get(name, 0.0) for r in rows[BASELINE]])
        new = np.array([r.get(name, 0.0) for r in rows["mpsflow"]])
        if old.min() <= 0.0:
            continue
        ratio = paired_ratios(old, new, rng)
        result["phases"][name] = {"baseline_ms": float(np.median(old)),
                                  "ms": float(np.median(new)),
                                  "baseline_mean_ms": float(old.mean()),
                                  "mean_ms": float(new.mean()), **ratio}
        (m0, m1), (t0, t1) = ratio["median_95"], ratio["total_95"]
        print(f"{name:14s} {np.median(old):9.3f} {np.median(new):9.3f}   "
              f"{ratio['median']:.4f} ({m0:.4f}-{m1:.4f}); {ratio['total']:.4f} "
              f"({t0:.4f}-{t1:.4f})")
    for p in packages:
        result[f"{p}_dt"] = float(sims[p].clock.dt)
    print(f"dt of the last step: baseline {sims[BASELINE].clock.dt:.4g} s, this "
          f"{sims['mpsflow'].clock.dt:.4g} s (cost per simulated second: the step ratio "
          "times their inverse ratio)")
    old_p = sims[BASELINE].state.pressure
    new_p = sims["mpsflow"].state.pressure
    same = old_p.shape == new_p.shape
    gap = float(np.abs(old_p - new_p).max() / max(np.abs(old_p).max(), 1e-300)) if same else None
    result["pressure_max_relative_difference"] = gap
    print("pressure after the steps, max |this - baseline| / max |baseline|: "
          + (f"{gap:.3g}" if same else "particle counts differ"))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
