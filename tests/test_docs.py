"""Documentation stays true: every module's ``__all__`` and docstrings, and the README's command table.

In the spirit of python-control's ``docstrings_test`` and sqlite-utils' ``test_docs``:

- every module of the package, found by walking it with :mod:`pkgutil` (so modules and
  subpackages added later are covered without touching this file), has an ``__all__``;
  every name in it exists and is documented (a docstring for a function or a class, a
  ``#:`` comment for a constant); every public function or class *defined* in the module
  is listed in it (helpers are private, ``_name``);
- every command of the README's command table exists in the CLI and answers ``--help``
  with exit 0 and an example, and every CLI command is in that table;
- the README stays a front page (at most 30 KB, the two set-up commands verbatim, a first
  plant file that loads), every page under docs/ is linked from it, each command's row links
  the page that documents it, and every link in README.md, CHANGELOG.md and docs/*.md
  resolves inside the repository, #anchors included.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import re
import sys
import textwrap
from pathlib import Path
from types import ModuleType

import pytest
from conftest import ROOT, readme_commands
from typer.testing import CliRunner

import dtnmpc_cli
from dtnmpc_cli.cli import app


def _module_names(package: ModuleType = dtnmpc_cli) -> list[str]:
    """The package and every module and subpackage below it (``__main__`` runs the CLI: skipped)."""
    names = [package.__name__]
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if info.name.rsplit(".", 1)[-1] != "__main__":
            names.append(info.name)
    return names


MODULES = _module_names()


def _top_level(module: ModuleType) -> dict[str, tuple[ast.stmt, ast.stmt | None, list[str]]]:
    """name -> (its defining statement, the statement after it, the source lines) at module level."""
    source = inspect.getsource(module)
    lines = source.splitlines()
    body = ast.parse(source).body
    found: dict[str, tuple[ast.stmt, ast.stmt | None, list[str]]] = {}
    for i, stmt in enumerate(body):
        after = body[i + 1] if i + 1 < len(body) else None
        if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names = [stmt.name]
        elif isinstance(stmt, ast.Assign):
            names = [n.id for t in stmt.targets for n in ast.walk(t) if isinstance(n, ast.Name)]
        elif isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
            names = [stmt.target.id]
        else:
            continue
        for name in names:
            found[name] = (stmt, after, lines)
    return found


def _documented(module: ModuleType, name: str) -> bool:
    """Whether ``name`` of ``module`` carries its own documentation.

    A function or class needs its own docstring (not one inherited, nor the signature a
    dataclass puts in ``__doc__``); a constant a Sphinx ``#:`` comment on the line above or
    on its line, or a string right after it. A name imported from another of our modules
    is judged where it is defined.
    """
    obj = getattr(module, name)
    home = getattr(obj, "__module__", None)
    if (inspect.isclass(obj) or inspect.isfunction(obj)) and home != module.__name__:
        return home in sys.modules and _documented(sys.modules[home], obj.__name__)
    if inspect.ismodule(obj):
        return bool(obj.__doc__ and obj.__doc__.strip())
    stmt, after, lines = _top_level(module).get(name, (None, None, []))
    if stmt is None:  # served by the module's __getattr__: documented there
        lazy = _top_level(module).get("__getattr__", (None, None, []))[0]
        return isinstance(lazy, ast.FunctionDef) and f"``{name}``" in (ast.get_docstring(lazy) or "")
    if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return bool((ast.get_docstring(stmt) or "").strip())
    if lines[stmt.lineno - 2].lstrip().startswith("#:") or "#:" in lines[stmt.lineno - 1]:
        return True
    return isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) \
        and isinstance(after.value.value, str)


def api_problems(module: ModuleType) -> list[str]:
    """What is wrong with ``module``'s public interface; empty when nothing is."""
    name = module.__name__
    if not (module.__doc__ or "").strip():
        return [f"{name} has no module docstring"]
    public = getattr(module, "__all__", None)
    if public is None:
        return [f"{name} has no __all__"]
    problems = []
    for item in public:
        if not hasattr(module, item):
            problems.append(f"{name}.__all__ lists {item!r}, which does not exist")
        elif not _documented(module, item):
            problems.append(f"{name}.{item} is in __all__ but has no docstring (or #: comment)")
    for item, obj in vars(module).items():
        if item.startswith("_") or not (inspect.isfunction(obj) or inspect.isclass(obj)):
            continue
        if obj.__module__ == name and item not in public:
            problems.append(f"{name}.{item} is public but not in __all__ (add it, or name it _{item})")
    return problems


