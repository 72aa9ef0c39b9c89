"""The library's front door: overrides validated like the file, names resolved, notebook ergonomics."""

from __future__ import annotations

import json as _json

import pytest
from conftest import GOOD, PLANTS_DIR
from typer.testing import CliRunner as _CliRunner

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.pipeline import (
    check_plant,
    design,
    load_plant,
    resolve_plant_path,
    shipped_plants,
    simulate_plant,
    simulate_tuned,
    with_overrides,
)


@pytest.fixture(scope="module")
def good_plant(tmp_path_factory):
    path = tmp_path_factory.mktemp("p") / "good.toml"
    path.write_text(GOOD)
    return load_plant(path)


@pytest.mark.parametrize("kwargs, key", [
    ({"integrator": "euler"}, "simulation.integrator"),
    ({"integrator": "RK45"}, "simulation.integrator"),
    ({"dt": -1.0}, "simulation.dt"),
    ({"dt": float("nan")}, "simulation.dt"),
    ({"t_final": 0.0}, "simulation.t_final"),
    ({"t_final": float("inf")}, "simulation.t_final"),
    ({"t_final": 0.001}, "simulation"),           # t_final <= dt, a cross-field rule
    ({"dt": 1e-9}, "simulation"),                 # more steps than max_steps
])
def test_simulation_overrides_are_validated_like_the_file(good_plant, kwargs, key):
    with pytest.raises(SpecError) as err:
        simulate_plant(good_plant, **kwargs)
    assert err.value.file == good_plant.plant.file
    assert err.value.key == key
    # the same value written in the file gives the same message
    name, value = next(iter(kwargs.items()))
    with pytest.raises(SpecError) as in_file:
        with_overrides(good_plant.settings, {f"simulation.{name}": value})
    assert in_file.value.message == err.value.message


def test_integrator_override_is_used_not_just_named(good_plant):
    res = simulate_plant(good_plant, "flc", integrator="rk45", t_final=0.5)
    assert res["flc"].trajectory.integrator == "rk45"


def test_design_refuses_unknown_controller(good_plant):
    a = analyse(*good_plant)
    with pytest.raises(SpecError, match="unknown controller 'pid'"):
        design(a, "pid")
    assert design(a, "flc").design.gains is not None


def test_overrides_change_the_tuning_without_text(good_plant):
    base = simulate_plant(good_plant, "dtnmpc", t_final=1.0)
    tuned = simulate_plant(good_plant, "dtnmpc", t_final=1.0, overrides={"controllers.dtnmpc.lambda": 1.0})
    assert tuned.settings.controllers.dtnmpc.lambda_ == 1.0
    assert good_plant.settings.controllers.dtnmpc.lambda_ == 0.01  # unchanged
    # a much heavier input weight gives a gentler first input
    assert abs(tuned["dtnmpc"].trajectory.u[0, 0]) < abs(base["dtnmpc"].trajectory.u[0, 0])
    # list entries, parameters and removing a key to switch the FLC design
    p, ps = with_overrides(good_plant.settings, {"simulation.x0[0]": 0.5, "parameters.k": 3.0,
                                    "controllers.flc.gains": None, "controllers.flc.poles": [-2, -3]})
    assert list(ps.x0) == [0.5, 0.0]
    assert check_plant((p, ps)).laws["flc"].design.gains == pytest.approx([6.0, 5.0])


