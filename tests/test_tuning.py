"""dtnmpc tune: candidates' metrics equal simulate's, the targets, determinism, robust mode, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import PLANTS_DIR
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.batch import simulate_batch
from dtnmpc_cli.cli import app
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.loader import spec_from_text
from dtnmpc_cli.metrics import batch_metrics
from dtnmpc_cli.pipeline import load_plant, simulate_plant
from dtnmpc_cli.setup import plant_from_spec
from dtnmpc_cli.studies.tuning import (
    Specs,
    TuneResult,
    TuningStudy,
    dtnmpc_candidate,
    flc_candidate,
    spec_warnings,
    tune,
    tune_plant,
    tuned_file_text,
)

runner = CliRunner()
FJ = PLANTS_DIR / "flexible_joint.toml"
PEND = PLANTS_DIR / "pendulum.toml"
TT = PLANTS_DIR / "two_tank.toml"
METRIC_KEYS = ("settling_time_s", "overshoot_pct", "u_max_abs", "rise_time_s", "iae", "ise", "effort",
               "steady_state_error")


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def _result(c, metrics) -> TuneResult:
    return TuneResult(c.controller, True, c.tuning, metrics, [], 1, [], {}, {})


def _two_tank_cands():
    p, ps = load_plant(TT)
    t = ps.controllers.dtnmpc
    rho = analyse(p, ps).relative_degree
    dt = float(ps.simulation.dt)
    return [dtnmpc_candidate(float(t.Ty) * 0.5, float(t.lambda_) * 0.1, int(t.kh), float(t.Rbar), "paper", None,
                             rho, dt),
            dtnmpc_candidate(float(t.Ty), float(t.lambda_), int(t.kh), float(t.Rbar), "paper", None, rho, dt),
            flc_candidate(20.0, rho)]


def _with_integrator(path, integrator, tmp_path):
    text = path.read_text()
    assert 'integrator = "backward-euler"' in text or "integrator" not in text
    if "integrator" in text:
        text = text.replace('integrator = "backward-euler"', f'integrator = "{integrator}"')
    else:
        text = text.replace("[simulation]", f'[simulation]\nintegrator = "{integrator}"', 1)
    out = tmp_path / f"{path.stem}-{integrator}.toml"
    out.write_text(text)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("path, cands", [
    (FJ, [dtnmpc_candidate(0.9, 0.0024, 33, 0.03, "paper", None, 3, 0.01),
          dtnmpc_candidate(0.88, 0.001, 57, 0.03, "integral", None, 3, 0.01),
          dtnmpc_candidate(0.35, 2e-6, 33, 0.03, "derivative", [0.05, 0.0, 0.0], 3, 0.01),
          flc_candidate(0.7, 3)]),
    (PEND, [dtnmpc_candidate(0.5, 0.001, 14, 0.1, "paper", None, 2, 0.01), flc_candidate(1.3, 2)]),
    (TT, "two_tank"),
    ("pend-rk45", [dtnmpc_candidate(0.5, 0.001, 14, 0.1, "paper", None, 2, 0.01), flc_candidate(1.3, 2)]),
    ("pend-radau", [flc_candidate(1.3, 2)]),
])
def test_candidate_metrics_are_what_simulate_reports_for_the_written_file(path, cands, tmp_path):
    """Every metric key, on every integrator (rk45 lanes together, each its own tuning; radau lane by lane)."""
    if path == TT:
        cands = _two_tank_cands()
    if isinstance(path, str):
        path = _with_integrator(PEND, path.split("-")[1], tmp_path)
    plant, plant_settings = load_plant(path)
    a = analyse(plant, plant_settings)
    text = path.read_text()
    for c in cands:
        study = TuningStudy(plant, a, c.controller, Specs(), (c.tuning.get("weighting", "paper"),))
        study.evaluate([c])
        got = study.metrics_of(0)
        written = tuned_file_text(text, [_result(c, got)])
        tuned, tuned_settings = plant_from_spec(spec_from_text(written, "tuned.toml"), "tuned.toml")
        run = simulate_plant((tuned, tuned_settings), c.controller).runs[0]
        assert run.status == "ok", (c.tuning, run.status)
        ref = run.metrics.as_dict()
        assert set(METRIC_KEYS) <= set(got)
        assert set(got) <= set(ref), (sorted(got), sorted(ref))
        for key in ref:
            if key not in got:  # v_max_abs of DT-NMPC (no virtual input): not reported by tune
                assert c.controller == "dtnmpc" and key == "v_max_abs" and ref[key] is None, key
            elif ref[key] is None:
                assert got[key] is None, key
            else:
                assert got[key] is not None, (c.tuning, key, ref[key])
                assert_allclose(got[key], ref[key], rtol=1e-9, atol=1e-12, err_msg=f"{c.tuning} {key}")


def test_written_file_keeps_everything_else(tmp_path):
    text = FJ.read_text()
    c = dtnmpc_candidate(0.9, 0.0024, 33, 0.03, "derivative", [0.1, 0.0, 0.0], 3, 0.01)
    out = tuned_file_text(text, [_result(c, {}), _result(flc_candidate(0.8, 3), {})])
    import difflib
    diff = [d for d in difflib.ndiff(text.splitlines(), out.splitlines()) if d[:1] in "+-"]
    headers = [d for d in diff if d[2:].startswith("[controllers.")]  # their comment says who wrote them
    assert sorted(d[:1] + d[2:].split("#")[0].strip() for d in headers) == sorted([
        "-[controllers.dtnmpc]", "+[controllers.dtnmpc]", "-[controllers.flc]", "+[controllers.flc]"])
    assert sorted(d[:1] + d[2:].split("=")[0].strip() for d in diff if d not in headers) == sorted([
        "-Ty", "-lambda", "+Ty", "+lambda", "+weighting", "+derivative_weights",
        "-bessel_settling_time", "+bessel_settling_time"])
    assert "# Single-link flexible-joint robot" in out and "# the paper's tuning (sec. 4.1)" not in out
    assert "[controllers.dtnmpc]             # written by dtnmpc tune\n" in out
    spec = spec_from_text(out, "x.toml")
    assert spec.controllers.dtnmpc.weighting == "derivative"
    assert spec.controllers.dtnmpc.derivative_weights == [0.1, 0.0, 0.0]
    # FLC given by gains (the pendulum): the gains give way to the Bessel settling time
    out2 = tuned_file_text(PEND.read_text(), [_result(flc_candidate(1.2, 2), {})])
    flc = spec_from_text(out2, "p.toml").controllers.flc
    assert flc.gains is None and flc.bessel_settling_time == 1.2


@pytest.mark.slow
def test_flexible_joint_target_is_found():
    """Paper weighting, settling <= 3 s, overshoot <= 0.5 %, |u| <= 75 V (docs/tune.md's first target)."""
    specs = Specs(3.0, 0.5, 75.0)
    r = tune(*load_plant(FJ), "dtnmpc", specs, budget=2000, seed=0)
    assert r.feasible and r.tuning["weighting"] == "paper"
    m = r.metrics
    assert m["settling_time_s"] <= 3.0 and m["overshoot_pct"] <= 0.5 and m["u_max_abs"] <= 75.0
    assert r.stability["sampled_stable"] is True
    assert r.tuning["kh"] == 33 and r.tuning["Rbar"] == 0.03  # only tau and lambda are searched
    assert r.evaluated == 2001
    # every Pareto point meets the overshoot spec and none dominates another
    pts = [(e["metrics"]["settling_time_s"], e["metrics"]["u_max_abs"]) for e in r.pareto]
    assert pts and all(e["metrics"]["overshoot_pct"] <= 0.5 for e in r.pareto)
    for p in pts:
        assert not any(q[0] <= p[0] and q[1] <= p[1] and q != p for q in pts)


def test_pendulum_paper_weighting_is_infeasible_with_misses():
    """The do-mpc loop's 1.6 s / 1.1 % / 2.02 N m: out of reach of the rank-one weighting."""
    r = tune(*load_plant(PEND), "dtnmpc", Specs(1.6, 1.1, 2.02), weighting="paper", budget=300, seed=0)
    assert not r.feasible
    assert r.misses and all(m["value"] is None or m["value"] > m["limit"] for m in r.misses)
    assert "damping 0.7071" in r.note


@pytest.mark.slow
def test_same_seed_same_result_other_seed_other_design():
    plant, plant_settings = load_plant(PEND)
    a = [tune(plant, plant_settings, "dtnmpc", Specs(3.0, 5.0, 2.0), budget=60, seed=s) for s in (1, 1)]
    assert a[0].tuning == a[1].tuning and a[0].metrics == a[1].metrics
    assert a[0].pareto == a[1].pareto
    an = analyse(plant, plant_settings)
    designs = []
    for seed in (1, 1, 2):
        study = TuningStudy(plant, an, "dtnmpc", Specs(3.0, 5.0, 2.0))
        study.run(30, seed)
        designs.append([c.tuning for c in study.pool.candidates])
    assert designs[0] == designs[1] and designs[0] != designs[2]
    assert len(designs[0]) == 30


def test_robust_percentile_matches_the_drawn_plants():
    from dtnmpc_cli.studies.draws import draw_samples, parameter_matrix, parse_vary_option
    plant, plant_settings = load_plant(PEND)
    out = tune_plant((plant, plant_settings), "dtnmpc", Specs(4.0, 10.0, None), budget=20, seed=3, robust=["m=10%"], samples=7)
    r = out.results[0]
    assert r.robust is not None and r.robust["samples"] == 7
    varies = [parse_vary_option("m=10%", plant)]
    P = parameter_matrix(plant, plant_settings, draw_samples(plant, varies, 7, 3), 7, varies)
    text = tuned_file_text(PEND.read_text(), [r])
    tuned, tuned_settings = plant_from_spec(spec_from_text(text, "t.toml"), "t.toml")
    from dtnmpc_cli.controllers import design_dtnmpc
    tr = simulate_batch(tuned, design_dtnmpc(analyse(tuned, tuned_settings)), P)
    m = batch_metrics(tr.t, tr.y[..., 0], tr.r[:, 0], tr.u[..., 0], complete=tr.status == 0)  # one channel
    for key in ("settling_time_s", "overshoot_pct", "u_max_abs"):
        assert_allclose(r.robust["p95"][key], np.percentile(m[key], 95), rtol=1e-9)


def test_robust_failed_run_is_a_violation():
    plant, plant_settings = load_plant(PEND)
    a = analyse(plant, plant_settings)
    cols = plant.parameter_vector({"m": np.array([0.104, 1e-9])})  # the second plant: a near-massless rod
    P = np.column_stack([np.broadcast_to(np.asarray(c, float), (2,)) for c in cols])
    cand = dtnmpc_candidate(0.6, 0.02, 14, 0.1, "paper", None, 2, 0.01)
    study = TuningStudy(plant, a, "dtnmpc", Specs(), ("paper",), P)
    study.evaluate([cand])
    assert study.pool.ok[0] is True  # the nominal run is fine
    assert study.pool.robust[0]["failed"] >= 1
    feasible, total, _ = study.scores()
    assert not feasible[0] and not np.isfinite(total[0])
    nominal_only = TuningStudy(plant, a, "dtnmpc", Specs(), ("paper",), P[:1])
    nominal_only.evaluate([cand])
    assert nominal_only.scores()[0][0]


def test_bad_library_input():
    from dtnmpc_cli.cli import FLAGS  # the library names parameters, the command line its flags
    with pytest.raises(SpecError) as info:
        Specs(overshoot_pct=-1.0)
    assert "--overshoot" in info.value.format(FLAGS) and str(info.value).startswith("overshoot_pct")
    with pytest.raises(SpecError) as info:
        tune_plant(PEND, "dtnmpc", Specs(), budget=0)
    assert "--budget" in info.value.format(FLAGS) and str(info.value).startswith("budget")
    with pytest.raises(SpecError, match="unknown weighting"):
        tune_plant(PEND, "dtnmpc", Specs(), weighting="chen", budget=5)


# ------------------------------------------------------------------ CLI

@pytest.mark.parametrize("args, fragment", [
    (["--overshoot", "-1"], "--overshoot"),
    (["--settling-time", "-0.5"], "--settling-time"),
    (["--u-max", "nan"], "--u-max"),
    (["--budget", "0"], "--budget"),
    (["--weighting", "chen"], "chen"),
    (["--samples", "0", "--robust", "m=10%"], "--samples"),
    (["--robust", "nosuch=10%"], "nosuch"),
])
def test_cli_bad_input_exit_2_writes_nothing(args, fragment, tmp_path):
    target = tmp_path / "t.toml"
    budget = [] if "--budget" in args else ["--budget", "5"]
    res = invoke("tune", PEND, *args, *budget, "--write", target, "--out", tmp_path / "out")
    assert res.exit_code == 2, res.output
    assert fragment in res.output
    assert not target.exists() and not (tmp_path / "out").exists()


def test_cli_write_onto_input_or_missing_folder(tmp_path):
    src = tmp_path / "p.toml"
    src.write_text(PEND.read_text())
    before = src.read_text()
    res = invoke("tune", src, "--budget", "5", "--write", src)
    assert res.exit_code == 2 and "input file" in res.output
    assert src.read_text() == before
    res = invoke("tune", src, "--budget", "5", "--write", tmp_path / "missing" / "t.toml")
    assert res.exit_code == 2 and "does not exist" in res.output
    res = invoke("tune", src, "--budget", "5", "--write", tmp_path)
    assert res.exit_code == 2 and "folder" in res.output


def test_cli_feasible_json_write_and_simulate(tmp_path):
    target = tmp_path / "tuned.toml"
    res = invoke("tune", PEND, "--controller", "dtnmpc", "--settling-time", "4", "--overshoot", "6",
                 "--budget", "40", "--json", "--write", target)
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["plant"] == "inverted-pendulum"
    assert doc["specs"] == {"settling_time_s": 4.0, "overshoot_pct": 6.0}
    (r,) = doc["results"]
    assert r["controller"] == "dtnmpc" and r["feasible"] is True and r["evaluated"] == 41
    assert set(r["tuning"]) == {"Ty", "lambda", "kh", "Rbar", "weighting"}
    assert isinstance(r["pareto"], list) and all({"tuning", "metrics"} <= set(e) for e in r["pareto"])
    # the chosen tuning meets the specs; the Pareto set meets the overshoot spec, is sorted by settling
    # time, and no point in it beats another in both settling time and max |u|
    assert r["metrics"]["settling_time_s"] <= 4.0 and r["metrics"]["overshoot_pct"] <= 6.0
    front = [(e["metrics"]["settling_time_s"], e["metrics"]["u_max_abs"]) for e in r["pareto"]]
    assert front and all(e["metrics"]["overshoot_pct"] <= 6.0 for e in r["pareto"])
    assert [ts for ts, _ in front] == sorted(ts for ts, _ in front)
    assert not any(b[0] < a[0] and b[1] < a[1] for a in front for b in front)
    run = simulate_plant(target, "dtnmpc").runs[0]
    assert_allclose(run.metrics.iae, r["metrics"]["iae"], rtol=1e-9)
    assert run.metrics.settling_time_s == pytest.approx(r["metrics"]["settling_time_s"], abs=1e-12)


def test_a_u_max_spec_the_limits_already_enforce_is_flagged():
    # cart pendulum: |u| <= 30 by its limits, so --u-max 30 (or more) binds nothing; 29.9 binds; a plant
    # with an unlimited input (the pendulum) can always exceed any value
    cart, cart_settings = load_plant(PLANTS_DIR / "cart_pendulum.toml")
    (w,) = spec_warnings(cart, cart_settings, Specs(u_max_abs=30.0))
    assert "max |u| spec 30 constrains nothing" in w and "[-30, 30]" in w
    assert spec_warnings(cart, cart_settings, Specs(u_max_abs=1e6)) != []
    assert spec_warnings(cart, cart_settings, Specs(u_max_abs=29.9)) == [] and spec_warnings(cart, cart_settings, Specs(settling_time_s=3)) == []
    assert spec_warnings(*load_plant(PEND), Specs(u_max_abs=1e-3)) == []
    res = invoke("tune", PLANTS_DIR / "cart_pendulum.toml", "--controller", "flc", "--u-max", "40", "--budget", "4",
                 "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["warnings"] == spec_warnings(cart, cart_settings, Specs(u_max_abs=40.0))
    assert "warning: the max |u| spec 40 constrains nothing" in " ".join(res.stderr.split())


def test_cli_infeasible_exit_1_json_still_printed(tmp_path):
    res = invoke("tune", PEND, "--controller", "flc", "--settling-time", "0.05", "--budget", "10", "--json")
    assert res.exit_code == 1
    r = json.loads(res.stdout)["results"][0]
    assert r["feasible"] is False and r["misses"][0]["spec"] == "settling_time_s"


@pytest.mark.slow
def test_cli_table_and_out_figures(tmp_path):
    res = invoke("tune", PEND, "--settling-time", "4", "--budget", "16", "--out", tmp_path / "o")
    assert res.exit_code in (0, 1), res.output
    assert "file's current" in res.stdout and "least IAE" in res.stdout
    names = sorted(p.name for p in (tmp_path / "o").iterdir())
    assert names == ["inverted-pendulum-tune-pareto.png", "inverted-pendulum-tune-response.png",
                     "inverted-pendulum-tune.json"]


# ------------------------------------------------------------------ review fixes

@pytest.mark.parametrize("reference", ["0.2*abs(sin(t))", "0.1 + 0.05*sign(sin(t))", "0.1*(sin(t) + abs(sin(t)))"])
def test_parametric_laws_equal_the_file_laws_for_nonsmooth_references(reference, tmp_path):
    """The parametric laws take w, w', ... as the file's laws do (distributions tidied away)."""
    from dtnmpc_cli.controllers import design_dtnmpc, design_flc
    from dtnmpc_cli.studies.tuning import current_candidate
    text = PEND.read_text()
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("reference"))
    path = tmp_path / "ref.toml"
    path.write_text(text.replace(line, f'reference = "{reference}"'))
    plant, plant_settings = load_plant(path)
    a = analyse(plant, plant_settings)
    dt = float(plant_settings.simulation.dt)
    pairs = [(design_dtnmpc(a, dt=dt), design_dtnmpc(a, dt=dt, parametric=True), "dtnmpc"),
             (design_flc(a), design_flc(a, parametric=True), "flc")]
    rng = np.random.default_rng(4)
    for file_law, base, name in pairs:
        lane = base.with_tuning_values(current_candidate(plant, a, name, dt).values)
        f_ref, f_got = file_law.function("math"), lane.function("math")
        for _ in range(5):
            t = float(rng.uniform(0.1, 5.0))
            x = rng.uniform(-0.5, 0.5, plant.n)
            xp = x + rng.uniform(-1e-3, 1e-3, plant.n)
            got = f_got(t, *x, *xp, file_law.u_d)
            ref = f_ref(t, *x, *xp, file_law.u_d)
            assert_allclose(got[0], ref[0], rtol=1e-9, atol=1e-12, err_msg=f"{name} {reference}")
    r = invoke("tune", path, "--controller", "dtnmpc", "--budget", "2", "--json")
    assert r.exit_code in (0, 1), r.output
    assert "internal error" not in r.output.lower()
    json.loads(r.stdout)


def test_rk45_file_is_tuned_and_the_result_is_what_simulate_reports(tmp_path):
    path = _with_integrator(PEND, "rk45", tmp_path)
    r = invoke("tune", path, "--controller", "flc", "--settling-time", "6", "--budget", "2", "--json",
               "--write", tmp_path / "tuned.toml")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)["results"][0]
    assert doc["feasible"] is True and doc["current"]["metrics"]["settling_time_s"] is not None
    run = simulate_plant(load_plant(tmp_path / "tuned.toml"), "flc").runs[0]
    assert_allclose(doc["metrics"]["settling_time_s"], run.metrics.settling_time_s, rtol=1e-9)


