"""Studies: sets of runs plus the figures and tables made from them.

``STUDIES`` maps a study name to a :class:`Study`; :func:`run_study` runs the
unfinished runs of a study in parallel (see :mod:`.runner`: a process pool, or a
dask.distributed cluster, :mod:`.cluster`) and then its analysis, which writes PNG
figures and Markdown/CSV tables into the study folder.
A study that compares with measurements a user supplies (``read_experiment``)
takes the file as ``run_study(..., experiment=PATH)``; it is checked before any
run starts.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import cpu_time, dam_break, hydrostatic, hydrostatic_3d, schemes, spheric_test2
from .runner import ProgressHook, RunningHook, RunSpec, run_all

if TYPE_CHECKING:
    from distributed import Client


@dataclass(frozen=True)
class Study:
    """A named set of runs and the analysis of their results.

    ``analyze(folders, out, reduced)`` writes the figures and tables; a study with
    ``read_experiment`` (path -> measured columns, raising ConfigError) is called as
    ``analyze(folders, out, reduced, experiment=data)`` when a file is given.
    """

    name: str
    description: str
    specs: Callable[[bool], list[RunSpec]] | None = None
    analyze: Callable[..., list[Path]] | None = None
    read_experiment: Callable[[Path], dict[str, np.ndarray]] | None = None
    #: A study that is not a set of simulation runs (``cpu-time``: benchmarks) does all
    #: its work in ``run(out, reduced, workers, progress)``; it has no ``specs`` and
    #: ``analyze``.
    run: Callable[[Path, bool, int | None, ProgressHook | None], list[Path]] | None = None


STUDIES: dict[str, Study] = {
    "hydrostatic-formulas": Study(
        "hydrostatic-formulas",
        "pnd/bdaf/ddaf/sdaf at l0 = 6 mm: div and p at P, field snapshots, table (Figs 2-4)",
        hydrostatic.formulas_specs, hydrostatic.analyze_formulas),
    "hydrostatic-resolution": Study(
        "hydrostatic-resolution",
        "1132 to 16000 particles per formula: average error at P, fields (Figs 5-6)",
        hydrostatic.resolution_specs, hydrostatic.analyze_resolution),
    "hydrostatic-sensitivity": Study(
        "hydrostatic-sensitivity",
        "formulas under density models, kernel widths, dt_max, SDAF + SPH gradient",
        hydrostatic.sensitivity_specs, hydrostatic.analyze_sensitivity),
    "hydrostatic-3d": Study(
        "hydrostatic-3d",
        "the 3D tank at rest at l0 = 20 and 12 mm, 2 s: pressure at P against rho g h",
        hydrostatic_3d.specs, hydrostatic_3d.analyze),
    "martin-moyce": Study(
        "martin-moyce",
        "column collapse front against Martin & Moyce (1952), per formula and resolution",
        dam_break.martin_moyce_specs, dam_break.analyze_martin_moyce),
    "dam-break-formulas": Study(
        "dam-break-formulas",
        "Hu & Kashiwagi dam break, pnd/bdaf/ddaf/sdaf: p and source at A, fields (Figs 8-10); "
        "--experiment time,pressure CSV",
        dam_break.formulas_specs, dam_break.analyze_formulas, dam_break.read_pressure_experiment),
    "zhou-1999": Study(
        "zhou-1999",
        "Zhou et al. (1999) dam break at 20 and 10 mm: wall pressure, water heights, impact table",
        dam_break.zhou_specs, dam_break.analyze_zhou),
    "spheric-test2": Study(
        "spheric-test2",
        "MARIN 3D dam break (SPHERIC Test 2) at l0 = 40, 30, 20 mm, 6 s: heights H1-H4, "
        "pressures P1-P8 against the measurements, targets table",
        spheric_test2.specs, spheric_test2.analyze),
    "schemes": Study(
        "schemes",
        "every scheme (sources x operators x shifting x surface x walls, pruned) on the "
        "hydrostatic tank, dam breaks and Martin & Moyce, ranked against issue 24's targets",
        schemes.schemes_specs, schemes.analyze_schemes),
    "cpu-time": Study(
        "cpu-time",
        "CPU time of 10 dam-break steps per formula, 5k-50k particles, 1 thread and all cores "
        "(Table 1)",
        run=cpu_time.run_cpu_time),
}


def run_study(name: str, out_dir: str | Path, reduced: bool = False, workers: int | None = None,
              progress: ProgressHook | None = None, experiment: str | Path | None = None,
              cluster: Client | str | None = None, running: RunningHook | None = None
              ) -> list[Path]:
    """Run (or resume) study ``name`` into ``out_dir`` and write its figures and tables.

    ``experiment`` is a file of measured data for a study that takes one (e.g.
    ``dam-break-formulas``: CSV with columns time in s, pressure in Pa); it is read
    and checked before the runs start. The runs go to a pool of ``workers`` processes,
    or with ``cluster`` (a ``distributed.Client``, a scheduler address or ``local:N``) to
    that cluster's workers (:func:`.cluster.run_on_cluster`); ``progress`` and
    ``running`` as in :func:`.runner.run_all`. Raises ConfigError (one line) for an
    unknown study, a study that takes no experiment file, a bad file, ``workers`` with
    ``cluster``, or a cluster for a study that runs no simulations.
    """
    from ..config import ConfigError

    if name not in STUDIES:
        raise ConfigError(f"unknown study {name!r}; allowed: {', '.join(STUDIES)}")
    study = STUDIES[name]
    measured = None
    if experiment is not None:
        if study.read_experiment is None:
            takes = [s.name for s in STUDIES.values() if s.read_experiment is not None]
            raise ConfigError(f"--experiment: study {name!r} takes no experiment file; "
                              f"studies that do: {', '.join(takes)}")
        measured = study.read_experiment(Path(experiment))
    if cluster is not None:
        if workers is not None:
            raise ConfigError("workers sizes the process pool; a cluster's workers are its "
                              "own (local:N starts N)", cli="--workers sizes the process pool; "
                              "with --cluster the workers are the cluster's (local:N starts N)")
        if study.run is not None:
            raise ConfigError(f"study {name!r} measures this machine and runs only here, "
                              "without a cluster")
        from .cluster import require_distributed

        require_distributed()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if study.run is not None:
        return study.run(out, reduced, workers, progress)
    assert study.specs is not None and study.analyze is not None
    if cluster is None:
        folders = run_all(study.specs(reduced), out, workers=workers, progress=progress,
                          running=running)
    else:
        from .cluster import run_on_cluster

        folders = run_on_cluster(study.specs(reduced), out, cluster, progress=progress,
                                 running=running)
    if measured is None:
        return study.analyze(folders, out, reduced)
    return study.analyze(folders, out, reduced, experiment=measured)


__all__ = ["STUDIES", "Study", "RunSpec", "run_all", "run_study"]
