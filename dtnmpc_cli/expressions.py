"""The safe expression parser: plant-file text -> sympy, without eval.

A plant file is untrusted input. Its expressions are parsed by Python's
``ast`` module in ``eval`` mode, every node is checked against an allowlist,
and the tree is converted to sympy by walking it. ``eval``, ``sympify`` and
``parse_expr`` are never applied to file content.

Constant subtrees are also evaluated in plain floating point while walking, so
that an expression built to hang or exhaust memory (``9**9**9**9``,
``exp(exp(exp(1000)))``) is refused as soon as a magnitude passes
:data:`MAX_MAGNITUDE`, before sympy ever sees the number.
"""

from __future__ import annotations

import ast
import cmath
import keyword
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import sympy as sp

from .errors import ExpressionError

__all__ = [
    "FUNCTIONS",
    "RESERVED_NAMES",
    "MAX_LENGTH",
    "MAX_DEPTH",
    "MAX_MAGNITUDE",
    "Name",
    "parse_expression",
    "check_identifier",
    "names_used",
    "UnknownNameError",
    "parse_complex",
]

#: The longest expression accepted, in characters.
MAX_LENGTH = 1000
#: The deepest expression tree accepted (operators and calls nested).
MAX_DEPTH = 40
#: The largest magnitude a constant may take anywhere in an expression.
MAX_MAGNITUDE = 1e300
#: Relative slack of the limits on computed numbers: 1e53 * 1e54 * 1e193 is 1.0000000000000002e300
#: in floating point, and a product of numbers within the limit that is exactly at it is not over.
_ROUNDING_SLACK = 1e-12
#: The smallest nonzero magnitude a constant may take (below it a float is zero).
MIN_MAGNITUDE = 1e-300
#: The largest |exponent| of a power whose base is not a plain number, after sympy folds
#: nested powers and products of powers (``((x+2)**99)**99`` is ``(x+2)**9801``).
MAX_SYMBOLIC_EXPONENT = 100


class UnknownNameError(ExpressionError):
    """An expression uses a name that is not declared (``name`` says which)."""

    def __init__(self, message: str, name: str):
        super().__init__(message)
        self.name = name


def _fn(sym: Callable, num: Callable, arity: int = 1):
    return (sym, num, arity)


def _sign(v: float) -> float:
    return math.copysign(1.0, v) if v != 0 else 0.0


#: Allowed functions: name -> (sympy constructor, float function, arity).
FUNCTIONS: dict[str, tuple[Callable, Callable, int]] = {
    "sin": _fn(sp.sin, math.sin),
    "cos": _fn(sp.cos, math.cos),
    "tan": _fn(sp.tan, math.tan),
    "asin": _fn(sp.asin, math.asin),
    "acos": _fn(sp.acos, math.acos),
    "atan": _fn(sp.atan, math.atan),
    "atan2": _fn(sp.atan2, math.atan2, 2),
    "sinh": _fn(sp.sinh, math.sinh),
    "cosh": _fn(sp.cosh, math.cosh),
    "tanh": _fn(sp.tanh, math.tanh),
    "exp": _fn(sp.exp, math.exp),
    "log": _fn(sp.log, math.log),
    "sqrt": _fn(sp.sqrt, math.sqrt),
    "abs": _fn(sp.Abs, abs),
    "sign": _fn(sp.sign, _sign),
}

#: Names that no parameter, state or input may take.
RESERVED_NAMES = frozenset(FUNCTIONS) | {"t", "pi"}

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")


def check_identifier(name: object) -> str:
    """Validate a name declared in a plant file.

    Parameters
    ----------
    name : object
        The candidate name.

    Returns
    -------
    str
        The name, unchanged.

    Raises
    ------
    ValueError
        If the name is not a plain identifier, is a Python keyword, or clashes
        with a function name, ``t`` or ``pi``.
    """
    if not isinstance(name, str):
        raise ValueError(f"a name must be a string, not {type(name).__name__}")
    if not _IDENTIFIER.fullmatch(name):  # fullmatch: "x\n" is not "x"
        raise ValueError(
            f"{name!r} is not a valid name: use a letter followed by up to 31 letters, "
            "digits or underscores")
    if keyword.iskeyword(name) or keyword.issoftkeyword(name):
        raise ValueError(f"{name!r} is a Python keyword; choose another name")
    if name in RESERVED_NAMES:
        raise ValueError(f"{name!r} is reserved (a function name, 't' or 'pi'); choose another name")
    return name


