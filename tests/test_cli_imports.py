"""Start-up work of `check` and `simulate`: they import only what they use and compile
each function once.

Each case runs the command in a fresh interpreter (``import dtnmpc_cli.cli`` and
its ``main()``, as the ``dtnmpc`` script does) and lists the modules loaded at
the end. The study and output-file modules are matched by their own name
wherever they live in the package, so moving them does not weaken the test.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import PLANTS_DIR

PENDULUM = str(PLANTS_DIR / "pendulum.toml")

#: never needed by check or simulate: figures, signal processing, the studies and code export
NEVER = ("matplotlib", "PIL", "scipy.signal", "dask", "distributed")
#: modules of the package a check or simulate never calls, by their last name
NEVER_OWN = ("plotting", "basin_plots", "montecarlo", "executor", "tuning", "basin", "reproduce",
             "codegen", "codegen_printers", "batch")

SCRIPT = r"""
import gc, json, sys
import dtnmpc_cli.cli as cli
out_file, *argv = sys.argv[1:]
sys.argv = ["dtnmpc", *argv]
code = 0
try:
    cli.main()
except SystemExit as exc:
    code = exc.code
with open(out_file, "w") as fh:
    json.dump({"code": code, "modules": sorted(sys.modules), "gc_enabled": gc.isenabled(),
               "frozen": gc.get_freeze_count()}, fh)
