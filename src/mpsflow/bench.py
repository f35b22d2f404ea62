"""Throughput benchmark of the full semi-implicit step (used by ``mpsflow bench``,
``benchmarks/bench_step.py`` and the ``cpu-time`` study).

:func:`bench_step` builds a case at about ``size`` particles, runs ``warmup``
untimed steps (numba compilation, the first AMG hierarchy, a settled PPE warm
start), then times ``steps`` steps and reports, per step: wall time, CPU time of
the process, particle-steps per second (all particles, walls and dummies
included, as the reference codes count), the time of each phase of
:data:`~mpsflow.integrator.PHASES`, the mean PPE iterations, and the peak
resident memory of the process. With ``checkpoint`` the timed steps start from
a saved state instead of the case's initial one: the first steps of a dam break
start from a lattice at rest, which flatters every neighbour loop (the cut-off
tests of a lattice are perfectly predictable, and the PPE needs few iterations);
a checkpoint of the flowing phase measures what a run actually costs.

:func:`bench_isolated` runs one :func:`bench_step` in a fresh process, so that
the thread count is set before any parallel code runs and the peak memory
belongs to that size alone; ``baseline_rss_mb`` (the same process before the
case is built) gives the memory per particle. :func:`bench_rounds` measures several
sizes and thread counts in interleaved rounds, and :func:`thread_speedups` turns
them into speed-ups from paired runs: on a shared machine, whose speed drifts over
minutes, runs of one configuration after the other would compare different moments.
"""

from __future__ import annotations

import multiprocessing as mp
import platform
import resource
import statistics
import time
from collections.abc import Callable
from typing import Any

from .integrator import PHASES, PhaseTimer

#: Benchmarked sizes (particles) of ``mpsflow bench`` by default.
DEFAULT_SIZES: tuple[int, ...] = (5000, 20000, 100000)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_step(size: int, steps: int = 40, warmup: int = 5, case: str = "dam-break",
               source: str | None = None, overrides: dict[str, Any] | None = None,
               checkpoint: str | None = None) -> dict[str, Any]:
    """Time ``steps`` steps of ``case`` at about ``size`` particles after ``warmup`` steps.

    The case runs the default scheme, or with ``source`` that source term in the
    paper's scheme (:data:`mpsflow.config.PAPER_SCHEME`, as the paper's Table 1).
    ``overrides`` are dotted configuration keys (e.g. ``{"solver.preconditioner":
    "jacobi"}``). With ``checkpoint`` (a checkpoint file of ``mpsflow run``) the run
    continues from that state with its own configuration; ``size``, ``case``,
    ``source`` and ``overrides`` are then not used. Times are per step, in milliseconds.
    """
    import numba

    from .cases import case_config
    from .config import PAPER_SCHEME
    from .simulation import Simulation

    baseline = _peak_rss_mb()
    if checkpoint is not None:
        sim = Simulation.from_checkpoint(checkpoint)
        case = sim.config.name
    else:
        settings: dict[str, Any] = {"particles.target_count": size}
        if source is not None:
            settings.update({**PAPER_SCHEME, "numerics.source": source})
        settings.update(overrides or {})
        sim = Simulation(case_config(case, settings))
    for _ in range(warmup):
        sim.step()
    start_time = sim.time
    sim.timer = PhaseTimer()
    iterations = 0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        iterations += sim.step().iterations
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    phases = {name: 1e3 * sim.timer.seconds.get(name, 0.0) / steps for name in PHASES}
    peak = _peak_rss_mb()
    return {
        "case": case,
        "source": sim.config.numerics.source,
        "particles": sim.state.n,
        "fluid": sim.state.count(0),
        "spacing": sim.spacing,
        "threads": numba.get_num_threads(),
        "preconditioner": sim.config.solver.preconditioner,
        "rtol": sim.config.solver.rtol,
        "steps": steps,
        "start_time": start_time,
        "checkpoint": checkpoint,
        "ms_per_step": 1e3 * wall / steps,
        "cpu_ms_per_step": 1e3 * cpu / steps,
        "particle_steps_per_second": sim.state.n * steps / wall,
        "phase_ms_per_step": phases,
        "other_ms_per_step": 1e3 * wall / steps - sum(phases.values()),
        "ppe_iterations_mean": iterations / steps,
        "ppe_builds": sim.solver.preconditioner.builds,
        "peak_rss_mb": peak,
        "baseline_rss_mb": baseline,
        "bytes_per_particle": (peak - baseline) * 2**20 / sim.state.n,
    }


def _child(threads: int, kwargs: dict[str, Any]) -> dict[str, Any]:
    """:func:`bench_step` in the spawned process, set up as the command line sets up its
    own (``threads`` numba threads, :func:`~mpsflow.memory.keep_freed_memory`)."""
    import numba

    from .memory import keep_freed_memory

    numba.set_num_threads(threads)
    keep_freed_memory()
    return bench_step(**kwargs)


def _run_isolated(size: int, threads: int, kwargs: dict[str, Any]) -> dict[str, Any]:
    """One :func:`bench_step` in a fresh (spawned) process with ``threads`` numba threads."""
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(_child, (threads, {"size": size, **kwargs}))


