"""Atomic file output: a temporary file in the target folder, then a rename.

An interrupted run never leaves a half-written file behind.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import SpecError

__all__ = ["atomic_write_bytes", "atomic_write_text", "ensure_dir", "check_out_dir"]


def check_out_dir(path: str | os.PathLike) -> Path:
    """Check, without creating anything, that ``path`` can be used as an output folder.

    Raises
    ------
    SpecError
        When a file of that name exists, or the nearest existing parent is not a
        writable folder.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise SpecError(f"--out {path}: a file of that name exists; give a folder")
    parent = p
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise SpecError(f"--out {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SpecError(f"--out {path}: no permission to write in {parent}")
    return p


def ensure_dir(path: str | os.PathLike) -> Path:
    """Create a folder (and its parents) if needed.

    Raises
    ------
    SpecError
        When the folder cannot be created (a file of that name, no permission).
    """
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise SpecError(f"--out {path}: a file of that name exists; give a folder") from None
    except OSError as exc:
        raise SpecError(f"--out {path}: cannot create the folder: {exc.strerror or exc}") from None
    return p


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    target = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as exc:
        raise SpecError(f"cannot write {target}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise SpecError(f"cannot write {target}: {exc.strerror or exc}") from None
        raise
    return target


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))
