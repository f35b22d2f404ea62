"""Collapse of a water column on a dry floor (Martin & Moyce 1952; Koshizuka & Oka 1996 set-up).

Column of width L = 0.146 m and height 2L (n^2 = 2) against the left wall of a
tank 4L wide. Validation quantity: the surge-front position Z (leading edge of
the fluid on the floor) against time, compared as Z/L over t sqrt(2g/L) with
the experiment in ``shared/data/martin_moyce_1952_surge_front.csv``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Column width L (m) of Koshizuka & Oka (1996).
COLUMN_WIDTH: float = 0.146
#: Tank inner width 4L and wall height 3L (the water never reaches it).
TANK_WIDTH: float = 4 * COLUMN_WIDTH
WALL_HEIGHT: float = 3 * COLUMN_WIDTH


def martin_moyce_config() -> dict[str, Any]:
    """Default configuration: l0 = L/25 (25 x 50 fluid particles), until the front nears x = 4L."""
    return {
        "name": "martin-moyce",
        "description": "water column L x 2L (L = 0.146 m) collapsing in a 4L tank",
        "dimension": 2,
        "particles": {"spacing": COLUMN_WIDTH / 25},
        "fluid": [{"lower": [0.0, 0.0], "upper": [COLUMN_WIDTH, 2 * COLUMN_WIDTH]}],
        "tank": {"lower": [0.0, 0.0], "upper": [TANK_WIDTH, WALL_HEIGHT],
                 "wall_layers": 2, "dummy_layers": 2},
        "time": {"end_time": 0.3},
        "output": {"frame_interval": 0.005, "probe_interval": 0.001},
    }


def surge_front(x: np.ndarray, y: np.ndarray, spacing: float, floor: float = 0.0) -> float:
    """Leading edge of the fluid on the floor, robust to splashed particles (m).

    Takes the fluid particles within 3 l0 of the floor, sorted by x from the left
    wall, and returns the last one before the first gap wider than 2 l0: droplets
    thrown ahead of the front do not count.
    """
    near = np.sort(x[y < floor + 3.0 * spacing])
    if near.size == 0:
        return float("nan")
    gaps = np.flatnonzero(np.diff(near) > 2.0 * spacing)
    return float(near[gaps[0]] if gaps.size else near[-1])


def leading_edge(x: np.ndarray, y: np.ndarray, spacing: float, floor: float = 0.0) -> float:
    """Largest x of the fluid particles within 3 l0 of the floor (m): the first fluid to
    reach a wall downstream, a film one particle thick included, which
    :func:`surge_front`'s gap test leaves out."""
    near = x[y < floor + 3.0 * spacing]
    return float(near.max()) if near.size else float("nan")
