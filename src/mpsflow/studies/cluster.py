"""A study's runs as tasks on a dask.distributed cluster (the optional ``cluster`` extra).

:func:`run_on_cluster` is :func:`.runner.run_all` with the process pool replaced by the
workers of a dask scheduler: each unfinished run (:func:`.runner.plan`) is one task that
calls :func:`.runner.execute`, so a finished run is skipped by its resolved
configuration, a cut-off run continues from its checkpoint and a run stopped by a health
check is recorded (``failed.json``) and not retried.

Results live in the study folder, which every worker must see at the same absolute
path (a shared file system): a run writes its checkpoints there as it goes, so when a
worker dies the scheduler hands the task to another worker and the run continues from
its last checkpoint; shipping results back to the client would lose everything since
the run began with the worker. The client writes a token into the folder and every
worker checks it before its first run (:func:`worker_problem`); a worker that cannot see
it, or has more than one thread (two runs in one process would share numba's threads),
is refused in one line. The figures and tables are made by the client from the run
folders, as after a pool run.
"""

from __future__ import annotations

import logging
import os
import re
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

from .. import io
from ..config import ConfigError
from ..memory import keep_freed_memory
from .runner import ProgressHook, RunningHook, RunSpec, _init_worker, execute, plan

if TYPE_CHECKING:
    from distributed import Client, Future, Worker

#: The one line that says how to get the optional dependency.
INSTALL: str = 'pip install "mpsflow[cluster]"'
#: File in the study folder holding the client's token (every worker must read it).
TOKEN_NAME: str = ".mpsflow-cluster"
#: Seconds to wait for a scheduler to answer, and for its first worker to join.
CONNECT_TIMEOUT_S: float = 30.0
#: Seconds between looks at the futures (the running count is refreshed as often).
POLL_S: float = 1.0

_LOCAL = re.compile(r"local:(\d+)")


class WorkerRefusedError(RuntimeError):
    """Raised by a task on a worker that cannot take the study's runs (why: its message)."""


def require_distributed() -> ModuleType:
    """The ``distributed`` module; ConfigError naming the install command when it is missing."""
    try:
        import distributed
    except ImportError:
        raise ConfigError(f"a cluster needs dask.distributed, which is not installed: {INSTALL}",
                          cli=f"--cluster needs dask.distributed: {INSTALL}") from None
    return distributed


def local_workers(address: str) -> int | None:
    """N of ``local:N`` (a LocalCluster of N workers), None for a scheduler address.

    Raises ConfigError for ``local:`` followed by anything but a positive integer.
    """
    if not address.startswith("local:"):
        return None
    match = _LOCAL.fullmatch(address)
    if match is None or int(match.group(1)) < 1:
        raise ConfigError(f"cluster {address!r}: expected local:N with N >= 1 workers, "
                          "or a scheduler address such as tcp://host:8786")
    return int(match.group(1))


@contextmanager
def connect(cluster: Client | str) -> Iterator[Client]:
    """A client of ``cluster``: a Client as given (left open), ``local:N`` (a LocalCluster of N
    single-threaded worker processes on the loopback interface, shut down on exit) or a
    scheduler address (the client closed on exit)."""
    distributed = require_distributed()
    if not isinstance(cluster, str):
        yield cluster
        return
    count = local_workers(cluster)
    if count is not None:
        # no memory limit: the nanny would otherwise kill a large run the pool would finish
        with (distributed.LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None,
                                       memory_limit=0, silence_logs=logging.ERROR) as local,
              distributed.Client(local) as client):
            yield client
        return
    try:
        client = distributed.Client(cluster, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"cannot reach the dask scheduler at {cluster!r}: {exc}") from None
    with client:
        yield client


def worker_problem(study_dir: str, token: str, nthreads: int) -> str | None:
    """Why a worker with ``nthreads`` threads cannot take runs of the study in ``study_dir``
    (absolute) whose client wrote ``token``, or None when it can."""
    if nthreads != 1:
        return (f"has {nthreads} threads; study runs need single-threaded workers "
                "(dask worker ADDRESS --nthreads 1 --nworkers N)")
    try:
        seen = (Path(study_dir) / TOKEN_NAME).read_text()
    except OSError:
        seen = None
    if seen != token:
        return (f"cannot see the study folder {study_dir}: results live in a folder every "
                "worker sees at the same path (a shared file system)")
    if not os.access(study_dir, os.W_OK):
        return f"cannot write to the study folder {study_dir}"
    return None