@pytest.mark.parametrize("overrides, key, fragment", [
    ({"controllers.dtnmpc.lambda": -1}, "controllers.dtnmpc.lambda", "greater than or equal to 0"),
    ({"controllers.dtnmpc.lamda": 1}, "controllers.dtnmpc.lamda", "unknown key 'lamda'"),
    ({"controllers.dtnmpc.kh": 2.5}, "controllers.dtnmpc.kh", "integer"),
    ({"model.f[0]": "__import__('os')"}, "model.f[0]", ""),
    ({"simulation.x0[7]": 1.0}, "simulation.x0[7]", "no entry [7]"),
    ({"name.sub": 1}, "name.sub", "not inside a table"),
    ({"controllers.flc.poles": [-1, -2]}, "controllers.flc", "exactly one"),
])
def test_bad_overrides_raise_spec_error_with_key_path(good_plant, overrides, key, fragment):
    with pytest.raises(SpecError) as err:
        simulate_plant(good_plant, overrides=overrides)
    assert err.value.key == key, err.value
    assert err.value.file == good_plant.plant.file
    assert fragment in err.value.message


def test_result_reprs_are_short_summaries():
    res = simulate_plant(PLANTS_DIR / "pendulum.toml")
    for obj in (res, res.runs[0], res.runs[1], res.runs[0].trajectory, check_plant((res.plant, res.settings))):
        text = repr(obj)
        assert len(text) < 300, text
    assert "inverted-pendulum" in repr(res) and "dtnmpc ok" in repr(res)
    assert repr(res["flc"]).startswith("<RunResult flc: ok")


def test_runs_by_controller_name():
    res = simulate_plant(PLANTS_DIR / "pendulum.toml", t_final=1.0)
    assert res["flc"] is res.run("flc") is res.runs[1]
    assert res[0] is res.runs[0]
    assert res.controllers == ("dtnmpc", "flc") and len(res) == 2
    assert [r.controller for r in res] == ["dtnmpc", "flc"]
    only = simulate_plant(PLANTS_DIR / "pendulum.toml", "flc", t_final=1.0)
    with pytest.raises(KeyError, match="runs: flc"):
        only["dtnmpc"]


def test_shipped_plants_resolve_by_name_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    names = shipped_plants()
    assert set(names) == {p.stem for p in PLANTS_DIR.glob("*.toml")}
    for name in names:
        for given in (name, f"{name}.toml", f"plants/{name}.toml"):
            assert resolve_plant_path(given) == names[name]
    assert load_plant("pendulum").plant.name == "inverted-pendulum"
    # a path that exists wins over a shipped name
    (tmp_path / "pendulum.toml").write_text(GOOD)
    assert resolve_plant_path("pendulum.toml").resolve() == (tmp_path / "pendulum.toml").resolve()
    assert load_plant("pendulum.toml").plant.name == "test-plant"
    # anything else stays as given, so the reader says "no such file"
    for given in ("nope", "../pendulum", "plants/sub/pendulum.toml", "pendulum.txt"):
        assert str(resolve_plant_path(given)) == given
    with pytest.raises(SpecError, match="no such file"):
        load_plant("nope")


def test_sine_above_nyquist_warns(good_plant):
    for freq, warned in ((10.0, False), (49.9, False), (50.0, True), (1e9, True), (130.0, True)):
        p, ps = with_overrides(good_plant.settings, {"simulation.disturbances": [
            {"target": "input", "shape": "sine", "amplitude": 1.0, "frequency_hz": freq}]})
        for warnings in (check_plant((p, ps)).warnings, simulate_plant((p, ps), "flc", t_final=0.1).warnings):
            hits = [w for w in warnings if "Nyquist" in w]
            assert bool(hits) == warned, (freq, warnings)
    # the alias is named: 130 Hz sampled at 100 Hz looks like 30 Hz
    assert any("30 Hz" in w for w in check_plant((p, ps)).warnings)
    # a finer --dt lifts the Nyquist frequency
    assert not [w for w in simulate_plant((p, ps), "flc", t_final=0.05, dt=0.001).warnings if "Nyquist" in w]


