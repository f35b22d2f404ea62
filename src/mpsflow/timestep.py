"""Time-step control: the adaptive dt of each step (equations.md section 10; issue 24 item 6).

The stability limit of a step is ``limit = min(C l0 / u_max, dt_max)``. A projection's
pressure scales with 1/dt (its source is rho/dt div u*, or rho/dt^2 times a PND
deviation), so a dt that follows the limit from step to step rescales the pressure
field with it. The controls:

* ``courant``: dt = limit (today's rule);
* ``smoothed``: dt = min(limit, (1 + g) dt_prev), with g = ``time.dt_growth``: it falls
  at once when the limit falls and rises by at most the fraction g per step;
* ``quantised``: dt is a level dt_max / 2^k, the largest level <= limit; it rises to a
  higher level only when the limit exceeds that level by the factor (1 + g), so a limit
  that wanders about a level's boundary does not toggle dt between two levels.

Invariant of every control: 0 < dt <= limit, so no control loosens the stability limit.
"""

from __future__ import annotations

import math
from typing import Literal, get_args

DtControl = Literal["courant", "smoothed", "quantised"]
DT_CONTROLS: tuple[str, ...] = get_args(DtControl)


def stability_limit(u_max: float, spacing: float, courant: float, dt_max: float) -> float:
    """min(C l0 / u_max, dt_max); dt_max when nothing moves."""
    return min(dt_max, courant * spacing / u_max) if u_max > 0.0 else dt_max


def _level(limit: float, dt_max: float) -> float:
    """The largest dt_max / 2^k (k >= 0) not above ``limit``."""
    k = max(0, math.ceil(math.log2(dt_max / limit) - 1e-12))
    level = dt_max / 2.0**k
    return level if level <= limit else level / 2.0


def next_dt(control: str, limit: float, previous: float | None, dt_max: float,
            growth: float) -> float:
    """The dt of the next step under ``control`` (module doc); ``previous`` is the last
    step's dt, None before the first step (every control then starts at its value for
    ``limit``)."""
    if control == "courant":
        return limit
    if control == "smoothed":
        return limit if previous is None else min(limit, (1.0 + growth) * previous)
    if control == "quantised":
        level = _level(limit, dt_max)
        if previous is None or level <= previous:
            return level
        # a rise: to the level above the previous one, and only with the margin
        held = _level(previous, dt_max)
        up = min(2.0 * held, level)
        return up if limit >= (1.0 + growth) * up else held
    raise ValueError(f"time.dt_control = {control!r}: expected one of {', '.join(DT_CONTROLS)}")
