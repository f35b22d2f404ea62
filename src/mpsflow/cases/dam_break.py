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
#: Sensor face at A (m): the paper gives no gauge size; 0.02 m is the largest face centred
#: at A that stays on the wall (floor to 0.02 m), 4 wall particles at l0 = 5 mm.
SENSOR_A: float = 0.02
#: Water that overtops a wall leaves the domain (and is counted as lost) this far beyond the
#: wall's inner face (m), inside the wall's layers; upwards the domain reaches DOMAIN_TOP.
DOMAIN_OVERHANG: float = 0.01
DOMAIN_TOP: float = 1.0


def dam_break_config() -> dict[str, Any]:
    """Default configuration: l0 = 5 mm (4592 particles), 1 s of flow.

    Probe A is a wall sensor of face SENSOR_A (see :mod:`mpsflow.probes`); the domain ends
    DOMAIN_OVERHANG beyond the walls' inner faces, so water overtopping the 0.22 m walls
    leaves it and is counted in ``particles_lost``.
    """
    return {
        "name": "dam-break",
        "description": "Hu & Kashiwagi dam break: 0.68 m x 0.12 m water column in a 1.18 m tank",
        "dimension": 2,
        "particles": {"spacing": 0.005},
        "fluid": [{"lower": [0.0, 0.0], "upper": [COLUMN_WIDTH, COLUMN_HEIGHT]}],
        "tank": {"lower": [0.0, 0.0], "upper": [TANK_WIDTH, WALL_HEIGHT],
                 "wall_layers": 2, "dummy_layers": 2},
        "domain": {"lower": [-DOMAIN_OVERHANG, -DOMAIN_OVERHANG],
                   "upper": [TANK_WIDTH + DOMAIN_OVERHANG, DOMAIN_TOP]},
        "probes": [{"name": "A", "position": list(PROBE_A), "sensor_size": SENSOR_A,
                    "sensor_normal": [-1.0, 0.0]}],
        "time": {"end_time": 1.0},
        "output": {"frame_interval": 0.02, "probe_interval": 0.0005},
    }
