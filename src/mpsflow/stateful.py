"""The state of a simulation's components, handed out and taken back by name.

A component (the particles, the neighbour list, the PPE solver, the probes, the health
monitor, the clock, the run statistics) gives its state as a flat mapping of entry
names to values, :meth:`Stateful.state`, and takes such a mapping back,
:meth:`Stateful.load_state`; ``c.load_state(c.state())`` leaves ``c`` as it was. A
value is a numpy array, or a Python number or string (stored in a checkpoint as a 0-d
array). Arrays are the component's own, not copies: a component never writes into an
array it handed out (it puts a new one in its place), so a mapping taken before a step
still holds the state before the step.

:func:`entry` checks one value read back (dtype, shape, range) and raises
:class:`StateError`, one line naming the entry, when it does not fit. This module
imports no other mpsflow module.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, TypeAlias

import numpy as np

#: One value of a component's state.
Entry: TypeAlias = np.ndarray | float | int | str | bool


class Stateful(Protocol):
    """A component whose state a checkpoint holds."""

    def state(self) -> Mapping[str, Entry]:
        """The component's state (arrays held, not copied)."""
        ...

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Take back what :meth:`state` returned (checked, see :func:`entry`)."""
        ...


class StateError(ValueError):
    """An entry of a component's state that is not what the component can take back."""

    def __init__(self, entry: str, reason: str) -> None:
        super().__init__(f"entry {entry!r}: {reason}")
        self.entry = entry
        self.reason = reason

    def within(self, component: str) -> StateError:
        """The same error, the entry named ``<component>.<entry>``."""
        return StateError(f"{component}.{self.entry}", self.reason)


def entry(state: Mapping[str, Any], key: str, dtype: type | str,
          shape: tuple[int | None, ...] = (), *, low: float | None = None,
          high: float | None = None, finite: bool = False, nan: bool = True) -> np.ndarray:
    """``state[key]`` as an array of ``dtype``, checked.

    The stored dtype must cast safely to ``dtype`` (any text for a text dtype), the
    shape must match ``shape`` (None: any length along that axis), every value must lie
    in ``[low, high]`` and, with ``finite``, be finite; without ``nan``, no value may be
    NaN (infinities are allowed unless ``finite``). Raises :class:`StateError`
    otherwise, KeyError for a missing entry.
    """
    value = np.asarray(state[key])
    want = np.dtype(dtype)
    text = want.kind == "U"
    if (value.dtype.kind == "U") != text or not (text or np.can_cast(value.dtype, want)):
        raise StateError(key, f"expected {want.name} values, got {value.dtype.name}")
    if value.ndim != len(shape) or any(
            n is not None and n != m for n, m in zip(shape, value.shape, strict=True)):
        axes = ["*" if n is None else str(n) for n in shape]
        expected = "(" + ", ".join(axes) + ("," if len(axes) == 1 else "") + ")"
        raise StateError(key, f"expected shape {expected}, got {value.shape}")
    value = value if text else value.astype(want, copy=False)
    if finite and not np.all(np.isfinite(value)):
        raise StateError(key, "holds NaN or infinite values")
    if not nan and np.any(np.isnan(value)):
        raise StateError(key, "holds NaN values")
    if low is not None and np.any(value < low):
        raise StateError(key, f"holds values below {low}")
    if high is not None and np.any(value > high):
        raise StateError(key, f"holds values above {high}")
    return value
