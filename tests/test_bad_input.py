"""Bad input at the edges (issue 27): every class of bad input ends in one line naming the
field or the file (exit 2), or for a numerical failure during a run in a health stop with
the last good state saved (exit 3); never a traceback, never a silent wrong result.

Each class is tried as a class, by tables over every field or entry and by hypothesis:

1. extreme but finite numbers in every numeric option; numerical failures inside a step;
2. silent nonsense: a tiny density, overlapping fluid blocks or obstacles;
3. case files that are not UTF-8 text;
4. damaged results folders (run.pvd, frames, summary.json, probes.csv; a killed run);
5. damaged checkpoint entries on resume;
6. the Python API refusing what the CLI refuses, in its own terms;
7. a full disk, Ctrl-C at start, empty paths, numbers given as text, a case too large
   for the machine's memory.

The command line runs in this process (click's runner) except where a signal is sent.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from mpsflow import cases
from mpsflow.cli import main
from mpsflow.config import (
    CaseConfig,
    ConfigError,
    Numerics,
    apply_overrides,
    load_toml,
    validate_config,
)
from mpsflow.health import SimulationError
from mpsflow.io import read_checkpoint, write_checkpoint
from mpsflow.output import results_writer
from mpsflow.pressure.amg import amg_cg, build_hierarchy
from mpsflow.simulation import Simulation

#: The case every test starts from: a small hydrostatic tank (about 300 particles).
SMALL: list[str] = ["particles.spacing=0.04", "time.end_time=0.01"]


def fast(examples: int) -> settings:
    """Hypothesis settings of this file: ``examples`` examples, the same ones every run."""
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


def base() -> dict[str, Any]:
    return apply_overrides(cases.CASES["hydrostatic"].defaults(), SMALL)


@pytest.fixture(autouse=True)
def _quiet_process(monkeypatch: pytest.MonkeyPatch) -> None:
    # the CLI in this process: no compile worker, and malloc left as it is
    monkeypatch.setenv("MPSFLOW_COMPILE_WORKER", "0")
    monkeypatch.setenv("MPSFLOW_KEEP_FREED_MEMORY", "0")


def cli(*args: str) -> tuple[int, str]:
    """Run ``mpsflow ARGS`` in this process: (exit status, stderr); an exception that the
    command line did not turn into an exit fails the test with its traceback."""
    result = CliRunner().invoke(main, list(args), catch_exceptions=True)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stderr


def one_error_line(stderr: str) -> str:
    """The single line ``error: ...`` the command line printed, checked."""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert "Traceback" not in stderr
    return lines[0]


def one_line(message: str) -> str:
    assert message and "\n" not in message and "Traceback" not in message, message
    return message


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A completed short run (frames, probes, steps, summary, checkpoint)."""
    out = tmp_path_factory.mktemp("run") / "r"
    Simulation.from_dict(base(), ["output.frame_interval=0.005"]).run(out_dir=out)
    return out


def copy_of(run_dir: Path, tmp_path: Path) -> Path:
    target = tmp_path / "copy"
    shutil.copytree(run_dir, target)
    return target


# --------------------------------------------------------------------------- class 1


def numeric_keys(model: type[BaseModel] = CaseConfig, prefix: str = "") -> dict[str, str]:
    """Every numeric option (dotted, list items as item 0) with its kind ("number" or
    "numbers"), [numerics] left out (its components validate their own options)."""
    from mpsflow.config import _numeric_kind, _unwrap

    keys = {}
    for name, field in model.model_fields.items():
        inner = _unwrap(field.annotation)
        kind = _numeric_kind(field.annotation)
        if isinstance(inner, type) and issubclass(inner, BaseModel):
            if inner is not Numerics:
                is_list = "list[" in str(field.annotation)
                keys.update(numeric_keys(inner, f"{prefix}{name}.{'0.' if is_list else ''}"))
        elif kind is not None and name != "dimension":
            keys[prefix + name] = kind
    return keys


