"""The package's architecture rules, checked on its source text with :mod:`ast` (nothing is imported).

Four rules from the house rules, each a finder that returns the violations it sees as
``(file, line number, line text)`` and a test that asserts there are none beyond a small,
visible ``KNOWN`` set:

a. **No module imports another module's private names** (:func:`private_imports`):
   ``from .x import _name`` / ``from dtnmpc_cli.x import _name`` and ``x._name`` where ``x`` is
   bound to one of the package's modules (``import dtnmpc_cli.x as x``, ``from . import x``).
   Allowed: a module's own privates, dunder names (``__version__``), and a package's
   ``__init__`` importing from the modules below it (it re-exports them).
b. **Function-local imports are for start-up time only and say so** (:func:`silent_local_imports`):
   every ``import`` / ``from ... import`` inside a function body, except under
   ``if TYPE_CHECKING:``, carries a comment containing ``start-up``, ``startup`` or ``lazy``
   (case-insensitive) on a line of the statement itself or on the line just above it. A run of
   consecutive import statements shares the comment above its first statement. The one other
   reason accepted is a module that exists on some platforms only (``fcntl``, ``resource``),
   which cannot be imported at the top: its comment says ``POSIX only``.
c. **The registry decides** (:func:`law_name_tests`): outside ``dtnmpc_cli/controllers/`` (where
   the registry lives), no code tests a value against the law names ``"dtnmpc"`` or ``"flc"``:
   no ``==`` / ``!=`` / ``in`` / ``not in`` with such a literal (alone, or inside a literal
   tuple, list or set), no ``match`` case on one, and no dict literal keyed by one (a table per
   law name is the registry's job). Scope, decided on what the check found: only *comparisons
   and keys* count. The strings in other places are not decisions and stay allowed: pydantic
   ``Literal["dtnmpc", "flc"]`` annotations, field names and aliases in spec.py (plant-file
   keys), default argument values, help and error texts, and a call argument such as
   ``laws.get("flc")``. The paper's tables in reproduce.py, one row per law of the paper, are
   data about the paper and allowed by name (``PAPER_ROWS``).
d. **No module over 800 lines** (:func:`long_modules`).

``KNOWN`` sets hold violations still to fix (none today): they are matched by file and line text
(not number), so an edit elsewhere in the file does not disturb them, and a known entry that no
longer occurs fails the test, so a set can only shrink. Two law-keyed tables are allowed by name:
the paper's rows (``PAPER_ROWS``) and the tuning search's table of laws (``LAW_TABLES``, whose keys
a test holds equal to the registry's). Each
finder has a self-test on a small synthetic package that shows it can fail.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "dtnmpc_cli"

#: a violation: (file relative to the repository, 1-based line number, the stripped line text)
Violation = tuple[str, int, str]

#: the line limit of a module (house rules: at most ~800 lines, one job each)
MAX_LINES = 800
#: words one of which a function-local import's comment must contain (case-insensitive): start-up
#: time, or a module of some platforms only
LOCAL_IMPORT_WORDS = ("start-up", "startup", "lazy", "posix only")
#: the law names the controller registry owns
LAW_NAMES = frozenset({"dtnmpc", "flc"})


# --------------------------------------------------------------------------------------------------
# reading a package's source


def package_sources(root: Path = ROOT, package: str = PACKAGE) -> dict[str, str]:
    """Every ``.py`` file of the package: path relative to ``root`` (posix) -> its text."""
    return {p.relative_to(root).as_posix(): p.read_text(encoding="utf-8")
            for p in sorted((root / package).rglob("*.py"))}


def module_name(path: str) -> str:
    """``dtnmpc_cli/studies/basin.py`` -> ``dtnmpc_cli.studies.basin``; a package's ``__init__`` -> the package."""
    parts = path.removesuffix(".py").split("/")
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def is_package(path: str) -> bool:
    """Whether the file is a package's ``__init__``."""
    return path.endswith("/__init__.py")


def resolve_from(path: str, node: ast.ImportFrom) -> str:
    """The absolute module a ``from ... import`` in ``path`` reads from (relative levels resolved)."""
    if not node.level:
        return node.module or ""
    base = module_name(path).split(".")
    # a module's level 1 is its package; a package's __init__ is its own level 1
    drop = node.level - 1 if is_package(path) else node.level
    base = base[:len(base) - drop] if drop else base
    return ".".join(base + ([node.module] if node.module else []))


