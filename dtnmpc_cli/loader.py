"""Reading plant files: bytes -> TOML -> validated :class:`PlantSpec`.

Every failure becomes a :class:`SpecError` that names the file, the key path
and, for TOML syntax errors, the line.
"""

from __future__ import annotations

import os
import re
import sys
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from .errors import SpecError
from .spec import PlantSpec, check_cross_fields

__all__ = ["MAX_FILE_BYTES", "load_spec", "read_plant_text", "spec_from_text", "spec_from_mapping", "validate_table",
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
    # a misspelt key also makes the right one "missing": report the typo first; of the union
    # members that report one value, a member's "wrong type" comes after what another member
    # found wrong with the value itself (nan: "not a finite number", not "not an integer")
    errors.sort(key=lambda e: (e["type"] != "extra_forbidden", e["type"].endswith("_type")))
    described = [_describe(error, errors) + (error["type"].endswith("_type"),) for error in errors]
    problems: list[tuple[str, str]] = []
    for key, msg, wrong_type in described:
        if wrong_type and any(k.startswith(key + "[") or k.startswith(key + ".") for k, _, _ in described):
            continue  # another member took the value's shape and says what is wrong inside it
        if all(k != key for k, _ in problems):  # union members report one value several times
            problems.append((key, msg))  # never empty: the entry of the deepest key is never skipped
    key, msg = problems[0]
    others = problems[1:]
    if others:
        listed = "; ".join(f"{k or '(top level)'}: {m}" for k, m in others)
        msg += f" (and {len(others)} more problem{'s' if len(others) > 1 else ''}: {listed})"
    return SpecError(msg, file=file, key=key or None)


def _describe(error: ErrorDetails, errors: list[ErrorDetails]) -> tuple[str, str]:
    """One pydantic error as (key path, message)."""
    # pydantic reports union members separately; keep the path, say it plainly
    loc = tuple(p for p in error["loc"] if not (isinstance(p, str) and _is_union_tag(p)))
    key = format_loc(loc)
    kind = error["type"]
    if kind == "extra_forbidden":
        msg = f"unknown key {str(loc[-1])!r}" + _suggest(loc, errors)
    elif kind == "missing":
        msg = "this key is required"
    else:
        msg = error["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if msg.startswith("Input should be"):  # pydantic's "input" is the value given, not the plant's input
            msg = "the value should be" + msg[len("Input should be"):]
        if "input" in error and kind.endswith("_type"):
            msg += f" (got {_short(error['input'])})"
            msg += _decimal_comma_hint(error["input"])
        if kind == "too_short" and key == "model.inputs":
            msg += '; a plant of one input writes input = "u" instead'
        if key == "model.input" and isinstance(error.get("input"), list):
            msg += ("; a plant of several inputs writes inputs = [...] (g with one entry per input in each "
                    "row, h a list of as many outputs)")
    return key, msg


_UNION_TAGS = {"int", "float", "str", "bool", "list[...]", "dict[...]",
               "union[int,float,str]", "constrained-float", "constrained-int",
               "function-before[_integral_float(), int]"}

#: How pydantic names the member of a union in an error location (``list[union[int,float,str]]``,
#: ``function-after[...]`` for a constrained number): never a key of a plant file.
_UNION_TAG = re.compile(r"(list|union|dict|function-(before|after|plain|wrap)|constrained-[a-z]+)\[")


def _is_union_tag(part: str) -> bool:
    return part in _UNION_TAGS or bool(_UNION_TAG.match(part))


_DECIMAL_COMMA = re.compile(r"\s*[+-]?[0-9]+,[0-9]+\s*")


def _decimal_comma_hint(value: Any) -> str:
    if isinstance(value, str) and _DECIMAL_COMMA.fullmatch(value):
        return f"; use a decimal point and no quotes: {value.strip().replace(',', '.')}"
    return ""


def _known_keys(loc: tuple) -> list[str]:
    """The keys allowed in the table at ``loc`` (the location of an unknown key)."""
    model: Any = PlantSpec
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        fields = {(f.alias or name): f for name, f in model.model_fields.items()}
        field = fields.get(str(part))
        if field is None:
            return []
        model = _model_of(field.annotation)
        if model is None:
            return []
    return [f.alias or name for name, f in model.model_fields.items()]


def _model_of(annotation: Any):
    """The pydantic model inside ``Optional[list[Model]]`` and the like, or None."""
    stack = [annotation]
    while stack:
        a = stack.pop()
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
        stack.extend(typing.get_args(a))
    return None


def _suggest(loc: tuple, errors: list) -> str:
    import difflib  # start-up time: only a misspelt key needs it
    key = str(loc[-1])
    missing = [str(e["loc"][-1]) for e in errors if e["type"] == "missing" and e["loc"][:-1] == loc[:-1]]
    known = _known_keys(loc)
    for pool in (missing, known):
        close = difflib.get_close_matches(key, pool, n=1, cutoff=0.5) or [
            m for m in pool if m.lower() == key.lower()]
        if close:
            return f"; did you mean {close[0]!r}?"
    if known:
        return f"; the keys allowed here are {', '.join(known)}"
    return "; check its spelling"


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


def validate_table(model, data, file: str = "<input>", key: str = ""):
    """Validate one table of a plant file (e.g. a tuning from Python) as the file's would be.

    Parameters
    ----------
    model : type of pydantic.BaseModel
        The table's model, e.g. :class:`~dtnmpc_cli.spec.DtnmpcTuning`.
    data : mapping
        The table's keys as the file spells them (``lambda``, not ``lambda_``).
    file : str
    key : str
        The table's key path, prefixed to the messages' key paths (``controllers.dtnmpc``).

    Raises
    ------
    SpecError
        Naming the key path, as a bad value in the file would.
    """
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = _translate(exc, file)
        inner = err.key
        raise SpecError(err.message, file=file,
                        key=(f"{key}.{inner}" if inner else key) or None) from None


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
    except ValueError as exc:  # Python refuses to read integers of more than 4300 digits
        raise _long_integer_error(text, file, exc) from None
    return spec_from_mapping(data, file)


_LONG_INTEGER = re.compile(r"[0-9][0-9_]{" + str(sys.get_int_max_str_digits() or 4300) + ",}")


def _long_integer_error(text: str, file: str, exc: ValueError) -> SpecError:
    """Locate the over-long integer that made the TOML reader fail, by line and key."""
    m = _LONG_INTEGER.search(text)
    if m is None:
        return SpecError(f"TOML value error: {str(exc)[:200]}", file=file)
    line_no = text.count("\n", 0, m.start()) + 1
    lines = text.splitlines()
    line = lines[line_no - 1]
    key = line.split("=", 1)[0].strip() if "=" in line else ""
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", key):
        key = ""
    for above in reversed(lines[:line_no - 1]):  # the table the key belongs to
        header = re.fullmatch(r"\s*\[\[?\s*([A-Za-z0-9_.-]+)\s*\]\]?\s*(#.*)?", above)
        if header:
            key = f"{header.group(1)}.{key}" if key else header.group(1)
            break
    digits = len(m.group(0).replace("_", ""))
    return SpecError(f"an integer of {digits} digits: numbers are limited to 1e300 in magnitude "
                     "(and integers to 4300 digits)", file=file, line=line_no, key=key or None)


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
