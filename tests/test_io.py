"""Tests of mpsflow.io: VTU/PVD frames, CSV/JSON/TOML tables and atomic writes."""

from __future__ import annotations

import json
import math
import os
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpsflow.io import (
    FRAME_FIELDS,
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    read_csv,
    read_frame,
    temp_path_for,
    write_csv,
    write_frame,
    write_json,
    write_pvd,
    write_toml,
)
from mpsflow.particles import DUMMY, FLUID, WALL, ParticleState

vtk = pytest.importorskip("vtk")
from vtk.util.numpy_support import vtk_to_numpy  # noqa: E402


def make_state(n: int, dim: int, seed: int = 0) -> ParticleState:
    """A state with distinct random values in every field."""
    rng = np.random.default_rng(seed)
    return ParticleState(
        position=rng.uniform(-1.0, 1.0, (n, dim)),
        velocity=rng.normal(size=(n, dim)),
        kind=rng.choice([FLUID, WALL, DUMMY], size=n),
        pressure=rng.uniform(0.0, 1e4, n),
        ids=rng.permutation(n).astype(np.int64) + 10**10,
        pnd=rng.uniform(5.0, 7.0, n),
        density=rng.uniform(900.0, 1100.0, n),
        divergence=rng.normal(size=n),
        source=rng.normal(size=n) * 1e6,
        surface=rng.random(n) < 0.3,
    )


def read_with_vtk(path: Path) -> vtk.vtkUnstructuredGrid:
    """Read a VTU file with VTK's own XML reader (as ParaView does)."""
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    assert reader.GetErrorCode() == 0
    return reader.GetOutput()


def leftovers(directory: Path) -> list[str]:
    """Names of temporary files left in ``directory``."""
    return sorted(p.name for p in directory.iterdir() if ".tmp-" in p.name)


# ----------------------------------------------------------------------- VTU


@pytest.mark.parametrize("dim", [2, 3])
def test_frame_round_trip_meshio_and_vtk(tmp_path: Path, dim: int) -> None:
    state = make_state(57, dim)
    path = tmp_path / "frames" / "frame_000003.vtu"
    write_frame(path, state, time=0.125)

    expected_points = np.zeros((state.n, 3))
    expected_points[:, :dim] = state.position
    expected_velocity = np.zeros((state.n, 3))
    expected_velocity[:, :dim] = state.velocity

    # meshio, directly and through read_frame
    mesh = meshio.read(path)
    np.testing.assert_array_equal(mesh.points, expected_points)
    np.testing.assert_array_equal(mesh.point_data["pressure"], state.pressure)
    assert [c.type for c in mesh.cells] == ["vertex"]
    np.testing.assert_array_equal(mesh.cells[0].data.ravel(), np.arange(state.n))

    frame = read_frame(path)
    assert set(FRAME_FIELDS) <= set(frame)
    np.testing.assert_array_equal(frame["points"], expected_points)
    np.testing.assert_array_equal(frame["velocity"], expected_velocity)
    np.testing.assert_array_equal(frame["kind"], state.kind)
    np.testing.assert_array_equal(frame["surface"], state.surface.astype(int))
    np.testing.assert_array_equal(frame["id"], state.ids)
    assert frame["id"].dtype == np.int64
    assert frame["kind"].dtype.kind == "i"
    assert frame["surface"].dtype.kind == "i"
    for name in ("pressure", "pnd", "density", "divergence", "source"):
        np.testing.assert_array_equal(frame[name], getattr(state, name))
    assert frame["TimeValue"].tolist() == [0.125]

    # VTK's reader
    grid = read_with_vtk(path)
    assert grid.GetNumberOfPoints() == state.n
    assert grid.GetNumberOfCells() == state.n
    np.testing.assert_array_equal(vtk_to_numpy(grid.GetPoints().GetData()), expected_points)
    pd = grid.GetPointData()
    np.testing.assert_array_equal(vtk_to_numpy(pd.GetArray("pressure")), state.pressure)
    np.testing.assert_array_equal(vtk_to_numpy(pd.GetArray("velocity")), expected_velocity)
    np.testing.assert_array_equal(vtk_to_numpy(pd.GetArray("id")), state.ids)
    np.testing.assert_array_equal(vtk_to_numpy(pd.GetArray("kind")), state.kind)
    assert pd.GetArray("velocity").GetNumberOfComponents() == 3
    assert {pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())} == set(FRAME_FIELDS)
    assert grid.GetFieldData().GetArray("TimeValue").GetValue(0) == 0.125
    assert grid.GetCellType(0) == vtk.VTK_VERTEX

    assert leftovers(path.parent) == []