def is_private(name: str) -> bool:
    """``_name`` is private; ``__dunder__`` names are not."""
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _line(source: str, lineno: int) -> str:
    return source.splitlines()[lineno - 1].strip()


def _parents(tree: ast.AST) -> dict[ast.AST, ast.AST]:
    return {child: parent for parent in ast.walk(tree) for child in ast.iter_child_nodes(parent)}


# --------------------------------------------------------------------------------------------------
# a. private names across modules


def private_imports(sources: Mapping[str, str], package: str = PACKAGE) -> list[Violation]:
    """Imports of, and attribute access to, another module's private names (rule a)."""
    modules = {module_name(p) for p in sources}
    found: list[Violation] = []
    for path, source in sources.items():
        here = module_name(path)
        tree = ast.parse(source)

        def ours_elsewhere(target: str, here: str = here, path: str = path) -> bool:
            if not (target == package or target.startswith(package + ".")) or target == here:
                return False
            # a package's __init__ re-exports what the modules below it define
            return not (is_package(path) and target.startswith(here + "."))

        bound: dict[str, str] = {}          # local name -> one of our modules
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                source_module = resolve_from(path, node)
                for alias in node.names:
                    submodule = f"{source_module}.{alias.name}"
                    if submodule in modules:      # ``from . import x``: x is a module
                        bound[alias.asname or alias.name] = submodule
                    elif is_private(alias.name) and ours_elsewhere(source_module):
                        found.append((path, node.lineno, _line(source, node.lineno)))
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name in modules:
                        if alias.asname:
                            bound[alias.asname] = alias.name
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and is_private(node.attr)):
                continue
            target = _dotted(node.value, bound, modules)
            if target is not None and ours_elsewhere(target):
                found.append((path, node.lineno, _line(source, node.lineno)))
    return sorted(set(found))


def _dotted(node: ast.expr, bound: Mapping[str, str], modules: set[str]) -> str | None:
    """The module an expression names (``x`` bound to a module, or ``dtnmpc_cli.a.b``), else None."""
    if isinstance(node, ast.Name):
        if node.id in bound:
            return bound[node.id]
        return node.id if node.id in modules else None
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value, bound, modules)
        if base is not None and f"{base}.{node.attr}" in modules:
            return f"{base}.{node.attr}"
    return None


# --------------------------------------------------------------------------------------------------
# b. function-local imports say why


def _comments(source: str) -> dict[int, str]:
    """Line number -> the text of the comment on that line."""
    out: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            out[tok.start[0]] = tok.string
    return out


def _under_type_checking(node: ast.AST, parents: Mapping[ast.AST, ast.AST]) -> bool:
    while node in parents:
        parent = parents[node]
        if isinstance(parent, ast.If) and node in parent.body:
            test = parent.test
            name = test.id if isinstance(test, ast.Name) else test.attr if isinstance(test, ast.Attribute) else ""
            if name == "TYPE_CHECKING":
                return True
        node = parent
    return False


def _in_function(node: ast.AST, parents: Mapping[ast.AST, ast.AST]) -> bool:
    while node in parents:
        node = parents[node]
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            return True
    return False


def _says_why(comment: str | None) -> bool:
    return comment is not None and any(word in comment.lower() for word in LOCAL_IMPORT_WORDS)


def silent_local_imports(sources: Mapping[str, str]) -> list[Violation]:
    """Function-local imports without a start-up comment (rule b)."""
    found: list[Violation] = []
    for path, source in sources.items():
        tree = ast.parse(source)
        parents = _parents(tree)
        comments = _comments(source)
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            if not _in_function(node, parents) or _under_type_checking(node, parents):
                continue
            end = node.end_lineno or node.lineno
            if any(_says_why(comments.get(n)) for n in range(node.lineno, end + 1)):
                continue
            # the comment above the first statement of this run of consecutive imports
            first = node
            body = _body_of(node, parents)
            i = body.index(node)
            while i > 0 and isinstance(body[i - 1], (ast.Import, ast.ImportFrom)) \
                    and (body[i - 1].end_lineno or 0) + 1 == first.lineno:
                i -= 1
                first = body[i]
                end = first.end_lineno or first.lineno
                if any(_says_why(comments.get(n)) for n in range(first.lineno, end + 1)):
                    break
            else:
                if _says_why(comments.get(first.lineno - 1)):
                    continue
                found.append((path, node.lineno, _line(source, node.lineno)))
    return sorted(found)


