"""Keeping freed memory in the process between time steps (glibc's malloc, issue 5).

A time step allocates its large arrays afresh: the neighbour sub-lists, the PPE
assembly's slots and matrix, the solver's vectors. glibc serves every request
above 32 MB with its own ``mmap`` and gives it back to the operating system when
it is freed, so the next step's arrays of the same size fault in new pages, each
one zeroed by the kernel. At a million particles that was 0.34-0.43 s of system
time per step (1,100-2,100 faults of 2 MB transparent huge pages): the PPE
assembly took 499 ms in the step against 220 ms alone on a warm heap.

:func:`keep_freed_memory` makes malloc serve large requests from its heap too and
never trim the heap's top back to the system, so freed arrays are reused by the
next step without faults. Measured at 1M particles, one thread: assembly 499 ->
186 ms, system time 0.34 s -> 0.002 s per step; peak resident memory 1,794 ->
1,841 MB over 20 steps (the heap holds the largest step's arrays; it does not grow
from step to step). At 20k particles the step time does not change measurably.

The setting is process-wide and lasts for the life of the process: memory a run
has freed stays with the process (it is reused by later allocations, not returned
to the system). Set the environment variable ``MPSFLOW_KEEP_FREED_MEMORY=0`` to
leave malloc as it is. Other C libraries than glibc are left alone.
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