def test_frame_overwrite_and_empty_state(tmp_path: Path) -> None:
    path = tmp_path / "frame.vtu"
    write_frame(path, make_state(10, 2), 0.0)
    empty = ParticleState(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    write_frame(path, empty, 1.5)
    frame = read_frame(path)
    assert frame["points"].shape == (0, 3)
    assert frame["velocity"].shape == (0, 3)
    assert frame["TimeValue"].tolist() == [1.5]
    assert read_with_vtk(path).GetNumberOfPoints() == 0
    assert leftovers(tmp_path) == []


def test_frame_failure_keeps_previous_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "frame.vtu"
    state = make_state(20, 3)
    write_frame(path, state, 0.5)
    before = path.read_bytes()

    def broken_write(filename: str | os.PathLike[str], *args: object, **kwargs: object) -> None:
        Path(filename).write_bytes(b'<?xml version="1.0"?>\n<VTKFile type="Unstr')
        raise RuntimeError("disk full")

    monkeypatch.setattr(meshio, "write", broken_write)
    with pytest.raises(RuntimeError, match="disk full"):
        write_frame(path, make_state(20, 3, seed=1), 1.0)
    assert path.read_bytes() == before
    assert leftovers(tmp_path) == []
    np.testing.assert_array_equal(read_frame(path)["pressure"], state.pressure)


# ----------------------------------------------------------------------- PVD


def test_pvd_lists_frames_with_times(tmp_path: Path) -> None:
    times = [0.0, 0.1, 0.2 + 1e-12, 1.0 / 3.0]
    frames: list[tuple[float, str]] = []
    for i, t in enumerate(times):
        rel = f"frames/frame_{i:06d}.vtu"
        write_frame(tmp_path / rel, make_state(5, 2, seed=i), t)
        # the last frame is given as an absolute path and must come out relative
        frames.append((t, str(tmp_path / rel) if i == len(times) - 1 else rel))
    pvd = tmp_path / "run.pvd"
    write_pvd(pvd, frames)

    root = ET.parse(pvd).getroot()
    assert root.tag == "VTKFile"
    assert root.get("type") == "Collection"
    datasets = root.findall("./Collection/DataSet")
    assert [float(d.get("timestep", "nan")) for d in datasets] == times
    files = [d.get("file") for d in datasets]
    assert files == [f"frames/frame_{i:06d}.vtu" for i in range(len(times))]
    for d, t in zip(datasets, times, strict=True):
        assert read_frame(pvd.parent / d.get("file", ""))["TimeValue"].tolist() == [t]
    assert leftovers(tmp_path) == []


def test_pvd_escapes_file_names(tmp_path: Path) -> None:
    pvd = tmp_path / "a.pvd"
    write_pvd(pvd, [(0.0, 'odd & "name" <x>.vtu')])
    dataset = ET.parse(pvd).getroot().find("./Collection/DataSet")
    assert dataset is not None
    assert dataset.get("file") == 'odd & "name" <x>.vtu'


# ----------------------------------------------------------------------- CSV


def test_csv_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n = 200
    columns = {
        "time": np.cumsum(rng.uniform(1e-5, 1e-3, n)),
        "energy": rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, n),
        "tiny": rng.uniform(size=n) * 1e-310,
        "step": np.arange(n, dtype=np.int64),
        "flag": rng.random(n) < 0.5,
        "f32": rng.normal(size=n).astype(np.float32),
    }
    columns["energy"][:3] = [np.inf, -np.inf, 0.0]
    path = tmp_path / "series.csv"
    write_csv(path, columns, header_comment="mpsflow test\nsecond line")

    lines = path.read_text().splitlines()
    assert lines[:2] == ["# mpsflow test", "# second line"]
    assert lines[2] == "time,energy,tiny,step,flag,f32"

    back = read_csv(path)
    assert list(back) == list(columns)
    for name in ("time", "energy", "tiny"):
        np.testing.assert_allclose(back[name], columns[name], rtol=1e-9, atol=0)
        np.testing.assert_array_equal(back[name], columns[name])  # repr is exact
    np.testing.assert_array_equal(back["step"], columns["step"])
    assert back["step"].dtype == np.int64
    np.testing.assert_array_equal(back["flag"], columns["flag"].astype(int))
    np.testing.assert_allclose(back["f32"], columns["f32"], rtol=1e-7)


