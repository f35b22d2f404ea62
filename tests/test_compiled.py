"""numba's on-disk cache of mpsflow kernels depends on every mpsflow source (compiled.py).

numba keys a cached kernel on its own file only; the kernels inline helpers from other
files, so a change to a helper alone left stale kernels in the cache (found in the fifth
performance pass). The stamp of every mpsflow kernel carries the package's source
fingerprint; other packages' kernels keep numba's own stamp.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from mpsflow import compiled, operators
from mpsflow.pressure import amg


def test_fingerprint_changes_with_any_source_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    before = compiled.source_fingerprint(tmp_path)
    assert compiled.source_fingerprint(tmp_path) == before
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    assert compiled.source_fingerprint(tmp_path) != before


def test_mpsflow_kernels_carry_the_fingerprint_other_kernels_do_not(tmp_path: Path) -> None:
    for kernel in (operators.pnd, amg._spmv):
        stamp = kernel._cache._impl._locator.get_source_stamp()
        assert stamp[1] == compiled.SOURCE_FINGERPRINT
    module = tmp_path / "outside.py"
    module.write_text("from numba import njit\n\n@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    spec = importlib.util.spec_from_file_location("outside", module)
    outside = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(outside)
    stamp = outside.f._cache._impl._locator.get_source_stamp()
    assert compiled.SOURCE_FINGERPRINT not in (stamp if isinstance(stamp, tuple) else (stamp,))


def test_a_second_copy_of_the_package_carries_its_own_fingerprint(tmp_path: Path) -> None:
    # benchmarks/ab_step.py imports a baseline tree's package beside mpsflow: each copy's
    # kernels must carry that copy's fingerprint, or one copy's cache entries would be
    # checked against the other's sources.
    copy = tmp_path / "mpsflow_copy"
    copy.mkdir()
    (copy / "compiled.py").write_text((compiled.PACKAGE_DIR / "compiled.py").read_text())
    (copy / "kernel.py").write_text(
        "from numba import njit\n\n@njit(cache=True)\ndef f(x):\n    return x + 2\n")
    modules = {}
    for name in ("compiled", "kernel"):
        spec = importlib.util.spec_from_file_location(f"mpsflow_copy_{name}", copy / f"{name}.py")
        modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(modules[name])
    copy_fingerprint = modules["compiled"].SOURCE_FINGERPRINT
    assert copy_fingerprint != compiled.SOURCE_FINGERPRINT
    stamp = modules["kernel"].f._cache._impl._locator.get_source_stamp()
    assert stamp[1] == copy_fingerprint
    stamp = operators.pnd._cache._impl._locator.get_source_stamp()
    assert stamp[1] == compiled.SOURCE_FINGERPRINT
