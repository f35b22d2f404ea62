"""Study runs on a dask.distributed cluster: a LocalCluster of two single-threaded workers
on the loopback interface, shut down however the tests end.

The runs are tiny (hydrostatic tank at l0 = 40 mm, about 250 steps at most) so that the
module takes a few tens of seconds; every wait on the cluster has a deadline.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from mpsflow.config import ConfigError
from mpsflow.io import read_checkpoint
from mpsflow.studies import run_study
from mpsflow.studies.cluster import (
    INSTALL,
    TOKEN_NAME,
    _check_workers,
    connect,
    local_workers,
    run_on_cluster,
    worker_problem,
)
from mpsflow.studies.runner import RunSpec, failure, run_all

#: Longest a wait on the cluster may take (s): it is a few seconds with numba's cache in
#: place; the margin covers workers that compile the kernels themselves (a cold cache).
DEADLINE_S = 300.0


def tiny(label: str, end_time: float, **extra: object) -> RunSpec:
    """A hydrostatic run at l0 = 40 mm, checkpointed every 0.01 s (about 25 steps)."""
    overrides = {"particles.spacing": 0.04, "time.end_time": end_time,
                 "output.frame_interval": 0.05, "output.checkpoint_interval": 0.01,
                 "numerics.source": "ddaf"}
    overrides.update(extra)
    return RunSpec(label, "hydrostatic", overrides)


@pytest.fixture(scope="module")
def client() -> Iterator[object]:
    pytest.importorskip("distributed")
    with connect("local:2") as cluster_client:  # closes the cluster on any exit
        cluster_client.wait_for_workers(2, timeout=DEADLINE_S)
        yield cluster_client


def on_cluster(*args: object, **kwargs: object) -> dict[str, Path]:
    """run_on_cluster(*args, **kwargs), failing the test after DEADLINE_S."""
    with ThreadPoolExecutor(1) as pool:
        return pool.submit(run_on_cluster, *args, **kwargs).result(timeout=DEADLINE_S)


def checkpoint_step(folder: Path) -> int:
    """The step of the run's latest checkpoint in ``folder`` (-1 when there is none)."""
    try:
        return int(read_checkpoint(folder / "checkpoint.npz")["clock.step"])
    except FileNotFoundError:
        return -1