def _best_of(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The fastest of ``runs`` (of one configuration), with ``ms_per_step_runs`` (every
    run, in order) and ``ms_per_step_median`` added; its memory is that of the run with
    the highest peak (``peak_rss_mb_runs``: every run's): the peak varies from run to
    run (heap fragmentation), and a peak is a bound only as its largest value."""
    best = dict(min(runs, key=lambda r: r["ms_per_step"]))
    best["ms_per_step_runs"] = [r["ms_per_step"] for r in runs]
    best["ms_per_step_median"] = statistics.median(best["ms_per_step_runs"])
    largest = max(runs, key=lambda r: r["peak_rss_mb"])
    for key in ("peak_rss_mb", "baseline_rss_mb", "bytes_per_particle"):
        best[key] = largest[key]
    best["peak_rss_mb_runs"] = [r["peak_rss_mb"] for r in runs]
    return best


def bench_isolated(size: int, threads: int, repeat: int = 1, **kwargs: Any) -> dict[str, Any]:
    """:func:`bench_step` in a fresh process with ``threads`` numba threads.

    With ``repeat`` > 1 the measurement is made that many times, each in its own
    process, and the fastest run is returned with ``ms_per_step_runs`` (every run)
    and ``ms_per_step_median`` added: on a shared machine the best of several runs
    is the steadiest estimate of what the code costs, the median of what a user sees.
    """
    return bench_rounds([size], [threads], repeat, **kwargs)[0]


def bench_rounds(sizes: list[int], threads: list[int], repeat: int = 1,
                 on_run: Callable[[dict[str, Any]], None] | None = None,
                 **kwargs: Any) -> list[dict[str, Any]]:
    """:func:`bench_step` for every size and thread count, each run in a fresh process,
    in ``repeat`` rounds: every round runs each size once per thread count, the thread
    counts one after the other, so the configurations compared share the moment.

    Returns a row per (threads, size), in that order: the fastest run, with
    ``ms_per_step_runs`` (one per round, in round order) and ``ms_per_step_median``.
    ``on_run`` is called with each run's result as it comes (progress reports).
    """
    if repeat < 1:
        raise ValueError(f"repeat must be at least 1, got {repeat}")
    runs: dict[tuple[int, int], list[dict[str, Any]]] = {(t, n): [] for t in threads
                                                          for n in sizes}
    for _ in range(repeat):
        for size in sizes:
            for n_threads in threads:
                run = _run_isolated(size, n_threads, kwargs)
                runs[(n_threads, size)].append(run)
                if on_run is not None:
                    on_run(run)
    return [_best_of(runs[key]) for key in runs]


def thread_speedups(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Speed-up of each thread count over the fewest threads measured, per size, from
    rows of :func:`bench_rounds`: ``best`` is the ratio of the fastest runs and
    ``paired_median`` the median over rounds of the ratio of the two runs of that round
    (neighbours in time; the median of the per-round ratios is what a drifting machine
    disturbs least). ``paired`` lists the per-round ratios.
    """
    out = []
    counts = sorted({r["threads"] for r in rows})
    for size in dict.fromkeys(r["particles"] for r in rows):
        by_threads = {r["threads"]: r for r in rows if r["particles"] == size}
        base = by_threads.get(counts[0])
        if base is None:
            continue
        for n_threads in counts[1:]:
            other = by_threads.get(n_threads)
            if other is None:
                continue
            paired = [a / b for a, b in zip(base["ms_per_step_runs"],
                                            other["ms_per_step_runs"], strict=False)]
            out.append({"particles": size, "threads": n_threads, "base_threads": counts[0],
                        "best": base["ms_per_step"] / other["ms_per_step"],
                        "paired_median": statistics.median(paired), "paired": paired})
    return out


def speedup_lines(rows: list[dict[str, Any]]) -> list[str]:
    """One line per :func:`thread_speedups` entry, for reports."""
    return [f"{s['particles']:>9} particles: {s['threads']} threads against "
            f"{s['base_threads']}: {s['best']:.2f}x (fastest runs), {s['paired_median']:.2f}x "
            f"(median of {len(s['paired'])} paired runs: "
            + ", ".join(f"{v:.2f}" for v in s["paired"]) + ")"
            for s in thread_speedups(rows)]


def machine() -> str:
    """A one-line description of this machine (processor, cores, Python, numba)."""
    import os

    import numba

    cpu = platform.processor() or platform.machine()
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"numba {numba.__version__}")


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Benchmark rows as a Markdown table (phase columns in ms per step, those of the
    fastest run when a row was repeated; memory columns those of its highest peak)."""
    head = ["particles", "threads", "source", "from t (s)", "ms/step", "particle-steps/s", "PPE it",
            *PHASES, "other", "peak RSS MB", "bytes/particle"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        runs = r.get("ms_per_step_runs", [r["ms_per_step"]])
        step = f"{r['ms_per_step']:.2f}"
        if len(runs) > 1:
            step += f" (best of {len(runs)}; median {r['ms_per_step_median']:.2f})"
        cells = [f"{r['particles']}", f"{r['threads']}", r["source"], f"{r['start_time']:.3f}",
                 step,
                 f"{r['particle_steps_per_second']:,.0f}", f"{r['ppe_iterations_mean']:.1f}",
                 *(f"{r['phase_ms_per_step'][p]:.2f}" for p in PHASES),
                 f"{r['other_ms_per_step']:.2f}", f"{r['peak_rss_mb']:.0f}",
                 f"{r['bytes_per_particle']:,.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