def with_items(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with an initial velocity, a domain, an obstacle, a probe and a height gauge,
    so that their options exist."""
    data = dict(data)
    data["fluid"] = [{**data["fluid"][0], "velocity": [0.0, 0.0]}]
    data["domain"] = {"lower": [-0.1, -0.1], "upper": [0.46, 0.7]}
    data["obstacles"] = [{"lower": [0.2, 0.0], "upper": [0.28, 0.08]}]
    data["probes"] = [{"name": "p", "position": [0.1, 0.1]}]
    data["height_gauges"] = [{"name": "g", "position": [0.1, 0.0]}]
    return data


EXTREMES: tuple[float, ...] = (1e-300, -1e-300, 5e-324, 1e300, -1e300, 1.7976931348623157e308,
                               0.0)
KEYS = numeric_keys()


def test_the_table_holds_every_numeric_option() -> None:
    for key in ("physics.density", "particles.spacing", "solver.rtol", "time.end_time",
                "fluid.0.upper", "output.frame_interval", "health.max_speed"):
        assert key in KEYS
    assert not any(k.startswith("numerics.") for k in KEYS)


def extreme_setting(key: str, value: Any, data: dict[str, Any]) -> Any:
    """The value that sets ``key`` to ``value`` (a vector: its first component, the others
    as in ``data`` or 1)."""
    node: Any = data
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, list) else (node or {}).get(part)
    if KEYS[key] == "numbers":
        return [value, *(node or [1.0, 1.0])[1:]]
    return value


@pytest.mark.parametrize("key", KEYS)
def test_extreme_numbers_are_refused_or_run_without_a_traceback(key: str) -> None:
    data = with_items(base())
    for value in EXTREMES:
        try:
            sim = Simulation.from_dict(data, {key: extreme_setting(key, value, data)})
        except ConfigError as exc:
            message = one_line(str(exc))
            field = key.split(".")[0]
            assert field in message or "particles.spacing" in message or "fluid" in message, \
                (key, value, message)
            continue
        try:  # an accepted value runs, or stops with a health check, in one line
            for _ in range(2):
                sim.step()
        except SimulationError as exc:
            one_line(str(exc))


@pytest.mark.parametrize(("setting", "expected"), [
    ("particles.spacing=1e-300", "particles.spacing = 1e-300: outside the sensible range"),
    ("particles.spacing=1e300", "particles.spacing = 1e+300: outside the sensible range"),
    ("physics.density=1e300", "physics.density = 1e+300: outside the sensible range"),
    ("solver.rtol=1e-300", "solver.rtol = 1e-300: outside the sensible range"),
    ("output.frame_interval=1e-300", "output.frame_interval = 1e-300: allowed: 0 or at least"),
])
def test_the_issues_extreme_numbers_end_in_one_line(tmp_path: Path, setting: str,
                                                    expected: str) -> None:
    status, stderr = cli("run", "hydrostatic", "--set", setting, "--quiet",
                         "--out", str(tmp_path / "x"))
    assert status == 2
    assert expected in one_error_line(stderr)


FAILURES = [ZeroDivisionError("float division by zero"), OverflowError("result too large"),
            FloatingPointError("invalid value"), np.linalg.LinAlgError("singular matrix")]


def failing_step(monkeypatch: pytest.MonkeyPatch, error: Exception, after: int) -> None:
    """Make the step's ``advance`` raise ``error`` from its call number ``after + 1`` on."""
    import mpsflow.simulation as simulation

    real, calls = simulation.advance, []

    def advance(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        if len(calls) > after:
            raise error
        return real(*args, **kwargs)

    monkeypatch.setattr(simulation, "advance", advance)


@pytest.mark.parametrize("error", FAILURES, ids=lambda e: type(e).__name__)
def test_a_numerical_failure_in_a_step_is_a_health_stop_with_the_last_good_state(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: Exception) -> None:
    failing_step(monkeypatch, error, after=3)
    out = tmp_path / "r"
    status, stderr = cli("run", "hydrostatic", *[a for s in SMALL for a in ("--set", s)],
                         "--quiet", "--out", str(out))
    line = one_error_line(stderr)
    assert status == 3
    assert "step 4, t = " in line and "numerical failure inside the step" in line
    assert type(error).__name__ in line and f"saved: mpsflow run --resume {out}" in line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "stopped" and summary["steps"] == 3
    assert summary["health_events"][-1]["kind"] == "numerical_failure"
    assert int(read_checkpoint(out / "checkpoint.npz")["clock.step"]) == 3


def test_a_cg_breakdown_ends_the_solve_unconverged_instead_of_dividing_by_zero() -> None:
    # a matrix that is not SPD (d.Ad = 0 along the first direction), preconditioned by
    # the hierarchy of an SPD one of the same size
    spd = (sp.identity(4, format="csr") * 2.0).tocsr()
    swap = sp.csr_matrix(np.kron(np.eye(2), [[0.0, 1.0], [1.0, 0.0]]))
    x, iterations, converged, residual = amg_cg(swap, np.array([1.0, 0.0, 1.0, 0.0]), None,
                                                build_hierarchy(spd), 1e-8, 10)
    assert not converged and iterations == 1 and np.all(x == 0.0)
    assert residual == pytest.approx(np.sqrt(2.0))


# --------------------------------------------------------------------------- class 2


def test_a_tiny_density_is_refused_and_the_smallest_allowed_gives_a_pressure() -> None:
    with pytest.raises(ConfigError, match="physics.density = 1e-300: outside the sensible"):
        Simulation.from_dict(base(), ["physics.density=1e-300"])
    sim = Simulation.from_dict(base(), ["physics.density=1e-3"])
    for _ in range(3):
        sim.step()
    # hydrostatic pressure rho g h at the bottom: about 1e-3 * 9.81 * 0.48 Pa
    assert 1e-3 < float(sim.state.pressure.max()) < 1e-2


def boxes(group: str, count: int) -> st.SearchStrategy[list[dict[str, list[float]]]]:
    """``count`` boxes on a 0.02 m grid inside the hydrostatic tank's interior."""
    cells = st.tuples(st.integers(0, 15), st.integers(0, 15), st.integers(1, 8),
                      st.integers(1, 8))
    return st.lists(cells, min_size=count, max_size=count).map(lambda items: [
        {"lower": [0.02 * x, 0.02 * y], "upper": [0.02 * min(x + w, 18), 0.02 * (y + h)]}
        for x, y, w, h in items])


def overlap(a: dict[str, list[float]], b: dict[str, list[float]]) -> bool:
    return all(min(ah, bh) > max(al, bl) + 1e-9 for al, ah, bl, bh in
               zip(a["lower"], a["upper"], b["lower"], b["upper"], strict=True))


@fast(120)
@given(fluid=boxes("fluid", 2), obstacles=boxes("obstacles", 2))
def test_overlapping_fluid_blocks_or_obstacles_are_refused_in_one_line(
        fluid: list[dict], obstacles: list[dict]) -> None:
    data = base()
    data["particles"] = {"spacing": 0.005}
    data["fluid"], data["obstacles"] = fluid, obstacles
    inside = [all(ol <= fl and fh <= oh for fl, fh, ol, oh in
                  zip(f["lower"], f["upper"], o["lower"], o["upper"], strict=True))
              for f in fluid for o in obstacles]
    expected = ("lies entirely inside obstacles" if any(inside) else
                "fluid.1 = " if overlap(*fluid) else
                "obstacles.1 = " if overlap(*obstacles) else None)
    try:
        validate_config(data)
    except ConfigError as exc:
        message = one_line(str(exc))
        assert expected is not None and expected in message, message
        if expected != "lies entirely inside obstacles":
            assert f"overlaps {expected.split('.')[0]}.0 = " in message, message
        return
    assert expected is None


def test_an_obstacle_into_the_tank_walls_is_refused_and_one_in_the_fluid_displaces_it(
        ) -> None:
    data = base()
    data["obstacles"] = [{"lower": [-0.05, 0.0], "upper": [0.1, 0.1]}]
    with pytest.raises(ConfigError, match=r"obstacles.0 = \[-0.05, 0.0\]..\[0.1, 0.1\]: "
                       "reaches through the tank interior's faces"):
        validate_config(data)
    # documented (docs/user-guide.md): fluid inside an obstacle's box is left out
    data["obstacles"] = [{"lower": [0.12, 0.0], "upper": [0.24, 0.2]}]
    sim = Simulation(validate_config(data))
    x = sim.state.position[sim.state.kind == 0]
    assert not np.any(np.all((x > [0.12, 0.0]) & (x < [0.24, 0.2]), axis=1))
    assert sim.state.count(0) > 0


# --------------------------------------------------------------------------- class 3

NOT_TEXT: dict[str, bytes] = {
    "random bytes": np.random.default_rng(27).bytes(2000),
    "latin-1": 'name = "café"\n'.encode("latin-1"),
    "utf-16": 'name = "x"\n'.encode("utf-16"),
    "a lone continuation byte": b'name = "\x80"\n',
}


@pytest.mark.parametrize("content", NOT_TEXT.values(), ids=NOT_TEXT.keys())
def test_a_case_file_that_is_not_utf8_is_refused_in_one_line(tmp_path: Path,
                                                              content: bytes) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    for command in ("run", "show-config"):
        status, stderr = cli(command, str(path))
        assert status == 2
        assert f"{path}: not a TOML text file (not UTF-8" in one_error_line(stderr)
    with pytest.raises(ConfigError, match="not a TOML text file"):
        Simulation.from_file(path)


def test_a_case_file_that_is_a_folder_is_refused_in_one_line(tmp_path: Path) -> None:
    (tmp_path / "case.toml").mkdir()
    status, stderr = cli("show-config", str(tmp_path / "case.toml"))
    assert status == 2 and f"{tmp_path / 'case.toml'}: " in one_error_line(stderr)


@fast(200)
@given(content=st.binary(max_size=300))
def test_any_bytes_read_as_a_mapping_or_are_refused_naming_the_file(
        tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "any.toml"
    path.write_bytes(content)
    try:
        assert isinstance(load_toml(path), dict)
    except ConfigError as exc:
        assert one_line(str(exc)).startswith(str(path))


# --------------------------------------------------------------------------- class 4


def _damage(run: Path, what: str) -> Path:
    """Damage the results folder ``run``; the damaged file."""
    frames = sorted((run / "frames").glob("*.vtu"))
    rng = np.random.default_rng(4)
    if what == "pvd garbage":
        (run / "run.pvd").write_bytes(rng.bytes(500))
        return run / "run.pvd"
    if what == "pvd without times":
        (run / "run.pvd").write_text('<VTKFile><Collection><DataSet file="frames/x.vtu"/>'
                                     "</Collection></VTKFile>")
        return run / "run.pvd"
    if what == "pvd listing no frames":
        (run / "run.pvd").write_text("<VTKFile><Collection/></VTKFile>")
        return run / "run.pvd"
    if what == "frame missing":
        frames[-1].unlink()
        return frames[-1]
    if what == "frame garbage":
        frames[-1].write_bytes(rng.bytes(3000))
        return frames[-1]
    if what == "frame truncated":
        frames[-1].write_bytes(frames[-1].read_bytes()[:900])
        return frames[-1]
    if what == "frame without kinds":
        frames[-1].write_text('<VTKFile type="UnstructuredGrid"><UnstructuredGrid><Piece '
                              'NumberOfPoints="0" NumberOfCells="0"/></UnstructuredGrid>'
                              "</VTKFile>")
        return frames[-1]
    if what == "probes garbage":
        (run / "probes.csv").write_bytes(rng.bytes(400))
        return run / "probes.csv"
    if what == "probes ragged":
        (run / "probes.csv").write_text("time,step,p.pressure\n0.1,1\n")
        return run / "probes.csv"
    if what == "probes without time":
        (run / "probes.csv").write_text("a,b\nx,y\n")
        return run / "probes.csv"
    if what == "probes with a text time":
        (run / "probes.csv").write_text("time,p.pressure\nx,2\n")
        return run / "probes.csv"
    summary = run / "summary.json"
    if what == "summary garbage":
        summary.write_bytes(rng.bytes(300))
    elif what == "summary not json":
        summary.write_text("{1,2")
    elif what == "summary a list":
        summary.write_text("[]")
    elif what == "summary of wrong types":
        summary.write_text(json.dumps({"steps": "x", "simulated_time": "y",
                                       "health_events": [1]}))
    else:
        raise AssertionError(what)
    return summary


DAMAGES: list[tuple[str, str]] = [
    ("pvd garbage", "plot"), ("pvd garbage", "animate"), ("pvd without times", "plot"),
    ("pvd listing no frames", "plot"), ("pvd listing no frames", "animate"),
    ("frame missing", "plot"), ("frame missing", "animate"), ("frame garbage", "plot"),
    ("frame garbage", "animate"), ("frame truncated", "animate"),
    ("frame without kinds", "plot"), ("probes garbage", "plot"), ("probes ragged", "plot"),
    ("probes without time", "plot"), ("probes with a text time", "plot"),
    ("summary garbage", "info"), ("summary not json", "info"), ("summary a list", "info"),
    ("summary of wrong types", "info"),
]


@pytest.mark.parametrize(("damage", "command"), DAMAGES)
def test_a_damaged_results_folder_is_refused_in_one_line_naming_the_file(
        run_dir: Path, tmp_path: Path, damage: str, command: str) -> None:
    run = copy_of(run_dir, tmp_path)
    damaged = _damage(run, damage)
    args = [command, str(run)] + (["--times", "0.01"] if command == "plot" else [])
    status, stderr = cli(*args)
    assert status == 2
    # a series without frames: animate names the folder (its message before issue 27)
    named = run if (damage, command) == ("pvd listing no frames", "animate") else damaged
    assert str(named) in one_error_line(stderr)


def test_info_on_a_killed_run_says_how_to_resume_it(run_dir: Path, tmp_path: Path) -> None:
    run = copy_of(run_dir, tmp_path)
    (run / "summary.json").unlink()  # what a SIGKILL leaves: the summary is written last
    result = CliRunner().invoke(main, ["info", str(run)])
    assert result.exit_code == 0, result.output
    assert "unfinished (no summary.json" in result.stdout
    assert f"resume:     mpsflow run --resume {run}" in result.stdout
    (run / "checkpoint.npz").write_bytes(b"not a checkpoint")
    status, stderr = cli("info", str(run))
    assert status == 2 and str(run / "checkpoint.npz") in one_error_line(stderr)


# --------------------------------------------------------------------------- class 5


def damaged(run_dir: Path, tmp_path: Path, changes: dict[str, Any]) -> Path:
    """A copy of ``run_dir`` whose checkpoint has ``changes`` (None: entry removed)."""
    run = copy_of(run_dir, tmp_path)
    data = read_checkpoint(run / "checkpoint.npz")
    for key, value in changes.items():
        if value is None:
            data.pop(key)
        else:
            data[key] = np.asarray(value)
    write_checkpoint(run / "checkpoint.npz", data)
    return run


def resume_and_step(run: Path) -> str | None:
    """Resume ``run`` for two more steps: None when it ran (or stopped in one line), the
    one-line refusal otherwise."""
    try:
        sim = Simulation.resume(run)
        sim.run(end_time=sim.time + 2.5 * sim.time_step())
    except ConfigError as exc:
        return one_line(str(exc))
    except SimulationError as exc:
        one_line(str(exc))
    return None


def issue_damages(data: dict[str, np.ndarray]) -> dict[str, tuple[dict[str, Any], str]]:
    steps = {k: v[:-2] for k, v in data.items() if k.startswith("writer.steps.")}
    solver = {k: v[:1] for k, v in data.items() if k.startswith("solver.") and v.ndim == 1
              and k not in ("solver.age", "solver.sizes", "solver.row_offset")}
    return {
        "probe columns": ({"probes.rows": data["probes.rows"][:, :-1]}, "probes.rows"),
        "shortened step table": (steps, "writer.steps.step"),
        "one shortened step column": ({"writer.steps.dt": data["writer.steps.dt"][:-1]},
                                      "writer.steps.dt"),
        "NaN time": ({"clock.time": np.nan}, "clock.time"),
        "negative time": ({"clock.time": -1.0}, "clock.time"),
        "unknown kinds": ({"state.kind": np.full_like(data["state.kind"], 9)}, "state.kind"),
        "NaN checkpoint time": ({"writer.next_checkpoint": np.nan},
                                "writer.next_checkpoint"),
        "frame after the checkpoint": ({"writer.frame_times": data["writer.frame_times"] + 1},
                                       "writer.frame_times"),
        "configuration no object": ({"config": "[1, 2]"}, "config"),
        "damaged hierarchy": ({**solver, "solver.coarse_inverse": np.zeros((3, 3))},
                              "solver."),
        "solver age": ({"solver.age": 5}, "solver.age"),
    }


def test_the_issues_damaged_checkpoints_are_refused_naming_the_entry(
        run_dir: Path, tmp_path: Path) -> None:
    data = read_checkpoint(run_dir / "checkpoint.npz")
    assert "solver.a_idx" in data  # the run's checkpoint holds an AMG hierarchy
    for name, (changes, entry) in issue_damages(data).items():
        message = resume_and_step(damaged(run_dir, tmp_path / name.replace(" ", "-"), changes))
        assert message is not None and f"entry '{entry}" in message, (name, message)


def mutations(value: np.ndarray) -> list[Any]:
    """Damaged versions of a checkpoint entry: NaN, negative, huge, another shape, text."""
    out: list[Any] = ["text", np.zeros((2, 2, 2))]
    if value.dtype.kind in "iuf" and value.size:
        out += [np.full(value.shape, -1), value.ravel()[:-1].reshape(-1),
                np.full(value.shape, 1e300)]
        if value.dtype.kind == "f":
            out.append(np.full_like(value, np.nan))
    return out


@pytest.fixture(scope="module")
def stored(run_dir: Path) -> dict[str, np.ndarray]:
    return read_checkpoint(run_dir / "checkpoint.npz")


@fast(60)
@given(data=st.data())
def test_any_damaged_entry_is_refused_naming_it_or_runs_in_one_line(
        run_dir: Path, tmp_path_factory: pytest.TempPathFactory,
        stored: dict[str, np.ndarray], data: st.DataObject) -> None:
    key = data.draw(st.sampled_from(sorted(k for k in stored if k != "format")))
    value = data.draw(st.sampled_from(mutations(stored[key])))
    run = damaged(run_dir, tmp_path_factory.mktemp("entry"), {key: value})
    message = resume_and_step(run)
    if message is not None:
        # a hierarchy is checked as a whole; a step column's length is the step column's
        named = ("solver." if key.startswith("solver.") else
                 "writer.steps." if key.startswith("writer.steps.") else key)
        assert f"entry '{named}" in message, (key, message)


# --------------------------------------------------------------------------- class 6

NOT_SECONDS: tuple[Any, ...] = (-1.0, 0.0, -0.001, math.nan, math.inf, -math.inf, "0.1",
                                True)


@pytest.mark.parametrize("value", NOT_SECONDS, ids=repr)
def test_the_api_refuses_end_times_and_steps_the_cli_refuses(value: Any) -> None:
    sim = Simulation.from_dict(base())
    with pytest.raises(ValueError, match=r"run\(\): end_time = .*: must be a finite number"):
        sim.run(end_time=value)
    with pytest.raises(ValueError, match=r"step\(\): dt = .*: must be a finite number"):
        sim.step(dt=value)
    assert sim.step_count == 0 and sim.time == 0.0


def test_api_errors_speak_in_api_terms_and_the_cli_keeps_its_own(run_dir: Path,
                                                                  tmp_path: Path) -> None:
    sim = Simulation.from_dict(base())
    with pytest.raises(ConfigError) as err:
        sim.run(out_dir=run_dir)
    assert str(err.value) == (f"out_dir {str(run_dir)!r}: folder holds another run; choose "
                              "another folder or pass overwrite=True")
    assert err.value.cli == (f"--out {str(run_dir)!r}: folder holds another run; choose "
                             "another folder or pass --overwrite")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="^out_dir .*: exists and is not a folder$"):
        sim.run(out_dir=tmp_path / "file")
    with pytest.raises(ConfigError, match="^out_dir '': empty; give a folder$"):
        results_writer(sim, "")
    with pytest.raises(ConfigError, match="^run_dir .*: no checkpoint.npz in this folder"):
        Simulation.resume(tmp_path)
    status, stderr = cli("run", "--resume", str(tmp_path))
    assert status == 2
    assert one_error_line(stderr).startswith(f"error: --resume {str(tmp_path)!r}: no "
                                             "checkpoint.npz")


# --------------------------------------------------------------------------- class 7


def test_a_full_disk_names_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import mpsflow.io.atomic as atomic

    def full(path: Path) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # as a write raises it

    monkeypatch.setattr(atomic, "_fsync_file", full)
    out = tmp_path / "r"
    status, stderr = cli("run", "hydrostatic", *[a for s in SMALL for a in ("--set", s)],
                         "--quiet", "--out", str(out))
    assert status == 2
    line = one_error_line(stderr)
    assert line.startswith(f"error: {out}") and line.endswith(": No space left on device")


@pytest.mark.parametrize("args", [("run", "hydrostatic", "--out", ""),
                                  ("run", "--resume", ""),
                                  ("plot", "RUN", "--out", ""),
                                  ("animate", "RUN", "--out", "")])
def test_an_empty_path_is_refused(run_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                  args: tuple[str, ...]) -> None:
    monkeypatch.chdir(tmp_path)
    status, stderr = cli(*[str(run_dir) if a == "RUN" else a for a in args])
    assert status == 2 and "'': empty; give a path" in one_error_line(stderr)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("key", KEYS)
def test_a_number_given_as_text_or_a_boolean_is_refused(key: str) -> None:
    data = with_items(base())
    for value in ("0.1", "2", True):
        setting = extreme_setting(key, value, data)
        with pytest.raises(ConfigError) as err:
            validate_config(apply_overrides(data, {key: setting}))
        assert "expected a number, got" in one_line(str(err.value))
        assert key.split(".")[0] in str(err.value)


def test_a_case_too_large_for_the_memory_is_refused_before_placing_particles(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import mpsflow.memory as memory

    monkeypatch.setattr(memory, "physical_memory", lambda: 8 * 2**30)
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=r"^particles.target_count = 50000000: about 5e\+07 "
                       "particles would need about 100 GB of memory"):
        Simulation.from_dict(base(), {"particles.target_count": 50_000_000})
    with pytest.raises(ConfigError, match=r"^particles.spacing = 0.0001: about 1.73e\+07"):
        Simulation.from_dict(base(), {"particles.spacing": 1e-4})
    assert time.perf_counter() - start < 1.0
    Simulation.from_dict(base())  # a small case fits


@pytest.mark.parametrize("delay", [0.3, 1.0])
def test_ctrl_c_at_start_prints_one_line(tmp_path: Path, delay: float) -> None:
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "MPSFLOW_COMPILE_WORKER": "0"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpsflow.cli", "run", "hydrostatic", "--set",
         "particles.spacing=0.04", "--quiet", "--out", str(tmp_path / "r")],
        stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode in (130, -signal.SIGINT), stderr
    assert "Traceback" not in stderr
    assert len(stderr.strip().splitlines()) == 1 and "interrupted" in stderr, stderr