@pytest.mark.slow
def test_chunking_does_not_change_the_metrics():
    plant, plant_settings = load_plant(PEND)
    a = analyse(plant, plant_settings)
    P = np.tile(plant_settings.plant_parameter_values, (5, 1)) * np.linspace(0.95, 1.05, 5)[:, None]
    cands = [dtnmpc_candidate(tau, 0.001, 14, 0.1, "paper", None, 2, 0.01) for tau in (0.3, 0.5, 0.8)]
    out = []
    for lanes in (None, 1, 4):
        study = TuningStudy(plant, a, "dtnmpc", Specs(), ("paper",), P)
        if lanes is not None:
            study.lanes_per_chunk = lanes
        study.evaluate(cands)
        out.append((study.pool.metrics, study.pool.ok, study.pool.robust))
    for metrics, ok, robust in out[1:]:  # bit-identical, NaN where undefined
        for key in metrics:
            np.testing.assert_array_equal(metrics[key], out[0][0][key], err_msg=key)
        assert ok == out[0][1]
        for r, r0 in zip(robust, out[0][2]):
            assert r.keys() == r0.keys()
            np.testing.assert_array_equal([r[k] for k in r], [r0[k] for k in r0])


@pytest.mark.parametrize("kwargs, fragment", [
    ({"seed": -1}, "--seed"),
    ({"robust": ["m=10%"], "samples": 10_000_001}, "--samples"),
    ({"robust": ["m=10%"], "samples": 50, "memory_budget_gib": 0.001}, "estimated"),
    ({"memory_budget_gib": 1e-6}, "estimated"),
])
def test_seed_samples_and_memory_are_checked(kwargs, fragment):
    from dtnmpc_cli.cli import FLAGS  # the library names parameters, the command line its flags
    with pytest.raises(SpecError) as info:
        tune_plant(PEND, "dtnmpc", Specs(), budget=2, **kwargs)
    assert fragment in info.value.format(FLAGS)
    assert fragment.lstrip("-") in str(info.value)


