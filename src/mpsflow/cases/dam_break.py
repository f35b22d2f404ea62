"""Dam break of Hu & Kashiwagi (2004) (the paper's second test, equations.md sections 12, 15)."""

from __future__ import annotations

from typing import Any

#: Tank inner width and wall height (m), from the paper.
TANK_WIDTH: float = 1.18
WALL_HEIGHT: float = 0.22
#: Water column width and height (m), from the paper.
COLUMN_WIDTH: float = 0.68
COLUMN_HEIGHT: float = 0.12
#: Probe A on the inner face of the right wall, 0.01 m above the floor (section 15).
PROBE_A: tuple[float, float] = (TANK_WIDTH, 0.01)


def dam_break_config() -> dict[str, Any]:
    """Default configuration: l0 = 5 mm (4592 particles), 1 s of flow."""
    return {
        "name": "dam-break",
        "description": "Hu & Kashiwagi dam break: 0.68 m x 0.12 m water column in a 1.18 m tank",
        "dimension": 2,
        "particles": {"spacing": 0.005},
        "fluid": [{"lower": [0.0, 0.0], "upper": [COLUMN_WIDTH, COLUMN_HEIGHT]}],
        "tank": {"lower": [0.0, 0.0], "upper": [TANK_WIDTH, WALL_HEIGHT],
                 "wall_layers": 2, "dummy_layers": 2},
        "probes": [{"name": "A", "position": list(PROBE_A)}],
        "time": {"end_time": 1.0},
        "output": {"frame_interval": 0.02, "probe_interval": 0.0005},
    }