def test_simulate_plant_refusal_names_the_file_and_keeps_the_failure():
    from dtnmpc_cli.errors import AnalysisError
    from dtnmpc_cli.pipeline import AnalysisRefused, check_plant
    path = PLANTS_DIR / "ball_beam.toml"
    with pytest.raises(AnalysisRefused) as info:
        simulate_plant(path)
    exc = info.value
    assert isinstance(exc, AnalysisError)  # callers catching AnalysisError still do
    assert exc.failure == check_plant(path).failure and exc.plant_name == "ball-beam"
    assert str(exc) == f"{exc.file}: {exc.failure}" and exc.file.endswith("ball_beam.toml")


# --- square MIMO plants: check analyses them, every other command refuses them ---------------


MIMO_DIR = PLANTS_DIR  # the square MIMO plants ship with the others
_runner = _CliRunner()


def _cli(*args):
    from dtnmpc_cli.cli import app
    return _runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("name, exit_code, relative_degree, row_degrees, minimum_phase", [
    ("quadruple_tank_minphase", 0, [1, 1], [1, 1], True),
    ("quadruple_tank_nonminphase", 0, [1, 1], [1, 1], False),
    ("two_link_arm", 0, [2, 2], [2, 2], True),
    # eps = 0: A(x) has rank 1 at every state, so its rows' degrees are no vector relative degree
    ("planar_vtol", 1, None, [2, 2], None),
])
@pytest.mark.slow
def test_mimo_check_json_document(name, exit_code, relative_degree, row_degrees, minimum_phase):
    r = _cli("check", MIMO_DIR / f"{name}.toml", "--json")
    assert r.exit_code == exit_code, r.output
    doc = _json.loads(r.stdout)
    for key in ("plant", "states", "inputs", "outputs", "relative_degree", "controllable", "involutive",
                "input_state_linearizable", "lie_derivatives", "decoupling", "decoupling_at_x0",
                "decoupling_determinant", "singular_set", "warnings"):
        assert key in doc, key
    assert "input" not in doc and "output" not in doc
    assert doc["relative_degree"] == relative_degree and doc["row_degrees"] == row_degrees
    m = len(doc["inputs"])
    assert len(doc["outputs"]) == m == 2
    assert len(doc["decoupling"]) == m and all(len(r) == m and all(isinstance(c, str) for c in r)
                                               for r in doc["decoupling"])
    assert all(isinstance(v, float) for row in doc["decoupling_at_x0"] for v in row)
    assert isinstance(doc["decoupling_determinant"], str)
    assert doc["zero_dynamics"]["minimum_phase"] is minimum_phase
    if exit_code == 1:
        assert doc["status"] == "failed" and "singular at every state" in doc["failure"]
        assert doc["zero_dynamics"]["dimension"] is None and "not defined" in doc["zero_dynamics"]["note"]
        assert doc["controllers"] == {}
    else:
        assert doc["status"] == "ok" and set(doc["controllers"]) == {"dtnmpc", "flc"}
        # the loops are linearised (continuous and sampled): stable exactly when minimum phase
        assert all(s["stable"] is minimum_phase and s["sampled"]["stable"] is minimum_phase
                   and len(s["eigenvalues"]) == len(doc["states"]) for s in doc["stability"])
        assert (doc["verdict"] == "the laws can be designed") is minimum_phase
        assert len(doc["controllers"]["flc"]["gains"]) == 2
    if minimum_phase is False:
        assert "zero dynamics are unstable" in doc["verdict"]
        assert any("non-minimum phase" in w for w in doc["warnings"])


def test_mimo_check_table_prints_the_matrix_and_the_verdict():
    r = _cli("check", MIMO_DIR / "quadruple_tank_nonminphase.toml")
    assert r.exit_code == 0, r.output
    out = r.stdout
    assert "decoupling matrix A(x)" in out
    assert "[gam1*k1/A1, 0" in out and "[0         , gam2*k2/A2]" in out
    assert "UNSTABLE" in out and "OK: the laws" not in out
    assert "unstable (non-minimum phase)" in out
    r = _cli("check", MIMO_DIR / "planar_vtol.toml")
    assert r.exit_code == 1
    assert "FAILED" in r.stdout and "everywhere (rank 1 < 2)" in r.stdout


