"""Atomic file writes: a killed process never leaves a truncated file.

Every file written by mpsflow goes through :func:`atomic_path` (directly or via
:func:`atomic_write_bytes` / :func:`atomic_write_text`). The content is first
written to a temporary file in the destination directory, flushed to disk with
``fsync`` and then moved onto the destination with :func:`os.replace`, which is
atomic on POSIX and Windows when source and destination share a file system.
Readers therefore see either the complete old file or the complete new one.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "temp_path_for"]


def temp_path_for(path: str | os.PathLike[str]) -> Path:
    """Return the temporary path used while writing ``path``.

    It lives in the same directory (so that ``os.replace`` stays on one file
    system) and is named ``.{name}.tmp-{pid}``.
    """
    target = Path(path)
    return target.with_name(f".{target.name}.tmp-{os.getpid()}")


def _fsync_file(path: Path) -> None:
    """Flush the content of the file at ``path`` to stable storage."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(directory: Path) -> None:
    """Flush a directory entry update to disk (best effort, POSIX only)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path to write to; move it onto ``path`` on success.

    The caller (or a library it calls, such as meshio) writes the complete file
    to the yielded path. When the ``with`` block exits normally the temporary
    file is fsynced and atomically renamed onto ``path``; if the block raises,
    the temporary file is removed and ``path`` is left untouched. Missing
    parent directories of ``path`` are created. An OSError that names no file (a
    full disk met by a write, say) is raised again naming ``path``.

    Example::

        with atomic_path("out/frame.vtu") as tmp:
            meshio.write(tmp, mesh, file_format="vtu")
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path_for(target)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"nothing was written to the temporary file {tmp}")
        _fsync_file(tmp)
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.filename is None and exc.errno is not None:
            raise OSError(exc.errno, exc.strerror, str(target)) from exc
        raise
    _fsync_dir(target.parent)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Atomically replace the file at ``path`` with ``data``."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> None:
    """Atomically replace the file at ``path`` with ``text``.

    The text is encoded with ``encoding`` and written verbatim (no newline
    translation, so ``"\\n"`` stays ``"\\n"`` on every platform).
    """
    atomic_write_bytes(path, text.encode(encoding))
