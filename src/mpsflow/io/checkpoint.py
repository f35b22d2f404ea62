"""Checkpoint files: a flat mapping of names to numpy arrays in one NPZ file, written atomically.

What the mapping holds is defined by :mod:`mpsflow.checkpoint`; this module only
stores and loads it. Loading never unpickles (``allow_pickle=False``): text entries
are stored as numpy unicode scalars.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Mapping

import numpy as np

from mpsflow.io.atomic import atomic_path

__all__ = ["read_checkpoint", "write_checkpoint"]


def write_checkpoint(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` as an uncompressed NPZ file at ``path`` (atomically)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        # a file object, so numpy does not append ".npz" to the temporary name
        np.savez(fh, **{name: np.asarray(value) for name, value in arrays.items()})


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read an NPZ file written by :func:`write_checkpoint` into a dict of arrays.

    Raises ValueError if the file is not a readable NPZ archive.
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise ValueError(f"{os.fspath(path)}: not a readable checkpoint "
                         f"({type(exc).__name__})") from None
