"""tuning.verification: a tuned answer holds with an accurate integrator and on fresh draws."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import GOOD, PLANTS_DIR, plant_from_text
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.batch import simulate_batch
from dtnmpc_cli.cli import app
from dtnmpc_cli.controllers import design
from dtnmpc_cli.loader import spec_from_text
from dtnmpc_cli.pipeline import load_plant, simulate_plant
from dtnmpc_cli.setup import plant_from_spec
from dtnmpc_cli.studies.draws import VALIDATION_STREAM, draw_samples, parameter_matrix, parse_vary_option
from dtnmpc_cli.studies.tuning import Specs, tune_plant, tuned_file_text
from dtnmpc_cli.studies.tuning.search import prepare_study
from dtnmpc_cli.studies.tuning.verification import (
    clopper_pearson_lower,
    first_verified,
    percentile_counting_failures,
    verify,
    verify_pareto,
)

PEND = PLANTS_DIR / "pendulum.toml"
runner = CliRunner()

#: The issue's case: the search's answer met the overshoot spec with backward Euler, not with rk45.
EDGE = {"specs": Specs(1.6, 1.1, 2.02), "weighting": "derivative"}


def _written(text: str, outcome, file: str = "tuned.toml"):
    return plant_from_spec(spec_from_text(tuned_file_text(text, outcome.results), file), file)


def _meets(metrics, specs: Specs) -> bool:
    return all(metrics[k] is not None and metrics[k] <= v for k, v in specs.as_dict().items())


def test_clopper_pearson_lower_bound_is_scipys_exact_interval():
    from scipy.stats import binomtest
    for k, n in ((0, 10), (3, 10), (912, 1000), (1000, 1000), (1, 1)):
        ref = binomtest(k, n, alternative="greater").proportion_ci(confidence_level=0.95, method="exact").low
        assert clopper_pearson_lower(k, n) == pytest.approx(ref, rel=1e-12, abs=1e-15)


def test_percentile_counts_a_failed_run_as_the_worst():
    x = np.arange(1.0, 101.0)
    assert percentile_counting_failures(x, 95.0) == pytest.approx(np.percentile(x, 95.0), rel=1e-15)
    y = x.copy()
    y[:4] = np.nan  # 4 failures of 100 push the p95 up, never hide
    z = np.sort(np.where(np.isnan(y), np.inf, y))
    assert percentile_counting_failures(y, 95.0) == pytest.approx(z[94] + 0.05 * (z[95] - z[94]), rel=1e-15)
    y[:6] = np.nan  # more than 5 %: the p95 is a failure
    assert percentile_counting_failures(y, 95.0) == math.inf


@pytest.mark.slow
def test_a_candidate_meeting_the_specs_with_backward_euler_only_is_not_returned():
    """Constructed: the spec sits between a candidate's backward-Euler and rk45 overshoot."""
    plant, settings = load_plant(PEND)
    study, current = prepare_study(plant, settings, "dtnmpc", Specs(), weighting="derivative")
    study.evaluate([current])
    be = study.metrics_of(0)["overshoot_pct"]
    rk = verify(study, 0)["metrics"]["overshoot_pct"]
    assert rk != be  # the integrators disagree at this tuning
    edge = (be + rk) / 2  # met by one of them only
    study, current = prepare_study(plant, settings, "dtnmpc", Specs(overshoot_pct=edge), weighting="derivative")
    study.evaluate([current])
    if be <= edge:  # the search would call it feasible; the verification must not
        assert list(study.feasible_order()) == [0]
        chosen, v, checked = first_verified(study, study.feasible_order())
        assert chosen is None and checked == 1 and not v["meets_specs"]
        assert v["misses"][0]["spec"] == "overshoot_pct" and v["misses"][0]["value"] == pytest.approx(rk)
    else:  # rk45 meets it and backward Euler does not: not feasible in the search at all
        assert list(study.feasible_order()) == []