def _body_of(node: ast.stmt, parents: Mapping[ast.AST, ast.AST]) -> list[ast.stmt]:
    parent = parents[node]
    for field in ("body", "orelse", "finalbody", "handlers"):
        stmts = getattr(parent, field, None)
        if isinstance(stmts, list) and node in stmts:
            return stmts
    return [node]


# --------------------------------------------------------------------------------------------------
# c. the registry decides


def _names_a_law(node: ast.AST | None) -> bool:
    """A law-name literal, or a literal tuple / list / set holding one."""
    if isinstance(node, ast.Constant):
        return isinstance(node.value, str) and node.value in LAW_NAMES
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return any(_names_a_law(e) for e in node.elts)
    return False


def law_name_tests(sources: Mapping[str, str], package: str = PACKAGE) -> list[Violation]:
    """Comparisons with, ``match`` cases on and dict literals keyed by a law name, outside controllers/ (rule c)."""
    tests = (ast.Eq, ast.NotEq, ast.In, ast.NotIn)
    found: list[Violation] = []
    for path, source in sources.items():
        if path.startswith(f"{package}/controllers/"):
            continue
        for node in ast.walk(ast.parse(source)):
            hit = False
            if isinstance(node, ast.Compare):
                operands = [node.left, *node.comparators]
                hit = any(isinstance(op, tests) and (_names_a_law(operands[i]) or _names_a_law(operands[i + 1]))
                          for i, op in enumerate(node.ops))
            elif isinstance(node, ast.MatchValue):
                hit = _names_a_law(node.value)
            elif isinstance(node, ast.Dict):
                hit = any(_names_a_law(key) for key in node.keys)
            if hit:
                found.append((path, node.lineno, _line(source, node.lineno)))
    return sorted(set(found))


# --------------------------------------------------------------------------------------------------
# d. module length


def long_modules(sources: Mapping[str, str], limit: int = MAX_LINES) -> list[tuple[str, int]]:
    """Modules longer than ``limit`` lines, with their length (rule d)."""
    return sorted((path, n) for path, source in sources.items() if (n := len(source.splitlines())) > limit)


# --------------------------------------------------------------------------------------------------
# the known violations, in files owned by helpers still at work (laws: controllers/ and codegen;
# sim: simulate, steps, batch, kernels, metrics; gates: cli, choices, output/, pipeline, spec,
# symbolic, numeric, loader, expressions, equilibrium, stability, budget, formatting)

def _known(by_file: Mapping[str, tuple[str, ...]]) -> set[tuple[str, str]]:
    """``{file: (line text, ...)}`` -> ``{(file, line text), ...}``."""
    return {(path, text) for path, texts in by_file.items() for text in texts}


#: (file, stripped line text) of private imports in others' files
KNOWN_PRIVATE: set[tuple[str, str]] = set()
#: (file, stripped line text) of function-local imports without a start-up comment in others' files
KNOWN_LOCAL_IMPORTS: set[tuple[str, str]] = set()
#: (file, stripped line text) of law-name tests in others' files
KNOWN_LAW_NAMES: set[tuple[str, str]] = set()
#: law-keyed literals that are not a choice among the registry's laws, allowed for good: the paper's
#: Tables 2 and 4 print one row per law of the paper, so reproduce.py keys the printed values and
#: the explanation of each row by the paper's law names (data about the paper, not a dispatch)
PAPER_ROWS: set[tuple[str, str]] = _known({
    "dtnmpc_cli/reproduce.py": (
        '"Table 2": ("flexible_joint.toml", "single-link flexible joint (Example 1)", {',
        '"Table 4": ("pendulum.toml", "inverted pendulum (Example 2)", {',
        '"Table 2": {"dtnmpc": _flexible_dtnmpc, "flc": _flexible_flc},',
        '"Table 4": {"dtnmpc": _pendulum_dtnmpc, "flc": _pendulum_flc},',
    ),
})
#: a table keyed by the registry's names, allowed because a test holds its keys equal to the
#: registry's (tests/test_tuning.py): what the tuning search does for each law lives in the studies
#: layer, which the registry (controllers layer) cannot import
LAW_TABLES: set[tuple[str, str]] = _known({
    "dtnmpc_cli/studies/tuning/laws.py": ("LAW_SEARCHES: dict[str, LawSearch] = {",),
})
#: files over MAX_LINES, each to be split by job
KNOWN_LONG: set[str] = set()