@dataclass(frozen=True)
class Name:
    """A name an expression may use.

    Attributes
    ----------
    symbol : sympy.Expr
        What the name stands for in the sympy result.
    value : float or None
        Its numeric value when it is a constant (a parameter), else None.
    """

    symbol: sp.Expr
    value: float | None = None


_DECIMAL_COMMA = re.compile(r"[+-]?[0-9]+,[0-9]+")
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_REFUSED_HINTS = {
    ast.Attribute: "attribute access (a.b) is not allowed",
    ast.Lambda: "lambda is not allowed",
    ast.Subscript: "indexing (a[i]) is not allowed",
    ast.Compare: "comparisons are not allowed",
    ast.BoolOp: "'and'/'or' are not allowed",
    ast.IfExp: "'if ... else' is not allowed",
    ast.List: "lists are not allowed inside an expression",
    ast.Tuple: "tuples are not allowed inside an expression",
    ast.Dict: "dictionaries are not allowed",
    ast.Set: "sets are not allowed",
    ast.ListComp: "comprehensions are not allowed",
    ast.GeneratorExp: "comprehensions are not allowed",
    ast.JoinedStr: "f-strings are not allowed",
    ast.NamedExpr: "':=' is not allowed",
    ast.Starred: "'*args' is not allowed",
    ast.Await: "'await' is not allowed",
}
_REFUSED_OPS = {
    ast.BitXor: "'^' is not a power here; use '**'",
    ast.FloorDiv: "'//' is not allowed; use '/'",
    ast.Mod: "'%' is not allowed",
    ast.MatMult: "'@' is not allowed",
    ast.BitAnd: "'&' is not allowed",
    ast.BitOr: "'|' is not allowed",
    ast.LShift: "'<<' is not allowed",
    ast.RShift: "'>>' is not allowed",
}


def _check_magnitude(value: float | None) -> float | None:
    if value is None:
        return None
    if not isinstance(value, complex) and math.isinf(value):
        raise ExpressionError(f"a number in the expression exceeds {MAX_MAGNITUDE:g} in magnitude")
    if isinstance(value, complex) or not math.isfinite(value):
        raise ExpressionError("the expression evaluates to a non-finite or complex number")
    if abs(value) > MAX_MAGNITUDE * (1 + _ROUNDING_SLACK):
        raise ExpressionError(f"a number in the expression exceeds {MAX_MAGNITUDE:g} in magnitude")
    return value


def _float_op(op: str, a: float, b: float) -> float:
    try:
        if op == "+":
            return a + b
        if op == "-":
            return a - b
        if op == "*":
            return a * b
        if op == "/":
            if b == 0:
                raise ExpressionError("division by zero")
            return a / b
        # power: refuse before computing anything huge
        if a == 0 and b < 0:
            raise ExpressionError("zero raised to a negative power")
        if a != 0 and abs(b) * math.log10(max(abs(a), 1e-300)) > 300:
            raise ExpressionError(f"a power in the expression exceeds {MAX_MAGNITUDE:g} in magnitude")
        r = a ** b
        if isinstance(r, complex):
            raise ExpressionError("a negative number raised to a fractional power is not real")
        return r
    except OverflowError:
        raise ExpressionError(f"a number in the expression exceeds {MAX_MAGNITUDE:g} in magnitude") from None