def _check_worker(study_dir: str, token: str, dask_worker: Worker) -> str | None:
    """:func:`worker_problem` of the worker it runs on (``Client.run`` passes ``dask_worker``)."""
    return worker_problem(study_dir, token, dask_worker.state.nthreads)


def run_task(spec: RunSpec, run_dir: str, study_dir: str, token: str) -> str:
    """The task of one run on a worker: check the worker, then :func:`.runner.execute`.

    One numba thread, as in a pool process; freed memory is kept as the command line
    does (``MPSFLOW_KEEP_FREED_MEMORY=0`` in the worker's environment turns it off).
    """
    from distributed import get_worker

    worker = get_worker()
    problem = worker_problem(study_dir, token, worker.state.nthreads)
    if problem is not None:
        raise WorkerRefusedError(f"worker {worker.address} {problem}")
    _init_worker(pool_worker=False)
    keep_freed_memory()
    return execute(spec, run_dir)


def run_on_cluster(specs: Sequence[RunSpec], out_dir: str | Path, cluster: Client | str,
                   progress: ProgressHook | None = None, running: RunningHook | None = None
                   ) -> dict[str, Path]:
    """Run every unfinished spec as a task on ``cluster``; the folder of each label.

    ``cluster`` is a ``distributed.Client``, a scheduler address or ``local:N``. The hooks
    are those of :func:`.runner.run_all`; ``running(n)`` counts the unfinished tasks up to
    the cluster's worker threads (every worker has one). A worker killed during a run
    (up to dask's ``distributed.scheduler.allowed-failures`` times per run) costs the
    steps since the run's last checkpoint; runs not yet finished when this returns with an
    error are cancelled (one computing on a worker finishes there; dask cannot stop it).
    """
    distributed = require_distributed()
    folders, todo = plan(specs, out_dir, progress)
    if not todo:
        return folders
    done = len(specs) - len(todo)
    study_dir = Path(out_dir).resolve()
    token = uuid.uuid4().hex
    marker = study_dir / TOKEN_NAME
    io.atomic_write_text(marker, token)
    try:
        with connect(cluster) as client:
            _check_workers(client, str(study_dir), token)
            futures = {client.submit(run_task, s, str(folders[s.label].resolve()),
                                     str(study_dir), token, key=f"mpsflow-{s.label}-{token}",
                                     pure=False): s.label for s in todo}
            pending = set(futures)
            try:
                while pending:
                    if running:
                        running(min(len(pending), sum(client.nthreads().values())))
                    try:
                        finished = distributed.wait(pending, timeout=POLL_S,
                                                    return_when="FIRST_COMPLETED").done
                    except TimeoutError:
                        continue
                    for future in finished:
                        pending.discard(future)
                        _result(future, futures[future])
                        done += 1
                        if progress:
                            progress(done, len(specs), futures[future])
            finally:  # cancel what is left; release the finished results on the scheduler too
                client.cancel(list(futures))
    finally:
        marker.unlink(missing_ok=True)
    if running:
        running(0)
    return folders


def _check_workers(client: Client, study_dir: str, token: str) -> None:
    """Wait for a first worker, then refuse (ConfigError) if any worker cannot take runs."""
    try:
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except TimeoutError:
        raise ConfigError(f"no worker joined the dask scheduler within "
                          f"{CONNECT_TIMEOUT_S:g} s") from None
    try:
        answers = client.run(_check_worker, study_dir, token)
    except ImportError as exc:
        raise ConfigError(f"a dask worker cannot import mpsflow ({exc}); install mpsflow "
                          "on every worker") from None
    refused = [f"worker {address} {problem}" for address, problem in sorted(answers.items())
               if problem is not None]
    if refused:
        raise ConfigError(refused[0] + (f" (and {len(refused) - 1} more)"
                                        if len(refused) > 1 else ""))


def _result(future: Future, label: str) -> None:
    """Raise a one-line ConfigError for a refused worker or a run that kept killing workers;
    re-raise any other error of the run's task."""
    from distributed import KilledWorker

    try:
        future.result()
    except WorkerRefusedError as exc:
        raise ConfigError(str(exc)) from None
    except KilledWorker:
        raise ConfigError(f"run {label!r}: its worker died on every try (out of memory?); "
                          "the finished runs are kept, rerun the study to resume") from None