def test_csv_first_line_is_header_without_comment(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    write_csv(path, {"a": np.array([1.5, np.nan]), "name": np.array(["x,y", "z"])})
    assert path.read_text().splitlines()[0] == "a,name"
    back = read_csv(path)
    assert back["a"][0] == 1.5 and math.isnan(back["a"][1])
    assert back["name"].tolist() == ["x,y", "z"]


def test_csv_empty_and_bad_input(tmp_path: Path) -> None:
    path = tmp_path / "empty.csv"
    write_csv(path, {"a": np.zeros(0), "b": np.zeros(0, dtype=int)})
    back = read_csv(path)
    assert list(back) == ["a", "b"] and all(v.size == 0 for v in back.values())
    with pytest.raises(ValueError, match="different lengths"):
        write_csv(path, {"a": np.zeros(2), "b": np.zeros(3)})
    with pytest.raises(ValueError, match="1-D"):
        write_csv(path, {"a": np.zeros((2, 2))})
    assert list(read_csv(path)) == ["a", "b"]  # failed writes left the file alone


@settings(max_examples=50, deadline=None)
@given(
    st.lists(
        st.floats(allow_nan=False, allow_infinity=True, width=64),
        min_size=1,
        max_size=30,
    )
)
def test_csv_round_trip_property(
    tmp_path_factory: pytest.TempPathFactory, values: list[float]
) -> None:
    path = tmp_path_factory.mktemp("csv") / "p.csv"
    data = np.array(values, dtype=np.float64)
    write_csv(path, {"x": data})
    back = read_csv(path)["x"]
    assert back.dtype == np.float64  # integral floats are written as "3.0", not "3"
    np.testing.assert_array_equal(back, data)


# ----------------------------------------------------------------- JSON/TOML


def test_json_handles_numpy_types(tmp_path: Path) -> None:
    obj = {
        "f64": np.float64(0.1),
        "f32": np.float32(2.5),
        "i64": np.int64(2**40),
        "i8": np.int8(-3),
        "flag": np.bool_(True),
        "vector": np.arange(3, dtype=np.int32),
        "matrix": np.eye(2),
        "nested": {"tuple": (np.float64(1.0), 2), np.int64(7): "numpy key"},
        "path": Path("out") / "run",
        "none": None,
    }
    path = tmp_path / "summary.json"
    write_json(path, obj)
    text = path.read_text()
    assert text.endswith("\n") and "\n  " in text  # pretty-printed
    back = json.loads(text)
    assert back == {
        "f64": 0.1,
        "f32": 2.5,
        "i64": 2**40,
        "i8": -3,
        "flag": True,
        "vector": [0, 1, 2],
        "matrix": [[1.0, 0.0], [0.0, 1.0]],
        "nested": {"tuple": [1.0, 2], "7": "numpy key"},
        "path": "out/run",
        "none": None,
    }
    assert leftovers(tmp_path) == []


def test_toml_drops_none_and_converts_numpy(tmp_path: Path) -> None:
    obj = {
        "name": "dam_break",
        "dt": np.float64(1e-4),
        "steps": np.int64(100),
        "unset": None,
        "physics": {"gravity": np.array([0.0, -9.81]), "nu": None, "deep": {"x": None}},
        "list": [1, None, 3],
        "cases": [{"a": 1, "b": None}],
    }
    path = tmp_path / "config.toml"
    write_toml(path, obj)
    back = tomllib.loads(path.read_text())
    assert back == {
        "name": "dam_break",
        "dt": 1e-4,
        "steps": 100,
        "physics": {"gravity": [0.0, -9.81], "deep": {}},
        "list": [1, 3],
        "cases": [{"a": 1}],
    }
    with pytest.raises(TypeError):
        write_toml(path, [1, 2])  # type: ignore[arg-type]
    assert leftovers(tmp_path) == []


# -------------------------------------------------------------------- atomic


def test_atomic_writes_leave_no_temp_files(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "file.txt"
    atomic_write_text(target, "first\n")
    atomic_write_text(target, "second\n")
    assert target.read_text() == "second\n"
    atomic_write_bytes(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in target.parent.iterdir()) == ["file.txt"]


def test_temp_path_naming(tmp_path: Path) -> None:
    tmp = temp_path_for(tmp_path / "frame.vtu")
    assert tmp.parent == tmp_path
    assert tmp.name == f".frame.vtu.tmp-{os.getpid()}"


def test_atomic_path_failure_keeps_previous_content(tmp_path: Path) -> None:
    target = tmp_path / "state.txt"
    atomic_write_text(target, "complete old content\n")
    with pytest.raises(RuntimeError, match="killed"), atomic_path(target) as tmp:
        assert tmp.parent == tmp_path
        with open(tmp, "w") as fh:
            fh.write("partial new con")
        assert tmp.exists()
        raise RuntimeError("killed midway")
    assert target.read_text() == "complete old content\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.txt"]


def test_atomic_path_failure_without_previous_file(tmp_path: Path) -> None:
    target = tmp_path / "new.txt"
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_atomic_path_requires_content(tmp_path: Path) -> None:
    target = tmp_path / "nothing.txt"
    with pytest.raises(FileNotFoundError), atomic_path(target):
        pass
    assert not target.exists()


def test_atomic_path_success_replaces(tmp_path: Path) -> None:
    target = tmp_path / "data.bin"
    target.write_bytes(b"old")
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"new")
        assert target.read_bytes() == b"old"  # not visible until the block ends
    assert target.read_bytes() == b"new"
    assert leftovers(tmp_path) == []