@pytest.mark.parametrize("args, fragment", [
    (["--seed", "-1"], "--seed"),
    (["--robust", "m=10%", "--samples", "10000001"], "--samples"),
])
def test_cli_seed_and_samples_cap_exit_2(args, fragment):
    r = invoke("tune", PEND, "--controller", "dtnmpc", "--budget", "2", *args)
    assert r.exit_code == 2, r.output
    assert fragment in r.output and "internal error" not in r.output.lower()


def test_best_eligible_checks_every_feasible_candidate_until_a_stable_one(monkeypatch):
    """A stable feasible candidate far down the IAE ranking is still found (no check budget)."""
    plant, plant_settings = load_plant(PEND)
    study = TuningStudy(plant, analyse(plant, plant_settings), "flc", Specs())
    study.evaluate([flc_candidate(ts, 2) for ts in np.geomspace(0.5, 4.0, 90)])
    feasible, _, objective = study.scores()
    ranked = [int(i) for i in np.argsort(objective, kind="stable") if feasible[i]]
    assert len(ranked) > 70
    wanted = ranked[-1]  # the worst IAE: the only one called stable
    monkeypatch.setattr(study, "stable", lambda i: (True, 0.5, "") if i == wanted else (False, 1.5, ""))
    assert study.best_eligible() == (wanted, True)


