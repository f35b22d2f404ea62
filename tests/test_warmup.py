"""The cold start's background compile (warmup.py) and the cache lock it relies on (compiled.py).

A second process compiles the kernels of a default run from the last one back, while
the run compiles from the first; numba's cache is shared between them, so both lock its
saves and loads (:func:`mpsflow.compiled.install_cache_lock`, which only a process that
starts or is the worker calls). The slowest test here makes a cold run (about a minute
of CPU time on two cores; ``benchmarks/startup.py`` times it).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from numba.core import caching

from mpsflow import compiled, warmup

# Lists, in a fresh process, every signature of every mpsflow kernel after a default run,
# and whether the warmup list's entries are cached.
_LIST_SIGNATURES = """
import json, sys
from numba.core.registry import CPUDispatcher
from mpsflow import warmup
warmup.default_run()
used = []
for name, module in sorted(sys.modules.items()):
    if not name.startswith("mpsflow"):
        continue
    for attr, value in sorted(vars(module).items()):
        if isinstance(value, CPUDispatcher) and value.py_func.__module__ == name:
            used += [[name, attr, repr(tuple(sig))] for sig in value.signatures]
cached = [warmup.is_cached(e) for e in warmup.load_signatures()]
print(json.dumps({"used": used, "cached": cached}))
"""


def _python(code: str, **env: str) -> str:
    """stdout of ``code`` run by this interpreter in a new process, with ``env`` added."""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(os.environ, **env), check=True)
    return done.stdout


def test_signature_list_names_exactly_the_kernels_of_a_default_run() -> None:
    # The first run fills the cache (if a test before has not). In the second, every kernel is
    # loaded from it, so no helper is compiled: the kernels with signatures are exactly those
    # the run calls from Python, the ones the worker must compile.
    _python("from mpsflow import warmup; warmup.default_run()", MPSFLOW_COMPILE_WORKER="0")
    report = json.loads(_python(_LIST_SIGNATURES, MPSFLOW_COMPILE_WORKER="0"))
    listed = [(e.module, e.function, e.args) for e in warmup.load_signatures()]
    assert len(set(listed)) == len(listed)
    assert sorted(listed) == sorted(tuple(u) for u in report["used"]), (
        "the kernels or their argument types changed: rewrite the list with "
        "`python -m mpsflow.warmup record`")
    assert report["cached"] == [True] * len(listed)


_COMPILE_BACKWARDS = """
import json
from mpsflow import warmup
entries = [e for e in warmup.load_signatures()
           if e.function in ("_row_pointers", "_solve_inputs", "_diagonal")]
assert [e.function for e in entries] == ["_row_pointers", "_solve_inputs", "_diagonal"]
before = [warmup.is_cached(e) for e in entries]
entries[1].dispatcher().compile(entries[1].arg_types())
compiled = warmup.compile_backwards(entries)
print(json.dumps({"before": before, "compiled": [e.function for e in compiled],
                  "after": [warmup.is_cached(e) for e in entries]}))