"""


def _run_main(tmp_path, *argv: str) -> dict:
    out_file = tmp_path / "modules.json"
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(out_file), *argv], capture_output=True,
                          text=True, cwd=tmp_path, timeout=180)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out_file.read_text())
    assert doc["code"] in (0, None), (doc["code"], proc.stderr)
    return doc


def _modules_after(tmp_path, *argv: str) -> list[str]:
    return _run_main(tmp_path, *argv)["modules"]


@pytest.fixture(scope="module")
def modules_after(tmp_path_factory):
    """``_modules_after`` run once per command line in this module (several tests read one run)."""
    runs = {}

    def get(*argv: str) -> list[str]:
        if argv not in runs:
            runs[argv] = _modules_after(tmp_path_factory.mktemp("run"), *argv)
        return runs[argv]
    return get


def _unwanted(modules: list[str], extra: tuple[str, ...] = ()) -> list[str]:
    roots = NEVER + extra
    own = [m for m in modules if m.startswith("dtnmpc_cli.") and m.rsplit(".", 1)[-1] in NEVER_OWN]
    return own + [m for m in modules if any(m == r or m.startswith(r + ".") for r in roots)]


#: a check designs and linearises the laws but never runs the loop: no simulation or step modules
NOT_IN_CHECK = ("dtnmpc_cli.simulate", "dtnmpc_cli.steps")


@pytest.mark.parametrize("argv, extra", [
    (("check", PENDULUM), NOT_IN_CHECK),
    (("simulate", PENDULUM), ("scipy.integrate",)),  # backward Euler: no solve_ivp
    (("simulate", PENDULUM, "--json"), ("scipy.integrate",)),
    # with --json the document is written by json, the table (and rich) never built
    (("check", PENDULUM, "--json"), ("rich", "scipy.integrate", *NOT_IN_CHECK)),
], ids=["check", "simulate", "simulate-json", "check-json"])
@pytest.mark.slow
def test_command_imports_only_what_it_uses(modules_after, argv, extra):
    modules = modules_after(*argv)
    assert "dtnmpc_cli.pipeline" in modules  # the command really ran
    assert _unwanted(modules, extra) == []


@pytest.mark.parametrize("argv", [("--help",), ("simulate", "--help"), ("tune", "--help")],
                         ids=["root", "simulate", "tune"])
def test_help_builds_its_choices_without_the_numeric_libraries(modules_after, argv):
    # the --controller, --weighting, --lang, --precision and --integrator choices come from the
    # registry and dtnmpc_cli.choices at start-up: neither may pull in sympy, numpy or scipy
    # (typer itself validates a command's options with pydantic)
    modules = modules_after(*argv)
    assert "dtnmpc_cli.choices" in modules and "dtnmpc_cli.controllers" in modules
    heavy = [m for m in modules if m.split(".")[0] in ("sympy", "numpy", "scipy")]
    assert heavy == []


@pytest.mark.parametrize("argv", [("plants",), ("plants", "--json")], ids=["plants", "plants-json"])
def test_listing_the_plants_reads_files_not_the_numeric_libraries(modules_after, argv):
    # `dtnmpc plants` lists names and descriptions: it took 2 s importing sympy through the front door
    modules = modules_after(*argv)
    assert "dtnmpc_cli.plants" in modules and "dtnmpc_cli.pipeline" not in modules
    assert [m for m in modules if m.split(".")[0] in ("sympy", "numpy", "scipy")] == []


def test_the_registry_imports_its_heavy_parts_on_use():
    # the light part (names, labels, colours) is plain data; the design functions and the tuning
    # models are imported when first asked for
    script = ("import sys; from dtnmpc_cli import controllers as c; before = 'sympy' in sys.modules; "
              "c.controller('flc').design; c.design_dtnmpc; print(before, 'sympy' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=180)
    assert proc.stdout.split() == ["False", "True"], proc.stderr


def test_check_table_still_uses_rich(modules_after):
    # the guard above is not vacuous: a table run does load rich
    assert "rich.table" in modules_after("check", PENDULUM)


@pytest.mark.parametrize("argv", [("check", PENDULUM, "--json"), ("reproduce", "--help")], ids=["check", "help"])
def test_main_freezes_the_start_up_heap_and_resumes_collection(tmp_path, argv):
    # main() pauses the collector for the imports; _run freezes what they built (sympy, scipy:
    # far more than 100 000 objects) and resumes it, so the work is collected as usual. A command
    # that stops before _run (--help) still ends with the collector running.
    doc = _run_main(tmp_path, *argv)
    assert doc["gc_enabled"] is True
    if argv[0] == "check":
        assert "sympy" in doc["modules"] and doc["frozen"] > 100_000, doc["frozen"]


def test_in_process_invocation_leaves_the_collector_alone():
    # a test's or notebook's process is not the console script's: no freeze there
    import gc

    from typer.testing import CliRunner

    from dtnmpc_cli.cli import app
    before = gc.get_freeze_count()
    result = CliRunner().invoke(app, ["check", PENDULUM, "--json"])
    assert result.exit_code == 0, result.output
    assert gc.isenabled() and gc.get_freeze_count() == before


def _count_compilations(monkeypatch) -> list:
    """Patch compile_exprs wherever the package bound it; record what each call compiles.

    The record is the call as compile_exprs sees it after renaming the arguments
    positionally, so the same function built around a fresh placeholder symbol counts
    as the same compilation.
    """
    import sympy as sp

    from dtnmpc_cli import numeric
    original = numeric.compile_exprs
    calls = []

    def recording(args, exprs, module="math", cse=True, **kw):
        rename = {a: sp.Symbol(f"_arg{i}") for i, a in enumerate(args)}
        key = (len(args), tuple(sp.sympify(e).xreplace(rename) for e in exprs), module, cse,
               tuple((s, sp.sympify(e).xreplace(rename)) for s, e in kw.get("definitions", ())))
        calls.append(key)
        return original(args, exprs, module, cse, **kw)

    for name, mod in list(sys.modules.items()):
        if name.startswith("dtnmpc_cli") and getattr(mod, "compile_exprs", None) is original:
            monkeypatch.setattr(mod, "compile_exprs", recording)
    return calls


@pytest.mark.parametrize("command", ["check", "simulate"])
def test_each_function_is_compiled_once(monkeypatch, command):
    # code generation is most of a check's own work: the equilibrium residual was compiled
    # for u_d and again for each law's linearisation, and simulate compiled the numpy
    # right-hand side and Jacobian (for batches) to evaluate h once over the trajectory
    from dtnmpc_cli import pipeline
    calls = _count_compilations(monkeypatch)
    plant = pipeline.load_plant(PENDULUM)
    if command == "check":
        pipeline.check_plant(plant)
    else:
        pipeline.simulate_plant(plant, "both")
    assert calls, "nothing was compiled: the recording did not take"
    assert len(calls) == len(set(calls)), [c[:1] + c[2:4] for c in calls if calls.count(c) > 1]
    assert [c for c in calls if c[2] == "numpy" and len(c[1]) > 1] == []