@pytest.mark.parametrize("weighting", ["paper", "integral", "derivative"])
def test_search_box_stays_inside_the_validated_ranges(weighting, tmp_path):
    """Long runs (t_final / 3 beyond Ty's 1e3 s, t_final / 3 dt beyond kh's 1e5): every corner validates."""
    from dtnmpc_cli.spec import DtnmpcTuning
    from dtnmpc_cli.studies.tuning.spaces import DtnmpcSpace
    text = PEND.read_text()
    lines = text.splitlines()
    tf = next(ln for ln in lines if ln.strip().startswith("t_final"))
    path = tmp_path / "long.toml"
    path.write_text(text.replace(tf, "t_final = 6000.0\nmax_steps = 2000000"))
    plant, plant_settings = load_plant(path)
    a = analyse(plant, plant_settings)
    space = DtnmpcSpace(plant, a, weighting, float(plant_settings.simulation.dt))
    for corner in np.array(np.meshgrid(*[[0.0, 0.5, 1.0]] * space.dim)).T.reshape(-1, space.dim):
        t = dict(space.candidate(corner).tuning)
        t["lambda"] = t.pop("lambda")
        DtnmpcTuning.model_validate(t)  # raises if a bound is broken


@pytest.mark.slow
def test_written_file_passes_check(tmp_path):
    target = tmp_path / "tuned.toml"
    r = invoke("tune", PEND, "--budget", "6", "--settling-time", "8", "--write", target)
    assert r.exit_code in (0, 1), r.output
    assert target.exists()
    c = invoke("check", target)
    assert c.exit_code == 0, c.output


