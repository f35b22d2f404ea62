"""Looking at results: plots, animation, run info, and the run log (file and --verbose)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from PIL import Image

import mpsflow.cases as cases
from mpsflow import plotting
from mpsflow.cli import main
from mpsflow.io import read_csv


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short dam break (the default scheme at the paper's dt cap: 250 steps of 0.2 ms)
    with 6 frames and a probe."""
    out = tmp_path_factory.mktemp("results") / "db"
    cases.dam_break(spacing=0.02, end_time=0.05, output__frame_interval=0.01,
                    time__dt_max_per_spacing=0.01).run(out_dir=out)
    return out


def check_png(path: Path, min_bytes: int = 10_000) -> tuple[int, int]:
    assert path.exists() and path.stat().st_size > min_bytes, path
    with Image.open(path) as image:
        assert image.format == "PNG"
        image.load()
        assert image.getextrema() != ((255, 255), (255, 255), (255, 255), (255, 255))
        return image.size


def test_plot_command_writes_probe_and_snapshot_pngs(run_dir: Path) -> None:
    result = CliRunner().invoke(main, ["plot", str(run_dir), "--times", "0.0,0.03,0.05",
                                       "--probe-field", "pressure", "--probe-field", "pnd"])
    assert result.exit_code == 0, result.output
    written = [Path(line) for line in result.output.split()]
    assert [p.name for p in written] == [
        "probes_pressure.png", "probes_pnd.png", "snapshot_pressure_00.png",
        "snapshot_pressure_01.png", "snapshot_pressure_02.png"]
    for path in written:
        width, height = check_png(path)
        assert width >= 800 and height >= 250


def test_snapshots_share_one_colour_scale(run_dir: Path, tmp_path: Path) -> None:
    frames = plotting.select_frames(plotting.frame_list(run_dir))
    assert len(frames) == plotting.DEFAULT_SNAPSHOTS
    loaded = plotting._load_frames(frames, "speed")
    lo, hi = plotting._colour_range(loaded)
    assert lo == 0.0 and hi > 0.1  # at rest at t = 0, moving at the end
    paths = plotting.plot_snapshots(run_dir, "speed", out_dir=tmp_path)
    assert len(paths) == plotting.DEFAULT_SNAPSHOTS
    for path in paths:
        check_png(path)
    with pytest.raises(ValueError, match="no field 'nope'"):
        plotting.plot_snapshots(run_dir, "nope", out_dir=tmp_path)


def test_animate_writes_a_gif_of_every_frame(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "db.gif"
    result = CliRunner().invoke(main, ["animate", str(run_dir), "--field", "speed",
                                       "--fps", "5", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 20_000
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == len(plotting.frame_list(run_dir)) == 6
        assert gif.size[0] >= 500


def test_info_prints_the_summary(run_dir: Path) -> None:
    result = CliRunner().invoke(main, ["info", str(run_dir)])
    assert result.exit_code == 0, result.output
    text = result.output
    for expected in ("status:     completed", "case:       dam-break (source mixed",
                     "spacing:    0.02 m", "steps:      250 to t = 0.05 s", "particle-steps/s",
                     "health:     0 events"):
        assert expected in text, text
    missing = CliRunner().invoke(main, ["info", str(run_dir / "nothing")])
    assert missing.exit_code == 2 and "error: " in missing.output


def test_run_log_holds_versions_configuration_and_frames(run_dir: Path) -> None:
    log = (run_dir / "run.log").read_text()
    for expected in ("mpsflow 0.1.0", "numpy ", "numba ", "scipy ", "platform ",
                     "case dam-break: source mixed", "l0 = 0.02 m", "health: max_speed",
                     "completed: 250 steps"):
        assert expected in log, expected
    frames = [line for line in log.splitlines() if " frame " in line]
    assert len(frames) == 6
    assert "frame 5: step 250, t = 0.05 s, dt 0.0002 s, PPE " in frames[-1]
    assert "kinetic energy" in frames[-1] and "fluid 204, particles 560" in frames[-1]


def test_verbose_prints_the_log_lines(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mpsflow.cli", "run", "hydrostatic", "--set",
         "particles.spacing=0.02", "--set", "time.end_time=0.004", "--set",
         "output.frame_interval=0.002", "--set", "time.dt_max_per_spacing=0.01", "--verbose",
         "--out", str(tmp_path / "v")],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "frame 2: step 20" in proc.stderr and "numba" in proc.stderr


def test_last_step_is_not_shortened_to_land_on_the_end_time(tmp_path: Path) -> None:
    # a projection step's pressure scales with 1/dt: a short last step would distort the
    # final frame, so the run ends with the first full step that reaches end_time
    end = 0.01 + 1e-5  # not a multiple of dt = dt_max = 3e-4 s at l0 = 30 mm
    cases.hydrostatic(spacing=0.03, end_time=end).run(out_dir=tmp_path / "h")
    steps = read_csv(tmp_path / "h" / "steps.csv")
    assert steps["dt"][-1] == steps["dt"][-2]
    assert end - 1e-12 <= steps["time"][-1] < end + steps["dt"][-1]
    assert steps["time"][-2] < end
