"""Exported laws (dtnmpc_cli.codegen): the C and Python code computes the simulator's numbers.

The generated C is compiled with the system compiler and the strict flags
(``-std=c99 -Wall -Wextra -Werror -pedantic -O2``), loaded with ctypes and
compared with the compiled Python law (``CompiledLaw.function("math")``) at
random states, previous states, times and steady-state inputs, return codes
included; then the project's simulator runs with the exported law in place of
the compiled one and the trajectories are compared. The same for the
generated Python module. Every shipped plant with a defined relative degree,
both controllers.
"""

from __future__ import annotations

import math
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import dtnmpc_cli
from dtnmpc_cli import codegen
from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.cli import app
from dtnmpc_cli.errors import AnalysisError, SpecError
from dtnmpc_cli.kernels import SINGULAR_TOL
from dtnmpc_cli.output.files import write_export
from dtnmpc_cli.pipeline import design, export_plant, load_plant, resolve_controllers
from dtnmpc_cli.simulate import simulate

PLANTS = Path(__file__).resolve().parent.parent / "dtnmpc_cli" / "plants"
EXPORTABLE = ["cart_pendulum", "flexible_joint", "pendulum", "tora", "two_tank"]
CC = codegen.find_c_compiler()
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc or clang) on this machine; "
                                                 "set CC to run the C equality tests")

RTOL = 1e-12          # random states: relative error of u, C or Python against the compiled law
TRAJ_TOL = 1e-9       # closed loop: states and inputs of the run with the exported law


def _export_and_build(path: Path, folder: Path) -> dict:
    """Design both laws of a plant file, export C (double and single) and Python, build, load."""
    plant, plant_settings = load_plant(path)
    analysis = analyse(plant, plant_settings)
    laws = {name: design(analysis, name) for name in resolve_controllers(plant_settings)}
    out = {"plant": plant, "settings": plant_settings, "laws": laws,
           "forms": {name: codegen.law_form(law, plant_settings.x0) for name, law in laws.items()}}
    c_code = codegen.export_laws(plant, plant_settings, list(laws.values()), "c")
    py_code = codegen.export_laws(plant, plant_settings, list(laws.values()), "python")
    prefix = c_code.prefix
    write_export(c_code, folder / "c")
    write_export(py_code, folder / "py")
    out.update(prefix=prefix, c_code=c_code, py_code=py_code, folder=folder)
    out["py"] = codegen.load_python_laws(folder / "py" / f"{prefix}_controller.py", prefix)
    if CC is not None:
        lib = codegen.compile_c(folder / "c" / f"{prefix}_controller.c", folder / "c" / "liblaw.so")
        out["c"] = codegen.load_c_laws(lib, prefix, plant.n)
        single = codegen.export_laws(plant, plant_settings, list(laws.values()), "c", "single")
        write_export(single, folder / "single")
        lib1 = codegen.compile_c(folder / "single" / f"{prefix}_controller.c",
                                 folder / "single" / "liblaw.so")
        out["single"] = codegen.load_c_laws(lib1, prefix, plant.n, precision="single")
    return out


@pytest.fixture(scope="session")
def exported(tmp_path_factory):
    """exported(path) -> the designed, exported and built laws of a plant file, built once."""
    cache: dict = {}

    def get(path: Path) -> dict:
        key = str(path)
        if key not in cache:
            cache[key] = _export_and_build(path, tmp_path_factory.mktemp(path.stem))
        return cache[key]
    return get


def _random_cases(plant, plant_settings, law, rng, count=1000, moves=(-4, -1)):
    """Random (t, x, x_prev, u_d): x_prev equal to x, moved by 10**moves (relative), moved
    below the discrete Lie derivatives' guard, or far.

    Moves between the guard (1e-8) and 1e-4 are left to
    :func:`test_ill_conditioned_moves_are_no_worse_than_the_simulator`: there the
    backward difference (phi(x) - phi(x_prev)) / (x - x_prev) loses digits in ANY
    double evaluation (about eps |phi| / |x - x_prev|), so two correct programs differ
    by more than 1e-12 relative.
    """
    n = plant.n
    x0 = np.asarray(plant_settings.x0, dtype=float)
    scale = np.maximum(1.0, np.abs(x0))
    t_final = float(plant_settings.simulation.t_final)
    cases = []
    for k in range(count):
        x = x0 + rng.uniform(-2.0, 2.0, n) * scale
        kind = k % 4
        if kind == 0:
            xp = x.copy()                                   # first sample
        elif kind == 1:
            xp = x - rng.choice([-1, 1], n) * 10.0 ** rng.uniform(*moves, n) * scale
        elif kind == 2:
            xp = x.copy()                                   # some states moved, some below the guard
            moved = rng.random(n) < 0.5
            xp[moved] -= rng.uniform(-0.1, 0.1, moved.sum())
            xp[~moved] -= 1e-11 * rng.uniform(-1, 1, (~moved).sum())
        else:
            xp = x0 + rng.uniform(-2.0, 2.0, n) * scale
        u_d = float(law.u_d) + rng.uniform(-1.0, 1.0)
        cases.append((float(rng.uniform(0.0, t_final)), x, xp, u_d))
    return cases


def _expected(plant, plant_settings, law, form, t, x, xp, u_d):
    """(code, u) the simulator would take from the compiled Python law at one sample."""
    fn = law.function("math")
    try:
        dec = float(fn(t, *x, *xp, 0.0)[2])
    except (ZeroDivisionError, ValueError, OverflowError, TypeError):
        dec = None
    if dec is not None and (abs(dec) <= SINGULAR_TOL * abs(form.dec_x0) or (dec > 0) != (form.dec_x0 > 0)):
        return 1, math.nan
    try:
        u = fn(t, *x, *xp, u_d)[0]
    except (ZeroDivisionError, ValueError, OverflowError):
        return 2, math.nan
    if isinstance(u, complex) or not math.isfinite(u):
        return 2, math.nan
    lo = -math.inf if plant_settings.u_min is None else plant_settings.u_min
    hi = math.inf if plant_settings.u_max is None else plant_settings.u_max
    return 0, min(max(float(u), lo), hi)


