"""Study runner: a set of runs executed in parallel, cached and resumable.

A study is a list of :class:`RunSpec` (a built-in case plus overrides, under a
label) and an analysis that turns the finished runs into figures and tables.
Each run gets its own results folder ``<out>/runs/<label>``. A run counts as
finished when that folder holds ``summary.json`` and a ``config.toml`` equal to
the one the spec resolves to now; finished runs are skipped, so rerunning a
study only runs what is missing or changed, and an interrupted study resumes.
Runs go to a process pool (one numba thread per process, one process per core).
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import tomllib
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..cases import case_config
from ..config import to_dict
from ..simulation import Simulation, resolve_config


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: built-in ``case`` with dotted-key ``overrides``, stored as ``label``."""

    label: str
    case: str
    overrides: dict[str, Any] = field(default_factory=dict)

    def resolved(self) -> dict[str, Any]:
        """The fully resolved configuration this run will use (as plain data)."""
        return to_dict(resolve_config(case_config(self.case, dict(self.overrides))))


def is_finished(spec: RunSpec, run_dir: Path) -> bool:
    """True when ``run_dir`` holds a completed run of exactly this configuration."""
    summary, config = run_dir / "summary.json", run_dir / "config.toml"
    if not (summary.exists() and config.exists()):
        return False
    try:
        return tomllib.loads(config.read_text()) == spec.resolved()
    except (OSError, tomllib.TOMLDecodeError):
        return False


def _init_worker() -> None:
    import numba

    numba.set_num_threads(1)


def execute(spec: RunSpec, run_dir: str) -> str:
    """Run one spec into ``run_dir`` (replacing an unfinished run there); return the label."""
    path = Path(run_dir)
    if path.exists():
        shutil.rmtree(path)
    sim = Simulation(case_config(spec.case, dict(spec.overrides)))
    sim.run(out_dir=path)
    return spec.label


ProgressHook = Callable[[int, int, str], None]


def run_all(specs: Sequence[RunSpec], out_dir: str | Path, workers: int | None = None,
            progress: ProgressHook | None = None) -> dict[str, Path]:
    """Run every unfinished spec (in parallel) and return the folder of each label.

    ``progress(done, total, label)`` is called after every finished run
    (including those skipped because they were already finished).
    """
    out = Path(out_dir)
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"study run labels must be unique: {labels}")
    folders = {s.label: out / "runs" / s.label for s in specs}
    todo = [s for s in specs if not is_finished(s, folders[s.label])]
    done = len(specs) - len(todo)
    if progress:
        progress(done, len(specs), "")
    if not todo:
        return folders
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo)))
    if workers == 1:
        _init_worker()
        for spec in todo:
            execute(spec, str(folders[spec.label]))
            done += 1
            if progress:
                progress(done, len(specs), spec.label)
        return folders
    # spawn, not fork: forking a process whose OpenMP runtime is running is unsafe
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                             mp_context=context) as pool:
        pending = {pool.submit(execute, s, str(folders[s.label])) for s in todo}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                label = fut.result()
                done += 1
                if progress:
                    progress(done, len(specs), label)
    return folders
