"""Numbers for people and documents: one finite-or-None test, one round-off cleaning, one formatter each.

Every table, message, CSV and JSON document of dtnmpc shows numbers through
these helpers, so that "the same number" is written the same way everywhere:

- :func:`finite_or_none` a float, or None for None, NaN and inf;
- :func:`clean_number` / :func:`clean_vector` / :func:`clean_complex` /
  :func:`clean_metrics` the same without representation noise: 12 significant
  digits, times on the dt grid, values below 1e-12 of their natural scale 0;
- :func:`format_number`, :func:`format_vector`, :func:`format_complex` and
  :func:`format_modulus` the text shown to people;

This module imports nothing of ours (the simulation and stability messages use
it too), and nothing beyond the standard library.
"""

from __future__ import annotations

import json
import math

__all__ = ["finite_or_none", "clean_number", "clean_vector", "clean_complex", "clean_complex_list",
           "clean_metrics", "GRID_METRICS", "format_number", "format_vector", "format_complex", "format_modulus", "dumps", "visible"]

#: Metrics that are times on the sample grid t_k = k dt.
GRID_METRICS = ("settling_time_s", "rise_time_s")


def finite_or_none(v) -> float | None:
    """``float(v)``, or None for None, NaN and inf (the one test of "is there a number")."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def clean_number(v, scale: float | None = None, grid: float | None = None) -> float | None:
    """A finite float without representation noise (None for None, NaN and inf).

    Parameters
    ----------
    v : float or None
    scale : float, optional
        ``|v| <= 1e-12 scale`` becomes 0 (round-off of a quantity of that size).
    grid : float, optional
        Round to a multiple of ``grid`` first (times on the sample grid).
    """
    v = finite_or_none(v)
    if v is None:
        return None
    if grid:
        v = round(v / grid) * grid
    if scale is not None and abs(v) <= 1e-12 * abs(scale):
        return 0.0
    return float(f"{v:.12g}") + 0.0  # + 0.0: no "-0.0"


def clean_vector(values) -> list:
    """Numbers of one vector, round-off relative to its largest entry set to 0."""
    vals = [float(v) for v in values]
    scale = max((abs(v) for v in vals if math.isfinite(v)), default=0.0)
    return [clean_number(v, scale) for v in vals]


def clean_complex(z: complex) -> list:
    """``[re, im]`` of ``z``, each cleaned relative to ``|z|``."""
    z = complex(z)
    return [clean_number(z.real, abs(z)), clean_number(z.imag, abs(z))]


def clean_complex_list(values) -> list:
    """:func:`clean_complex` of each value."""
    return [clean_complex(z) for z in values]


def clean_metrics(metrics: dict, channel) -> dict:
    """Metric values for people and files: times on the dt grid, errors round-off free.

    Parameters
    ----------
    metrics : dict of str to float or None
    channel : Channel
        The run's channel the metrics measure (:meth:`Trajectory.channel
        <dtnmpc_cli.simulate.Trajectory.channel>`; y, r of shape (K + 1,), and dt):
        for dt and the size of the step |r_final - y0|.
    """
    step = None
    if len(channel.y) and len(channel.r):
        y0, r_final = float(channel.y[0]), float(channel.r[-1])
        if math.isfinite(y0) and math.isfinite(r_final):
            step = abs(r_final - y0) or max(abs(r_final), 1.0)
    scales = {"steady_state_error": step, "overshoot_pct": 100.0}
    return {k: clean_number(v, scales.get(k), channel.dt if k in GRID_METRICS else None) for k, v in metrics.items()}


def format_number(v, spec: str = ".4g", none: str = "n/a", unit: str = "") -> str:
    """``v`` formatted with ``spec`` (and `` unit`` when given), ``none`` when there is no number."""
    if v is None:
        return none
    return format(v, spec) + ((" " + unit) if unit else "")


def format_vector(values, spec: str = ".6g", clean: bool = False) -> str:
    """``[a, b, ...]`` with each entry formatted with ``spec``.

    With ``clean``, entries are :func:`clean_vector`'s (round-off relative to the
    largest entry is 0; a non-finite entry reads ``nan``).
    """
    if clean:
        return "[" + ", ".join(f"{x:{spec}}" if x is not None else "nan" for x in clean_vector(values)) + "]"
    return "[" + ", ".join(f"{float(v):{spec}}" for v in values) + "]"


def format_complex(z: complex) -> str:
    """An eigenvalue for people: ``-4`` or ``-4+4.59j`` (4 significant digits)."""
    if abs(z.imag) < 1e-12 or abs(z.imag) <= 1e-9 * abs(z):  # a double root's round-off split
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.4g}j"


def format_modulus(m: float) -> str:
    """|z| with the digits that matter near 1 ("1 + 4e-08" rather than "1")."""
    if m != 1.0 and abs(m - 1.0) < 1e-5:
        return f"1 {'+' if m > 1 else '-'} {abs(m - 1.0):.2g}"
    return f"{m:.6g}"


def dumps(doc: dict) -> str:
    """JSON text of a report document, the one writer of every ``--json`` and JSON file.

    Every float goes through :func:`~dtnmpc_cli.formatting.clean_number` here, so no document of any command
    carries representation noise (2.5100000000000002 is 2.51) and NaN or inf
    never appears (it becomes null).
    """
    return json.dumps(_plain_numbers(doc), indent=2, allow_nan=False)


def _plain_numbers(value):
    if isinstance(value, dict):
        return {k: _plain_numbers(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain_numbers(v) for v in value]
    if isinstance(value, float):
        return clean_number(value)
    return value


def visible(text: str, keep: str = "\n\t") -> str:
    """``text`` with its control characters (other than ``keep``) shown as ``\\xHH`` escapes, so a
    plant path or a name never sends a terminal escape sequence (ESC, CR, BEL, C1 codes)."""
    return "".join(ch if ch in keep or not (ord(ch) < 32 or 127 <= ord(ch) < 160)
                   else f"\\x{ord(ch):02x}" for ch in str(text))