@pytest.mark.slow
def test_the_written_file_meets_every_spec_with_rk45():
    """The issue's cases: what tune writes must pass `simulate --integrator rk45` on each spec."""
    text = PEND.read_text()
    outcome = tune_plant(PEND, "dtnmpc", EDGE["specs"], weighting=EDGE["weighting"], budget=600, seed=0)
    r = outcome.results[0]
    assert r.verification is not None and r.verification["integrator"] == "rk45"
    if r.feasible:
        assert r.verification["meets_specs"]
        run = simulate_plant(_written(text, outcome), "dtnmpc", integrator="rk45").runs[0]
        m = run.metrics.as_dict()
        assert run.status == "ok" and _meets(m, EDGE["specs"]), m
        # the verification reports what simulate reports
        for key in ("settling_time_s", "overshoot_pct", "u_max_abs"):
            assert r.verification["metrics"][key] == pytest.approx(m[key], rel=1e-9, abs=1e-12)
    else:
        assert r.misses
    # every Pareto point carries its own rk45 verdict
    assert r.pareto and all(p["verification"]["integrator"] == "rk45" for p in r.pareto)


@pytest.mark.slow
def test_a_plant_of_our_own_tuned_file_meets_the_specs_with_rk45(tmp_path):
    text = GOOD.replace("t_final = 2.0", "t_final = 6.0")
    path = tmp_path / "second_order.toml"
    path.write_text(text)
    specs = Specs(settling_time_s=2.0, overshoot_pct=1.0, u_max_abs=20.0)
    outcome = tune_plant(path, "both", specs, budget=300, seed=1)
    for r in outcome.results:
        assert r.verification is not None
        if r.feasible:
            run = simulate_plant(_written(text, outcome, str(path)), r.controller, integrator="rk45").runs[0]
            assert run.status == "ok" and _meets(run.metrics.as_dict(), specs), (r.controller, r.tuning)


@pytest.mark.slow
def test_validation_p95_is_a_batch_run_of_the_written_file_on_the_same_fresh_draws():
    text = PEND.read_text()
    specs = Specs(1.8, 1.5, 2.1)
    outcome = tune_plant(PEND, "dtnmpc", specs, weighting="derivative", budget=200, seed=0,
                         robust=["m=10%"], samples=10, validate=300)
    r = outcome.results[0]
    v = r.validation
    assert v is not None and v["samples"] == 300 and 0 <= v["share_lower_95"] <= v["share_meeting_specs"] <= 1
    # independently: the written file's law (designed from the file, not the search's parametric one)
    # on the validation stream's draws
    plant, settings = _written(text, outcome)
    law = design(analyse(plant, settings), "dtnmpc")
    varies = [parse_vary_option("m=10%", plant)]
    P = parameter_matrix(plant, settings, draw_samples(plant, varies, 300, 0, stream=VALIDATION_STREAM), 300, varies)
    b = simulate_batch(plant, law, P)
    m = b.measure(False)
    ok = b.status == 0
    for key in ("settling_time_s", "overshoot_pct", "u_max_abs"):
        col = np.where(ok, np.asarray(m[key], dtype=float).reshape(-1), np.nan)
        ref = percentile_counting_failures(col, 95.0)
        got = v["p95"][key]
        assert (got is None and not math.isfinite(ref)) or got == pytest.approx(ref, rel=1e-9), key
    good = ok.copy()
    for key, lim in specs.as_dict().items():
        col = np.asarray(m[key], dtype=float).reshape(-1)
        good &= np.isfinite(col) & (col <= lim)
    assert v["share_meeting_specs"] == pytest.approx(good.mean(), abs=1e-12)
    # the validation decides feasibility: its p95 meets every spec, or the answer is not feasible
    assert r.feasible == (r.feasible and v["meets_specs"])
    if not v["meets_specs"]:
        assert not r.feasible and "fresh" in r.note


def test_fresh_draws_are_another_stream_of_the_same_seed():
    plant, settings = load_plant(PEND)
    varies = [parse_vary_option("m=10%", plant)]
    a = draw_samples(plant, varies, 50, 3)["m"]
    assert np.array_equal(a, draw_samples(plant, varies, 50, 3, stream=0)["m"])  # the studies' draws unchanged
    b = draw_samples(plant, varies, 50, 3, stream=VALIDATION_STREAM)["m"]
    assert not np.any(a == b) and abs(np.corrcoef(a, b)[0, 1]) < 0.5


