"""Keeping freed memory in the process between time steps (glibc's malloc; opt-in).

A time step allocates its large arrays afresh: the neighbour sub-lists, the PPE
assembly's slots and matrix, the solver's vectors. glibc serves every request above
its mmap threshold with its own ``mmap`` and gives it back to the operating system
when it is freed, so the next step's arrays of the same size fault in new pages, each
one zeroed by the kernel: system time that grows with the particle count.
:func:`keep_freed_memory` makes malloc serve large requests from its heap too and never
trim the heap's top back to the system, so the next step reuses the freed arrays
without faults. The heap then holds the largest step's arrays (it does not grow from
step to step). The effect, measured at 20k and 1M particles
(``benchmarks/keep_freed_memory.py``): docs/performance.md.

The setting is process-wide and lasts for the life of the process: memory freed stays
with the process (reused by later allocations, not returned to the system), for every
library in it. So importing or running mpsflow does not apply it; the command line
(``mpsflow``) does, and a Python program that wants it calls :func:`keep_freed_memory`
once, before its first large run. The environment variable
``MPSFLOW_KEEP_FREED_MEMORY=0`` makes the call do nothing. Other C libraries than glibc
are left alone.

:func:`peak_bytes` estimates a run's peak memory from its particle count before any
particle is placed, and :func:`physical_memory` says what the machine has, so that a
case too large for the machine is refused at once instead of paging for minutes.
"""

from __future__ import annotations

import ctypes
import os
import sys

#: Environment variable that turns the setting off when it is "0".
ENV_VARIABLE: str = "MPSFLOW_KEEP_FREED_MEMORY"

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_TRIM_NEVER = 2**31 - 1  # the largest value mallopt takes (an int), 2 GiB

_applied: bool | None = None

#: Peak bytes per particle of a run, by dimension, as measured (docs/performance.md)
#: rounded up: 2D 1,400-1,800 at up to a million particles, 3D 2,400-3,100 at 50k-1M
#: (the MARIN dam break, with the 3D default r_e of 2.6 l0 for the MPS Laplacian).
BYTES_PER_PARTICLE: dict[int, int] = {2: 2_000, 3: 3_500}


def peak_bytes(particles: float, dimension: int) -> float:
    """Estimated peak memory (bytes) of a run of ``particles`` particles in ``dimension``
    space dimensions (the case's own arrays, lists and PPE; not the process's base)."""
    return float(particles) * BYTES_PER_PARTICLE[dimension]


def physical_memory() -> int | None:
    """The machine's physical memory in bytes (None where the system does not say)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):  # no sysconf (Windows), or no such name
        return None


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed memory for reuse (once per process).

    Returns whether the setting is in effect: False where the variable
    :data:`ENV_VARIABLE` is "0" or the C library is not glibc.
    """
    global _applied
    if _applied is None:
        _applied = False
        if os.environ.get(ENV_VARIABLE, "1") != "0" and sys.platform.startswith("linux"):
            try:
                mallopt = ctypes.CDLL(None).mallopt
            except (OSError, AttributeError):  # not glibc (musl has no mallopt)
                return False
            mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
            mallopt.restype = ctypes.c_int
            # every large request from the heap, and the heap's top never given back
            _applied = bool(mallopt(_M_MMAP_MAX, 0)) and bool(
                mallopt(_M_TRIM_THRESHOLD, _TRIM_NEVER))
    return _applied
