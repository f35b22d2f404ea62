"""Checkpoints, resume and interruption.

* A run stopped at a checkpoint and resumed gives the probe series, step table, frames
  and final state of an uninterrupted run, bit for bit (1 numba thread).
* SIGTERM finishes the step, writes a checkpoint and exits with 130; ``--resume`` continues.
* SIGKILL at a random moment leaves only complete, readable files.
* The same configuration and thread count gives the same results.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import meshio
import numba
import numpy as np
import pytest

import mpsflow.cases as cases
from mpsflow.checkpoint import CHECKPOINT_NAME, FORMAT, checkpoint_config
from mpsflow.config import ConfigError
from mpsflow.io import read_checkpoint, read_csv, read_pvd, write_checkpoint, write_toml
from mpsflow.simulation import Simulation

#: A dam break coarse enough for about a millisecond per step, long enough for the
#: neighbour list to be rebuilt many times after the checkpoint: the default scheme (its
#: shifting, corrected gradient and surface test are part of what must resume) at the
#: paper's dt cap, 0.2 ms, for 750 steps.
RUN = {"spacing": 0.02, "end_time": 0.15, "output__frame_interval": 0.01,
       "output__checkpoint_interval": 0.0, "output__probe_interval": 0.0,
       "time__dt_max_per_spacing": 0.01}
STOP_STEP = 263


@pytest.fixture
def one_thread():
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)


class StopAt:
    """Callback that asks the run to stop after step ``step``."""

    def __init__(self, step: int) -> None:
        self.step = step

    def after_step(self, sim: Simulation, info) -> None:
        if sim.step_count == self.step:
            sim.request_stop("test")


def same_state(a: Simulation, b: Simulation) -> None:
    for name, value in a.state.arrays().items():
        assert np.array_equal(value, b.state.arrays()[name]), name


def same_files(a: Path, b: Path) -> None:
    for name in ("probes.csv", "steps.csv", "run.pvd"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    frames_a = sorted(p.name for p in (a / "frames").iterdir())
    assert frames_a == sorted(p.name for p in (b / "frames").iterdir())
    for name in frames_a:
        assert (a / "frames" / name).read_bytes() == (b / "frames" / name).read_bytes(), name


def _steps_keep_their_starting_arrays(sim: Simulation, until) -> None:
    sim.step()
    while not until(sim):
        before = {k: v.copy() for k, v in sim.state.arrays().items()}
        step = sim.step_count
        sim.step()
        snap = sim.last_good
        assert snap is not None and snap.step == step
        for name, value in before.items():
            assert np.array_equal(snap.states["state"][name], value, equal_nan=True), name
        assert not np.shares_memory(snap.states["state"]["position"], sim.state.position)


def test_last_good_state_is_the_state_before_the_step() -> None:
    # The snapshot holds the state's arrays without copying them: a step (the
    # semi-implicit step, removing particles that left the domain) must leave the arrays
    # it started from untouched. A dam break (pressures, walls), then a block falling out
    # of its domain. (Sorting, every 100 steps, comes before the snapshot.)
    sim = cases.dam_break(spacing=0.02)
    _steps_keep_their_starting_arrays(sim, lambda s: s.step_count >= 30)
    assert float(np.abs(sim.state.pressure).max()) > 100.0
    sim = Simulation.from_dict({
        "name": "drop", "particles": {"spacing": 0.02},
        "fluid": [{"lower": [0.0, 0.1], "upper": [0.1, 0.2]}],
        "domain": {"lower": [-0.1, 0.09], "upper": [0.2, 0.3]},
        "time": {"end_time": 0.2}, "health": {"max_lost_fraction": 1.0},
    })
    _steps_keep_their_starting_arrays(sim, lambda s: s.lost > 0 or s.step_count >= 2000)
    assert sim.lost > 0


@pytest.mark.parametrize("preconditioner", ["jacobi", "amg"])
def test_resumed_run_equals_uninterrupted_run_bit_for_bit(tmp_path: Path, one_thread,
                                                          preconditioner: str) -> None:
    # with AMG the hierarchy kept from step to step is rebuilt from the checkpoint
    run = RUN | {"solver__preconditioner": preconditioner}
    straight = cases.dam_break(**run)
    expected = straight.run(out_dir=tmp_path / "a")
    interrupted = cases.dam_break(**run)
    part = interrupted.run(out_dir=tmp_path / "b", callbacks=[StopAt(STOP_STEP)])
    assert part.status == "interrupted" and interrupted.step_count == STOP_STEP
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert summary["resume"] == f"mpsflow run --resume {tmp_path / 'b'}"

    resumed = Simulation.resume(tmp_path / "b")
    assert (resumed.step_count, resumed.time) == (STOP_STEP, interrupted.time)
    builds_at_checkpoint = resumed.nlist.builds
    result = resumed.run()
    assert result.status == "completed"
    assert resumed.nlist.builds > builds_at_checkpoint + 3  # rebuilt after the checkpoint
    if preconditioner == "amg":
        assert resumed.solver.preconditioner.builds == straight.solver.preconditioner.builds > 3
    assert resumed.step_count == straight.step_count
    same_state(straight, resumed)
    for name, column in expected.probes.items():
        assert np.array_equal(column, result.probes[name]), name
    same_files(tmp_path / "a", tmp_path / "b")
    for key in ("steps", "simulated_time", "neighbour_builds", "ppe_iterations_max",
                "dt_min", "particles_lost", "health_events"):
        assert result.summary[key] == expected.summary[key], key

    # the Python API: a Simulation from the checkpoint file continues in memory
    again = Simulation.from_checkpoint(tmp_path / "a" / CHECKPOINT_NAME,
                                       ["time.end_time=0.2"])
    assert again.step_count == straight.step_count
    straight.run(end_time=0.2)
    again.run()
    same_state(straight, again)


def test_a_finished_run_is_extended_by_resuming_with_a_later_end_time(
        tmp_path: Path, one_thread) -> None:
    short = {**RUN, "end_time": 0.05}
    straight = cases.dam_break(**RUN)
    straight.run(out_dir=tmp_path / "a")
    cases.dam_break(**short).run(out_dir=tmp_path / "b")
    resumed = Simulation.resume(tmp_path / "b", ["time.end_time=0.15"])
    resumed.run()
    same_state(straight, resumed)
    same_files(tmp_path / "a", tmp_path / "b")
    config = tomllib.loads((tmp_path / "b" / "config.toml").read_text())
    assert config["time"]["end_time"] == 0.15
    log = (tmp_path / "b" / "run.log").read_text()
    assert "resumed from checkpoint.npz at step 250" in log


def test_a_hard_interrupt_leaves_a_consistent_checkpoint(tmp_path: Path, one_thread) -> None:
    short = {**RUN, "end_time": 0.03, "output__frame_interval": 0.002}

    class Abort:
        def after_step(self, sim: Simulation, info) -> None:
            if sim.step_count == 40:  # after the results writer handled step 40
                raise KeyboardInterrupt

    straight = cases.dam_break(**short)
    straight.run(out_dir=tmp_path / "a")
    with pytest.raises(KeyboardInterrupt):
        cases.dam_break(**short).run(out_dir=tmp_path / "b", callbacks=[Abort()])
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert int(read_checkpoint(tmp_path / "b" / CHECKPOINT_NAME)["clock.step"]) == 40
    assert read_csv(tmp_path / "b" / "steps.csv")["step"].tolist() == list(range(1, 41))
    resumed = Simulation.resume(tmp_path / "b")
    resumed.run()
    same_state(straight, resumed)
    same_files(tmp_path / "a", tmp_path / "b")


def test_resume_refuses_other_physics_and_missing_checkpoints(tmp_path: Path) -> None:
    cases.hydrostatic(spacing=0.02, end_time=0.002).run(out_dir=tmp_path / "r")
    with pytest.raises(ConfigError, match="--set numerics.source: cannot change when resuming"):
        Simulation.resume(tmp_path / "r", ["numerics.source=ddaf"])
    config = tmp_path / "r" / "config.toml"
    config.write_text(config.read_text().replace('source = "mixed"', 'source = "bdaf"'))
    with pytest.raises(ConfigError, match="numerics.source: differs from the checkpoint"):
        Simulation.resume(tmp_path / "r")
    with pytest.raises(ConfigError, match="no checkpoint.npz in this folder"):
        Simulation.resume(tmp_path)
    (tmp_path / "bad.npz").write_bytes(b"not a zip file")
    with pytest.raises(ConfigError, match="not a readable checkpoint"):
        Simulation.from_checkpoint(tmp_path / "bad.npz")


def test_checkpoint_file_round_trip(tmp_path: Path) -> None:
    sim = cases.hydrostatic(spacing=0.02, end_time=0.002)
    sim.run()
    sim.save_checkpoint(tmp_path / "c.npz")
    data = read_checkpoint(tmp_path / "c.npz")
    assert str(data["format"]) == FORMAT
    assert int(data["clock.step"]) == sim.step_count
    assert np.array_equal(data["state.pressure"], sim.state.pressure)  # the PPE warm start
    write_checkpoint(tmp_path / "d.npz", data)
    again = read_checkpoint(tmp_path / "d.npz")
    assert all(np.array_equal(again[k], v) for k, v in data.items())
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def saved(path: Path, data: dict, changed: dict, dropped: tuple[str, ...] = ()) -> Path:
    """``data`` with the entries ``changed`` and without those starting with ``dropped``,
    written to ``path``."""
    write_checkpoint(path, {k: v for k, v in {**data, **changed}.items()
                            if not k.startswith(dropped)})
    return path


def test_checkpoint_formats_read_and_refused(tmp_path: Path) -> None:
    sim = cases.hydrostatic(spacing=0.02, end_time=0.002)
    sim.run()
    data = sim.checkpoint_arrays()
    assert any(k.startswith("solver.") for k in data)

    # format 1 (before the hierarchy was stored) still reads; without solver entries the
    # hierarchy is built on the next solve
    v2 = read_checkpoint(V2_CHECKPOINT)
    old = Simulation.from_checkpoint(saved(tmp_path / "v1.npz", v2, {"format": np.array(
        "mpsflow-checkpoint-1")}, ("solver.",)))
    old.step()
    assert old.step_count == int(v2["step"]) + 1
    with pytest.raises(ConfigError, match="format 'mpsflow-checkpoint-9' is not one this "
                       "mpsflow reads .*written by another mpsflow version"):
        Simulation.from_checkpoint(saved(tmp_path / "v9.npz", data,
                                         {"format": np.array("mpsflow-checkpoint-9")}))
    with pytest.raises(ConfigError, match="not an mpsflow checkpoint"):
        Simulation.from_checkpoint(saved(tmp_path / "other.npz", data,
                                         {"format": np.array("something")}))
    with pytest.raises(ConfigError, match="incomplete or damaged, cannot restore it "
                       r"\(KeyError: 'nlist.reference'\)"):
        Simulation.from_checkpoint(saved(tmp_path / "cut.npz", data, {}, ("nlist.reference",)))
    with pytest.raises(ConfigError, match=r"\(KeyError: 'run'\)"):
        Simulation.from_checkpoint(saved(tmp_path / "cut2.npz", v2, {}, ("run",)))


#: A checkpoint of format 2 written by mpsflow 6b114a7, and the particles and probe
#: series that version reached continuing it (tests/data/make_checkpoint_v2.py).
V2_CHECKPOINT = Path(__file__).parent / "data" / "checkpoint_v2.npz"
V2_CONTINUED = Path(__file__).parent / "data" / "checkpoint_v2_continued.npz"


@pytest.mark.parametrize("into_folder", [False, True])
def test_a_format_2_checkpoint_continues_as_the_version_that_wrote_it(
        tmp_path: Path, one_thread, into_folder: bool) -> None:
    expected = np.load(V2_CONTINUED)
    end = ["time.end_time=0.04"]
    if into_folder:  # the results writer takes its schedule back too
        run_dir = tmp_path / "run"
        (run_dir / "frames").mkdir(parents=True)
        shutil.copy(V2_CHECKPOINT, run_dir / CHECKPOINT_NAME)
        write_toml(run_dir / "config.toml", checkpoint_config(read_checkpoint(V2_CHECKPOINT)))
        sim = Simulation.resume(run_dir, end)
    else:
        sim = Simulation.from_checkpoint(V2_CHECKPOINT, end)
    assert sim.solver.state()  # the stored AMG hierarchy
    result = sim.run()
    # The same steps, and the same numbers to round-off: the HL Laplacian's branch in the
    # PPE assembly (066cd6a) changed how the compiler sums the SPH rows, by 3e-17 m in
    # positions and 2e-11 Pa in pressure after these 134 steps (bit for bit before it).
    assert sim.step_count == int(expected["steps"])
    for name, value in sim.state.arrays().items():
        want = expected[name]
        if value.dtype.kind == "f":
            scale = max(float(np.max(np.abs(want), initial=0.0)), 1.0)
            np.testing.assert_allclose(value, want, rtol=0, atol=1e-12 * scale, err_msg=name)
        else:
            assert np.array_equal(value, want), name
    for name, column in result.probes.items():
        want = expected[f"probes.{name}"]
        scale = max(float(np.nanmax(np.abs(want), initial=0.0)), 1.0)
        np.testing.assert_allclose(column, want, rtol=0, atol=1e-12 * scale, equal_nan=True,
                                   err_msg=name)
    if into_folder:
        steps = read_csv(tmp_path / "run" / "steps.csv")["step"]
        assert steps.tolist() == list(range(1, sim.step_count + 1))
        assert str(read_checkpoint(tmp_path / "run" / CHECKPOINT_NAME)["format"]) == FORMAT


@pytest.mark.parametrize(("entry", "value", "message"), [
    ("state.kind", np.zeros(3, dtype=np.int8), r"entry 'state.kind': expected shape \(\d+,\)"),
    ("state.kind", "text", "entry 'state.kind': expected int8 values, got str"),
    ("state.position", np.full((2, 2), np.nan), "entry 'state.position': holds NaN"),
    ("state.ids", -1, "entry 'state.ids': expected shape"),
    ("clock.step", -3, "entry 'clock.step': holds values below 0"),
    ("clock.time", np.inf, "entry 'clock.time': holds NaN or infinite values"),
    ("nlist.reference", np.zeros((4, 3)), r"entry 'nlist.reference': expected shape \(\*, 2\)"),
    ("probes.rows", np.zeros((2, 3)), r"entry 'probes.rows': expected shape \(\*, \d+\)"),
    ("health.events", "[{\"kind\": 1}]", "entry 'health.events': unreadable"),
    ("health.crossed_ids", np.array([1.5]), "entry 'health.crossed_ids': expected int64"),
    ("stats.wall", -1.0, "entry 'stats.wall': holds values below 0"),
    ("phases.solve", np.nan, "entry 'phases.solve': holds NaN"),
])
def test_a_damaged_entry_is_refused_in_one_line_naming_it(
        tmp_path: Path, entry: str, value, message: str) -> None:
    sim = cases.hydrostatic(spacing=0.03, end_time=0.002)
    sim.run()
    path = saved(tmp_path / "bad.npz", sim.checkpoint_arrays(), {entry: np.asarray(value)})
    with pytest.raises(ConfigError, match=f"incomplete or damaged, cannot restore it "
                       f"\\(StateError: {message}") as err:
        Simulation.from_checkpoint(path)
    assert "\n" not in str(err.value)


def test_a_damaged_writer_entry_is_refused_when_resuming(tmp_path: Path) -> None:
    cases.hydrostatic(spacing=0.03, end_time=0.002).run(out_dir=tmp_path / "r")
    path = tmp_path / "r" / CHECKPOINT_NAME
    data = read_checkpoint(path)
    names = data["writer.frame_names"].copy()
    names[-1] = "../../x.vtu"
    saved(path, data, {"writer.frame_names": names})
    with pytest.raises(ConfigError, match="cannot resume .entry 'writer.frame_names': holds a "
                       "name that is no frames/frame_NNNNNN.vtu"):
        Simulation.resume(tmp_path / "r").run()


def test_components_take_back_their_state() -> None:
    # every component's load_state(state()) leaves it as it was, and the snapshot holds
    # the probe rows recorded so far without copying them (later rows come after them)
    sim = cases.dam_break(spacing=0.03, end_time=0.01, output__probe_interval=0.001)
    sim.run()
    snap = sim.snapshot()
    rows = snap.states["probes"]["rows"]
    before = rows.copy()
    assert len(rows) == len(sim.probes) > 0
    sim.run(end_time=0.02)
    assert len(sim.probes) > len(rows)
    assert np.array_equal(rows, before, equal_nan=True)
    assert np.array_equal(sim.probes.state()["rows"][:len(rows)], rows, equal_nan=True)
    again = cases.dam_break(spacing=0.03, end_time=0.01, output__probe_interval=0.001)
    for name, component in again.components().items():
        component.load_state(snap.states[name])
        state = component.state()
        assert state.keys() == snap.states[name].keys(), name
        for key, value in state.items():
            a, b = np.asarray(value), np.asarray(snap.states[name][key])
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (name, key)


def test_same_configuration_gives_the_same_results() -> None:
    # default (multi-threaded) numba: every parallel loop writes per particle, no reductions
    first = cases.dam_break(spacing=0.02, end_time=0.02)
    second = cases.dam_break(spacing=0.02, end_time=0.02)
    a, b = first.run(), second.run()
    same_state(first, second)
    assert all(np.array_equal(a.probes[k], b.probes[k]) for k in a.probes)


# ----------------------------------------------------------------------- processes

def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "mpsflow.cli", *args]


ENV = {**os.environ, "NUMBA_NUM_THREADS": "1"}
LONG = ["run", "dam-break", "--set", "particles.spacing=0.02", "--set", "time.end_time=0.15",
        "--set", "output.frame_interval=0.01", "--set", "output.checkpoint_interval=0.05",
        "--set", "output.probe_interval=0.0", "--quiet"]


def wait_for_frames(folder: Path, count: int, proc: subprocess.Popen, timeout: float = 120
                    ) -> None:
    deadline = time.monotonic() + timeout
    while len(list((folder / "frames").glob("frame_*.vtu"))) < count:
        assert proc.poll() is None, "the run ended before it could be interrupted"
        assert time.monotonic() < deadline
        time.sleep(0.02)


def test_sigterm_writes_a_checkpoint_and_resume_matches_a_straight_run(tmp_path: Path) -> None:
    straight = subprocess.run(cli(*LONG, "--out", str(tmp_path / "a")), env=ENV,
                              capture_output=True, text=True, timeout=300)
    assert straight.returncode == 0, straight.stderr
    out = tmp_path / "b"
    proc = subprocess.Popen(cli(*LONG, "--out", str(out)), env=ENV, stderr=subprocess.PIPE,
                            text=True)
    wait_for_frames(out, 4, proc)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted (SIGTERM) at step "), stderr
    assert lines[0].endswith(f"resume with: mpsflow run --resume {out}")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    step = int(read_checkpoint(out / CHECKPOINT_NAME)["clock.step"])
    assert step == summary["steps"]
    resumed = subprocess.run(cli("run", "--resume", str(out), "--quiet"), env=ENV,
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    same_files(tmp_path / "a", out)


def check_complete(folder: Path) -> None:
    """Every result file is complete: VTU, PVD, CSV, NPZ, JSON and TOML all read back."""
    files = [p for p in folder.rglob("*") if p.is_file() and ".tmp-" not in p.name]
    assert files
    for path in files:
        if path.suffix == ".vtu":
            mesh = meshio.read(path)
            assert mesh.points.shape[0] > 0 and "pressure" in mesh.point_data, path
        elif path.suffix == ".pvd":
            for _, frame in read_pvd(path):
                assert frame.exists(), frame
        elif path.suffix == ".csv":
            table = read_csv(path)
            assert len({len(c) for c in table.values()}) == 1, path
        elif path.suffix == ".npz":
            data = read_checkpoint(path)
            assert str(data["format"]) == FORMAT
            assert data["state.position"].shape[0] == data["state.pressure"].shape[0]
        elif path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".toml":
            tomllib.loads(path.read_text())


def test_sigkill_at_a_random_moment_leaves_complete_files(tmp_path: Path) -> None:
    seed = random.randrange(1_000_000)
    delay = random.Random(seed).uniform(0.0, 1.0)
    out = tmp_path / "k"
    args = ["run", "hydrostatic", "--set", "particles.spacing=0.02", "--set",
            "time.end_time=1.0", "--set", "output.frame_interval=0.001", "--set",
            "output.checkpoint_interval=0.002", "--set", "output.probe_interval=0.0",
            "--quiet", "--out", str(out)]
    proc = subprocess.Popen(cli(*args), env=ENV, stderr=subprocess.DEVNULL)
    wait_for_frames(out, 2, proc)
    time.sleep(delay)
    proc.kill()
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, f"seed {seed}"
    check_complete(out)
    # the folder resumes from its checkpoint and stays consistent
    t_checkpoint = float(read_checkpoint(out / CHECKPOINT_NAME)["clock.time"])
    resumed = subprocess.run(
        cli("run", "--resume", str(out), "--set", f"time.end_time={t_checkpoint + 0.01!r}",
            "--quiet"), env=ENV, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, (seed, resumed.stderr)
    check_complete(out)
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]
    steps = read_csv(out / "steps.csv")["step"]
    assert steps.tolist() == list(range(1, steps[-1] + 1)), f"seed {seed}"
    frames = read_pvd(out / "run.pvd")
    assert sorted(p.name for p in (out / "frames").iterdir()) == [p.name for _, p in frames]


def test_a_3d_run_with_an_obstacle_resumes_bit_for_bit(tmp_path: Path, one_thread) -> None:
    # the MARIN dam break at l0 = 80 mm (obstacle, square wall sensors, height gauges),
    # 0.1 s (32 steps), stopped after step 15
    overrides = {"particles.spacing": 0.08, "time.end_time": 0.1,
                 "output.frame_interval": 0.05, "output.checkpoint_interval": 0.0}
    straight = Simulation(cases.case_config("spheric-test2", overrides))
    expected = straight.run(out_dir=tmp_path / "a")
    interrupted = Simulation(cases.case_config("spheric-test2", overrides))
    part = interrupted.run(out_dir=tmp_path / "b", callbacks=[StopAt(15)])
    assert part.status == "interrupted"
    resumed = Simulation.resume(tmp_path / "b")
    result = resumed.run()
    assert result.status == "completed" and resumed.step_count == straight.step_count
    same_state(straight, resumed)
    for name, column in expected.probes.items():
        assert np.array_equal(column, result.probes[name]), name
    same_files(tmp_path / "a", tmp_path / "b")
