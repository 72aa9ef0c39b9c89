"""Code printers for the exported laws: C99 (double or float) and plain Python (``math``).

Both subclass sympy's printers (as pydy's code generators do) and change only
what the exported law needs:

- constants are literals: pi and e print as digits (``M_PI`` is not C99), and a
  float prints with enough digits to round-trip (17 significant for double,
  9 for float);
- powers print the same operation in both languages: ``sqrt`` for 1/2,
  ``1/sqrt`` for -1/2, a division for -1, ``pow`` otherwise (never ``cbrt``,
  which would give a real root of a negative base where the model has none);
  in Python a non-integer power is ``math.pow``, which raises on a negative
  base as C's ``pow`` returns NaN there, instead of ``**`` turning complex;
- a piecewise expression prints as one inline conditional, so only the branch
  taken is evaluated (the discrete Lie derivatives' guard).

A printer records every function it cannot translate in ``unsupported``;
:func:`check_printed` refuses to export such a law.
"""

from __future__ import annotations

import math

import sympy as sp
from sympy.codegen.ast import float32, real
from sympy.printing.c import C99CodePrinter
from sympy.printing.precedence import precedence
from sympy.printing.pycode import PythonCodePrinter

from .form import NotExportable

__all__ = ["CLawPrinter", "PythonLawPrinter", "check_printed", "FLT_TRUE_MIN"]

#: The smallest positive float (a subnormal, 2^-149): a constant below half of it rounds to 0 in float.
FLT_TRUE_MIN = 1.401298464324817e-45


class CLawPrinter(C99CodePrinter):
    """C99 printer of a law's expressions, in double or single precision.

    Parameters
    ----------
    single : bool
        Print ``float`` code: ``sinf``, ``fabsf``, ``powf`` and ``F`` literals.
    """

    def __init__(self, single: bool = False):
        settings = {"type_aliases": {real: float32}} if single else {}
        super().__init__(settings)
        self.single = single
        #: Constants written as 0 because float has no number that small (``export`` warns of them).
        self.below_float_range: list[float] = []
        self.literal_digits = 9 if single else 17

    @property
    def unsupported(self) -> set:
        return set(self._not_supported)

    def literal(self, value: float) -> str:
        """A float constant as a C literal that round-trips (17 digits, or 9 and ``F`` for float).

        Raises
        ------
        ValueError
            For a value with no finite literal of the type.
        """
        return self._literal(value)

    def _literal(self, value: float) -> str:
        value = float(value)
        if not math.isfinite(value) or (self.single and abs(value) > 3.4028234663852886e38):
            raise ValueError(f"the constant {value!r} has no finite {'float' if self.single else 'double'} literal")
        if self.single and 0.0 < abs(value) < FLT_TRUE_MIN / 2:
            # float has no such number (it rounds to 0): written as 0, and said (never in silence)
            self.below_float_range.append(value)
            value = 0.0
        text = f"{value:.{self.literal_digits}g}"
        if not any(ch in text for ch in ".eEn"):
            text += ".0"
        elif "e" in text and "." not in text.split("e")[0]:
            mantissa, exp = text.split("e")
            text = f"{mantissa}.0e{exp}"
        return text + ("F" if self.single else "")

    def _print_Float(self, expr):
        return self._literal(float(expr))

    def _print_Integer(self, expr):
        # integers print as floating literals: no integer arithmetic (or overflow) in the law
        return self._literal(float(int(expr)))

    def _print_Rational(self, expr):
        return f"({self._literal(float(expr.p))}/{self._literal(float(expr.q))})"

    def _print_Pi(self, expr):
        return self._literal(math.pi)

    def _print_Exp1(self, expr):
        return self._literal(math.e)

    def _print_Pow(self, expr):
        base, exp = expr.base, expr.exp
        fn = "f" if self.single else ""
        prec = precedence(expr)
        if exp == sp.S.Half:
            return f"sqrt{fn}({self._print(base)})"
        if exp == -sp.S.Half:
            return f"{self._literal(1.0)}/sqrt{fn}({self._print(base)})"
        if exp == sp.S.NegativeOne:
            return f"{self._literal(1.0)}/{self.parenthesize(base, prec)}"
        return f"pow{fn}({self._print(base)}, {self._print(exp)})"

    def _print_Piecewise(self, expr):
        if expr.args[-1].cond != True:  # noqa: E712 (sympy's true)
            raise ValueError("a piecewise expression of a law has no default branch")
        out = self._print(expr.args[-1].expr)
        for e, c in reversed(expr.args[:-1]):
            out = f"(({self._print(c)}) ? ({self._print(e)}) : ({out}))"
        return out


class PythonLawPrinter(PythonCodePrinter):
    """Python printer of a law's expressions that needs only the ``math`` module."""

    def __init__(self):
        super().__init__({"fully_qualified_modules": True, "standard": "python3"})

    @property
    def unsupported(self) -> set:
        return set(self._not_supported)

    def _print_Float(self, expr):
        return repr(float(expr))

    def _print_Integer(self, expr):
        return repr(float(int(expr)))

    def _print_Rational(self, expr):
        return f"({float(expr.p)!r}/{float(expr.q)!r})"

    def _print_Pi(self, expr):
        return repr(math.pi)

    def _print_Exp1(self, expr):
        return repr(math.e)

    def _print_Pow(self, expr, rational=False):
        base, exp = expr.base, expr.exp
        prec = precedence(expr)
        if exp == sp.S.Half:
            return f"math.sqrt({self._print(base)})"
        if exp == -sp.S.Half:
            return f"1.0/math.sqrt({self._print(base)})"
        if exp == sp.S.NegativeOne:
            return f"1.0/{self.parenthesize(base, prec, strict=False)}"
        if exp.is_Integer:
            return f"{self.parenthesize(base, prec, strict=False)}**{int(exp)}"
        return f"math.pow({self._print(base)}, {self._print(exp)})"

    def _print_Piecewise(self, expr):
        if expr.args[-1].cond != True:  # noqa: E712
            raise ValueError("a piecewise expression of a law has no default branch")
        out = self._print(expr.args[-1].expr)
        for e, c in reversed(expr.args[:-1]):
            out = f"(({self._print(e)}) if ({self._print(c)}) else ({out}))"
        return out


def check_printed(printer, law_name: str, lang: str) -> None:
    """Refuse a law whose printing met a function the target lacks (``printer.unsupported``).

    Raises
    ------
    NotExportable
        Naming the functions (and, for DiracDelta, why a Lie derivative produced it).
    """
    if printer.unsupported:
        names = ", ".join(sorted(str(f) for f in printer.unsupported))
        hint = (" (the derivative of sign(); a Lie derivative through sign() is not defined)"
                if "DiracDelta" in names else "")
        raise NotExportable(f"the {law_name} law uses {names}{hint}, which has no equivalent in "
                            f"{lang}; it cannot be exported")