def _check_folded(expr: sp.Expr) -> None:
    """Apply the limits to what sympy made of a non-constant operation, not to its operands.

    sympy folds as it builds: ``(a**99)**99`` becomes ``a**9801``, ``x**60*x**60``
    becomes ``x**120`` and ``x*10**300*10**300`` becomes ``10**600*x``. Only the new
    node, its arguments and (when a number is distributed over a sum) their arguments can
    be folded, so only these two levels are looked at.
    """
    nodes = [expr]
    for arg in expr.args:
        nodes.append(arg)
        if isinstance(arg, (sp.Mul, sp.Pow)):
            nodes.extend(arg.args)
    for node in nodes:
        if isinstance(node, sp.Pow) and node.exp.is_Number and not node.base.is_Number:
            if abs(node.exp) > MAX_SYMBOLIC_EXPONENT:
                raise ExpressionError(
                    f"the effective exponent {node.exp} of {_clip(node)} is too large; the limit is "
                    f"{MAX_SYMBOLIC_EXPONENT} (nested powers multiply their exponents)")
        elif node.is_Number and node != 0:
            magnitude = _number_magnitude(node)
            if magnitude > MAX_MAGNITUDE * (1 + _ROUNDING_SLACK):
                raise ExpressionError(f"a constant factor in the expression exceeds {MAX_MAGNITUDE:g} "
                                      "in magnitude (constants multiply when sympy collects them)")
            if magnitude < MIN_MAGNITUDE * (1 - _ROUNDING_SLACK):
                raise ExpressionError(f"a constant factor in the expression is smaller than "
                                      f"{MIN_MAGNITUDE:g} in magnitude")


def _number_magnitude(number: sp.Number) -> float:
    """|number| as a float, inf when it does not fit, without converting huge integers to text."""
    if isinstance(number, sp.Integer):
        p = abs(int(number))
        return math.inf if p.bit_length() > 1000 else float(p)
    if isinstance(number, sp.Rational):
        p, q = abs(int(number.p)), int(number.q)
        if p.bit_length() - q.bit_length() > 1000:
            return math.inf
        if q.bit_length() - p.bit_length() > 1000:
            return 0.0
        return p / q
    try:
        return abs(float(number))
    except (OverflowError, TypeError, ValueError):
        return math.inf


def _clip(expr: sp.Expr) -> str:
    text = str(expr)
    return text if len(text) <= 60 else "a power"


def names_used(source: str) -> set[str]:
    """The plain names an expression text refers to, read from its syntax tree (not its text).

    ``1.e+3`` uses no name; ``e*2`` uses ``e``. Text that does not parse uses none (the
    parser reports it).
    """
    try:
        tree = ast.parse(source.strip(), mode="eval") if len(source) <= MAX_LENGTH else None
    except (SyntaxError, RecursionError, MemoryError, ValueError):
        return set()
    if tree is None:
        return set()
    return {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)}


#: Operators of one precedence level: a left-deep chain of them (``a + b - c + ...``) is a flat
#: sum or product, one level of nesting however long (Python's AST nests it one node per term).
_CHAIN_FAMILY = {ast.Add: "sum", ast.Sub: "sum", ast.Mult: "product", ast.Div: "product"}


def _family(node: ast.AST) -> str | None:
    return _CHAIN_FAMILY.get(type(node.op)) if isinstance(node, ast.BinOp) else None


