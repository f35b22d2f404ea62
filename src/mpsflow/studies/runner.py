"""Study runner: a set of runs executed in parallel, cached and resumable.

A study is a list of :class:`RunSpec` (a built-in case plus overrides, under a
label) and an analysis that turns the finished runs into figures and tables.
Each run gets its own results folder ``<out>/runs/<label>``. A run counts as
finished when that folder holds ``summary.json`` and a ``config.toml`` equal to
the one the spec resolves to now; finished runs are skipped, so rerunning a
study only runs what is missing or changed, and an interrupted study resumes: a
run that was cut off continues from its latest checkpoint.
Runs go to a process pool (one numba thread per process, one process per core), or to
the workers of a dask.distributed cluster (:mod:`.cluster`), which share :func:`plan`
and :func:`execute`.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import threading
import time
import tomllib
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import io
from ..cases import case_config
from ..checkpoint import CHECKPOINT_NAME, stored_config
from ..config import ConfigError, to_dict, validate_config
from ..memory import keep_freed_memory
from ..simulation import Simulation, SimulationError, resolve_config


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: built-in ``case`` with dotted-key ``overrides``, stored as ``label``."""

    label: str
    case: str
    overrides: dict[str, Any] = field(default_factory=dict)

    def resolved(self) -> dict[str, Any]:
        """The fully resolved configuration this run will use (as plain data)."""
        return to_dict(resolve_config(case_config(self.case, dict(self.overrides))))


#: Written instead of summary.json when a run stopped on a SimulationError (e.g. blew up).
FAILED_MARKER: str = "failed.json"


def failure(run_dir: Path) -> str | None:
    """The error message of a run that failed, or None."""
    path = run_dir / FAILED_MARKER
    if not path.exists():
        return None
    return str(json.loads(path.read_text())["error"])


def is_finished(spec: RunSpec, run_dir: Path) -> bool:
    """True when ``run_dir`` holds a completed (or definitively failed) run of this configuration.

    A run that stopped on a SimulationError is a result too (the configuration is
    unstable) and is not rerun.
    """
    summary, config = run_dir / "summary.json", run_dir / "config.toml"
    if not config.exists():
        return False
    if not (run_dir / FAILED_MARKER).exists():
        if not summary.exists():
            return False
        try:  # an interrupted run also writes a summary; only a completed one counts
            if json.loads(summary.read_text()).get("status", "completed") != "completed":
                return False
        except (OSError, ValueError):
            return False
    return _same_config(spec, run_dir)


def exit_with_parent(parent: int, poll: float = 2.0) -> None:
    """Block until the process ``parent`` is no longer this process's parent, then exit.

    Run in a daemon thread of every study worker: a study killed outright (SIGKILL, or a
    SIGTERM to the study process alone) would otherwise leave its workers computing.
    Results are written atomically and runs resume from their checkpoints, so an abrupt
    exit loses at most the steps since the last checkpoint.
    """
    while os.getppid() == parent:
        time.sleep(poll)
    os._exit(1)


def _init_worker(pool_worker: bool = True) -> None:
    import numba

    numba.set_num_threads(1)
    if pool_worker:  # a process of the study's own: keep freed memory as the CLI does
        keep_freed_memory()
        threading.Thread(target=exit_with_parent, args=(os.getppid(),), daemon=True).start()


def _same_config(spec: RunSpec, run_dir: Path) -> bool:
    """True when ``run_dir/config.toml`` is the configuration of ``spec``.

    Compared as validated configurations, the stored one completed as the version that
    wrote it ran (:func:`mpsflow.checkpoint.stored_config`), without the keys that do not
    change a resolved run.
    """
    try:
        stored = to_dict(validate_config(stored_config(
            tomllib.loads((run_dir / "config.toml").read_text()))))
    except (OSError, tomllib.TOMLDecodeError, ConfigError):
        return False
    return _run_defining(stored) == _run_defining(spec.resolved())


def _run_defining(resolved: dict[str, Any]) -> dict[str, Any]:
    """``resolved`` without ``time.dt_max_per_spacing``, which its explicit dt_max makes
    irrelevant to the run."""
    time = {k: v for k, v in resolved["time"].items() if k != "dt_max_per_spacing"}
    return {**resolved, "time": time}


def _resumable(spec: RunSpec, run_dir: Path) -> Simulation | None:
    """The interrupted run of ``spec`` in ``run_dir``, ready to continue, or None."""
    if not (run_dir / CHECKPOINT_NAME).exists() or not _same_config(spec, run_dir):
        return None
    try:
        return Simulation.resume(run_dir)
    except ConfigError:  # an unreadable or foreign checkpoint: start again
        return None


def execute(spec: RunSpec, run_dir: str) -> str:
    """Run one spec into ``run_dir`` and return its label.

    An interrupted run of the same configuration there (killed, or stopped by a signal)
    continues from its latest checkpoint; anything else there is replaced.
    """
    path = Path(run_dir)
    sim = _resumable(spec, path)
    if sim is None:
        if path.exists():
            shutil.rmtree(path)
        sim = Simulation(case_config(spec.case, dict(spec.overrides)))
    try:
        sim.run(out_dir=path)
    except SimulationError as exc:
        io.write_json(path / FAILED_MARKER, {"error": str(exc), "time": sim.time,
                                             "step": sim.step_count})
    return spec.label


#: ``progress(done, total, label)``: runs finished of all, and the label of the last one.
ProgressHook = Callable[[int, int, str], None]
#: ``running(n)``: the number of runs computing now, called whenever it changes.
RunningHook = Callable[[int], None]


def plan(specs: Sequence[RunSpec], out_dir: str | Path, progress: ProgressHook | None = None
         ) -> tuple[dict[str, Path], list[RunSpec]]:
    """The folder ``<out_dir>/runs/<label>`` of each label, and the specs not finished there;
    ``progress(finished, total, "")`` is told the count before any run starts.

    Raises ValueError when two specs share a label.
    """
    out = Path(out_dir)
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"study run labels must be unique: {labels}")
    folders = {s.label: out / "runs" / s.label for s in specs}
    todo = [s for s in specs if not is_finished(s, folders[s.label])]
    if progress:
        progress(len(specs) - len(todo), len(specs), "")
    return folders, todo


def run_all(specs: Sequence[RunSpec], out_dir: str | Path, workers: int | None = None,
            progress: ProgressHook | None = None, running: RunningHook | None = None
            ) -> dict[str, Path]:
    """Run every unfinished spec in a pool of ``workers`` processes; the folder of each label.

    ``progress(done, total, label)`` is called after every finished run
    (including those skipped because they were already finished), ``running(n)`` with
    the runs in progress: min(workers, runs not finished), as the pool runs that many.
    """
    folders, todo = plan(specs, out_dir, progress)
    if not todo:
        return folders
    done = len(specs) - len(todo)
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo)))
    if workers == 1:
        _init_worker(pool_worker=False)
        if running:
            running(1)
        for spec in todo:
            execute(spec, str(folders[spec.label]))
            done += 1
            if progress:
                progress(done, len(specs), spec.label)
        if running:
            running(0)
        return folders
    # spawn, not fork: forking a process whose OpenMP runtime is running is unsafe
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                             mp_context=context) as pool:
        pending = {pool.submit(execute, s, str(folders[s.label])) for s in todo}
        while pending:
            if running:
                running(min(workers, len(pending)))
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                label = fut.result()
                done += 1
                if progress:
                    progress(done, len(specs), label)
    if running:
        running(0)
    return folders