def _compare_random(built, target, controller, seed=0):
    plant, law, form = built["plant"], built["laws"][controller], built["forms"][controller]
    plant_settings = built["settings"]
    call = built[target][controller]
    rng = np.random.default_rng(seed)
    codes = {0: 0, 1: 0, 2: 0}
    worst = 0.0
    for t, x, xp, u_d in _random_cases(plant, plant_settings, law, rng):
        want_code, want_u = _expected(plant, plant_settings, law, form, t, x, xp, u_d)
        code, (u,) = call(t, list(x), list(xp), [u_d])
        assert code == want_code, (target, controller, t, x, xp, u_d, code, want_code)
        codes[code] += 1
        if code == 0:
            err = abs(u - want_u) / max(abs(want_u), 1e-300)
            worst = max(worst, err if want_u != 0.0 else abs(u))
            np.testing.assert_allclose(u, want_u, rtol=RTOL, atol=0.0,
                                       err_msg=f"{target} {controller} at t={t}, x={x}, xp={xp}")
        else:
            assert math.isnan(u), "the law wrote u although it returned a failure code"
    return codes, worst


@pytest.mark.slow
@needs_cc
@pytest.mark.parametrize("name", EXPORTABLE)
def test_c_law_equals_the_compiled_law_at_random_states(exported, name):
    built = exported(PLANTS / f"{name}.toml")
    for controller in built["laws"]:
        codes, worst = _compare_random(built, "c", controller)
        assert codes[0] >= 300, codes  # most samples are regular ones


@pytest.mark.slow
@pytest.mark.parametrize("name", EXPORTABLE)
def test_python_module_equals_the_compiled_law_at_random_states(exported, name):
    built = exported(PLANTS / f"{name}.toml")
    for controller in built["laws"]:
        codes, _ = _compare_random(built, "py", controller)
        assert codes[0] >= 300, codes


@needs_cc
def test_random_states_reach_every_return_code_and_the_limits(exported):
    """The comparison above is not vacuous: singular states, domain errors and saturation occur."""
    cart = exported(PLANTS / "cart_pendulum.toml")
    codes, _ = _compare_random(cart, "c", "dtnmpc")
    assert codes[1] > 50  # |theta| beyond pi/2: the decoupling -cos(theta)/l changed sign
    tank = exported(PLANTS / "two_tank.toml")
    codes, _ = _compare_random(tank, "c", "flc")
    assert codes[2] > 50  # sqrt of a negative level
    rng = np.random.default_rng(1)
    saturated = 0
    for t, x, xp, u_d in _random_cases(cart["plant"], cart["settings"], cart["laws"]["flc"], rng, 200):
        code, (u,) = cart["c"]["flc"](t, list(x), list(xp), [u_d])
        saturated += code == 0 and abs(u) == 30.0
    assert saturated > 10


@needs_cc
@pytest.mark.parametrize("name", ["flexible_joint", "tora", "cart_pendulum"])
def test_ill_conditioned_moves_are_no_worse_than_the_simulator(exported, name):
    """Previous states 1e-8..1e-4 away: against the law evaluated with 30 digits (mpmath), the C
    law's error is as small as the compiled Python law's own (its round-off, amplified by the
    backward difference, not a different law)."""
    import mpmath
    import sympy as sp
    built = exported(PLANTS / f"{name}.toml")
    plant, plant_settings = built["plant"], built["settings"]
    for controller, law in built["laws"].items():
        exact = sp.lambdify(law.args, law.expressions[0], "mpmath")
        rng = np.random.default_rng(11)
        worse = 0
        cases = [c for i, c in enumerate(_random_cases(plant, plant_settings, law, rng, 400, moves=(-8, -4))) if i % 4 == 1]
        for t, x, xp, u_d in cases:
            want_code, want_u = _expected(plant, plant_settings, law, built["forms"][controller], t, x, xp, u_d)
            code, (u,) = built["c"][controller](t, list(x), list(xp), [u_d])
            assert code == want_code
            if code != 0 or abs(want_u) in (abs(plant_settings.u_min or math.inf), abs(plant_settings.u_max or math.inf)):
                continue
            with mpmath.workdps(30):
                true = float(exact(*[mpmath.mpf(float(v)) for v in (t, *x, *xp, u_d)]))
            err_c, err_py = abs(u - true), abs(want_u - true)
            assert err_c <= 1e-12 * abs(true) + 16 * err_py + 1e-300, (t, x, xp, u, want_u, true)
            worse += err_c > err_py
        assert worse <= len(cases) // 2  # not systematically worse


def _closed_loop(built, target, controller):
    plant, law, form = built["plant"], built["laws"][controller], built["forms"][controller]
    ext = codegen.ExternalLaw(law, built[target][controller], form.dec_x0)
    ref = simulate(plant, law)
    run = simulate(plant, ext)
    assert run.status == ref.status, (run.status, run.message, ref.status, ref.message)
    assert run.x.shape == ref.x.shape
    np.testing.assert_allclose(run.x, ref.x, rtol=TRAJ_TOL, atol=TRAJ_TOL)
    np.testing.assert_allclose(run.u, ref.u, rtol=TRAJ_TOL, atol=TRAJ_TOL)
    return ref


@needs_cc
@pytest.mark.parametrize("name", EXPORTABLE)
def test_simulator_with_the_c_law_matches_the_python_run(exported, name):
    built = exported(PLANTS / f"{name}.toml")
    for controller in built["laws"]:
        _closed_loop(built, "c", controller)


@pytest.mark.parametrize("name", EXPORTABLE)
def test_simulator_with_the_python_module_matches_the_python_run(exported, name):
    built = exported(PLANTS / f"{name}.toml")
    for controller in built["laws"]:
        _closed_loop(built, "py", controller)


@needs_cc
def test_closed_loop_comparison_sees_a_wrong_law(exported):
    """The trajectory test fails when the external law differs (here: its input scaled by 1 + 1e-6)."""
    built = exported(PLANTS / "pendulum.toml")
    law, form = built["laws"]["dtnmpc"], built["forms"]["dtnmpc"]
    good = built["c"]["dtnmpc"]

    def off(t, x, xp, u_d):
        code, u = good(t, x, xp, u_d)
        return code, [q * (1 + 1e-6) for q in u]
    run = simulate(built["plant"], codegen.ExternalLaw(law, off, form.dec_x0))
    ref = simulate(built["plant"], law)
    assert np.max(np.abs(run.x - ref.x)) > TRAJ_TOL


