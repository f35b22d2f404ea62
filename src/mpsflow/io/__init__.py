"""File input/output of mpsflow.

The physics code never writes files; every format lives here and every write
is atomic (:mod:`mpsflow.io.atomic`):

* :mod:`mpsflow.io.vtk`: VTU particle frames and the PVD time series.
* :mod:`mpsflow.io.tables`: CSV tables, JSON and TOML documents.
* :mod:`mpsflow.io.checkpoint`: checkpoint NPZ files.
"""

from mpsflow.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text, temp_path_for
from mpsflow.io.checkpoint import read_checkpoint, write_checkpoint
from mpsflow.io.tables import (
    read_csv,
    read_shipped_csv,
    to_builtin,
    write_csv,
    write_json,
    write_toml,
)
from mpsflow.io.vtk import (
    FRAME_FIELDS,
    frame_point_data,
    read_frame,
    read_pvd,
    write_frame,
    write_pvd,
)

__all__ = [
    "FRAME_FIELDS",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "frame_point_data",
    "read_checkpoint",
    "read_csv",
    "read_shipped_csv",
    "read_frame",
    "read_pvd",
    "temp_path_for",
    "to_builtin",
    "write_checkpoint",
    "write_csv",
    "write_json",
    "write_pvd",
    "write_frame",
    "write_toml",
]
