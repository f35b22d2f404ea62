"""Dam break of Zhou, De Kat & Buchner (1999) with a wall pressure sensor and height gauges.

A water column W = 1.2 m wide and H = 0.6 m high at the left of a tank 3.22 m
long (walls 1.0 m high, open top) collapses and hits the right wall. Measured
quantities, as in the experiment:

* ``P``: pressure on the inner face of the right wall, centred 0.16 m above the
  floor, averaged over a 0.09 m sensor face (:mod:`mpsflow.probes`);
* ``H495``, ``H992``: free-surface elevation at 0.495 m and 0.992 m from the right
  wall (height gauges, :mod:`mpsflow.probes`);
* ``front``: a height gauge 0.02 m from the right wall, whose first non-zero height
  marks the arrival of the front at the wall.

Results are compared in the experiment's dimensionless form, p/(rho g H) and
h/H against t sqrt(g/H). No measured data ship with mpsflow.
"""

from __future__ import annotations

from typing import Any

#: Tank inner length and wall height (m).
TANK_LENGTH: float = 3.22
WALL_HEIGHT: float = 1.0
#: Water column width and height H (m).
COLUMN_WIDTH: float = 1.2
COLUMN_HEIGHT: float = 0.6
#: Pressure sensor: centre on the right wall and face size (m).
SENSOR_CENTRE: tuple[float, float] = (TANK_LENGTH, 0.16)
SENSOR_SIZE: float = 0.09
#: Height gauges of the experiment: name -> distance from the right wall (m).
GAUGES: dict[str, float] = {"H495": 0.495, "H992": 0.992}
#: A numerical gauge 0.02 m from the right wall: its first non-zero height is the arrival
#: of the front at the wall (not a gauge of the experiment).
FRONT_GAUGE: tuple[str, float] = ("front", 0.02)
#: Overtopping water leaves the domain this far beyond the walls' inner faces (m);
#: upwards the domain reaches DOMAIN_TOP, well above the run-up on the right wall.
DOMAIN_OVERHANG: float = 0.02
DOMAIN_TOP: float = 3.0


def zhou_config() -> dict[str, Any]:
    """Default configuration: l0 = 20 mm (60 x 30 = 1800 fluid particles), 2.0 s of flow.

    The geometry's lengths (3.22, 1.2, 0.6 m) are multiples of 20 mm, so the right wall's
    inner face lies on the lattice at 20 mm and at 10 mm.
    """
    return {
        "name": "zhou-1999",
        "description": "Zhou et al. (1999) dam break: 1.2 m x 0.6 m column in a 3.22 m tank",
        "dimension": 2,
        "particles": {"spacing": 0.02},
        "fluid": [{"lower": [0.0, 0.0], "upper": [COLUMN_WIDTH, COLUMN_HEIGHT]}],
        "tank": {"lower": [0.0, 0.0], "upper": [TANK_LENGTH, WALL_HEIGHT],
                 "wall_layers": 2, "dummy_layers": 2},
        "domain": {"lower": [-DOMAIN_OVERHANG, -DOMAIN_OVERHANG],
                   "upper": [TANK_LENGTH + DOMAIN_OVERHANG, DOMAIN_TOP]},
        "probes": [{"name": "P", "position": list(SENSOR_CENTRE), "sensor_size": SENSOR_SIZE,
                    "sensor_normal": [-1.0, 0.0]}],
        "height_gauges": [{"name": name, "position": [TANK_LENGTH - distance, 0.0]}
                          for name, distance in (*GAUGES.items(), FRONT_GAUGE)],
        "time": {"end_time": 2.0},
        "output": {"frame_interval": 0.05, "probe_interval": 0.001},
    }
