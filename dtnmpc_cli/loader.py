"""Reading plant files: bytes -> TOML -> validated :class:`PlantSpec`.

Every failure becomes a :class:`SpecError` that names the file, the key path
and, for TOML syntax errors, the line.
"""

from __future__ import annotations

import os
import re
import tomllib
from pathlib import Path
from typing import Any, Mapping

from pydantic import ValidationError

from .errors import SpecError
from .spec import PlantSpec, check_cross_fields

__all__ = ["MAX_FILE_BYTES", "load_spec", "read_plant_text", "spec_from_text", "spec_from_mapping",
           "format_loc"]

#: Plant files larger than this are refused unread.
MAX_FILE_BYTES = 1_000_000


def format_loc(loc: tuple) -> str:
    """Render a pydantic error location as a key path: ``controllers.dtnmpc.kh``, ``model.f[1]``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _translate(exc: ValidationError, file: str) -> SpecError:
    errors = exc.errors(include_url=False)
    # a misspelt key also makes the right one "missing": report the typo first
    errors.sort(key=lambda e: e["type"] != "extra_forbidden")
    first = errors[0]
    # pydantic reports union members separately; keep the path, say it plainly
    loc = tuple(p for p in first["loc"] if not (isinstance(p, str) and p in _UNION_TAGS))
    key = format_loc(loc)
    kind = first["type"]
    if kind == "extra_forbidden":
        msg = f"unknown key {str(loc[-1])!r}" + _suggest(str(loc[-1]), errors)
    elif kind == "missing":
        msg = "this key is required"
    else:
        msg = first["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if "input" in first and kind.endswith("_type"):
            msg += f" (got {_short(first['input'])})"
    more = len(errors) - 1
    if more:
        msg += f" (and {more} more problem{'s' if more > 1 else ''})"
    return SpecError(msg, file=file, key=key or None)


_UNION_TAGS = {"int", "float", "str", "bool", "list[...]", "dict[...]",
               "union[int,float,str]", "constrained-float", "constrained-int"}


def _suggest(key: str, errors: list) -> str:
    import difflib
    missing = [str(e["loc"][-1]) for e in errors if e["type"] == "missing"]
    close = difflib.get_close_matches(key, missing, n=1, cutoff=0.5) or [
        m for m in missing if m.lower() == key.lower()]
    return f"; did you mean {close[0]!r}?" if close else "; check its spelling"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def spec_from_mapping(data: Mapping[str, Any], file: str = "<input>") -> PlantSpec:
    """Validate a parsed TOML mapping.

    Parameters
    ----------
    data : mapping
        The parsed document.
    file : str
        Named in error messages.

    Returns
    -------
    PlantSpec

    Raises
    ------
    SpecError
    """
    try:
        spec = PlantSpec.model_validate(data)
    except ValidationError as exc:
        raise _translate(exc, file) from None
    try:
        check_cross_fields(spec)
    except SpecError as exc:
        raise exc.with_file(file) from None
    return spec


def read_plant_text(path: str | os.PathLike) -> str:
    """Read a plant file as text, refusing missing, oversized, binary and non-UTF-8 files.

    Raises
    ------
    SpecError
    """
    file = str(path)
    p = Path(path)
    try:
        if not p.is_file():
            raise SpecError("no such file" if not p.exists() else "not a regular file", file=file)
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise SpecError(f"the file is {size} bytes; plant files are limited to {MAX_FILE_BYTES}",
                            file=file)
        raw = p.read_bytes()
    except OSError as exc:
        raise SpecError(f"cannot read the file: {exc.strerror or exc}", file=file) from None
    if b"\x00" in raw:
        raise SpecError("the file is binary, not TOML text", file=file)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise SpecError("the file is not valid UTF-8 text", file=file, line=line) from None


def spec_from_text(text: str, file: str = "<input>") -> PlantSpec:
    """Parse TOML text and validate it.

    Raises
    ------
    SpecError
        With the line for TOML syntax errors.
    """
    if not text.strip():
        raise SpecError("the file is empty; a plant file needs name, [model], [simulation] "
                        "and [controllers]", file=file)
    if len(text) > MAX_FILE_BYTES:
        raise SpecError(f"the text is longer than {MAX_FILE_BYTES} characters", file=file)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        line = int(m.group(1)) if m else None
        if m:
            msg = msg[:m.start()].strip() + f" (column {m.group(2)})"
        raise SpecError(f"TOML syntax error: {msg}", file=file, line=line) from None
    except RecursionError:
        raise SpecError("TOML syntax error: the document is nested too deeply", file=file) from None
    return spec_from_mapping(data, file)


def load_spec(path: str | os.PathLike) -> PlantSpec:
    """Read and validate a plant file.

    Parameters
    ----------
    path : str or path-like
        The TOML file.

    Returns
    -------
    PlantSpec

    Raises
    ------
    SpecError
        If the file cannot be read, is not UTF-8 TOML, or fails validation.
    """
    return spec_from_text(read_plant_text(path), str(path))