@needs_cc
def test_singular_run_ends_singular_with_the_c_law_too(exported, write_plant, tmp_path):
    """A run that reaches the singular set ends 'singular' at the same sample with the C law."""
    text = (PLANTS / "cart_pendulum.toml").read_text()
    text = text.replace("x0 = [0.6, 0.0]", "x0 = [1.2, 3.0]").replace("u_max = 30.0", "u_max = 0.5") \
               .replace("u_min = -30.0", "u_min = -0.5")
    built = _export_and_build(write_plant(text, "cart_fast.toml"), tmp_path)
    for controller in built["laws"]:
        ref = _closed_loop(built, "c", controller)
        assert ref.status == "singular"


@needs_cc
def test_single_precision_stays_near_double_along_the_run(exported):
    """Float code (--precision single) along the double closed loop: the input drifts little."""
    for name in ("pendulum", "flexible_joint"):
        built = exported(PLANTS / f"{name}.toml")
        for controller, law in built["laws"].items():
            ref = simulate(built["plant"], law)
            peak = np.max(np.abs(ref.u[:-1]))
            dev = 0.0
            for k in range(1, len(ref.t) - 1):
                _, (u32,) = built["single"][controller](ref.t[k], list(ref.x[k]), list(ref.x[k - 1]),
                                                        [law.u_d])
                dev = max(dev, abs(u32 - ref.u[k]))
            assert dev <= 2e-5 * peak, (name, controller, dev, peak)  # measured: <= 2.3e-6


MAGLEV = """
name = "maglev"
[parameters]
m = 0.02
k = 2e-5
R = 10.0
L = 0.5
grav = 9.81
[model]
states = ["z", "vz", "i"]
input = "u"
f = ["vz", "grav - (k/m)*i**2/z**2", "-(R/L)*i"]
g = ["0", "0", "1/L"]
h = "z"
[simulation]
dt = 0.01
t_final = 6.0
x0 = [0.024, 0.0, 1.98]
reference = 0.02
[controllers.dtnmpc]
Ty = 0.1
lambda = 1e-6
kh = 10
Rbar = 1.0
lie = "discrete"
[controllers.flc]
gains = [1000.0, 300.0, 30.0]
"""

SINGLE_TOL = 2e-4   # float law against the double law, of max |u| along a run; measured <= 3.4e-5


def _single_against_double(built) -> list:
    """Worst |u_float - u_double| / max |u_double| of each law along each law's closed loop.

    Along the other controller's loop too: there the DT-NMPC law meets settled
    states whose previous sample differs by a few float steps (the FLC loop of
    a magnetic levitation settles to 1e-8), where a guard sized for double lets
    float divide round-off.
    """
    runs = {name: simulate(built["plant"], law) for name, law in built["laws"].items()}
    out = []
    for name, law in built["laws"].items():
        fn = law.function("math")
        for run_name, ref in runs.items():
            dev, peak = 0.0, 0.0
            for k in range(1, len(ref.t)):
                try:
                    u64, _, dec = fn(ref.t[k], *ref.x[k], *ref.x[k - 1], law.u_d)
                except (ValueError, ZeroDivisionError, OverflowError):
                    continue
                code, (u32,) = built["single"][name](ref.t[k], list(ref.x[k]), list(ref.x[k - 1]), [law.u_d])
                if not math.isfinite(u64) or abs(dec) <= SINGULAR_TOL * abs(built["forms"][name].dec_x0):
                    continue  # singular or outside the domain in double: the codes are tested elsewhere
                assert code == codegen.RC_OK, (name, run_name, k, code)
                dev, peak = max(dev, abs(u32 - u64)), max(peak, abs(u64))
            out.append((name, run_name, dev / peak))
    return out


@needs_cc
@pytest.mark.parametrize("name", ["maglev", *EXPORTABLE])
def test_single_precision_law_follows_the_double_law_on_every_loop(exported, write_plant, name):
    """The float law's guards are sized for float: within SINGLE_TOL of max |u| of the double law."""
    path = write_plant(MAGLEV, "maglev.toml") if name == "maglev" else PLANTS / f"{name}.toml"
    built = exported(path)
    worst = _single_against_double(built)
    assert all(rel <= SINGLE_TOL for _, _, rel in worst), worst


@needs_cc
def test_single_precision_guards_are_sized_for_float_and_double_is_untouched(exported, write_plant):
    """Float C carries no double-sized guard; the double C's guards are the simulator's."""
    built = exported(write_plant(MAGLEV, "maglev.toml"))
    prefix = built["prefix"]
    single = (built["folder"] / "single" / f"{prefix}_controller.c").read_text()
    double = (built["folder"] / "c" / f"{prefix}_controller.c").read_text()
    assert "1.0e-08F" not in single and "1.0e-08" in double
    guard = f"{codegen.SINGLE_GUARD_REL:.9g}F"
    assert guard in single
    # the float guard uses each state's own scale: z's size at x0 (0.024), i's (1.98)
    for state, scale in ((0, 0.024), (2, 1.98)):
        found = re.search(rf"{re.escape(guard)}\*fabsf\(x_{state}\) \+ ([0-9.e+-]+)F < fabsf", single)
        assert found, (state, single)
        assert float(found.group(1)) == pytest.approx(codegen.SINGLE_GUARD_REL * scale, rel=1e-6)
    # the comparison of the single guard's formula with the simulator's double one
    assert codegen.SINGLE_GUARD_REL == pytest.approx(math.sqrt(2.0 ** -23))
    assert SINGULAR_TOL == codegen.singular_tol("single")


def test_single_precision_refuses_an_unknown_comparison_with_the_previous_state():
    import sympy as sp
    x, xp = sp.symbols("x xp", real=True)
    with pytest.raises(codegen.NotExportable, match="previous state"):
        codegen.single_precision_guards([sp.Piecewise((x, x > xp), (0, True))], [x], [xp], [1.0])


def test_time_varying_reference_is_compiled_in(exported, write_plant, tmp_path):
    """w(t) and its derivatives enter the exported law: the input depends on t as the law's does."""
    from conftest import GOOD
    text = GOOD.replace('reference = 0.0', 'reference = "0.5*sin(2*t) + 0.1*t"')
    built = _export_and_build(write_plant(text), tmp_path)
    assert built["laws"]["dtnmpc"].quasi_static
    assert "caller supplies u_d(t)" in " ".join(built["c_code"].warnings)
    for target in ("py", "c") if CC else ("py",):
        for controller in built["laws"]:
            _compare_random(built, target, controller, seed=3)
            _closed_loop(built, target, controller)
        a = built[target]["flc"](0.0, [0.3, 0.1], [0.3, 0.1], [0.0])
        b = built[target]["flc"](1.0, [0.3, 0.1], [0.3, 0.1], [0.0])
        assert a[1] != b[1]
    assert "U_D[test_plant_NU] = {0.0}" in built["c_code"].files["test_plant_controller.c"]


