"""The MARIN 3D dam break with a box obstacle (Kleefsman et al. 2005; SPHERIC Test 2).

A water column 1.228 m long, 1 m wide (the tank's width) and 0.55 m high stands against
the far end wall (x = 1.992-3.22 m) of a tank 3.22 x 1 x 1 m with an open roof; released
at t = 0, it flows in -x onto a box 0.161 x 0.403 x 0.161 m on the floor, centred
across the tank (y = 0), whose water-facing face is at x = 0.8245 m. Coordinates as in
``shared/data/spheric_test2_README.md`` (x along the tank from the obstacle-side wall,
y across it from -0.5 to 0.5, z up). Measured quantities, named as in the benchmark:

* ``H1``-``H4``: free-surface elevation (height gauges, :mod:`mpsflow.probes`) on the
  tank's centre line at x = 0.496 (behind the obstacle), 0.992, 1.488 and 2.638 m
  (inside the reservoir);
* ``P1``-``P4``: pressure on the obstacle's front face (x = 0.8245, normal +x) at
  z = 0.021, 0.061, 0.101, 0.141 m; ``P5``-``P8``: on its top face (z = 0.161, normal
  +z) at x = 0.8035, 0.7635, 0.7235, 0.6835 m. All eight lie 0.0255 m off the
  obstacle's centre plane (y = +0.0255; the benchmark's figure leaves the side
  unclear, and the case is symmetric in y, so the side does not matter). Each is a
  wall sensor with a square face of SENSOR_SIZE = 0.04 m, the sensors' pitch: the
  largest face that does not overlap the next sensor and fits the obstacle.

The obstacle is built on its own lattice from its lower corner with its sides rounded
to whole cells (:mod:`mpsflow.geometry`): at l0 = 20 mm its water-facing face lies at
0.8235 m, at 30 mm at 0.8135 m. The sensors stay at the benchmark's positions.
The measured series ship with the package (``data/spheric_test2_marin_*.csv``,
read by :func:`mpsflow.studies.spheric_test2.experiment`).
"""

from __future__ import annotations

from typing import Any

#: Tank inner box (m): x 0..3.22, y -0.5..0.5, walls 1 m high.
TANK_LOWER: tuple[float, float, float] = (0.0, -0.5, 0.0)
TANK_UPPER: tuple[float, float, float] = (3.22, 0.5, 1.0)
#: Water column (m).
COLUMN_LOWER: tuple[float, float, float] = (1.992, -0.5, 0.0)
COLUMN_UPPER: tuple[float, float, float] = (3.22, 0.5, 0.55)
COLUMN_HEIGHT: float = 0.55
#: The obstacle box (m); its water-facing face is x = OBSTACLE_UPPER[0].
OBSTACLE_LOWER: tuple[float, float, float] = (0.6635, -0.2015, 0.0)
OBSTACLE_UPPER: tuple[float, float, float] = (0.8245, 0.2015, 0.161)
#: Height gauges: name -> x on the centre line (m).
GAUGES: dict[str, float] = {"H1": 0.496, "H2": 0.992, "H3": 1.488, "H4": 2.638}
#: Lateral position of the pressure sensors (m) and their face size (m).
SENSOR_Y: float = 0.0255
SENSOR_SIZE: float = 0.04
#: Pressure sensors: name -> (centre on the obstacle's face, normal into the water).
SENSORS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    **{f"P{k + 1}": ((OBSTACLE_UPPER[0], SENSOR_Y, 0.021 + 0.04 * k), (1.0, 0.0, 0.0))
       for k in range(4)},
    **{f"P{k + 5}": ((OBSTACLE_UPPER[0] - 0.021 - 0.04 * k, SENSOR_Y, OBSTACLE_UPPER[2]),
                     (0.0, 0.0, 1.0)) for k in range(4)},
}
#: The benchmark's flow time (s).
END_TIME: float = 6.0


def spheric_test2_config() -> dict[str, Any]:
    """Default configuration: l0 = 40 mm (about 10 500 fluid particles), 6 s of flow."""
    return {
        "name": "spheric-test2",
        "description": "MARIN dam break (SPHERIC Test 2): 1.228 x 1 x 0.55 m column, box "
                       "obstacle, 3.22 x 1 x 1 m tank",
        "dimension": 3,
        "particles": {"spacing": 0.04},
        "fluid": [{"lower": list(COLUMN_LOWER), "upper": list(COLUMN_UPPER)}],
        "tank": {"lower": list(TANK_LOWER), "upper": list(TANK_UPPER),
                 "wall_layers": 2, "dummy_layers": 2},
        "obstacles": [{"lower": list(OBSTACLE_LOWER), "upper": list(OBSTACLE_UPPER),
                       "wall_layers": 2, "dummy_layers": 2}],
        "probes": [{"name": name, "position": list(centre), "sensor_size": SENSOR_SIZE,
                    "sensor_normal": list(normal)} for name, (centre, normal) in SENSORS.items()],
        "height_gauges": [{"name": name, "position": [x, 0.0, 0.0]}
                          for name, x in GAUGES.items()],
        "time": {"end_time": END_TIME},
        "output": {"frame_interval": 0.05, "probe_interval": 0.001},
    }

