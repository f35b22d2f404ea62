"""numba's on-disk cache of mpsflow kernels (compiled.py): stale kernels are cleared on
request, and importing mpsflow changes nothing in numba or in the C library.

numba keys a cached kernel on its own file only; the kernels inline helpers from other
files, so a change to a helper alone would leave stale kernels in the cache.
:func:`mpsflow.compiled.clear_stale_cache` (called by the command line and by this test
suite's conftest) deletes them when the package's sources change.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from mpsflow import compiled


def _python(code: str, *args: str, **env: str) -> str:
    """stdout of ``code`` run by this interpreter in a new process, with ``env`` added."""
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          env=dict(os.environ, **env), check=True).stdout


def test_fingerprint_changes_with_any_source_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    before = compiled.source_fingerprint(tmp_path)
    assert compiled.source_fingerprint(tmp_path) == before
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    assert compiled.source_fingerprint(tmp_path) != before


_UNTOUCHED = """
import json, pkgutil, importlib
from numba.core import caching
watched = {"save": caching.IndexDataCacheFile.save, "load": caching.IndexDataCacheFile.load,
           "stamp": caching._SourceFileBackedLocatorMixin.get_source_stamp}
import mpsflow
for module in pkgutil.walk_packages(mpsflow.__path__, "mpsflow."):
    if not module.name.endswith("__main__"):
        importlib.import_module(module.name)
from mpsflow import memory, warmup
warmup.default_run()  # a Simulation built and stepped through the Python API
now = {"save": caching.IndexDataCacheFile.save, "load": caching.IndexDataCacheFile.load,
       "stamp": caching._SourceFileBackedLocatorMixin.get_source_stamp}
print(json.dumps({"numba": [k for k in watched if watched[k] is not now[k]],
                  "malloc": memory._applied}))
"""


def test_importing_and_running_mpsflow_changes_nothing_in_numba_or_malloc() -> None:
    report = json.loads(_python(_UNTOUCHED, MPSFLOW_COMPILE_WORKER="0").strip().splitlines()[-1])
    assert report == {"numba": [], "malloc": None}


_HELPER = "from numba import njit\n\n@njit(inline='always')\ndef h(x):\n    return x + {}\n"
_KERNEL = "from numba import njit\n\nfrom .helper import h\n\n@njit(cache=True)\n" \
          "def k(x):\n    return h(x)\n"
_CALL = "import sys; sys.path.insert(0, sys.argv[1]); from pkg.kernel import k; print(k(1))"
_CLEAR = "import sys; from pathlib import Path; from mpsflow.compiled import clear_stale_cache; " \
         "print(clear_stale_cache(Path(sys.argv[1]) / 'pkg'))"


def test_a_kernel_whose_helper_changed_is_compiled_afresh_after_clearing(tmp_path: Path) -> None:
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "helper.py").write_text(_HELPER.format(1))
    (package / "kernel.py").write_text(_KERNEL)
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    root = str(tmp_path)
    assert _python(_CALL, root, **env).strip() == "2"  # compiled and cached
    (package / "helper.py").write_text(_HELPER.format(2))
    # numba's own check: kernel.py is unchanged, so the cached kernel (old helper) loads
    assert _python(_CALL, root, **env).strip() == "2", "numba now tracks inlined helpers"
    assert int(_python(_CLEAR, root, **env)) == 2  # the kernel's index and data file
    assert _python(_CALL, root, **env).strip() == "3"
    assert int(_python(_CLEAR, root, **env)) == 0  # sources unchanged since: nothing to do


def test_clearing_deletes_only_the_packages_cache_files(tmp_path: Path) -> None:
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "alpha.py").write_text("x = 1\n")
    folder = compiled.cache_folder(package)
    assert folder is not None
    folder.mkdir(parents=True, exist_ok=True)
    ours = ["alpha.f-3.py312.nbi", "alpha.f-3.py312.1.nbc"]
    others = ["beta.g-1.py312.nbi", "beta.g-1.py312.1.nbc", "alpha.cpython-312.pyc"]
    for name in ours + others:
        (folder / name).write_bytes(b"")
    assert compiled.clear_stale_cache(package) == 2
    assert sorted(p.name for p in folder.iterdir() if p.name in ours + others) == sorted(others)
    assert (folder / compiled.FINGERPRINT_NAME).read_text() == \
        compiled.source_fingerprint(package)
    for name in ours:
        (folder / name).write_bytes(b"")
    assert compiled.clear_stale_cache(package) == 0  # the same sources: kept
    (package / "alpha.py").write_text("x = 2\n")
    assert compiled.clear_stale_cache(package) == 2