def _unexpected(found: Iterable[Violation], known: set[tuple[str, str]]) -> tuple[list[str], list[str]]:
    """The violations not in ``known``, and the known entries that no longer occur."""
    seen = {(path, text) for path, _, text in found}
    new = [f"{path}:{n}: {text}" for path, n, text in found if (path, text) not in known]
    gone = [f"{path}: {text}" for path, text in sorted(known - seen)]
    return new, gone


@pytest.fixture(scope="module")
def sources() -> dict[str, str]:
    return package_sources()


def test_no_private_names_across_modules(sources):
    new, gone = _unexpected(private_imports(sources), KNOWN_PRIVATE)
    assert not new, "another module's private names used (give them a public home):\n" + "\n".join(new)
    assert not gone, "known violations fixed: remove them from KNOWN_PRIVATE:\n" + "\n".join(gone)


def test_function_local_imports_say_why(sources):
    new, gone = _unexpected(silent_local_imports(sources), KNOWN_LOCAL_IMPORTS)
    assert not new, ("function-local imports without a start-up comment (move them to the top, or say "
                     "why on the line or just above):\n" + "\n".join(new))
    assert not gone, "known violations fixed: remove them from KNOWN_LOCAL_IMPORTS:\n" + "\n".join(gone)


def test_registry_decides_the_law(sources):
    new, gone = _unexpected(law_name_tests(sources), KNOWN_LAW_NAMES | PAPER_ROWS | LAW_TABLES)
    assert not new, "law names tested outside controllers/ (ask the registry):\n" + "\n".join(new)
    assert not gone, "known violations fixed: remove them from KNOWN_LAW_NAMES:\n" + "\n".join(gone)


def test_no_module_over_the_line_limit(sources):
    long = long_modules(sources)
    new = [f"{path}: {n} lines" for path, n in long if path not in KNOWN_LONG]
    gone = sorted(KNOWN_LONG - {path for path, _ in long})
    assert not new, f"modules over {MAX_LINES} lines (split them by job):\n" + "\n".join(new)
    assert not gone, "known long modules now short: remove them from KNOWN_LONG:\n" + "\n".join(gone)


def test_the_source_is_found(sources):
    """The checks above read the real package (a wrong root would make them pass vacuously)."""
    assert f"{PACKAGE}/__init__.py" in sources and f"{PACKAGE}/cli.py" in sources
    assert len(sources) > 30


# --------------------------------------------------------------------------------------------------
# self-tests: each finder fails on a small synthetic package built to break its rule


SYNTHETIC_PRIVATE = {
    "pkg/__init__.py": "from .a import _ok_reexport\n",
    "pkg/a.py": "_secret = 1\n_ok_reexport = 2\nprint(_secret)\n__version__ = '1'\n",
    "pkg/b.py": ("from .a import _secret\n"
                 "from .a import __version__\n"
                 "from . import a\n"
                 "import pkg.a as alias\n"
                 "import pkg.a\n"
                 "x = a._secret\n"
                 "y = alias._secret\n"
                 "z = pkg.a._secret\n"
                 "w = a.__doc__\n"
                 "v = (1)._private\n"),
    "pkg/sub/__init__.py": "from .c import _fine\nfrom ..a import _secret\n",
    "pkg/sub/c.py": "_fine = 1\nfrom . import _fine\nfrom .. import a\nq = a._secret\n",
}


