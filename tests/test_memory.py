"""mpsflow.memory: freed large arrays are reused without new page faults (glibc)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the setting concerns glibc's malloc")

# Allocate, touch and free a 64 MB array ten times; print the minor page faults.
_PROBE = textwrap.dedent("""
    import resource, sys
    import numpy as np
    from mpsflow.memory import keep_freed_memory
    applied = keep_freed_memory()
    a = np.ones(8_000_000); del a  # the first one faults its pages in
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(10):
        a = np.ones(8_000_000); del a
    print(applied, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
""")


def _probe(keep: str) -> tuple[bool, int]:
    env = {**os.environ, "MPSFLOW_KEEP_FREED_MEMORY": keep}
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    return out[0] == "True", int(out[1])


def test_freed_arrays_are_reused_without_page_faults() -> None:
    applied, faults = _probe("1")
    if not applied:
        pytest.skip("not glibc: malloc left as it is")
    # 10 x 64 MB = 16,000 pages of 4 KB (or 320 huge pages) if the memory went back
    assert faults < 50


def test_the_environment_variable_turns_it_off() -> None:
    applied, faults = _probe("0")
    assert not applied
    if _probe("1")[0]:  # glibc: without the setting every array faults its pages in again
        assert faults >= 200  # 320 huge pages at the fewest