HOSTILE = '''
name = "9lives.v2-test"
description = "ends a comment */ and a trigraph ??/ with \\\\ and a\\nnewline"
[parameters]
k = 2.0
x_0 = 0.5
ud_0 = 0.25
[model]
states = ["c_0", "x__prev", "xp_0"]
input = "u_d__"
f = ["x__prev", "-k*sin(c_0) - x_0*x__prev + tanh(xp_0)",
     "-xp_0 + sqrt(abs(c_0) + 1) + 0.01*abs(x__prev)"]
g = ["0", "ud_0 + 1 + 0.1*cos(c_0)", "0"]
h = "c_0"
units = { c_0 = "rad */ x", x__prev = "rad/s" }
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.5, 0.0, 0.1]
reference = "0.2*cos(t)"
u_min = -3
u_max = 3
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
[controllers.flc]
gains = [4.0, 4.0]
'''


@pytest.mark.slow
def test_names_comments_and_functions_of_a_hostile_file(write_plant, tmp_path):
    """States named like the code's own symbols, comment terminators and a digit-led name:
    the files still compile, import and agree; the prefix follows the contract."""
    built = _export_and_build(write_plant(HOSTILE), tmp_path)
    assert built["prefix"] == "_9lives_v2_test"
    assert set(built["c_code"].files) == {"_9lives_v2_test_controller.h", "_9lives_v2_test_controller.c"}
    header = built["c_code"].files["_9lives_v2_test_controller.h"]
    assert header.count("*/") == 1 + header.count("/*") - 1  # only the comments' own terminators
    assert "??/" not in header
    for target in ("py", "c") if CC else ("py",):
        for controller in built["laws"]:
            _compare_random(built, target, controller, seed=5)
            _closed_loop(built, target, controller)


def test_exported_files_need_only_math_and_declare_only_configured_laws(write_plant, tmp_path):
    from conftest import GOOD
    only_flc = GOOD.split("[controllers.dtnmpc]")[0] + "[controllers.flc]\ngains = [4.0, 4.0]\n"
    code = export_plant(write_plant(only_flc), "c")
    h, c = code.files["test_plant_controller.h"], code.files["test_plant_controller.c"]
    assert "test_plant_flc" in h and "dtnmpc(" not in h and "dtnmpc(" not in c
    assert "#define test_plant_NX  2" in h and "#define test_plant_NU  1" in h
    assert "extern const double test_plant_U_D[test_plant_NU];" in h
    assert re.findall(r"#include\s*<([^>]+)>", c + h) == ["math.h"]
    assert "malloc" not in c and "static" not in c and "M_PI" not in c
    py = export_plant(write_plant(GOOD), "python").files["test_plant_controller.py"]
    assert re.findall(r"^\s*(?:import|from)\s+(\S+)", py, re.M) == ["math"]


runner = CliRunner()


def test_refuses_what_cannot_be_exported(write_plant):
    with pytest.raises(AnalysisError, match="relative degree"):
        export_plant(PLANTS / "ball_beam.toml", "c")
    with pytest.raises(SpecError, match="lang 'fortran' is not one of c, python") as err:
        export_plant(PLANTS / "pendulum.toml", "fortran")
    from dtnmpc_cli.cli import FLAGS  # the library names its parameter; the command line, its flag
    assert "--lang 'fortran'" in err.value.format(FLAGS)
    with pytest.raises(SpecError, match="single"):
        export_plant(PLANTS / "pendulum.toml", "python", precision="single")


SIGN_IN_LIE = """
name = "sign-lie"
[model]
states = ["x1", "x2"]
input = "u"
f = ["x2 + 0.1*sign(x1)", "-x1"]
g = ["0", "1"]
h = "x1"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0, 0.0]
reference = 0.5
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
lie = "discrete"
"""


def test_sign_in_a_discrete_lie_derivative_exports_and_equals_the_compiled_law(exported, write_plant):
    """The discrete L_f^2 h differentiates sign(x1): the one tidy step makes that 0 almost
    everywhere (no Dirac delta is left), so the law exports and computes the simulator's numbers."""
    path = write_plant(SIGN_IN_LIE)
    built = exported(path)
    assert "DiracDelta" not in built["py_code"].files[next(iter(built["py_code"].files))]
    codes, _ = _compare_random(built, "py", "dtnmpc")
    assert codes[0] >= 300, codes
    if CC is not None:
        codes, _ = _compare_random(built, "c", "dtnmpc")
        assert codes[0] >= 300, codes


# --------------------------------------------------------------------------- command line


def _files(folder: Path) -> list:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")) if folder.exists() else []


def test_cli_export_c_default_folder_and_paths_printed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["export", str(PLANTS / "pendulum.toml"), "--lang", "c"])
    assert res.exit_code == 0, res.output
    folder = tmp_path / "inverted-pendulum-export"
    assert _files(folder) == ["inverted_pendulum_controller.c", "inverted_pendulum_controller.h"]
    printed = [line for line in res.stdout.splitlines() if line.strip()]
    assert sorted(Path(p).name for p in printed) == _files(folder)
    assert all(Path(p).exists() for p in printed)
    header = (folder / "inverted_pendulum_controller.h").read_text()
    for needle in ("x[0] = theta [rad]", "x[1] = omega [rad/s]", "u[0] = u [N m]",
                   "dt = 0.01 s", "pendulum.toml", f"dtnmpc {dtnmpc_cli.__version__}", "inverted_pendulum_dtnmpc(double t",
                   "inverted_pendulum_flc(double t"):
        assert needle in header, needle


