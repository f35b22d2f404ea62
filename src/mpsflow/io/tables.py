"""Tabular and structured output: CSV time series, JSON and TOML documents.

All writers are atomic (see :mod:`mpsflow.io.atomic`).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from mpsflow.io.atomic import atomic_write_text

__all__ = ["read_csv", "to_builtin", "write_csv", "write_json", "write_toml"]


# --------------------------------------------------------------------------- CSV


def _format_column(name: str, values: np.ndarray) -> list[str]:
    """Format one column as strings (floats lossless via ``repr``)."""
    kind = values.dtype.kind
    if kind == "b":
        return ["1" if v else "0" for v in values.tolist()]
    if kind in "iu":
        return [str(v) for v in values.tolist()]
    if kind == "f":
        return [repr(v) for v in values.astype(np.float64).tolist()]
    if kind in "USO":
        return [str(v) for v in values.tolist()]
    raise TypeError(f"column {name!r} has unsupported dtype {values.dtype}")


def write_csv(
    path: str | os.PathLike[str],
    columns: Mapping[str, np.ndarray],
    header_comment: str | None = None,
) -> None:
    """Write equally long 1-D ``columns`` as a CSV file (atomically).

    The first line holds the column names, in ``columns`` order, then one line
    per row. Floats are written with ``repr`` (shortest string that reads back
    to the same float64, so the round trip is exact), integers as integers and
    booleans as 0/1; string columns are quoted where the CSV dialect needs it.
    If ``header_comment`` is given, each of its lines is written before the
    column names prefixed with ``"# "``; :func:`read_csv` skips such lines.
    """
    names = list(columns)
    arrays = [np.asarray(columns[name]) for name in names]
    for name, array in zip(names, arrays, strict=True):
        if array.ndim != 1:
            raise ValueError(f"column {name!r} must be 1-D, got shape {array.shape}")
    lengths = {array.shape[0] for array in arrays}
    if len(lengths) > 1:
        sizes = {name: array.shape[0] for name, array in zip(names, arrays, strict=True)}
        raise ValueError(f"columns have different lengths: {sizes}")
    buffer = io.StringIO()
    if header_comment is not None:
        for line in header_comment.splitlines() or [""]:
            buffer.write(f"# {line}".rstrip() + "\n")
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(names)
    formatted = [_format_column(name, a) for name, a in zip(names, arrays, strict=True)]
    writer.writerows(zip(*formatted, strict=True))
    atomic_write_text(path, buffer.getvalue())


def _parse_column(values: list[str]) -> np.ndarray:
    """Turn a column of strings into int64, float64 or str array (first that fits)."""
    try:
        return np.array([int(v) for v in values], dtype=np.int64)
    except (ValueError, OverflowError):
        pass
    try:
        return np.array([float(v) for v in values], dtype=np.float64)
    except ValueError:
        return np.array(values, dtype=str)


def read_csv(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a CSV file written by :func:`write_csv` into arrays by column name.

    Leading lines starting with ``#`` are skipped. Each column becomes an
    int64 array if every entry is an integer, else float64 if every entry is a
    number, else a string array. Columns of an empty table are float64. Raises
    ValueError naming the file when it is not CSV text or its rows differ in length.
    """
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            lines = fh.read().splitlines()
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a CSV text file (not UTF-8 at byte {exc.start})"
                         ) from None
    start = 0
    while start < len(lines) and lines[start].startswith("#"):
        start += 1
    try:
        rows = [row for row in csv.reader(lines[start:]) if row]
    except csv.Error as exc:
        raise ValueError(f"{path}: not a CSV table ({exc})") from None
    if not rows:
        return {}
    names, body = rows[0], rows[1:]
    for number, row in enumerate(body, start=2):
        if len(row) != len(names):
            raise ValueError(f"{path}: row {number} has {len(row)} fields, expected {len(names)}")
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(names):
        column = [row[j] for row in body]
        out[name] = _parse_column(column) if column else np.zeros(0, dtype=np.float64)
    return out


# ------------------------------------------------------------------ JSON / TOML


def read_shipped_csv(name: str) -> dict[str, np.ndarray]:
    """:func:`read_csv` of the file ``name`` shipped in the package's ``data`` folder
    (the experimental series the studies compare with)."""
    with resources.as_file(resources.files("mpsflow") / "data" / name) as path:
        return read_csv(path)


def to_builtin(obj: Any, *, drop_none: bool = False) -> Any:
    """Recursively convert ``obj`` to plain Python types for serialisation.

    numpy scalars become Python scalars, numpy arrays nested lists, tuples and
    sets lists, paths strings, dataclass instances dicts and mapping keys
    strings (numpy scalar keys are converted first). With ``drop_none`` every
    ``None`` (dict values and list items) is removed.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        out: dict[str, Any] = {}
        for key, value in obj.items():
            if drop_none and value is None:
                continue
            k = key.item() if isinstance(key, np.generic) else key
            out[k if isinstance(k, str) else str(k)] = to_builtin(value, drop_none=drop_none)
        return out
    if isinstance(obj, np.ndarray):
        return to_builtin(obj.tolist(), drop_none=drop_none)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, list | tuple | set | frozenset):
        items = sorted(obj, key=repr) if isinstance(obj, set | frozenset) else obj
        return [to_builtin(v, drop_none=drop_none) for v in items if not (drop_none and v is None)]
    if isinstance(obj, os.PathLike):
        return Path(obj).as_posix()
    return obj


def write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as pretty-printed JSON (2-space indent, UTF-8), atomically.

    numpy scalars and arrays, tuples, sets, paths and dataclasses are converted
    with :func:`to_builtin`. Non-finite floats are written as ``NaN`` /
    ``Infinity`` (as Python's :mod:`json` reads them back).
    """
    text = json.dumps(to_builtin(obj), indent=2, ensure_ascii=False)
    atomic_write_text(path, text + "\n")


def write_toml(path: str | os.PathLike[str], obj: Mapping[str, Any]) -> None:
    """Write the mapping ``obj`` as TOML with tomli_w, atomically.

    TOML has no null, so ``None`` values are dropped recursively (from tables
    and arrays); numpy types, tuples, paths and dataclasses are converted with
    :func:`to_builtin`.
    """
    if not isinstance(obj, Mapping):
        raise TypeError(f"TOML documents must be mappings, got {type(obj).__name__}")
    atomic_write_text(path, tomli_w.dumps(to_builtin(obj, drop_none=True)))
