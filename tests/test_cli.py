"""The command-line interface: runs write readable results; bad input fails in one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import meshio
import pytest

from mpsflow.io import read_csv

SHORT = ["--set", "time.end_time=0.004", "--set", "output.frame_interval=0.002", "--quiet"]


def mpsflow(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run the CLI in a subprocess, as a user would."""
    return subprocess.run([sys.executable, "-m", "mpsflow.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


@pytest.mark.parametrize(("case", "spacing"), [("hydrostatic", "0.02"), ("dam-break", "0.01")])
def test_run_builtin_case_writes_vtu_series(tmp_path: Path, case: str, spacing: str) -> None:
    out = tmp_path / "run"
    proc = mpsflow("run", case, "--set", f"particles.spacing={spacing}", *SHORT, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    frames = sorted((out / "frames").glob("*.vtu"))
    assert len(frames) >= 2
    pvd = (out / "run.pvd").read_text()
    for frame in frames:
        assert frame.name in pvd
        mesh = meshio.read(frame)
        assert mesh.points.shape[0] > 0
        for field in ("pressure", "velocity", "kind", "pnd", "divergence", "surface"):
            assert field in mesh.point_data
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] > 0
    assert 0.004 - 1e-12 <= summary["simulated_time"] < 0.004 + summary["dt_max"] + 1e-12
    probes = read_csv(out / "probes.csv")
    assert len(probes["time"]) > 0
    # the resolved configuration reruns
    rerun = mpsflow("run", str(out / "config.toml"), "--quiet", "--out", str(tmp_path / "again"))
    assert rerun.returncode == 0, rerun.stderr


def test_cases_and_show_config() -> None:
    listed = mpsflow("cases")
    assert listed.returncode == 0
    assert "hydrostatic" in listed.stdout and "dam-break" in listed.stdout
    for name in ("bdaf", "ddaf", "sdaf", "pnd"):
        assert name in listed.stdout
    shown = mpsflow("show-config", "dam-break", "--set", "numerics.source=ddaf")
    assert shown.returncode == 0
    assert 'source = "ddaf"' in shown.stdout


@pytest.mark.parametrize(
    ("setting", "expected"),
    [
        ("numerics.source=foo", "numerics.source"),
        ("particles.spacing=-0.01", "particles.spacing"),
        ("fluid.0.upper=[2.0, 0.1]", "outside the tank"),
        ("numerics.sorce=ddaf", "did you mean 'numerics.source'"),
        ("time.end_time=abc", "time.end_time"),
        ("probes.0.position=[5.0, 5.0]", "probes.0.position"),
    ],
)
def test_bad_input_is_one_line_without_traceback(tmp_path: Path, setting: str,
                                                 expected: str) -> None:
    proc = mpsflow("run", "dam-break", "--set", setting, "--quiet", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ")
    assert expected in lines[0]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x" / "summary.json").exists()


def test_unknown_case_and_missing_file() -> None:
    for arg in ("no-such-case", "missing.toml"):
        proc = mpsflow("run", arg)
        assert proc.returncode == 2
        assert len(proc.stderr.strip().splitlines()) == 1
        assert "Traceback" not in proc.stderr


def test_output_folder_holding_a_run_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    first = mpsflow("run", "hydrostatic", "--set", "particles.spacing=0.02", *SHORT,
                    "--out", str(out))
    assert first.returncode == 0, first.stderr
    second = mpsflow("run", "hydrostatic", "--set", "particles.spacing=0.02", *SHORT,
                     "--out", str(out))
    assert second.returncode == 2
    assert "holds another run" in second.stderr


def test_study_command_lists_and_rejects() -> None:
    listed = mpsflow("study")
    assert listed.returncode == 0
    names = ("hydrostatic-formulas", "hydrostatic-resolution", "hydrostatic-sensitivity",
             "hydrostatic-3d", "martin-moyce", "dam-break-formulas", "zhou-1999",
             "spheric-test2", "schemes", "cpu-time")
    for name in names:
        assert name in listed.stdout
    bad = mpsflow("study", "no-such-study")
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        f"error: unknown study 'no-such-study'; allowed: {', '.join(names)}"]
    no_data = mpsflow("study", "martin-moyce", "--experiment", "nothing.csv")
    assert no_data.returncode == 2
    assert no_data.stderr.strip().splitlines() == [
        "error: --experiment: study 'martin-moyce' takes no experiment file; studies that do: "
        "dam-break-formulas"]