def test_the_walk_finds_the_package_and_its_subpackages():
    assert "dtnmpc_cli" in MODULES and "dtnmpc_cli.cli" in MODULES and "dtnmpc_cli.plants" in MODULES
    assert len(MODULES) >= 25  # every module of the package, not a hand-made list


@pytest.mark.slow
@pytest.mark.parametrize("name", MODULES)
def test_module_interface_is_complete_and_documented(name):
    problems = api_problems(importlib.import_module(name))
    assert not problems, "\n".join(problems)


def test_the_check_fails_on_an_undocumented_or_unlisted_public_function(tmp_path, monkeypatch):
    # the checker itself can fail: a module with a public function and no docstring is caught
    (tmp_path / "fake_module_for_docs.py").write_text(textwrap.dedent('''\
        """A module."""
        __all__ = ["documented", "bare", "LIMIT", "ghost"]
        LIMIT = 3
        #: A documented constant.
        SIZE = 4


        def documented():
            """Has a docstring."""


        def bare():
            return 1


        def unlisted():
            """Public, documented, but not in __all__."""


        def _helper():
            return 2
        '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("fake_module_for_docs")
    try:
        problems = api_problems(module)
    finally:
        sys.modules.pop("fake_module_for_docs", None)
    assert problems == [
        "fake_module_for_docs.bare is in __all__ but has no docstring (or #: comment)",
        "fake_module_for_docs.LIMIT is in __all__ but has no docstring (or #: comment)",
        "fake_module_for_docs.__all__ lists 'ghost', which does not exist",
        "fake_module_for_docs.unlisted is public but not in __all__ (add it, or name it _unlisted)",
    ]


# --- the README's command table ----------------------------------------------------------------

README_COMMANDS = readme_commands()
CLI_COMMANDS = sorted(c.name or c.callback.__name__ for c in app.registered_commands)


def test_the_readme_table_lists_every_cli_command():
    assert README_COMMANDS, "no `dtnmpc NAME` rows found in README.md's command table"
    assert set(CLI_COMMANDS) == set(README_COMMANDS)
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "| `dtnmpc --version` |" in readme


@pytest.mark.parametrize("command", README_COMMANDS)
def test_every_readme_command_answers_help_with_an_example(command):
    result = CliRunner().invoke(app, [command, "--help"])
    assert result.exit_code == 0, result.output
    assert "Example" in result.output, result.output
    assert f"dtnmpc {command}" in result.output  # the example is of this command


def test_readme_version_option_prints_the_version():
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.output == f"dtnmpc {dtnmpc_cli.__version__}\n"


# --- the README and the pages under docs/ -----------------------------------------------------

README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README, ROOT / "CHANGELOG.md", *sorted(DOCS.glob("*.md"))]
README_LIMIT_BYTES = 30 * 1024  # a front page, not a manual: reference detail lives in docs/

#: The two set-up commands: they must keep working exactly as printed (CI runs the second).
SETUP_COMMANDS = [
    "python3 -m venv .venv && .venv/bin/pip install . && .venv/bin/dtnmpc report plants/pendulum.toml",
    "python3 -m venv .venv && .venv/bin/pip install '.[test,dask]' && .venv/bin/python -m pytest",
]

_FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.M | re.S)
_CODE_SPAN = re.compile(r"`+[^`]*`+")
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^()\s]+)\)")


def _prose(text: str) -> str:
    """The Markdown text without fenced code blocks (a ``# comment`` in TOML is no heading)."""
    return _FENCE.sub("", text)


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip())  # a link: its text
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The #anchors a Markdown page defines (its headings; a repeated heading gets -1, -2, ...)."""
    seen: dict[str, int] = {}
    out = set()
    for line in _prose(path.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"#{1,6} +(.+?) *#* *$", line)
        if not m:
            continue
        slug = _slug(m.group(1))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def links(text: str) -> list[str]:
    """Every link target of a Markdown text (images included), outside code."""
    return _LINK.findall(_CODE_SPAN.sub("", _prose(text)))


def link_problems(path: Path, text: str | None = None) -> list[str]:
    """What is wrong with the links of the page at ``path`` (its ``text``, read from the file
    unless given); empty when every one resolves inside the repository."""
    problems = []
    for target in links(path.read_text(encoding="utf-8") if text is None else text):
        where = f"{path.relative_to(ROOT)}: ({target})"
        if re.match(r"[a-z][a-z0-9+.-]*:", target, re.I):
            problems.append(f"{where} leaves the repository")
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if ROOT not in dest.parents and dest != ROOT:
            problems.append(f"{where} points outside the repository")
        elif not dest.exists():
            problems.append(f"{where}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            problems.append(f"{where}: no heading with anchor #{anchor} in {dest.name}")
    return problems


def test_the_anchor_rule_is_githubs():
    assert _slug("Outcomes on the shipped plants (as measured, `--seed 0`)") == \
        "outcomes-on-the-shipped-plants-as-measured---seed-0"
    assert _slug("`dtnmpc simulate`") == "dtnmpc-simulate"
    assert _slug("DT-NMPC, law (20)") == "dt-nmpc-law-20"
    assert _slug("The shipped plants' maps") == "the-shipped-plants-maps"


def test_the_link_check_can_fail():
    text = ("[a](README.md) [b](../README.md#commands) [c](../README.md#no-such) "
            "[d](../../elsewhere.md) [e](https://example.org) `[f](ghost.md)`\n"
            "```\n[g](ghost.md)\n```\n")
    # judged as a page of docs/ (never written there); code spans and blocks are not links
    assert link_problems(DOCS / "x.md", text) == [
        "docs/x.md: (README.md): no such file",
        "docs/x.md: (../README.md#no-such): no heading with anchor #no-such in README.md",
        "docs/x.md: (../../elsewhere.md) points outside the repository",
        "docs/x.md: (https://example.org) leaves the repository",
    ]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_link_resolves_inside_the_repository(page):
    problems = link_problems(page)
    assert not problems, "\n".join(problems)
    assert "../shared/" not in page.read_text(encoding="utf-8")


def test_readme_is_a_front_page_of_at_most_30_kb():
    size = len(README.read_bytes())
    assert size <= README_LIMIT_BYTES, f"README.md is {size} bytes: move reference detail to docs/"


def test_readme_keeps_the_two_setup_commands_verbatim():
    lines = [line.strip() for line in README.read_text(encoding="utf-8").splitlines()]
    for command in SETUP_COMMANDS:
        assert command in lines, command


def test_every_docs_page_is_linked_from_the_readme():
    linked = {(ROOT / t.partition("#")[0]).resolve() for t in links(README.read_text(encoding="utf-8"))
              if not t.startswith("#")}
    assert (ROOT / "CHANGELOG.md").resolve() in linked
    for page in sorted(DOCS.glob("*.md")):
        assert page.resolve() in linked, f"{page.relative_to(ROOT)} is not linked from README.md"


@pytest.mark.parametrize("command", [c for c in README_COMMANDS if c != "plants"])
def test_each_command_row_links_the_page_that_documents_it(command):
    row = next(line for line in README.read_text(encoding="utf-8").splitlines()
               if line.startswith(f"| `dtnmpc {command}"))
    pages = [t.partition("#")[0] for t in _LINK.findall(_CODE_SPAN.sub("", row))]
    assert pages, f"the README row of {command} links no page"
    assert any(f"dtnmpc {command}" in (ROOT / p).read_text(encoding="utf-8") for p in pages)


def _first_toml_block(path: Path) -> str:
    m = re.search(r"^```toml\n(.*?)^```", path.read_text(encoding="utf-8"), re.M | re.S)
    assert m, f"no TOML block in {path.name}"
    return m.group(1)


@pytest.mark.parametrize("page", [README, DOCS / "plant-file.md"], ids=["README", "plant-file"])
def test_the_documented_plant_file_loads(page):
    """The README's first plant file, and plant-file.md's file of every key, are valid files."""
    import tomllib

    from dtnmpc_cli.loader import spec_from_mapping
    from dtnmpc_cli.setup import plant_from_spec
    plant, plant_settings = plant_from_spec(spec_from_mapping(tomllib.loads(_first_toml_block(page))))
    assert plant.n == 2
