"""VTK output: one VTU file per frame and a ParaView PVD collection.

Frames are VTK XML unstructured grids (``.vtu``, binary, zlib-compressed)
written with meshio, with one ``vertex`` cell per particle so that ParaView
shows the particles without a glyph filter. Points always have 3 columns
(``z = 0`` for 2-D states), as VTK requires.

Point data of a frame:

========== ======= ==========================================
name       type    content
========== ======= ==========================================
pressure   float64 ``state.pressure``
velocity   float64 ``state.velocity`` padded to 3 components
kind       int32   0 fluid, 1 wall, 2 dummy
pnd        float64 particle number density
density    float64 SPH-type density
divergence float64 velocity divergence
source     float64 PPE source term
surface    int32   1 on free-surface particles, else 0
id         int64   stable particle identifier
========== ======= ==========================================

The simulation time is stored as the field data array ``TimeValue`` (the name
ParaView recognises).
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import meshio.vtu
import numpy as np

from mpsflow.io.atomic import atomic_path, atomic_write_text
from mpsflow.particles import ParticleState

__all__ = ["FRAME_FIELDS", "frame_point_data", "read_frame", "read_pvd", "write_frame", "write_pvd"]

#: Names of the point-data arrays in a frame, in file order.
FRAME_FIELDS: tuple[str, ...] = (
    "pressure",
    "velocity",
    "kind",
    "pnd",
    "density",
    "divergence",
    "source",
    "surface",
    "id",
)


def _pad3(array: np.ndarray) -> np.ndarray:
    """Return an ``(N, 3)`` float64 copy of an ``(N, 2)`` or ``(N, 3)`` array."""
    a = np.asarray(array, dtype=np.float64)
    n, d = a.shape
    out = np.zeros((n, 3), dtype=np.float64)
    out[:, :d] = a
    return out


def frame_point_data(state: ParticleState) -> dict[str, np.ndarray]:
    """Per-particle arrays of ``state`` as they are written to a frame.

    Keys are :data:`FRAME_FIELDS`; vectors are padded to 3 components and the
    dtypes are those of the module table.
    """
    n = state.n
    return {
        "pressure": np.ascontiguousarray(state.pressure, dtype=np.float64).reshape(n),
        "velocity": _pad3(state.velocity),
        "kind": np.ascontiguousarray(state.kind, dtype=np.int32).reshape(n),
        "pnd": np.ascontiguousarray(state.pnd, dtype=np.float64).reshape(n),
        "density": np.ascontiguousarray(state.density, dtype=np.float64).reshape(n),
        "divergence": np.ascontiguousarray(state.divergence, dtype=np.float64).reshape(n),
        "source": np.ascontiguousarray(state.source, dtype=np.float64).reshape(n),
        "surface": np.ascontiguousarray(state.surface, dtype=np.int32).reshape(n),
        "id": np.ascontiguousarray(state.ids, dtype=np.int64).reshape(n),
    }


def write_frame(path: str | os.PathLike[str], state: ParticleState, time: float) -> None:
    """Write ``state`` at simulation time ``time`` as a VTU file at ``path``.

    The file is written atomically (see :func:`mpsflow.io.atomic.atomic_path`);
    missing parent directories are created.
    """
    points = _pad3(state.position)
    cells = [meshio.CellBlock("vertex", np.arange(state.n, dtype=np.int64).reshape(-1, 1))]
    mesh = meshio.Mesh(
        points,
        cells,
        point_data=frame_point_data(state),
        field_data={"TimeValue": np.array([float(time)], dtype=np.float64)},
    )
    with atomic_path(path) as tmp:
        # The temporary name does not end in .vtu, so the format must be explicit.
        meshio.write(tmp, mesh, file_format="vtu", binary=True, compression="zlib")
        _insert_time_value(tmp, float(time))


def _insert_time_value(path: Path, time: float) -> None:
    """Add a ``TimeValue`` FieldData array to the VTU file at ``path``.

    meshio 5.3 reads FieldData but does not write it, so the (tiny, ASCII)
    element is inserted after the ``<UnstructuredGrid>`` start tag.
    """
    data = path.read_bytes()
    match = re.search(rb"<UnstructuredGrid[^>]*>\n?", data)
    if match is None or b"<FieldData>" in data[: match.end() + 64]:
        return
    element = (
        '<FieldData>\n<DataArray type="Float64" Name="TimeValue" NumberOfTuples="1"'
        f' format="ascii">{time!r}</DataArray>\n</FieldData>\n'
    ).encode()
    path.write_bytes(data[: match.end()] + element + data[match.end() :])


def write_pvd(path: str | os.PathLike[str], frames: Sequence[tuple[float, str]]) -> None:
    """Write a ParaView collection file listing ``frames`` as a time series.

    ``frames`` holds ``(time, file)`` pairs. A relative ``file`` is taken to
    be relative to the folder of the PVD file already; an absolute one is made
    relative to it. Paths are written with forward slashes. The file is
    written atomically.
    """
    base = Path(path).absolute().parent
    lines = [
        '<?xml version="1.0"?>',
        '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
        "  <Collection>",
    ]
    for time, file in frames:
        file_path = Path(file)
        if file_path.is_absolute():
            file_path = Path(os.path.relpath(file_path, base))
        lines.append(
            f'    <DataSet timestep={quoteattr(repr(float(time)))} group="" part="0"'
            f" file={quoteattr(file_path.as_posix())}/>"
        )
    lines += ["  </Collection>", "</VTKFile>", ""]
    atomic_write_text(path, "\n".join(lines))


def read_pvd(path: str | os.PathLike[str]) -> list[tuple[float, Path]]:
    """The ``(time, file)`` pairs of a PVD collection, files as paths next to the PVD file.

    Raises ValueError naming the file when it is not a PVD collection (not XML, a data
    set without a file or a finite time), FileNotFoundError when it is missing.
    """
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{os.fspath(path)}: not a ParaView collection (PVD) file "
                         f"({exc})") from None
    base = Path(path).parent
    frames = []
    for ds in root.iter("DataSet"):
        stamp, file = ds.get("timestep", ""), ds.get("file", "")
        try:
            time = float(stamp)
        except ValueError:
            time = np.nan
        if not (np.isfinite(time) and file):
            raise ValueError(f"{os.fspath(path)}: DataSet timestep={stamp!r} file={file!r} "
                             "is not a frame (a finite time and a file)")
        frames.append((time, base / file))
    return frames


def read_frame(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a VTU frame (via meshio's VTU reader) into a dict of arrays.

    The result holds ``"points"`` (``(N, 3)``), every point-data array under
    its own name, and the field data arrays (``"TimeValue"`` for frames from
    :func:`write_frame`) unless their names clash with point data. Raises
    FileNotFoundError for a missing file and ValueError naming it for one that is
    not a readable VTU file (meshio's own ``read`` would exit the process instead).
    """
    if not Path(path).is_file():
        raise FileNotFoundError(f"{os.fspath(path)}: frame file missing")
    try:
        mesh = meshio.vtu.read(os.fspath(path))
    except Exception as exc:  # a damaged file can fail anywhere in the parser
        # meshio 5.3 cannot decode the empty arrays of a frame without particles.
        try:
            empty = _read_empty_frame(path)
        except (ET.ParseError, ValueError):
            empty = None
        if empty is None:
            raise ValueError(f"{os.fspath(path)}: not a readable VTU frame "
                             f"({type(exc).__name__}: {exc or 'damaged'})") from None
        return empty
    out: dict[str, np.ndarray] = {"points": np.asarray(mesh.points)}
    for name, data in mesh.point_data.items():
        out[name] = np.asarray(data)
    for name, data in mesh.field_data.items():
        out.setdefault(name, np.asarray(data))
    return out


