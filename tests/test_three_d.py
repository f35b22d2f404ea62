"""3D end to end (issue 25): the reduced hydrostatic-3d study against rho g h, and the
square face of a 3D wall pressure sensor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import fluid_inside_tank
from PIL import Image

from mpsflow.cases import case_config
from mpsflow.cases.hydrostatic import hydrostatic_3d_config
from mpsflow.config import ConfigError, validate_config
from mpsflow.geometry import FluidBlock, Tank, build_particles
from mpsflow.io import read_csv
from mpsflow.methods import REGISTRIES
from mpsflow.particles import FLUID
from mpsflow.probes import ProbeRecorder, Sensor
from mpsflow.simulation import Simulation
from mpsflow.studies import run_study
from mpsflow.studies.hydrostatic_3d import ERROR_TARGET_PCT


def test_reduced_hydrostatic_3d_study_reads_rho_g_h_and_keeps_every_particle_in(
        tmp_path: Path) -> None:
    # l0 = 40 mm (972 fluid particles, 9 x 9 x 12), 0.3 s in the default scheme;
    # measured: p_P -0.1 % from rho g (H - l0/2 - z_P) over 0.2-0.3 s
    run_study("hydrostatic-3d", tmp_path, reduced=True, workers=1)
    table = read_csv(tmp_path / "table_hydrostatic_3d.csv")
    assert list(table["run"]) == ["l40"]
    assert table["fluid"][0] == 9 * 9 * 12
    assert abs(table["mean_error_pct"][0]) <= ERROR_TARGET_PCT, table["mean_error_pct"]
    assert table["through_wall"][0] == 0 and table["lost"][0] == 0
    assert np.isfinite(table["noise_index_p"][0])
    with Image.open(tmp_path / "hydrostatic_3d_pressure.png") as image:
        assert image.width > 300 and image.height > 200


L0 = 0.01


@pytest.mark.parametrize(("centre", "size", "normal"), [
    ([0.2, 0.1, 0.06], 0.04, [-1.0, 0.0, 0.0]),  # the x = 0.2 wall, 4 x 4 whole footprints
    ([0.0, 0.1, 0.06], 0.035, [1.0, 0.0, 0.0]),  # the x = 0 wall, edge footprints 0.75
    ([0.1, 0.1, 0.0], 0.05, [0.0, 0.0, 3.0]),    # the floor, the normal is normalised
])
def test_3d_sensor_averages_a_linear_field_over_its_square_face(
        centre: list[float], size: float, normal: list[float]) -> None:
    state = build_particles(L0, [FluidBlock([0.0, 0.0, 0.0], [0.2, 0.2, 0.15])],
                            Tank([0.0, 0.0, 0.0], [0.2, 0.2, 0.2]))
    x, y, z = state.position.T
    state.pressure = 1000.0 + 3000.0 * x - 2000.0 * y + 5000.0 * z
    recorder = ProbeRecorder(["S"], [centre], 1.3 * L0, 1.0, L0, [Sensor(size, normal)])
    average, weight = recorder.sensor_average(state, 0)
    cx, cy, cz = centre
    assert average[0] == pytest.approx(1000.0 + 3000.0 * cx - 2000.0 * cy + 5000.0 * cz,
                                       rel=1e-12)
    assert weight * L0**2 == pytest.approx(size**2)  # the footprints tile the square face


def test_a_3d_sensor_normal_off_the_axes_is_refused_in_one_line() -> None:
    data = hydrostatic_3d_config()
    data["probes"] = [{"name": "S", "position": [0.36, 0.18, 0.1], "sensor_size": 0.04,
                       "sensor_normal": [-1.0, 1.0, 0.0]}]
    with pytest.raises(ConfigError, match=r"^probes\.0\.sensor_normal = .*one axis"):
        validate_config(data)


#: Components whose hydrostatic pressure is off in 2D as well (docs/validation/schemes.md):
#: the PND source's swings (about 1/dt^2), and the CMPS numerators, which have no gradient
#: of a linear pressure field inside the fluid (docs/operators.md). Measured after 12
#: steps at l0 = 60 mm: mean fluid pressure / rho g h 0.58 (pnd), 2.2 (cmps), 1.9 (cmps-gc);
#: the other components 1.00-1.03 (the SPH and MPS gradients 1.17 and 1.12, still in
#: their start-up).
OFF_IN_2D: set[tuple[str, str]] = {("numerics.source", "pnd"), ("numerics.gradient", "cmps"),
                                   ("numerics.gradient", "cmps-gc")}


@pytest.mark.parametrize(("key", "name"), [
    (registry.key, name) for registry in REGISTRIES if registry.key.startswith("numerics.")
    for name in registry.names()])
def test_every_scheme_component_runs_in_3d(key: str, name: str) -> None:
    # the 3D tank at l0 = 60 mm (6 x 6 x 8 fluid particles), 12 steps from rest
    sim = Simulation(case_config("hydrostatic-3d", {"particles.spacing": 0.06, key: name}))
    for _ in range(12):
        sim.step()
    state = sim.state
    fluid = state.kind == FLUID
    assert np.isfinite(state.pressure).all() and np.isfinite(state.velocity).all()
    assert fluid_inside_tank(sim) and not sim.health.crossed_ids
    z = state.position[fluid, 2]
    ratio = state.pressure[fluid].mean() / np.mean(1000.0 * 9.81 * (0.48 - 0.03 - z))
    if (key, name) not in OFF_IN_2D:
        assert 0.9 < ratio < 1.25, ratio


def test_a_fluid_particle_inside_the_obstacle_counts_as_through_a_wall() -> None:
    sim = Simulation(case_config("spheric-test2", {"particles.spacing": 0.08}))
    state = sim.state
    assert sim.health.screen(state, 0, 0.0).beyond_walls == 0
    fluid = np.flatnonzero(state.kind == FLUID)
    # the obstacle's middle, and either side of its first layer's centre line on the
    # water-facing side (the built box is l0/2 beyond it: 0.6635-0.8235 m at 80 mm)
    lower, upper = sim.health.solid_bounds[0]
    assert upper[0] == pytest.approx(0.6635 + 2 * 0.08 - 0.04)
    state.position[fluid[0]] = 0.5 * (lower + upper)
    state.position[fluid[1]] = [upper[0] - 1e-6, 0.0, 0.05]
    state.position[fluid[2]] = [upper[0] + 1e-6, 0.0, 0.05]  # outside: not counted
    screen = sim.health.screen(state, 1, 0.01)
    assert screen.beyond_walls == 2
    assert sorted(screen.crossed_ids) == sorted(state.ids[fluid[:2]])