@pytest.mark.parametrize("args, message", [
    (["tune", "--budget", "0"], "--budget must be at least 1"),
    (["montecarlo", "--samples", "0"], "--samples must be at least 1"),
    (["basin", "--grid", "0"], "--grid: cannot read '0'"),
])
def test_every_study_takes_a_mimo_plant_up_to_its_argument_validation(args, message, tmp_path):
    """No command refuses a plant for its number of inputs: a bad option is the only complaint."""
    r = _cli(args[0], MIMO_DIR / "two_link_arm.toml", *args[1:])
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert "several inputs" not in r.output and "model.inputs" not in r.output
    assert "Traceback" not in r.output


@pytest.mark.slow
def test_mimo_plant_from_python_and_the_designed_laws():
    p, ps = load_plant(MIMO_DIR / "two_link_arm.toml")
    res = check_plant((p, ps))
    assert set(res.laws) == {"dtnmpc", "flc"} and res.failure is None and res.designed
    sim = simulate_plant((p, ps))
    assert [r.status for r in sim.runs] == ["ok", "ok"] and all(r.settled for r in sim.runs)


@pytest.mark.parametrize("args", [
    ["montecarlo", "--samples", "3", "--vary", "k=10%"], ["basin", "--grid", "x1=-1:1:3"], ["tune", "--budget", "3"],
])
def test_studies_name_the_file_when_the_analysis_refuses_it(args, tmp_path):
    from conftest import MIMO_GOOD
    # A(x) = [[1, 0.5], [0, x3]] is singular at the file's x0 (x3 = 0)
    text = MIMO_GOOD.replace('["0", "1"]]', '["0", "x3"]]').replace("x0 = [1.0, 0.0, 0.5, 0.0]",
                                                                   "x0 = [1.0, 0.0, 0.0, 0.0]")
    path = tmp_path / "singular_at_x0.toml"
    path.write_text(text)
    r = _cli(args[0], path, *args[1:])
    assert r.exit_code == 1, r.output
    assert f"{path}: " in r.output and "singular" in r.output and "Traceback" not in r.output


def test_simulate_tuned_runs_nothing_when_no_controller_was_tuned():
    # the front door runs the tuned loop for `tune --out`; the output layer only draws it
    from types import SimpleNamespace

    from dtnmpc_cli.pipeline import simulate_tuned
    outcome = SimpleNamespace(results=[SimpleNamespace(controller="dtnmpc", tuning=None)])
    assert simulate_tuned(outcome, "", "unused.toml") is None


@pytest.mark.parametrize("mimo", [False, True])
@pytest.mark.parametrize("change, words", [
    # x1 rests at the reference 0, outside its limits [0.5, 2]: every run ends out_of_bounds
    ("limits = { x1 = [0.5, 2.0] }", "x1 = 0 outside simulation.limits.x1 = [0.5, 2], so every run ends out_of_bounds"),
    # the reference state is beyond |x| <= 0.15: every run ends diverged on its way there
    ("divergence_limit = 0.15", "beyond simulation.divergence_limit = 0.15, so every run ends diverged"),
])
def test_a_reference_the_loop_can_never_hold_is_failed(tmp_path, mimo, change, words):
    """The reference equilibrium outside the state limits, or beyond the divergence limit: check's
    verdict is FAILED with the reason (exit 1), as for a reference the input limits cannot hold."""
    from conftest import MIMO_GOOD

    from dtnmpc_cli.cli import app
    text = (MIMO_GOOD.replace("reference = [0.0, 0.2]", "reference = [0.0, 0.2]\n" + change) if mimo else
            GOOD.replace("reference = 0.0", "reference = 0.0\n" + change))
    if "divergence" in change:  # keep x0 inside the limit, the reference equilibrium beyond it
        text = (text.replace("reference = [0.0, 0.2]", "reference = [0.0, 0.2]") if mimo
                else text.replace("reference = 0.0", "reference = 0.2").replace("x0 = [1.0, 0.0]", "x0 = [0.1, 0.0]"))
        if mimo:
            text = text.replace("x0 = [1.0, 0.0, 0.5, 0.0]", "x0 = [0.1, 0.0, 0.1, 0.0]")
    path = tmp_path / "p.toml"
    path.write_text(text)
    res = _runner.invoke(app, ["check", str(path), "--json"])
    assert res.exit_code == 1, res.output
    doc = _json.loads(res.stdout)
    assert doc["verdict_level"] == "failed" and words in doc["failure"]
    # and the runs do end as the verdict says
    run = simulate_plant(path, "flc").runs[0]
    assert run.status == ("out_of_bounds" if "limits" in change else "diverged")