def same_files(a: Path, b: Path) -> None:
    for name in ("config.toml", "probes.csv", "steps.csv", "run.pvd"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    frames = sorted(p.name for p in (a / "frames").iterdir())
    assert frames == sorted(p.name for p in (b / "frames").iterdir()) and frames
    for name in frames:
        assert (a / "frames" / name).read_bytes() == (b / "frames" / name).read_bytes(), name


def test_missing_extra_is_refused_in_one_line(monkeypatch: pytest.MonkeyPatch,
                                              tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    with pytest.raises(ConfigError) as err:
        run_study("hydrostatic-formulas", tmp_path, reduced=True, cluster="local:2")
    assert INSTALL in str(err.value) and "\n" not in str(err.value)
    assert err.value.cli == f"--cluster needs dask.distributed: {INSTALL}"
    assert not (tmp_path / "runs").exists()


def test_cluster_options_are_checked_before_anything_runs(tmp_path: Path) -> None:
    assert local_workers("local:3") == 3 and local_workers("tcp://10.0.0.1:8786") is None
    for bad in ("local:0", "local:x", "local:"):
        with pytest.raises(ConfigError, match="local:N with N >= 1"):
            local_workers(bad)
    with pytest.raises(ConfigError, match="workers sizes the process pool"):
        run_study("hydrostatic-formulas", tmp_path, cluster="local:2", workers=2)
    with pytest.raises(ConfigError, match="runs only here"):
        run_study("cpu-time", tmp_path, cluster="local:2")


def test_cli_refuses_workers_with_a_cluster_in_one_line(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "mpsflow.cli", "study", "hydrostatic-formulas",
                           "--reduced", "--out", str(tmp_path), "--cluster", "local:2",
                           "--workers", "2"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip() == ("error: --workers sizes the process pool; with --cluster "
                                   "the workers are the cluster's (local:N starts N)")


def test_worker_problem_names_threads_and_an_unseen_folder(tmp_path: Path) -> None:
    assert "has 4 threads" in worker_problem(str(tmp_path), "t", 4)
    assert "cannot see the study folder" in worker_problem(str(tmp_path), "t", 1)
    (tmp_path / TOKEN_NAME).write_text("another client's token")
    assert "cannot see the study folder" in worker_problem(str(tmp_path), "t", 1)
    (tmp_path / TOKEN_NAME).write_text("t")
    assert worker_problem(str(tmp_path), "t", 1) is None


def test_workers_that_cannot_see_the_folder_are_refused(client: object,
                                                        tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"worker tcp://127\.0\.0\.1:\d+ cannot see the "
                       r"study folder .* \(and 1 more\)"):
        _check_workers(client, str(tmp_path), "a token no file holds")


def test_cluster_runs_equal_pool_runs_and_finished_runs_are_skipped(
        client: object, tmp_path: Path) -> None:
    specs = [tiny("ddaf", 0.05), tiny("bdaf", 0.05, **{"numerics.source": "bdaf"}),
             tiny("stops", 0.05, **{"solver.max_iterations": 1,
                                    "health.max_unconverged_steps": 1})]
    run_all(specs, tmp_path / "pool", workers=1)
    reports: list[tuple[int, int, str]] = []
    counts: list[int] = []
    folders = on_cluster(specs, tmp_path / "cluster", client,
                         progress=lambda d, t, label: reports.append((d, t, label)),
                         running=counts.append)
    assert reports[0] == (0, 3, "") and [r[0] for r in reports[1:]] == [1, 2, 3]
    assert sorted(r[2] for r in reports[1:]) == ["bdaf", "ddaf", "stops"]
    assert counts[0] == 2 and counts[-1] == 0  # two workers, each one run at a time
    for label in ("ddaf", "bdaf"):
        same_files(tmp_path / "pool" / "runs" / label, folders[label])
    # the health check's stop is recorded as the pool records it, and not retried
    assert failure(folders["stops"]) == failure(tmp_path / "pool" / "runs" / "stops")
    assert "did not converge" in failure(folders["stops"])
    assert not (tmp_path / "cluster" / TOKEN_NAME).exists()
    stamps = {label: (path / "config.toml").stat().st_mtime_ns for label, path in folders.items()}
    reports.clear()
    on_cluster(specs, tmp_path / "cluster", client,
               progress=lambda d, t, label: reports.append((d, t, label)))
    assert reports == [(3, 3, "")]  # every run finished (or stopped): nothing submitted
    assert stamps == {label: (path / "config.toml").stat().st_mtime_ns
                      for label, path in folders.items()}


def test_killed_worker_run_continues_from_its_checkpoint_elsewhere(
        client: object, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="distributed")
    spec = tiny("ddaf", 0.1)
    run_all([spec], tmp_path / "straight", workers=1)
    folder = tmp_path / "study" / "runs" / "ddaf"
    with ThreadPoolExecutor(1) as pool:
        study = pool.submit(run_on_cluster, [spec], tmp_path / "study", client)
        deadline = time.monotonic() + DEADLINE_S
        while checkpoint_step(folder) < 50:  # checkpoints every 25 steps, of 250
            assert time.monotonic() < deadline and not study.done(), "no checkpoint written"
            time.sleep(0.02)
        busy = [address for address, keys in client.processing().items() if keys]
        assert len(busy) == 1 and not (folder / "summary.json").exists()
        pid = client.run(os.getpid, workers=busy)[busy[0]]
        os.kill(pid, signal.SIGKILL)
        print(f"killed worker {busy[0]} (pid {pid})")
        study.result(timeout=DEADLINE_S)
    print("\n".join(r.getMessage() for r in caplog.records if r.levelno >= logging.INFO))
    log = (folder / "run.log").read_text()
    print(log)
    resumed = re.search(r"resumed from checkpoint\.npz at step (\d+)", log)
    assert resumed and 50 <= int(resumed.group(1)) < 250  # continued, not restarted
    assert json.loads((folder / "summary.json").read_text())["status"] == "completed"
    assert busy[0] not in client.scheduler_info()["workers"]  # its nanny started a new one
    same_files(tmp_path / "straight" / "runs" / "ddaf", folder)
