"""Pictures of a 3D run: the oblique view and the vertical slice of `mpsflow plot`, the
slice's GIF, and the 2D file names kept. The results folders are written with mpsflow.io
(frames of a built tank at a few times), so no simulation runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.image import imread
from PIL import Image

from mpsflow import io, plotting
from mpsflow.cli import main
from mpsflow.geometry import FluidBlock, Obstacle, Tank, build_particles
from mpsflow.particles import FLUID

L0 = 0.025
#: The lattice rows of y (cell centres): the fluid fills rows 0..3, the tank's solids -4..7.
ROWS = (np.arange(-4, 8) + 0.5) * L0


def write_run(out: Path, dim: int, times: tuple[float, ...] = (0.0, 0.05, 0.1),
              summary: bool = True) -> Path:
    """A results folder with frames of a small tank (3D: with an obstacle), the fluid
    moving along x and a hydrostatic pressure, a summary with the spacing and a config
    naming the obstacle."""
    if dim == 3:
        state = build_particles(L0, [FluidBlock([0, 0, 0], [0.1, 0.1, 0.1])],
                                Tank([0, 0, 0], [0.2, 0.1, 0.15]),
                                [Obstacle([0.15, 0, 0], [0.175, 0.1, 0.05])])
    else:
        state = build_particles(L0, [FluidBlock([0, 0], [0.1, 0.1])], Tank([0, 0], [0.2, 0.15]))
    fluid = state.kind == FLUID
    z0 = state.position[:, -1].copy()
    frames = []
    for k, t in enumerate(times):
        state.position[fluid, 0] += 0.2 * t * z0[fluid]  # a shear: the top moves ahead
        state.pressure[fluid] = 1000.0 * 9.81 * (0.1 - z0[fluid]) * (1.0 + t)
        name = f"frames/frame_{k:06d}.vtu"
        io.write_frame(out / name, state, t)
        frames.append((t, name))
    io.write_pvd(out / "run.pvd", frames)
    if summary:
        io.write_json(out / "summary.json", {"spacing": L0, "dimension": dim})
    io.write_toml(out / "config.toml", {"dimension": dim, "particles": {"spacing": L0},
                                        "obstacles": [{"lower": [0.15, 0.0, 0.0],
                                                       "upper": [0.175, 0.1, 0.05]}]})
    return out


@pytest.fixture(scope="module")
def run3d(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_run(tmp_path_factory.mktemp("results") / "tank3d", 3)


def coloured(path: Path, width: float = 0.75) -> int:
    """Pixels of the PNG's left part (without the colour bar) that are neither grey nor
    white: the colour-mapped fluid."""
    image = imread(path)
    rgb = image[:, : int(width * image.shape[1]), :3]
    return int(np.count_nonzero(rgb.max(axis=2) - rgb.min(axis=2) > 0.15))


def test_3d_snapshots_write_a_view_and_a_slice(run3d: Path, tmp_path: Path) -> None:
    paths = plotting.plot_snapshots(run3d, times=[0.0, 0.1], out_dir=tmp_path, dpi=60)
    assert [p.name for p in paths] == [
        "snapshot_pressure_00_view.png", "snapshot_pressure_00_slice.png",
        "snapshot_pressure_01_view.png", "snapshot_pressure_01_slice.png"]
    for path in paths:
        image = imread(path)
        assert image.ndim == 3 and image.shape[1] == 8 * 60 and image.shape[2] == 4, path
        assert coloured(path) > 200, path  # the fluid, coloured, in both kinds of picture
    assert imread(paths[0]).shape[0] == 5 * 60  # the view: 8 x 5 inches


def test_slice_through_the_wall_shows_no_fluid(run3d: Path, tmp_path: Path) -> None:
    # the row y = -l0/2 lies in the tank's front wall: grey solids only, no colour
    paths = plotting.plot_snapshots(run3d, times=[0.1], out_dir=tmp_path, dpi=60,
                                    slice_y=ROWS[3])
    assert coloured(paths[1]) == 0
    assert np.count_nonzero(imread(paths[1])[..., :3].min(axis=2) < 0.9) > 1000  # walls
    with pytest.raises(ValueError, match=r"slice y = 0\.5 m: outside the particles"):
        plotting.plot_snapshots(run3d, out_dir=tmp_path, slice_y=0.5)


def test_slice_mask_keeps_the_particles_within_half_a_spacing() -> None:
    y = np.array([0.0, 0.0124, 0.0125, 0.0126, -0.0124, -0.0125, 0.03])
    points = np.column_stack([np.zeros_like(y), y, np.ones_like(y)])
    assert plotting.slice_mask(points, 0.0, L0).tolist() == [True, True, False, False,
                                                             True, False, False]


def test_the_default_slice_is_one_lattice_row_of_fluid_and_solids(run3d: Path) -> None:
    loaded = plotting._load_frames(plotting.frame_list(run3d)[:1], "pressure")
    _, extent, spacing, plane = plotting._scene(run3d, loaded, None)
    assert spacing == L0 and plane is not None and plane[1] == L0
    # the middle of the y-extent falls between the rows 1 and 2; the slice is one of them
    assert 0.5 * (extent[0][1] + extent[1][1]) == pytest.approx(0.05)
    assert min(abs(plane[0] - ROWS[[5, 6]])) < 1e-12
    frame, values = plotting._in_slice(loaded[0][1], loaded[0][2], plane)
    points, kind = loaded[0][1]["points"], loaded[0][1]["kind"]
    assert np.all(np.abs(frame["points"][:, 1] - plane[0]) < L0 / 2)
    row = np.abs(points[:, 1] - plane[0]) < 1e-9
    assert len(values) == np.count_nonzero(row)  # exactly that row
    # fluid 4 x 4 in x-z; tank (8 + 8) x (6 + 4) cells less its inside 8 x 6; obstacle 1 x 2
    assert np.count_nonzero(frame["kind"] == FLUID) == np.count_nonzero(row & (kind == FLUID))
    assert np.count_nonzero(frame["kind"] == FLUID) == 16
    assert np.count_nonzero(frame["kind"] != FLUID) == 16 * 10 - 8 * 6 + 2


def test_2d_run_keeps_one_snapshot_per_time(tmp_path: Path) -> None:
    run = write_run(tmp_path / "tank2d", 2)
    paths = plotting.plot_snapshots(run, times=[0.0, 0.1], out_dir=tmp_path / "p", dpi=60)
    assert [p.name for p in paths] == ["snapshot_pressure_00.png", "snapshot_pressure_01.png"]
    assert coloured(paths[0]) > 200
    with pytest.raises(ValueError, match="a 2D run has no slice"):
        plotting.plot_snapshots(run, out_dir=tmp_path / "p", slice_y=0.05)


def test_slice_y_reaches_plot_and_animate_through_the_cli(run3d: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["plot", str(run3d), "--times", "0.1", "--slice-y",
                                       str(ROWS[3]), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert [Path(p).name for p in result.output.split()] == [
        "snapshot_pressure_00_view.png", "snapshot_pressure_00_slice.png"]
    assert coloured(tmp_path / "snapshot_pressure_00_slice.png") == 0  # the wall row
    gif = tmp_path / "slice.gif"
    result = CliRunner().invoke(main, ["animate", str(run3d), "--slice-y", str(ROWS[5]),
                                       "--out", str(gif)])
    assert result.exit_code == 0, result.output
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == 3
    for command in ("plot", "animate"):
        result = CliRunner().invoke(main, [command, str(run3d), "--slice-y", "-1"])
        assert result.exit_code == 2 and "slice y = -1 m: outside the particles" in result.output


def test_3d_run_without_a_spacing_is_refused_in_one_line(tmp_path: Path) -> None:
    run = write_run(tmp_path / "bare", 3, times=(0.0,), summary=False)
    plotting.plot_snapshots(run, out_dir=tmp_path / "p", dpi=40)  # l0 from config.toml
    (run / "config.toml").write_text("dimension = 3\n")
    with pytest.raises(ValueError, match=r"summary.json: no particle spacing"):
        plotting.plot_snapshots(run, out_dir=tmp_path / "p")