@pytest.mark.parametrize("args, words", [
    (["--budget", "1000000000"], "largest budget that fits"),
    (["--robust", "m=10%", "-n", "10000000"], "--max-minutes"),
    (["--max-minutes", "0.0001"], "above --max-minutes 0.0001"),
    (["--robust", "m=10%", "--validate", "0"], "--validate must be at least 1"),
    (["--validate", "10"], "--validate applies to --robust only"),
    (["--verify-integrator", "euler"], "--verify-integrator"),
])
def test_bounds_refuse_before_any_run_and_write_nothing(tmp_path, args, words):
    written, out = tmp_path / "tuned.toml", tmp_path / "figs"
    res = runner.invoke(app, ["tune", str(PEND), "--settling-time", "2", *args, "--write", str(written),
                              "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert words in " ".join(res.output.split())
    assert not written.exists() and (not out.exists() or not any(out.iterdir()))


def test_a_robust_search_is_refused_before_its_plants_are_drawn(monkeypatch):
    import dtnmpc_cli.studies.tuning.search as search
    drawn = []
    monkeypatch.setattr(search, "draw_samples", lambda *a, **k: drawn.append(1) or {})
    with pytest.raises(Exception, match="max_minutes|max-minutes"):
        tune_plant(load_plant(PEND), "dtnmpc", Specs(2.0), robust=["m=10%"], samples=10_000_000)
    assert not drawn


def test_one_run_plant_of_our_own_verification_equals_simulate_with_rk45():
    """Fast: the verification's numbers are simulate's (rk45, the file's tuning), for m = 1."""
    plant, settings = plant_from_text(GOOD.replace("t_final = 2.0", "t_final = 6.0"))
    study, current = prepare_study(plant, settings, "flc", Specs(settling_time_s=5.0))
    study.evaluate([current])
    v = verify(study, 0)
    ref = simulate_plant((plant, settings), "flc", integrator="rk45").runs[0].metrics.as_dict()
    assert ref["settling_time_s"] is not None  # e'' + 4 e' + 4 e = 0 settles within 6 s
    for key in ("settling_time_s", "overshoot_pct", "u_max_abs", "iae"):
        assert v["metrics"][key] == pytest.approx(ref[key], rel=1e-9, abs=1e-12), key
    assert v["meets_specs"] == (ref["settling_time_s"] <= 5.0)
    assert_allclose(v["dt"], settings.simulation.dt)


@pytest.mark.parametrize("controller", ["flc", "dtnmpc"])
def test_pareto_points_verified_as_lanes_of_one_batch_are_each_ones_verification(controller):
    """verify_pareto runs the points together (a tuning per rk45 lane): each is verify's record of it."""
    from dtnmpc_cli.studies.tuning.spaces import dtnmpc_candidate, flc_candidate
    plant, settings = plant_from_text(GOOD.replace("t_final = 2.0", "t_final = 4.0"))
    study, current = prepare_study(plant, settings, controller, Specs(settling_time_s=2.5, overshoot_pct=5.0))
    if controller == "flc":
        cands = [flc_candidate(s, 2) for s in (0.8, 1.5, 2.5, 4.0)]
    else:
        cands = [dtnmpc_candidate(ty, lam, 10, 0.1, "paper", None, 2, settings.simulation.dt)
                 for ty, lam in ((0.3, 0.01), (0.5, 0.001), (0.8, 0.05))]
    study.evaluate([current, *cands])
    indices = [3, 0, 1, 2]
    together = verify_pareto(study, indices)
    assert len(together) == len(indices)
    for i, v in zip(indices, together):
        alone = verify(study, i)
        assert v["integrator"] == alone["integrator"] == "rk45"
        assert v["meets_specs"] == alone["meets_specs"]
        for key, want in alone["metrics"].items():
            if want is None or isinstance(want, str):
                assert v["metrics"][key] == want, key
            else:
                assert v["metrics"][key] == pytest.approx(want, rel=1e-9, abs=1e-12), key
    assert verify_pareto(study, []) == []
    assert len({v["metrics"]["iae"] for v in together}) == len(indices)  # the lanes really differ