"""


def test_worker_compiles_backwards_and_stops_at_the_first_cached_kernel(tmp_path: Path) -> None:
    report = json.loads(_python(_COMPILE_BACKWARDS, NUMBA_CACHE_DIR=str(tmp_path)))
    assert report["before"] == [False, False, False]  # an empty cache
    assert report["compiled"] == ["_diagonal"]  # from the end, up to the cached _solve_inputs
    assert report["after"] == [False, True, True]


def test_worker_is_not_wanted_on_a_warm_cache_or_when_switched_off(monkeypatch) -> None:
    entries = warmup.load_signatures()
    warmup.default_run()  # every kernel of the list compiled or loaded, so cached
    assert warmup.is_cached(entries[-1]) is True
    assert warmup.worker_wanted(entries) is False
    monkeypatch.setattr(warmup, "is_cached", lambda entry: False)  # as on a cold cache
    monkeypatch.setattr(warmup, "_usable_cores", lambda: 2)
    assert warmup.worker_wanted(entries) is True
    monkeypatch.setenv(warmup.WORKER_ENV, "0")
    assert warmup.worker_wanted(entries) is False
    monkeypatch.delenv(warmup.WORKER_ENV)
    monkeypatch.setattr(warmup, "_usable_cores", lambda: 1)
    assert warmup.worker_wanted(entries) is False


def test_the_lock_is_installed_only_where_a_worker_starts(monkeypatch, numba_cache_class
                                                          ) -> None:
    original = numba_cache_class.save
    monkeypatch.setattr(warmup, "worker_wanted", lambda entries: False)
    with warmup.compile_worker() as worker:
        assert worker is None and numba_cache_class.save is original

    class Started:  # stands in for the worker process
        def poll(self) -> int:
            return 0

    monkeypatch.setattr(warmup, "worker_wanted", lambda entries: True)
    monkeypatch.setattr(warmup.subprocess, "Popen", lambda *args, **kwargs: Started())
    with warmup.compile_worker() as worker:
        assert isinstance(worker, Started)
        assert getattr(numba_cache_class.save, "_mpsflow", False)


def test_unreadable_signature_list_starts_no_worker(tmp_path: Path) -> None:
    broken = tmp_path / "signatures.json"
    broken.write_text(json.dumps([{"module": "mpsflow.operators", "function": "gone",
                                   "args": "(float64,)"}]))
    with warmup.compile_worker(broken) as worker:
        assert worker is None
    with warmup.compile_worker(tmp_path / "missing.json") as worker:
        assert worker is None


def test_signature_text_round_trips() -> None:
    for entry in warmup.load_signatures():
        assert repr(entry.arg_types()) == entry.args


@pytest.fixture
def numba_cache_class(monkeypatch):
    """numba's cache-file class, its save and load restored after the test."""
    for name in ("save", "load"):
        monkeypatch.setattr(caching.IndexDataCacheFile, name,
                            getattr(caching.IndexDataCacheFile, name))
    return caching.IndexDataCacheFile


@pytest.mark.skipif(compiled.fcntl is None, reason="flock needs POSIX")
def test_cache_saves_wait_for_the_folder_lock(tmp_path: Path, numba_cache_class) -> None:
    assert compiled.install_cache_lock()
    locked = numba_cache_class.save
    assert compiled.install_cache_lock() and numba_cache_class.save is locked  # once only
    cache_file = numba_cache_class(str(tmp_path), "kernel", "stamp")
    saver = threading.Thread(target=cache_file.save, args=("key", ("machine", "code")))
    with compiled.cache_folder_lock(str(tmp_path)):
        saver.start()
        time.sleep(0.3)
        assert saver.is_alive()  # blocked on the lock another holder has
        assert not list(tmp_path.glob("kernel*"))
    saver.join(timeout=10)
    assert not saver.is_alive()
    assert cache_file.load("key") == ("machine", "code")


def _run_dam_break(out: Path, cache: Path | None, worker: str) -> str:
    """probes.csv of a two-step ``mpsflow run dam-break`` with numba's cache in ``cache``
    (None: this process's cache)."""
    env = dict(os.environ, **{warmup.WORKER_ENV: worker})
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    subprocess.run([sys.executable, "-m", "mpsflow.cli", "run", "dam-break", "--set",
                    "time.end_time=1e-4", "--out", str(out), "--quiet"], check=True, env=env)
    return (out / "probes.csv").read_text()


def test_cold_run_with_the_worker_fills_a_cache_that_later_runs_trust(tmp_path: Path) -> None:
    # A cold run (empty cache, the worker compiling from the far end) gives the results of a
    # run on the default cache; every kernel of the list is then cached, and a second run
    # on that cache, loading what the two processes saved, gives them again.
    reference = _run_dam_break(tmp_path / "reference", None, "0")
    cache = tmp_path / "cold-cache"
    assert _run_dam_break(tmp_path / "cold", cache, "1") == reference
    check = "from mpsflow import warmup; print(all(warmup.is_cached(e) " \
            "for e in warmup.load_signatures()))"
    assert _python(check, NUMBA_CACHE_DIR=str(cache)).strip() == "True"
    assert _run_dam_break(tmp_path / "warm", cache, "1") == reference