_VTK_DTYPES: dict[str, type[np.generic]] = {
    "Int8": np.int8,
    "Int16": np.int16,
    "Int32": np.int32,
    "Int64": np.int64,
    "UInt8": np.uint8,
    "UInt16": np.uint16,
    "UInt32": np.uint32,
    "UInt64": np.uint64,
    "Float32": np.float32,
    "Float64": np.float64,
}


def _read_empty_frame(path: str | os.PathLike[str]) -> dict[str, np.ndarray] | None:
    """Read a VTU file whose piece has no points, or return None if it has some."""
    root = ET.parse(path).getroot()
    piece = root.find("./UnstructuredGrid/Piece")
    if piece is None or int(piece.get("NumberOfPoints", "-1")) != 0:
        return None
    out: dict[str, np.ndarray] = {"points": np.zeros((0, 3), dtype=np.float64)}
    for array in piece.findall("./PointData/DataArray"):
        components = int(array.get("NumberOfComponents", "1"))
        dtype = _VTK_DTYPES.get(array.get("type", "Float64"), np.float64)
        shape = (0, components) if components > 1 else (0,)
        out[array.get("Name", "")] = np.zeros(shape, dtype=dtype)
    for array in root.findall("./UnstructuredGrid/FieldData/DataArray"):
        if array.get("format") == "ascii" and array.text is not None:
            dtype = _VTK_DTYPES.get(array.get("type", "Float64"), np.float64)
            out.setdefault(array.get("Name", ""), np.array(array.text.split(), dtype=dtype))
    return out