def test_private_imports_self_test():
    found = private_imports(SYNTHETIC_PRIVATE, package="pkg")
    assert {(p, n) for p, n, _ in found} == {
        ("pkg/b.py", 1), ("pkg/b.py", 6), ("pkg/b.py", 7), ("pkg/b.py", 8),
        ("pkg/sub/__init__.py", 2),        # an __init__ may re-export from below it, not from beside it
        ("pkg/sub/c.py", 2),               # a submodule reading its package's private
        ("pkg/sub/c.py", 4),
    }


def test_resolve_from_relative_levels():
    parse = lambda text: ast.parse(text).body[0]
    assert resolve_from("pkg/sub/c.py", parse("from . import x")) == "pkg.sub"
    assert resolve_from("pkg/sub/c.py", parse("from ..a import x")) == "pkg.a"
    assert resolve_from("pkg/sub/__init__.py", parse("from .c import x")) == "pkg.sub.c"
    assert resolve_from("pkg/sub/__init__.py", parse("from ..a import x")) == "pkg.a"
    assert resolve_from("pkg/b.py", parse("from pkg.a import x")) == "pkg.a"


SYNTHETIC_LOCAL = {"pkg/m.py": '''\
import json
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy


def silent():
    import os
    return os


def commented_inline():
    import os  # lazy: os is slow to import
    return os


def platform_only():
    import fcntl  # here, not at the top: POSIX only
    return fcntl


def commented_above():
    # start-up time: only this command needs scipy
    import scipy
    import scipy.linalg
    from scipy import signal
    x = 1
    import re
    return scipy, signal, x, re


def typed():
    if TYPE_CHECKING:
        import numpy
    return None


def wrong_word():
    # avoids a cycle
    from pkg import other
    return other


def nested():
    def inner():
        import os  # Startup cost
        return os
    return inner


def multi_line():
    from os import (  # noqa
        path,  # lazy
    )
    return path
'''}


def test_silent_local_imports_self_test():
    found = silent_local_imports(SYNTHETIC_LOCAL)
    lines = SYNTHETIC_LOCAL["pkg/m.py"].splitlines()
    assert [text for _, _, text in found] == ["import os", "import re", "from pkg import other"]
    assert [lines[n - 1].strip() for _, n, _ in found] == ["import os", "import re", "from pkg import other"]


SYNTHETIC_LAWS = {
    "pkg/controllers/registry.py": 'LAWS = {"flc": 1, "dtnmpc": 2}\nok = name == "flc"\n',
    "pkg/m.py": '''\
from typing import Literal

Law = Literal["dtnmpc", "flc"]


def f(name: str = "flc", laws=None):
    a = name == "dtnmpc"
    b = "flc" != name
    c = name in ("flc", "dtnmpc")
    d = name not in ["flc"]
    e = {"flc": 1}
    g = laws.get("flc")
    h = "flc" in name.split()
    i = name == "other"
    match name:
        case "dtnmpc":
            pass
        case _:
            pass
    raise ValueError("flc needs a relative degree")
''',
}


def test_law_name_tests_self_test():
    found = law_name_tests(SYNTHETIC_LAWS, package="pkg")
    assert all(path == "pkg/m.py" for path, _, _ in found)          # controllers/ is the registry's
    assert [n for _, n, _ in found] == [7, 8, 9, 10, 11, 13, 16]


def test_long_modules_self_test():
    sources = {"pkg/short.py": "x = 1\n" * 800, "pkg/long.py": "x = 1\n" * 801}
    assert long_modules(sources) == [("pkg/long.py", 801)]


def test_unexpected_reports_new_and_fixed():
    found = [("a.py", 3, "from .b import _x")]
    assert _unexpected(found, set()) == (["a.py:3: from .b import _x"], [])
    assert _unexpected(found, {("a.py", "from .b import _x")}) == ([], [])
    assert _unexpected([], {("a.py", "from .b import _x")}) == ([], ["a.py: from .b import _x"])


def test_line_texts_match_the_source():
    """``KNOWN`` entries are matched by stripped line text: the finders report exactly that."""
    source = "def f():\n        import os   \n"
    assert silent_local_imports({"pkg/m.py": source}) == [("pkg/m.py", 2, "import os")]
    assert re.fullmatch(r"\S.*\S", _line(source, 2))
