"""Atomic file output: a temporary file in the target folder, then a rename.

An interrupted run never leaves a half-written file behind, and a run that
writes several files publishes them together (:func:`staged_folder`), so a
folder never holds a mix of two runs' files. Files get the permissions a
plain ``open()`` would give them: ``0o666`` less the umask for a new file, the
old file's mode when one is replaced. A file is only ever replaced when it is a
regular file and not an input of the run (:func:`protect_input`): a FIFO, a
device, a folder or the plant file being read is refused, never replaced.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from ..errors import SpecError, parameter

__all__ = ["atomic_file", "atomic_write_bytes", "atomic_write_text", "ensure_dir", "check_out_dir", "staged_folder",
           "current_umask", "write_export", "protect_input", "check_replaceable", "check_write_target"]

#: Prefix of the hidden folder a run's files are staged in before they are published.
STAGE_PREFIX = ".dtnmpc-stage-"


#: (st_dev, st_ino) of the files this process reads as input: never written over.
_INPUTS: set[tuple[int, int]] = set()


def protect_input(path: str | os.PathLike) -> None:
    """Mark a file as an input of this run: no writer of this module will replace it.

    The command line marks the plant file it reads; a written name that happens to
    equal it (``--out`` onto the plant's own folder) is then refused, not replaced.
    """
    with contextlib.suppress(OSError):
        st = os.stat(path)
        _INPUTS.add((st.st_dev, st.st_ino))


def check_replaceable(target: str | os.PathLike) -> None:
    """Refuse to write ``target`` when it exists and is not a regular file, or is an input.

    Raises
    ------
    SpecError
        Naming the target and what it is.
    """
    try:
        st = os.stat(target)
    except OSError:
        return  # nothing there (or a dangling link): a new file is made
    if not stat.S_ISREG(st.st_mode):
        kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        raise SpecError(f"cannot write {target}: it is {kind}, not a regular file; give another name")
    if (st.st_dev, st.st_ino) in _INPUTS:
        raise SpecError(f"cannot write {target}: it is the plant file this run reads; write elsewhere "
                        f"(another {parameter('out_dir')} folder or name)")


def check_write_target(source: str | os.PathLike, target: str | os.PathLike) -> None:
    """Refuse a file to write onto the input file, onto a folder, a FIFO or a device, or into a
    missing or read-only folder, before any work (``tune --write``).

    Raises
    ------
    SpecError
    """
    source, target = Path(source), Path(target)
    flag = parameter("write")
    if target.exists() and target.is_dir():
        raise SpecError(f"{flag} {target}: is a folder; give a file name")
    if target.exists() and source.exists() and os.path.samefile(source, target):
        raise SpecError(f"{flag} {target}: that is the input file; write the tuned copy elsewhere")
    check_replaceable(target)  # a FIFO or a device node is refused, never replaced by a regular file
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise SpecError(f"{flag} {target}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SpecError(f"{flag} {target}: no permission to write in {parent}")


def current_umask() -> int:
    """The process's umask, read without changing it where the system allows."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # no other way: set and restore at once
    os.umask(mask)
    return mask


def check_out_dir(path: str | os.PathLike) -> Path:
    """Check, without creating anything, that ``path`` can be used as an output folder.

    Raises
    ------
    SpecError
        When a file of that name exists, or the nearest existing parent is not a
        writable folder.
    """
    p = Path(path)
    try:
        return _check_out_dir(p, path)
    except OSError as exc:  # e.g. ENAMETOOLONG from stat, ELOOP: a message, not a crash
        raise SpecError(f"{parameter('out_dir')} {path}: {exc.strerror or exc}") from None


def _check_out_dir(p: Path, path) -> Path:
    if p.exists() and not p.is_dir():
        raise SpecError(f"{parameter('out_dir')} {path}: a file of that name exists; give a folder")
    parent = p
    while not parent.exists():
        if parent.is_symlink():
            raise SpecError(f"{parameter('out_dir')} {path}: {parent} is a symbolic link to {os.readlink(parent)}, "
                            "which does not exist")
        if parent == parent.parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise SpecError(f"{parameter('out_dir')} {path}: {parent} is not a folder")
    name_max = _pathconf(parent, "PC_NAME_MAX", 255)
    # our file names and their temporary names add up to ~100 characters inside the folder
    for part in p.parts:
        if len(os.fsencode(part)) > name_max:
            raise SpecError(f"{parameter('out_dir')} {path}: a name in the path is longer than the system's limit of "
                            f"{name_max} bytes")
    path_max = _pathconf(parent, "PC_PATH_MAX", 4096)
    if len(os.fsencode(os.path.abspath(p))) + 160 > path_max:
        raise SpecError(f"{parameter('out_dir')} {path}: the path is too long for the files it would hold "
                        f"(limit {path_max} bytes)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SpecError(f"{parameter('out_dir')} {path}: no permission to write in {parent}")
    return p


def _pathconf(folder: Path, name: str, default: int) -> int:
    try:
        value = os.pathconf(folder, name)
    except (OSError, ValueError, AttributeError):
        return default
    return value if value and value > 0 else default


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
        if p.is_symlink() and not p.exists():
            raise SpecError(f"{parameter('out_dir')} {path}: a symbolic link to a folder that does not exist") from None
        raise SpecError(f"{parameter('out_dir')} {path}: a file of that name exists; give a folder") from None
    except OSError as exc:
        raise SpecError(f"{parameter('out_dir')} {path}: cannot create the folder: {exc.strerror or exc}") from None
    return p


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, *, text: bool = False) -> Iterator[IO]:
    """Open ``path`` for writing so that it appears whole or not at all.

    The content goes to a hidden temporary file in the same folder, which gets
    the permissions ``open()`` would give (a replaced file keeps its own) and is
    renamed over ``path`` when the block ends; on any error it is removed.

    Parameters
    ----------
    path : path-like
    text : bool
        A UTF-8 text stream with ``newline=""`` (for csv) instead of a binary one.

    Raises
    ------
    SpecError
        When the file cannot be written.
    """
    target = Path(path)
    check_replaceable(target)
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as exc:
        raise SpecError(f"cannot write {target}: {exc.strerror or exc}") from None
    try:
        # mkstemp makes the file 0600; give it what open() would have
        os.fchmod(fd, _mode_for(target))
        with (os.fdopen(fd, "w", encoding="utf-8", newline="") if text else os.fdopen(fd, "wb")) as fh:
            yield fh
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


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_file(path) as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _mode_for(target: Path) -> int:
    """Permission bits of a replaced file, else 0o666 less the umask (as open() does)."""
    try:
        return os.stat(target).st_mode & 0o7777
    except OSError:
        return 0o666 & ~current_umask()


@contextlib.contextmanager
def staged_folder(folder: str | os.PathLike):
    """Write a run's files into a hidden staging folder, then publish them together.

    Yields the staging folder; write every file there under its final name.
    When the block ends normally, the folder is locked (``flock``, so two
    runs into one folder publish one after the other) and each staged file is
    renamed into it. When the block raises (including KeyboardInterrupt or
    a termination turned into an exception), the staging folder is removed and
    the folder is left as it was.

    Parameters
    ----------
    folder : path-like
        The output folder; created if needed.

    Yields
    ------
    pathlib.Path
        The staging folder, inside ``folder``.

    Raises
    ------
    SpecError
        When the folder cannot be created or written.
    """
    out = ensure_dir(folder)
    try:
        stage = Path(tempfile.mkdtemp(dir=out, prefix=STAGE_PREFIX))
    except OSError as exc:
        raise SpecError(f"cannot write in {out}: {exc.strerror or exc}") from None
    try:
        yield stage
        with _locked(out):
            for item in sorted(stage.iterdir()):  # every target checked before any is replaced
                check_replaceable(out / item.name)
            for item in sorted(stage.iterdir()):
                target = out / item.name
                with contextlib.suppress(OSError):  # a replaced file keeps its mode
                    os.chmod(item, os.stat(target).st_mode & 0o7777)
                os.replace(item, target)
            _fsync_dir(out)
    except OSError as exc:
        raise SpecError(f"cannot write in {out}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)


@contextlib.contextmanager
def _locked(folder: Path):
    """An exclusive advisory lock on ``folder`` (no-op where flock is missing)."""
    try:
        import fcntl  # here, not at the top: POSIX only
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.EBADF):
            raise
    finally:
        os.close(fd)


def write_export(code, out: str | os.PathLike) -> list[Path]:
    """Write exported code's files (:class:`dtnmpc_cli.codegen.ExportedCode`) into ``out``
    (created if needed), published together (:func:`staged_folder`: never a header without
    its source).

    Returns
    -------
    list of pathlib.Path
        The paths written, in order.
    """
    check_out_dir(out)
    with staged_folder(out) as stage:
        names = [atomic_write_text(stage / name, text).name for name, text in code.files.items()]
    return [Path(out) / name for name in names]