def _depth(tree: ast.AST) -> int:
    """Nesting depth of an AST, computed without recursion.

    An operand of a sum (product) that is itself a sum (product) adds no level, so
    ``x1 + x2 + ... + x200`` has depth 2, while ``sin(sin(...))`` or powers add one
    level per call or operator.
    """
    deepest = 0
    stack = [(tree, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > MAX_DEPTH + 5:
            return deepest
        family = _family(node)
        for child in ast.iter_child_nodes(node):
            stack.append((child, d if family is not None and _family(child) == family else d + 1))
    return deepest


def _literal(value: object) -> tuple[sp.Expr, float]:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ExpressionError(f"expected a number or an expression, got {value!r}")
    if isinstance(value, int):
        if abs(value) > MAX_MAGNITUDE:
            raise ExpressionError(f"the number exceeds {MAX_MAGNITUDE:g} in magnitude")
        return sp.Integer(value), float(value)
    if not math.isfinite(value):
        raise ExpressionError(f"the number {value!r} is not finite")
    _check_magnitude(value)
    return sp.Float(value), float(value)


def parse_expression(source: object, names: Mapping[str, Name], *, allow_time: bool = False,
                     time_symbol: sp.Symbol | None = None) -> tuple[sp.Expr, float | None]:
    """Parse a plant-file expression into sympy, safely.

    Parameters
    ----------
    source : str, int or float
        The expression text, or a plain TOML number.
    names : mapping of str to Name
        The names the expression may use (parameters, states, ...).
    allow_time : bool
        Whether ``t`` (time) may appear.
    time_symbol : sympy.Symbol, optional
        The symbol that ``t`` maps to; a fresh ``Symbol('t')`` by default.

    Returns
    -------
    expr : sympy.Expr
        The expression.
    value : float or None
        Its numeric value when it depends on constants only, else None.

    Raises
    ------
    ExpressionError
        For anything outside the allowlist, unknown names, malformed text,
        non-finite constants and expressions built to exhaust resources.
    """
    if isinstance(source, (int, float)) and not isinstance(source, bool):
        return _literal(source)
    if not isinstance(source, str):
        raise ExpressionError(f"expected a number or an expression string, got {type(source).__name__}")
    text = source.strip()
    if not text:
        raise ExpressionError("the expression is empty")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"the expression is {len(text)} characters long; the limit is {MAX_LENGTH}")
    if not text.isascii() or not text.isprintable():
        raise ExpressionError("the expression contains characters other than printable ASCII")
    if _DECIMAL_COMMA.fullmatch(text):
        raise ExpressionError(f"{text!r} is not a number: use a decimal point, "
                              f"{text.replace(',', '.')!r}")
    depth = 0
    for ch in text:  # reject deep nesting before the parser recurses on it
        if ch == "(":
            depth += 1
            if depth > MAX_DEPTH:
                raise ExpressionError(f"the expression is nested deeper than {MAX_DEPTH} levels")
        elif ch == ")":
            depth -= 1
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        col = f" at column {exc.offset}" if exc.offset else ""
        raise ExpressionError(f"cannot parse {text!r}{col}: {exc.msg}") from None
    except (RecursionError, MemoryError, ValueError):
        raise ExpressionError("the expression is too complex to parse") from None
    if _depth(tree) > MAX_DEPTH:
        raise ExpressionError(f"the expression is nested deeper than {MAX_DEPTH} levels")
    t_sym = time_symbol if time_symbol is not None else sp.Symbol("t")
    walker = _Walker(names, allow_time, t_sym)
    expr, value = walker.visit(tree.body)
    if expr.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
        raise ExpressionError("the expression is undefined (division by zero or log(0))")
    if expr.has(sp.I):
        raise ExpressionError("the expression is complex; only real expressions are allowed")
    return expr, value


class _Walker:
    def __init__(self, names: Mapping[str, Name], allow_time: bool, t_sym: sp.Symbol):
        self.names = names
        self.allow_time = allow_time
        self.t_sym = t_sym

    def visit(self, node: ast.AST) -> tuple[sp.Expr, float | None]:
        if isinstance(node, ast.Constant):
            if isinstance(node.value, complex):
                raise ExpressionError("complex numbers are not allowed")
            if isinstance(node.value, str):
                raise ExpressionError("strings are not allowed inside an expression")
            return _literal(node.value)
        if isinstance(node, ast.Name):
            return self._name(node.id)
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                e, v = self.visit(node.operand)
                return -e, (None if v is None else -v)
            if isinstance(node.op, ast.UAdd):
                return self.visit(node.operand)
            raise ExpressionError(f"the operator {type(node.op).__name__} is not allowed")
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                raise ExpressionError(_REFUSED_OPS.get(type(node.op), "this operator is not allowed"))
            return self._binop(op, node)
        if isinstance(node, ast.Call):
            return self._call(node)
        hint = _REFUSED_HINTS.get(type(node))
        raise ExpressionError(hint or f"{type(node).__name__} is not allowed in an expression")

    def _name(self, name: str) -> tuple[sp.Expr, float | None]:
        if name == "pi":
            return sp.pi, math.pi
        if name == "t":
            if not self.allow_time:
                raise ExpressionError("'t' (time) is not allowed here; only a reference may depend on time")
            return self.t_sym, None
        if name in FUNCTIONS:
            raise ExpressionError(f"{name!r} is a function; call it as {name}(...)")
        if name in self.names:
            n = self.names[name]
            return n.symbol, n.value
        known = ", ".join(sorted(self.names)) or "none"
        raise UnknownNameError(f"unknown name {name!r} (known names: {known}; and pi)", name)

    def _binop(self, op: str, node: ast.BinOp) -> tuple[sp.Expr, float | None]:
        family = _family(node)
        if family is None:
            a, av = self.visit(node.left)
            b, bv = self.visit(node.right)
            return self._combine(op, a, av, b, bv)
        # a left-deep chain a + b - c + ... is folded in a loop, left to right as Python
        # groups it, so its length costs no recursion
        chain = [node]
        while isinstance(left := chain[-1].left, ast.BinOp) and _family(left) == family:
            chain.append(left)
        acc, acc_v = self.visit(chain[-1].left)
        for link in reversed(chain):
            link_op = _BINOPS[type(link.op)]
            b, bv = self.visit(link.right)
            acc, acc_v = self._combine(link_op, acc, acc_v, b, bv)
        return acc, acc_v

    def _combine(self, op: str, a: sp.Expr, av: float | None, b: sp.Expr,
                 bv: float | None) -> tuple[sp.Expr, float | None]:
        value = None
        if av is not None and bv is not None:
            value = _check_magnitude(_float_op(op, av, bv))
        if op == "**" and av is None and bv is not None and abs(bv) > MAX_SYMBOLIC_EXPONENT:
            raise ExpressionError(
                f"the exponent {bv:g} is too large; the limit is {MAX_SYMBOLIC_EXPONENT}")
        if op == "/" and bv == 0:
            raise ExpressionError("division by zero")
        if op == "+":
            result = a + b
        elif op == "-":
            result = a - b
        elif op == "*":
            result = a * b
        elif op == "/":
            result = a / b
        else:
            result = a ** b
        if value is None:
            _check_folded(result)
        return result, value

    def _call(self, node: ast.Call) -> tuple[sp.Expr, float | None]:
        if not isinstance(node.func, ast.Name):
            hint = _REFUSED_HINTS.get(type(node.func))
            raise ExpressionError(hint or "only the listed functions may be called, by plain name")
        fname = node.func.id
        if fname not in FUNCTIONS:
            allowed = ", ".join(sorted(FUNCTIONS))
            raise ExpressionError(f"unknown function {fname!r} (allowed: {allowed})")
        if node.keywords:
            raise ExpressionError(f"{fname}() takes no keyword arguments")
        sym, num, arity = FUNCTIONS[fname]
        if len(node.args) != arity:
            raise ExpressionError(f"{fname}() takes {arity} argument{'s' if arity > 1 else ''}, "
                                  f"got {len(node.args)}")
        parts = [self.visit(arg) for arg in node.args]
        value = None
        if all(v is not None for _, v in parts):
            try:
                value = num(*[v for _, v in parts])
            except (ValueError, OverflowError, ZeroDivisionError):
                raise ExpressionError(f"{fname}() is undefined or overflows at this constant argument") from None
            value = _check_magnitude(value)
        return sym(*[e for e, _ in parts]), value


def parse_complex(source: object) -> complex:
    """Parse a pole such as ``"-4+4.59j"`` or ``-2.0``, without eval.

    Raises
    ------
    ExpressionError
        If the text is not a finite complex number.
    """
    if isinstance(source, (int, float)) and not isinstance(source, bool):
        value = complex(source)
    elif isinstance(source, str) and len(source) <= 64:
        try:
            value = complex(source.replace(" ", "").replace("i", "j"))
        except ValueError:
            raise ExpressionError(f"{source!r} is not a complex number such as '-4+4.59j'") from None
    else:
        raise ExpressionError(f"expected a number or a string such as '-4+4.59j', got {source!r}")
    if not cmath.isfinite(value):
        raise ExpressionError(f"the pole {source!r} is not finite")
    return value