def test_cli_export_python_and_controller_choice(tmp_path):
    out = tmp_path / "deep" / "er"
    res = runner.invoke(app, ["export", str(PLANTS / "two_tank.toml"), "--lang", "python",
                              "--controller", "flc", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert _files(out) == ["two_tank_controller.py"]
    text = (out / "two_tank_controller.py").read_text()
    assert "def two_tank_flc(t, x):" in text and "two_tank_dtnmpc" not in text


@needs_cc
def test_cli_export_single_precision_compiles(tmp_path):
    res = runner.invoke(app, ["export", str(PLANTS / "flexible_joint.toml"), "--precision", "single",
                              "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    c = (tmp_path / "flexible_joint_controller.c").read_text()
    assert "sinf(" in c and "double" not in c
    codegen.compile_c(tmp_path / "flexible_joint_controller.c", tmp_path / "lib.so")


@pytest.mark.parametrize("argv, code, message", [
    (["--lang", "fortran"], 2, "fortran"),
    (["--precision", "half"], 2, "half"),
    (["--lang", "python", "--precision", "single"], 2, "single"),
    (["--controller", "flc"], 2, "controllers.flc"),
])
def test_cli_bad_command_lines_exit_2_and_write_nothing(tmp_path, write_plant, argv, code, message):
    from conftest import GOOD
    plant = write_plant(GOOD.split("[controllers.flc]")[0])
    out = tmp_path / "out"
    res = runner.invoke(app, ["export", str(plant), "--out", str(out), *argv])
    assert res.exit_code == code, res.output
    assert message in res.output
    assert "Traceback" not in res.output
    assert not out.exists()


def test_cli_ball_beam_is_refused_with_the_reason(tmp_path):
    out = tmp_path / "bb"
    res = runner.invoke(app, ["export", str(PLANTS / "ball_beam.toml"), "--out", str(out)])
    assert res.exit_code == 1, res.output
    assert "relative degree" in res.output and "no law to export" in res.output
    assert not out.exists()


def test_cli_unwritable_out_exits_2_and_writes_nothing(tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    res = runner.invoke(app, ["export", str(PLANTS / "pendulum.toml"), "--out", str(blocker)])
    assert res.exit_code == 2, res.output
    assert "file.txt" in res.output
    res = runner.invoke(app, ["export", str(PLANTS / "pendulum.toml"), "--out", str(blocker / "sub")])
    assert res.exit_code == 2, res.output
    assert blocker.read_text() == "x"
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(stat.S_IRUSR | stat.S_IXUSR)
        try:
            res = runner.invoke(app, ["export", str(PLANTS / "pendulum.toml"), "--out", str(locked / "x")])
            assert res.exit_code == 2, res.output
            assert _files(locked) == []
        finally:
            locked.chmod(stat.S_IRWXU)


def test_cli_bad_plant_file_exits_2(write_plant, tmp_path):
    res = runner.invoke(app, ["export", str(write_plant("name = 'x'\n[model\n")), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


@needs_cc
def test_readme_control_loop_example_compiles_against_the_exported_header(exported):
    """docs/export.md's C control loop uses the exported interface as it is (strict flags)."""
    built = exported(PLANTS / "pendulum.toml")
    readme = (Path(__file__).resolve().parent.parent / "docs" / "export.md").read_text()
    start = readme.index('#include "inverted_pendulum_controller.h"')
    example = readme[start:readme.index("```", start)]
    src = built["folder"] / "c" / "loop.c"
    src.write_text(example)
    import subprocess
    proc = subprocess.run([CC, *codegen.STRICT_CFLAGS, "-c", str(src), "-o", str(src.with_suffix(".o"))],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("name", ["ball_beam", "cart_pendulum", "flexible_joint", "pendulum", "tora",
                                  "two_tank"])
def test_exported_form_is_the_simulators_cse_form(name):
    # one CSE pass: the code prints exactly the temporaries and outputs the simulator evaluates
    import sympy as sp

    from dtnmpc_cli.numeric import cse_form
    plant, plant_settings = load_plant(name)
    an = analyse(plant, plant_settings)
    for controller in ("dtnmpc", "flc"):
        law = design(an, controller)
        form = cse_form(law.args, law.expressions)
        lf = codegen.law_form(law, plant_settings.x0)
        back = dict(zip([lf.t, *lf.x, *lf.xp, lf.ud], form.args))
        back.update({s: f for (s, _), (f, _) in zip(lf.temporaries, form.temporaries)})
        assert len(lf.temporaries) == len(form.temporaries)
        for (_, e), (_, f) in zip(lf.temporaries, form.temporaries):
            assert e.xreplace(back) == f
        assert lf.u.xreplace(back) == form.outputs[0]
        assert lf.decoupling.xreplace(back) == form.outputs[2]
        assert all(str(s).startswith("c_") for s, _ in lf.temporaries)
        assert not any(isinstance(s, sp.Dummy) for e in [lf.u, lf.decoupling] for s in e.free_symbols)


# --------------------------------------------------------------------------- square MIMO plants

#: Two inputs: y1 = x1 of relative degree 2 with a nonlinear L_f h (the discrete Lie derivative
#: reads x_prev), y2 = x3 of relative degree 1; A(x) = [[1, 0.3], [0.5, x4]], det A = x4 - 0.15,
#: and x4 falls at about 0.5 per second from 1 (u1 moves it a little), so det A vanishes near
#: t = 1.7 s.
MIMO_SINGULAR_2 = '''
name = "coupled-2"
[model]
states = ["x1", "x2", "x3", "x4"]
inputs = ["u1", "u2"]
f = ["x2 + 0.1*sin(x1)", "-x1 - 0.5*x2", "-x3 + 0.2*x1", "-0.5"]
g = [["0", "0"], ["1", "0.3"], ["0.5", "x4"], ["0.01", "0"]]
h = ["x1", "x3"]
[simulation]
dt = 0.01
t_final = 2.0
x0 = [0.5, 0.0, 0.2, 1.0]
reference = [0.0, "0.1*sin(t)"]
u_min = [-2.0, -1.5]
u_max = [2.0, 1.0]
[controllers.dtnmpc]
Ty = [0.5, 0.2]
lambda = 0.01
kh = 10
Rbar = [0.1, 0.2]
[controllers.flc]
gains = [[4.0, 4.0], [3.0]]
'''

#: Three inputs (the general m x m elimination): relative degree 1 each, A(x) =
#: [[1, 0.2, 0], [0.1, x4, 0.3], [0, 0.4, 1]], det A = x4 - 0.14 (0.86 at x0); only u1 is
#: limited, u3 only from above.
MIMO_3 = '''
name = "coupled-3"
[model]
states = ["x1", "x2", "x3", "x4"]
inputs = ["u1", "u2", "u3"]
f = ["-x1 + 0.2*x2", "-x2 + sin(x1)", "-x3 + x2*x3", "-0.1*x4"]
g = [["1", "0.2", "0"], ["0.1", "x4", "0.3"], ["0", "0.4", "1"], ["0", "0", "0.05"]]
h = ["x1", "x2", "x3"]
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.3, -0.2, 0.1, 1.0]
reference = [0.5, 0.0, -0.2]
u_min = [-3.0, -1e6, -1e6]
u_max = [3.0, 1e6, 2.0]
[controllers.dtnmpc]
Ty = 0.3
lambda = 0.001
kh = 10
Rbar = 1.0
[controllers.flc]
gains = [[5.0], [5.0], [5.0]]
'''

MIMO_TOL = dict(rtol=1e-12, atol=1e-12)   # C against the simulator's law, per input


def _mimo_build(path: Path, folder: Path) -> dict:
    """Design both laws of a square plant, export C (double), build it once, load it."""
    plant, plant_settings = load_plant(path)
    analysis = analyse(plant, plant_settings)
    laws = {name: design(analysis, name) for name in resolve_controllers(plant_settings)}
    forms = {name: codegen.law_form(law, plant_settings.x0) for name, law in laws.items()}
    code = codegen.export_laws(plant, plant_settings, list(laws.values()), "c")
    write_export(code, folder)
    lib = codegen.compile_c(folder / f"{code.prefix}_controller.c", folder / "liblaw.so")
    py_code = codegen.export_laws(plant, plant_settings, list(laws.values()), "python")
    write_export(py_code, folder / "py")
    return {"plant": plant, "settings": plant_settings, "laws": laws, "forms": forms, "code": code, "folder": folder, "py_code": py_code,
            "c": codegen.load_c_laws(lib, code.prefix, plant.n, m=plant.m),
            "python": codegen.load_python_laws(folder / "py" / f"{code.prefix}_controller.py", code.prefix)}


@pytest.fixture(scope="module")
def mimo(tmp_path_factory):
    """The two shipped square plants of the task and two constructed ones, each built once."""
    if CC is None:
        pytest.skip("no C compiler")
    root = tmp_path_factory.mktemp("mimo")
    paths = {"two_link_arm": PLANTS / "two_link_arm.toml",
             "quadruple_tank_minphase": PLANTS / "quadruple_tank_minphase.toml"}
    for name, text in (("coupled_2", MIMO_SINGULAR_2), ("coupled_3", MIMO_3)):
        paths[name] = root / f"{name}.toml"
        paths[name].write_text(text)
    cache: dict = {}

    def get(name: str) -> dict:
        if name not in cache:
            cache[name] = _mimo_build(paths[name], root / name)
        return cache[name]
    return get


_A_FUNCTIONS: dict = {}


def _decoupling_matrix_function(law):
    """A(x) alone, row-major, compiled from the law's first m * m pieces (once per law)."""
    from dtnmpc_cli.numeric import compile_exprs
    m = law.layout.m
    if id(law) not in _A_FUNCTIONS:
        _A_FUNCTIONS[id(law)] = (law, compile_exprs(law.args, law.expressions[:m * m], "math"))
    return _A_FUNCTIONS[id(law)][1]


def _expected_mimo(plant, plant_settings, law, form, t, x, xp, u_d):
    """(code, u) the simulator would take at one sample: A(x) from the law's own compiled
    pieces, the singular test on det A against det A(x0), then the assembled law (the
    simulator's function) and each input clipped to its limits."""
    from dtnmpc_cli.controllers.assembly import det_small
    m = plant.m
    a_fn = _decoupling_matrix_function(law)
    args = (t, *x, *xp, *u_d)
    try:
        a = [float(v) for v in a_fn(*args)]
    except (ZeroDivisionError, ValueError, OverflowError, TypeError):
        return 2, [math.nan] * m
    if not all(math.isfinite(v) for v in a):
        return 2, [math.nan] * m
    det = det_small([a[i * m:(i + 1) * m] for i in range(m)])
    if abs(det) <= SINGULAR_TOL * abs(form.dec_x0) or (det > 0) != (form.dec_x0 > 0):
        return 1, [math.nan] * m
    try:
        out = law.function("math")(*args)
        u = [float(q) for q in out[:m]]
    except (ZeroDivisionError, ValueError, OverflowError, TypeError):
        return 2, [math.nan] * m
    if not all(math.isfinite(q) for q in u):
        return 2, [math.nan] * m
    lo = [-math.inf if v is None else v for v in plant_settings.u_lower]
    hi = [math.inf if v is None else v for v in plant_settings.u_upper]
    return 0, [min(max(q, lo[j]), hi[j]) for j, q in enumerate(u)]


def _mimo_cases(plant, plant_settings, law, rng, count):
    """Random (t, x, x_prev, u_d) around x0 (x_prev equal, moved a little, or far)."""
    n, m = plant.n, plant.m
    x0 = np.asarray(plant_settings.x0, dtype=float)
    scale = np.maximum(1.0, np.abs(x0))
    ud0 = np.broadcast_to(np.asarray(law.u_d, dtype=float), (m,))
    t_final = float(plant_settings.simulation.t_final)
    cases = []
    for k in range(count):
        x = x0 + rng.uniform(-1.5, 1.5, n) * scale
        xp = (x.copy() if k % 3 == 0 else x - rng.uniform(-1e-2, 1e-2, n) * scale if k % 3 == 1
              else x0 + rng.uniform(-1.5, 1.5, n) * scale)
        u_d = ud0 + rng.uniform(-1.0, 1.0, m) * np.maximum(1.0, np.abs(ud0))
        cases.append((float(rng.uniform(0.0, t_final)), x.tolist(), xp.tolist(), u_d.tolist()))
    return cases


def _compare_mimo(built, controller, count=400, seed=0, lang="c"):
    plant, law, form = built["plant"], built["laws"][controller], built["forms"][controller]
    plant_settings = built["settings"]
    call = built[lang][controller]
    codes = {0: 0, 1: 0, 2: 0}
    clipped = np.zeros(plant.m, dtype=int)
    for t, x, xp, u_d in _mimo_cases(plant, plant_settings, law, np.random.default_rng(seed), count):
        want_code, want_u = _expected_mimo(plant, plant_settings, law, form, t, x, xp, u_d)
        code, u = call(t, x, xp, u_d)
        assert code == want_code, (controller, t, x, xp, u_d, code, want_code)
        codes[code] += 1
        if code == 0:
            np.testing.assert_allclose(u, want_u, **MIMO_TOL, err_msg=f"{controller} t={t} x={x} xp={xp}")
            clipped += [u[j] in (plant_settings.u_lower[j], plant_settings.u_upper[j]) for j in range(plant.m)]
        else:
            assert all(math.isnan(q) for q in u), "the law wrote u although it returned a failure code"
    return codes, clipped


@pytest.mark.slow
@pytest.mark.parametrize("lang", ["c", "python"])
@pytest.mark.parametrize("name", ["two_link_arm", "quadruple_tank_minphase", "coupled_2", "coupled_3"])
def test_mimo_c_law_equals_the_compiled_law_at_random_states(mimo, name, lang):
    """Both laws of a square plant, C (and the Python export) against the simulator's (pieces +
    numeric assembly), at random states, previous states, times and u_d: return codes,
    clipping and every input."""
    built = mimo(name)
    for controller in built["laws"]:
        # the Python module prints the same CSE form as the C: fewer states check it as well
        codes, clipped = _compare_mimo(built, controller, count=400 if lang == "c" else 150, lang=lang)
        assert codes[0] >= (100 if lang == "c" else 35), (controller, codes)
        if name == "quadruple_tank_minphase":
            assert codes[2] > 20, codes  # sqrt of a negative level: outside the model's domain


@pytest.mark.parametrize("lang", ["c", "python"])
def test_mimo_random_states_reach_the_singular_set_and_each_inputs_limits(mimo, lang):
    """Not vacuous: det A changes sign (x4 < 0.15 / 0.14) and every limited input saturates."""
    for name in ("coupled_2", "coupled_3"):
        built = mimo(name)
        clipped = 0
        for controller in built["laws"]:
            codes, hits = _compare_mimo(built, controller, count=200, seed=3, lang=lang)
            assert codes[1] > 25, (name, controller, codes)
            clipped = clipped + hits
        limited = [j for j in range(built["plant"].m) if abs(built["settings"].u_upper[j]) < 1e3]
        assert all(clipped[j] > 5 for j in limited), (name, clipped)
    arm = mimo("two_link_arm")
    _, clipped = _compare_mimo(arm, "flc", count=200, seed=3, lang=lang)
    assert (clipped > 5).all(), clipped


@pytest.mark.parametrize("lang", ["c", "python"])
def test_mimo_singular_state_returns_1_and_leaves_u_unchanged(mimo, lang):
    """At det A = 0 exactly, at det A of the other sign and just inside the relative test."""
    for name, x4_zero in (("coupled_2", 0.15), ("coupled_3", 0.14)):
        built = mimo(name)
        m = built["plant"].m
        dec0 = built["forms"]["flc"].dec_x0
        laws = built[lang]
        for x4 in (x4_zero, x4_zero - 0.5, x4_zero + 0.5 * SINGULAR_TOL * dec0):
            x = [0.1, 0.2, 0.3, x4]
            for controller in ("dtnmpc", "flc"):
                code, u = laws[controller](0.3, x, x, [0.0] * m)  # one convention: FLC ignores x_prev, u_d
                assert code == codegen.RC_SINGULAR, (name, controller, x4, code, u)
                assert all(math.isnan(q) for q in u)
        code, u = laws["flc"](0.3, [0.1, 0.2, 0.3, x4_zero + 0.1])
        assert code == codegen.RC_OK and all(math.isfinite(q) for q in u)


def _mimo_closed_loop(built, controller, t_final, lang="c"):
    plant, law, form = built["plant"], built["laws"][controller], built["forms"][controller]
    ref = simulate(plant, law, t_final=t_final)
    run = simulate(plant, codegen.ExternalLaw(law, built[lang][controller], form.dec_x0), t_final=t_final)
    assert run.status == ref.status, (run.status, run.message, ref.status, ref.message)
    assert run.x.shape == ref.x.shape and run.u.shape == ref.u.shape
    np.testing.assert_allclose(run.x, ref.x, rtol=TRAJ_TOL, atol=TRAJ_TOL)
    np.testing.assert_allclose(run.u, ref.u, rtol=TRAJ_TOL, atol=TRAJ_TOL)
    return ref


@pytest.mark.parametrize("lang", ["c", "python"])
@pytest.mark.parametrize("name, t_final", [("two_link_arm", 1.0), ("quadruple_tank_minphase", 60.0),
                                           ("coupled_3", 1.0)])
def test_mimo_simulator_with_the_c_law_matches_the_python_run(mimo, name, t_final, lang):
    """The simulator with the exported law (C or Python) in place of the compiled one: the same
    trajectory."""
    built = mimo(name)
    for controller in built["laws"]:
        ref = _mimo_closed_loop(built, controller, t_final, lang)
        assert ref.status == "ok"
        assert np.ptp(ref.u, axis=0).min() > 0  # every input moves: the loop is not trivial


@pytest.mark.parametrize("lang", ["c", "python"])
def test_mimo_run_into_the_singular_set_ends_singular_with_the_c_law_too(mimo, lang):
    """det A = x4 - 0.15 vanishes near t = 1.7 s: both runs end "singular" at the same sample."""
    built = mimo("coupled_2")
    for controller in built["laws"]:
        ref = _mimo_closed_loop(built, controller, 2.0, lang)
        assert ref.status == "singular", (ref.status, ref.message)
        assert 1.6 < ref.t[-1] <= 1.71


def test_mimo_header_and_source(mimo):
    """P_NU is the number of inputs, P_U_D the steady-state inputs, limits per input documented;
    only <math.h>; the m > 2 helpers are static; the SISO-only wording is absent."""
    arm, three = mimo("two_link_arm"), mimo("coupled_3")
    h = arm["code"].files["two_link_arm_controller.h"]
    c = arm["code"].files["two_link_arm_controller.c"]
    assert "#define two_link_arm_NU  2" in h
    assert "u[0] = tau1 [N m], limits [-60, 60]" in h and "u[1] = tau2 [N m], limits [-30, 30]" in h
    assert "det A(x0)" in h and "the simulator's test" in h
    u_d = np.ravel(arm["laws"]["dtnmpc"].u_d)
    printed = re.search(r"two_link_arm_U_D\[two_link_arm_NU\] = \{([^}]*)\};", c).group(1)
    assert [float(v) for v in printed.split(",")] == [float(v) for v in u_d]
    assert re.findall(r"#include <(\w+)\.h>", c + h) == ["math"]
    c3 = three["code"].files["coupled_3_controller.c"]
    assert "static double coupled_3_det(" in c3 and "static int coupled_3_solve(" in c3
    assert "#define coupled_3_NU  3" in three["code"].files["coupled_3_controller.h"]
    py = arm["py_code"].files["two_link_arm_controller.py"]
    assert "two_link_arm_NU = 2" in py and "two_link_arm_INPUTS = ('tau1', 'tau2')" in py
    printed = re.search(r"two_link_arm_U_D = \(([^)]*)\)", py).group(1)
    assert [float(v) for v in printed.split(",") if v.strip()] == [float(v) for v in u_d]
    assert re.findall(r"^(?:import|from) (\w+)", py, re.M) == ["math"]
    py3 = three["py_code"].files["coupled_3_controller.py"]
    assert "def _det(" in py3 and "def _solve(" in py3 and "def _det(" not in py


def test_mimo_single_precision_compiles_and_follows_the_double_law(mimo, tmp_path):
    built = mimo("two_link_arm")
    plant, plant_settings = built["plant"], built["settings"]
    code = codegen.export_laws(plant, plant_settings, list(built["laws"].values()), "c", "single")
    write_export(code, tmp_path)
    assert "float u[two_link_arm_NU]" in code.files["two_link_arm_controller.h"]
    lib = codegen.compile_c(tmp_path / "two_link_arm_controller.c", tmp_path / "lib1.so")
    single = codegen.load_c_laws(lib, code.prefix, plant.n, "single", m=plant.m)
    ref = simulate(plant, built["laws"]["flc"], t_final=1.0)
    for controller in built["laws"]:
        worst = 0.0
        for k in range(1, len(ref.t)):
            x, xp = ref.x[k].tolist(), ref.x[k - 1].tolist()
            c1, u1 = single[controller](ref.t[k], x, xp, np.ravel(built["laws"][controller].u_d))
            c2, u2 = built["c"][controller](ref.t[k], x, xp, np.ravel(built["laws"][controller].u_d))
            assert c1 == c2 == 0
            worst = max(worst, float(np.max(np.abs(np.subtract(u1, u2)))))
        assert worst <= 2e-4 * 60.0, (controller, worst)


def test_cli_export_mimo_plant(tmp_path, write_plant):
    """`dtnmpc export` takes a square plant (exit 0, both files, --controller honoured), in C
    and in Python."""
    path = write_plant(MIMO_3, "coupled_3.toml")
    r = CliRunner().invoke(app, ["export", str(path), "--controller", "flc", "--out", str(tmp_path / "c3")])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "c3").iterdir()) == [
        "coupled_3_controller.c", "coupled_3_controller.h"]
    header = (tmp_path / "c3" / "coupled_3_controller.h").read_text()
    assert "int coupled_3_flc(" in header and "coupled_3_dtnmpc" not in header
    if CC is not None:
        codegen.compile_c(tmp_path / "c3" / "coupled_3_controller.c", tmp_path / "c3.so")
    r = CliRunner().invoke(app, ["export", str(path), "--lang", "python", "--out", str(tmp_path / "py")])
    assert r.exit_code == 0, r.output
    laws = codegen.load_python_laws(tmp_path / "py" / "coupled_3_controller.py", "coupled_3")
    code, u = laws["flc"](0.0, [0.3, -0.2, 0.1, 1.0])
    assert code == codegen.RC_OK and len(u) == 3 and all(math.isfinite(q) for q in u)


def test_codegen_imports_neither_the_front_door_nor_output():
    """Layers point down: code export sits below pipeline and output (a fresh interpreter)."""
    import subprocess
    import sys
    code = ("import sys, dtnmpc_cli.codegen; "
            "print(sorted(m for m in sys.modules if m.startswith(('dtnmpc_cli.pipeline', 'dtnmpc_cli.output', "
            "'dtnmpc_cli.cli', 'dtnmpc_cli.studies'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(Path(dtnmpc_cli.__file__).parent.parent)})
    assert out.stdout.strip() == "[]"


def test_codegen_asks_the_registry_not_the_law_names():
    """What differs per law comes from the registry or the law record: no "dtnmpc"/"flc" literal."""
    folder = Path(codegen.__file__).parent
    for path in folder.glob("*.py"):
        text = path.read_text()
        assert '"dtnmpc"' not in text and '"flc"' not in text, path.name


def test_single_precision_writes_a_subnormal_constant_and_refuses_one_float_cannot_hold():
    """A constant below float's normal range (1.18e-38) is written as its (subnormal) literal,
    never dropped to 0.0F; one below half the smallest float (7e-46), which float cannot hold, is
    written as 0.0F and said in a warning (never in silence)."""
    from dtnmpc_cli.codegen.printers import FLT_TRUE_MIN, CLawPrinter
    single = CLawPrinter(single=True)
    for value in (1e-39, -3.3e-42, 2 * FLT_TRUE_MIN):
        text = single.literal(value)
        assert text.endswith("F") and float(text[:-1]) != 0.0
        assert np.float32(float(text[:-1])) == np.float32(value)  # the float the compiler makes of it
    assert single.literal(0.0) == "0.0F" and single.below_float_range == []
    assert single.literal(1e-50) == "0.0F" and single.below_float_range == [1e-50]
    assert float(CLawPrinter().literal(1e-50)) == 1e-50  # double holds it
    # end to end: the term c x1^3 with c = 1e-39 is in the float law; with c = 1e-50 export warns
    import tempfile

    from conftest import GOOD
    for c, code in (("1e-39", 0), ("1e-50", 0)):
        text = GOOD.replace('f = ["x2", "-k*x1 - x2"]', 'f = ["x2", "-k*x1 - x2 + cc*x1**3"]').replace(
            "[parameters]", f"[parameters]\ncc = {c}")
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "tiny.toml"
            path.write_text(text)
            res = CliRunner().invoke(app, ["export", str(path), "--precision", "single", "--controller", "flc",
                                           "--out", str(Path(tmp) / "out")])
            assert res.exit_code == code, res.output
            src = next((Path(tmp) / "out").glob("*_controller.c")).read_text()
            said = "below the float range" in " ".join(res.output.split())
            assert ("e-39F" in src and not said) if c == "1e-39" else said