def test_an_initial_state_outside_the_limits_fails_check(tmp_path):
    from dtnmpc_cli.cli import app
    path = tmp_path / "x0.toml"
    path.write_text(GOOD.replace("reference = 0.0", "reference = 0.0\nlimits = { x1 = [-1.0, 0.5] }"))  # x0 = [1, 0]
    res = _runner.invoke(app, ["check", str(path), "--json"])
    assert res.exit_code == 1
    doc = _json.loads(res.stdout)
    assert doc["verdict_level"] == "failed" and "initial state x0 = [1, 0] has x1 = 1 outside" in doc["failure"]
    assert simulate_plant(path, "flc").runs[0].status == "out_of_bounds"


def test_a_law_is_not_run_against_other_references_than_it_was_designed_for():
    from dtnmpc_cli.controllers import design
    from dtnmpc_cli.simulate import simulate
    plant, settings = load_plant(PLANTS_DIR / "pendulum.toml")
    law = design(analyse(plant, settings), "flc")
    _, other = with_overrides(settings, {"simulation.reference": 0.5})
    with pytest.raises(ValueError, match="designed for the references"):
        simulate(plant, law, other)
    _, moved = with_overrides(settings, {"simulation.x0": [1.0, 0.0]})  # another x0 is fine
    assert simulate(plant, law, moved, t_final=0.2).x[0, 0] == 1.0


def test_tuned_runs_keep_the_tuning_over_a_set_of_the_same_table_and_write_refuses_sets(tmp_path):
    from dtnmpc_cli.cli import app
    from dtnmpc_cli.studies.tuning import Specs, tune_plant
    text = (PLANTS_DIR / "pendulum.toml").read_text()
    loaded = load_plant(PLANTS_DIR / "pendulum.toml")
    sets = {"controllers.flc.gains": [1.0, 1.0], "simulation.t_final": 5.0}
    plant, settings = with_overrides(loaded.settings, {**sets, "controllers.flc.poles": None,
                                                       "controllers.flc.bessel_settling_time": None})
    outcome = tune_plant((plant, settings), "flc", Specs(settling_time_s=4.0), budget=5)
    res = simulate_tuned(outcome, text, str(PLANTS_DIR / "pendulum.toml"), sets)
    run = res.runs[0]
    tuned = outcome.results[0].tuning["bessel_settling_time"]
    assert run.law.design.gains != [1.0, 1.0] and run.trajectory.t_final == 5.0  # tuned gains, the run's t_final
    assert tuned is not None
    written = tmp_path / "t.toml"
    r = _runner.invoke(app, ["tune", "pendulum", "-c", "flc", "--budget", "3", "--set", "simulation.t_final=5",
                             "--write", str(written)])
    assert r.exit_code == 2 and "--write writes the plant file with the tuned tables only" in " ".join(r.output.split())
    assert not written.exists()
    r = _runner.invoke(app, ["simulate", "pendulum", "--set", "parameters.mm=0.2"])
    assert r.exit_code == 2 and "no parameter 'mm'" in r.output