# ------------------------------------------------------------------ square MIMO plants

@pytest.fixture(scope="module")
def mimo_file(tmp_path_factory):
    from conftest import MIMO_GOOD
    path = tmp_path_factory.mktemp("mimo") / "mimo.toml"
    path.write_text(MIMO_GOOD, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def mimo_tuned(mimo_file, tmp_path_factory):
    """A small MIMO tune of both laws at loose specs, written (``--json --write``)."""
    target = tmp_path_factory.mktemp("mimo-out") / "tuned.toml"
    res = invoke("tune", mimo_file, "--settling-time", "1.5", "--overshoot", "10", "--u-max", "10",
                 "--budget", "12", "--json", "--write", target)
    return res, target


def test_mimo_tune_finds_a_tuning_meeting_every_spec_on_every_channel(mimo_tuned):
    res, _ = mimo_tuned
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["plant"] == "test-mimo" and [r["controller"] for r in doc["results"]] == ["dtnmpc", "flc"]
    for r in doc["results"]:
        assert r["feasible"] is True and r["misses"] == [] and r["evaluated"] == 13
        assert r["stability"]["sampled_stable"] is True
        m = r["metrics"]
        assert set(m) == {"x1", "x3", "input_metrics"} and set(m["input_metrics"]) == {"u1", "u2"}
        for out in ("x1", "x3"):
            assert m[out]["settling_time_s"] <= 1.5 and m[out]["overshoot_pct"] <= 10.0
        assert all(v["u_max_abs"] <= 10.0 for v in m["input_metrics"].values())
        assert all({"tuning", "metrics"} <= set(e) for e in r["pareto"]) and r["pareto"]
    dt_tuning, flc_tuning = doc["results"][0]["tuning"], doc["results"][1]["tuning"]
    assert set(dt_tuning) == {"Ty", "lambda", "kh", "Rbar", "weighting"} and len(dt_tuning["Ty"]) == 2
    assert dt_tuning["weighting"] == "paper" and dt_tuning["kh"] == 10 and dt_tuning["Rbar"] == 0.1
    assert set(flc_tuning) == {"bessel_settling_time"} and len(flc_tuning["bessel_settling_time"]) == 2


def test_mimo_tuned_file_simulates_to_the_reported_metrics(mimo_tuned):
    """`simulate FILE` of the written file gives every channel's metrics the tune reported."""
    res, target = mimo_tuned
    reported = {r["controller"]: r["metrics"] for r in json.loads(res.stdout)["results"]}
    text = target.read_text(encoding="utf-8")
    assert "Ty = [" in text and "bessel_settling_time = [" in text and "gains" not in text
    for run in simulate_plant(target).runs:
        rep = reported[run.controller]
        assert run.status == "ok"
        for name, m in run.metrics.outputs.items():
            for key, value in rep[name].items():
                got = getattr(m, key)
                # round-off-level values (a steady-state error of 1e-12) differ in their last digits
                assert_allclose(np.nan if got is None else got, np.nan if value is None else value,
                                rtol=1e-9, atol=1e-10, err_msg=f"{run.controller} {name} {key}")
        for name, vals in run.metrics.inputs.items():
            for key, value in rep["input_metrics"][name].items():
                assert_allclose(vals[key], value, rtol=1e-9, atol=1e-10, err_msg=f"{run.controller} {name} {key}")


def test_mimo_tune_impossible_spec_is_infeasible_exit_1_json_printed(mimo_file):
    res = invoke("tune", mimo_file, "--controller", "flc", "--settling-time", "0.015", "--budget", "6", "--json")
    assert res.exit_code == 1, res.output
    (r,) = json.loads(res.stdout)["results"]
    assert r["feasible"] is False and r["misses"] and r["misses"][0]["spec"] == "settling_time_s"
    assert r["misses"][0]["channel"] in ("x1", "x3")


def test_mimo_tune_other_weightings_are_refused(mimo_file):
    from dtnmpc_cli.studies.tuning import tune_plant
    for w in ("integral", "any"):
        with pytest.raises(SpecError, match="'paper' weighting only"):
            tune_plant(mimo_file, "dtnmpc", Specs(), weighting=w, budget=2)
    res = invoke("tune", mimo_file, "--controller", "dtnmpc", "--weighting", "derivative", "--budget", "2")
    assert res.exit_code == 2 and "'paper' weighting only" in res.output and "Traceback" not in res.output
    # the file's own weighting: the message names the file and the key
    other = mimo_file.with_name("mimo-integral.toml")
    other.write_text(mimo_file.read_text(encoding="utf-8").replace("Rbar = 0.1", 'Rbar = 0.1\nweighting = "integral"'),
                     encoding="utf-8")
    res = invoke("tune", other, "--controller", "dtnmpc", "--budget", "2")
    assert res.exit_code == 2 and "mimo-integral.toml" in res.output
    assert "controllers.dtnmpc.weighting" in res.output and "--weighting paper" in res.output


def test_mimo_worst_case_columns():
    """The search judges the worst channel: max over outputs/inputs, IAE summed; NaN stays NaN."""
    from dtnmpc_cli.metrics import METRIC_NAMES
    from dtnmpc_cli.studies.tuning import worst_case
    per = {k: np.array([[1.0, 3.0], [2.0, np.nan]]) for k in METRIC_NAMES}
    w = worst_case(per)
    assert_allclose(w["settling_time_s"], [3.0, np.nan])
    assert_allclose(w["u_max_abs"], [3.0, np.nan])
    assert_allclose(w["iae"], [4.0, np.nan])


def test_mimo_rk45_and_robust_tunes_run_and_report_per_channel(mimo_file):
    """rk45 lanes run one by one with their own tuning values; the robust p95 is of the worst channel."""
    from dtnmpc_cli.studies.tuning import tune_plant, tuned_plant
    text = mimo_file.read_text(encoding="utf-8").replace("t_final = 2.0", 't_final = 2.0\nintegrator = "rk45"')
    out = tune_plant(plant_from_spec(spec_from_text(text, "rk.toml"), "rk.toml"), "flc", Specs(settling_time_s=1.5),
                     budget=3)
    (r,) = out.results
    run = simulate_plant(tuned_plant(text, "rk.toml", out), "flc").runs[0]
    for name, m in run.metrics.outputs.items():
        assert_allclose(m.iae, r.metrics[name]["iae"], rtol=1e-9)
    rob = tune_plant(mimo_file, "flc", Specs(settling_time_s=1.5), budget=2, robust=["k=10%"], samples=2)
    (r,) = rob.results
    assert r.robust["samples"] == 2 and set(r.robust["p95"]) >= {"settling_time_s", "u_max_abs", "iae"}
    assert "input_metrics" in r.metrics


# ------------------------------------------------------------------ one search space per law, keyed by the registry

def test_every_registered_law_has_a_search_and_nothing_else_does():
    from dtnmpc_cli.controllers import controller_names
    from dtnmpc_cli.studies.tuning.laws import LAW_SEARCHES, law_search
    assert tuple(LAW_SEARCHES) == controller_names()
    with pytest.raises(SpecError, match="unknown controller"):
        law_search("pid")


def test_one_output_dtnmpc_space_is_the_closed_form_paper_ratio():
    """x = (1/2, 1/2): tau the geometric mean of the box, lambda = 10^-1 T_hat[rho, rho] A(x0)^2 / (k_h R_bar),
    with T_hat = k_h dt T_y T_y^T and T_y[rho] = tau^rho / rho! (eq. 12), both rounded to 4 digits."""
    from dtnmpc_cli.studies.tuning.spaces import DtnmpcSpace
    plant, plant_settings = load_plant(PEND)
    a = analyse(plant, plant_settings)
    t = plant_settings.controllers.dtnmpc
    dt, rho, kh, rbar = float(plant_settings.simulation.dt), a.relative_degree, int(t.kh), float(t.Rbar)
    space = DtnmpcSpace(plant, a, "paper", dt)
    assert space.dim == 2
    c = space.candidate(np.array([0.5, 0.5]))
    lo, hi = space.tau_range
    tau = float(f"{math.sqrt(lo * hi):.4g}")
    t_hat_rr = kh * dt * (tau ** rho / math.factorial(rho)) ** 2
    lam = float(f"{0.1 * t_hat_rr * float(a.decoupling_at_x0) ** 2 / (kh * rbar):.4g}")
    assert c.tuning == {"Ty": pytest.approx(tau, rel=1e-12), "lambda": pytest.approx(lam, rel=1e-12), "kh": kh,
                        "Rbar": rbar, "weighting": "paper"}
    row = [kh * dt * (tau ** rho / math.factorial(rho)) * tau ** k / math.factorial(k) for k in range(rho + 1)]
    np.testing.assert_allclose(c.values, [*row, lam * kh * rbar], rtol=1e-12)


def test_several_outputs_search_one_tau_per_output_and_the_lanes_follow_the_law(mimo_file):
    """m = 2: x[0], x[1] the taus, x[2] the ratio; the lanes are T_hat_i[rho_i, .] of each output, then
    lambda k_h R_bar_i; FLC: Bessel gains of each output's settling time, in output order."""
    from dtnmpc_cli.controllers.flc import bessel_poles
    from dtnmpc_cli.studies.tuning.spaces import DtnmpcSpace, FlcSpace
    plant, plant_settings = load_plant(mimo_file)
    a = analyse(plant, plant_settings)
    dt = float(plant_settings.simulation.dt)
    space = DtnmpcSpace(plant, a, "paper", dt)
    assert space.dim == plant.m + 1 == 3
    c = space.candidate(np.array([0.0, 1.0, 0.5]))
    taus = c.tuning["Ty"]
    assert isinstance(taus, list) and len(taus) == 2 and taus[0] < taus[1]
    kh = c.tuning["kh"]
    rbars = c.tuning["Rbar"] if isinstance(c.tuning["Rbar"], list) else [c.tuning["Rbar"]] * 2
    expected = []
    for tau, rho in zip(taus, a.relative_degrees):
        ty = [tau ** k / math.factorial(k) for k in range(rho + 1)]
        expected += [kh * dt * ty[rho] * v for v in ty]
    expected += [c.tuning["lambda"] * kh * r for r in rbars]
    np.testing.assert_allclose(c.values, expected, rtol=1e-12)
    flc = FlcSpace(plant, a, dt).candidate(np.array([0.25, 0.75]))
    settling = flc.tuning["bessel_settling_time"]
    assert isinstance(settling, list) and len(settling) == 2
    gains = []
    for ts, rho in zip(settling, a.relative_degrees):  # the monic polynomial prod(s - p_j) = s^rho + sum k_j s^j
        gains += list(np.real(np.poly(bessel_poles(rho, ts)))[::-1][:rho])
    np.testing.assert_allclose(flc.values, gains, rtol=1e-10)


# ------------------------------------------------------------------ the tuned file's comments

_WRITTEN = {"flexible_joint": ({"Ty": 0.9, "lambda": 0.0024, "kh": 33, "Rbar": 0.03, "weighting": "paper"},
                               {"bessel_settling_time": 0.8}),
            "pendulum": ({"Ty": 0.5, "lambda": 0.01, "kh": 10, "Rbar": 0.1, "weighting": "paper"},
                         {"bessel_settling_time": 1.2}),
            "two_link_arm": ({"Ty": [0.4, 0.4], "lambda": 1e-6, "kh": 10, "Rbar": [1.0, 1.0], "weighting": "paper"},
                             {"bessel_settling_time": [1.0, 1.5]})}
_TUNING_KEYS = ("Ty", "lambda", "kh", "Rbar", "weighting", "derivative_weights", "bessel_settling_time", "gains",
                "poles")


@pytest.mark.parametrize("name", sorted(_WRITTEN))
def test_written_tables_say_who_wrote_them_and_to_which_specs(name):
    """Each written header's comment is replaced (or added): by dtnmpc tune, the specs with their units,
    whether the tuning meets them; every other comment and key of the shipped file is kept."""
    import dataclasses
    path = PLANTS_DIR / f"{name}.toml"
    text = path.read_text()
    plant, _ = load_plant(path)
    results = [TuneResult(c, c == "dtnmpc", t, None, [], 1, [], {}, {}) for c, t in zip(("dtnmpc", "flc"), _WRITTEN[name])]
    out = tuned_file_text(text, results, Specs(3.0, 0.5, 75.0))
    before, after = text.splitlines(), out.splitlines()
    # every line but the written headers and tuning keys is kept, in order
    def kept(lines):
        return [x for x in lines if not x.startswith("[controllers.") and x.split("=")[0].strip() not in _TUNING_KEYS]
    assert kept(before) == kept(after)
    assert [x for x in before if x.lstrip().startswith("#")] == [x for x in after if x.lstrip().startswith("#")]
    units = {plant.unit(n) for n in plant.input_names}
    unit = units.pop() if len(units) == 1 else ""
    assert unit  # every file here names it: V, N m, N m
    specs_text = f"settling time <= 3 s, overshoot <= 0.5 %, max |u| <= 75 {unit}"
    heads = {x.split("#")[0].strip(): x for x in after if x.startswith("[controllers.")}
    old = {x.split("#")[0].strip(): x for x in before if x.startswith("[controllers.")}
    assert heads["[controllers.dtnmpc]"].split("#", 1)[1] == f" written by dtnmpc tune: {specs_text}"
    assert heads["[controllers.flc]"].split("#", 1)[1] == (f" written by dtnmpc tune: {specs_text} "
                                                           "(nearest tuning: misses them)")
    for key, line in old.items():  # a replaced comment keeps its column
        if "#" in line:
            assert heads[key].index("#") == line.index("#")
    assert "the paper's tuning" not in out
    spec = spec_from_text(out, path.name)
    assert spec.controllers.flc.bessel_settling_time == _WRITTEN[name][1]["bessel_settling_time"]
    # written again: replaced, not appended to; without specs the comment names none
    again = tuned_file_text(out, [dataclasses.replace(results[0], feasible=True)])
    line = next(x for x in again.splitlines() if x.startswith("[controllers.dtnmpc]"))
    assert line.split("#", 1)[1] == " written by dtnmpc tune" and again.count("written by dtnmpc tune") == 2


def test_tuned_plant_comment_names_the_outcomes_specs():
    from dtnmpc_cli.studies.tuning.tuned_file import tuned_comment
    r = TuneResult("flc", False, {"bessel_settling_time": 1.0}, None, [], 1, [], {}, {})
    assert tuned_comment(r) == "# written by dtnmpc tune (nearest tuning: misses the specs)"
    assert tuned_comment(r, Specs(overshoot_pct=2.0), "V") == ("# written by dtnmpc tune: overshoot <= 2 % "
                                                               "(nearest tuning: misses them)")
    ok = TuneResult("flc", True, {"bessel_settling_time": 1.0}, None, [], 1, [], {}, {})
    assert tuned_comment(ok, Specs(u_max_abs=75.0)) == "# written by dtnmpc tune: max |u| <= 75"
    assert tuned_comment(ok, Specs()) == "# written by dtnmpc tune: no specs"


@pytest.mark.parametrize("integrator, calls", [("rk45", 1), ("radau", 3)])
def test_rk45_candidates_run_as_lanes_of_one_batch_radau_one_by_one(integrator, calls, tmp_path, monkeypatch):
    """rk45 lanes run together with a tuning value each (as backward Euler's); radau one lane per call."""
    from dtnmpc_cli.studies.tuning import study as study_module
    path = _with_integrator(PEND, integrator, tmp_path)
    plant, plant_settings = load_plant(path)
    cands = [flc_candidate(s, 2) for s in (1.0, 1.3, 2.0)]
    study = TuningStudy(plant, analyse(plant, plant_settings), "flc", Specs(), ("paper",))
    seen = []

    def counting(*args, **kwargs):
        seen.append(len(args[2]))
        return simulate_batch(*args, **kwargs)

    monkeypatch.setattr(study_module, "simulate_batch", counting)
    study.evaluate(cands)
    assert len(seen) == calls and sum(seen) == 3
    for i, c in enumerate(cands):  # each lane is its own tuning's single run
        alone = TuningStudy(plant, analyse(plant, plant_settings), "flc", Specs(), ("paper",))
        alone.evaluate([c])
        for key, want in alone.metrics_of(0).items():
            got = study.metrics_of(i)[key]
            assert (got is None) == (want is None), key
            if want is not None:
                assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=key)
