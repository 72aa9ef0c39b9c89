"""Monte Carlo: SPEC parsing, reproducibility across chunking and backends, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import PLANTS_DIR
from dtnmpc_cli.cli import app
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.loader import read_plant_text
from dtnmpc_cli.montecarlo import (draw_samples, montecarlo_json, parameter_matrix, parse_vary,
                                   parse_vary_option, run_montecarlo)
from dtnmpc_cli.pipeline import load_plant

PEND = PLANTS_DIR / "pendulum.toml"


@pytest.fixture(scope="module")
def plant():
    return load_plant(PEND)


@pytest.fixture(scope="module")
def text():
    return read_plant_text(PEND)


def test_spec_forms(plant):
    v = parse_vary("m", "10%", plant, "x")
    assert (v.kind, v.a, v.b) == ("uniform", pytest.approx(0.0936), pytest.approx(0.1144))
    v = parse_vary("m", "0.09:0.12", plant, "x")
    assert (v.kind, v.a, v.b) == ("uniform", 0.09, 0.12)
    v = parse_vary("m", "normal:0.104:0.005", plant, "x")
    assert (v.kind, v.a, v.b) == ("normal", 0.104, 0.005)


@pytest.mark.parametrize("option, fragment", [
    ("m", "NAME=SPEC"), ("m=", "cannot read"), ("m=abc", "cannot read"), ("m=10%%", "cannot read"),
    ("m=0.12:0.09", "LOW < HIGH"), ("m=normal:1", "cannot read"), ("m=normal:1:-1", "must be positive"),
    ("m=normal:1:0", "positive"), ("zz=10%", "unknown parameter 'zz'"), ("m=-5%", "positive percentage"),
    ("m=inf:1", "cannot read"),
])
def test_bad_specs(plant, option, fragment):
    with pytest.raises(SpecError) as info:
        parse_vary_option(option, plant)
    assert fragment in str(info.value)


def test_non_physical_spread_reports_the_count(plant):
    v = parse_vary("m", "normal:0.104:0.1", plant, "--vary m=normal:0.104:0.1")
    draws = draw_samples(plant, [v], 1000, 1)
    expected = int((draws["m"] <= 0).sum())
    assert expected > 0
    with pytest.raises(SpecError) as info:
        parameter_matrix(plant, draws, 1000, [v])
    assert f"{expected} of 1000 samples make 'm' <= 0" in str(info.value)
    assert info.value.key == "--vary m=normal:0.104:0.1"


def test_derived_parameters_follow_the_draws(plant):
    v = parse_vary("m", "20%", plant, "x")
    draws = draw_samples(plant, [v], 50, 2)
    P = parameter_matrix(plant, draws, 50)
    c = P[:, plant.parameter_names.index("c")]
    np.testing.assert_allclose(c, 1 / (draws["m"] * 0.98 ** 2), rtol=1e-14)


def _run(plant, text, **kw):
    varies = [parse_vary("m", "30%", plant, "x"), parse_vary("l", "0.9:1.1", plant, "y")]
    return run_montecarlo(plant, text, ["dtnmpc", "flc"], 40, varies, seed=7, t_final=3.0, **kw)


def _same(a, b):
    for sa, sb in zip(a.results, b.results):
        assert np.array_equal(sa.status, sb.status)
        for k in sa.metrics:
            assert np.array_equal(sa.metrics[k], sb.metrics[k], equal_nan=True), k
    assert np.array_equal(a.parameters, b.parameters)


def test_same_seed_same_numbers_whatever_the_chunking(plant, text):
    base = _run(plant, text, chunk_size=40)
    _same(base, _run(plant, text, chunk_size=7))
    _same(base, _run(plant, text, chunk_size=3))
    other = run_montecarlo(plant, text, ["dtnmpc"], 40, [parse_vary("m", "30%", plant, "x")], seed=8,
                           t_final=3.0)
    assert not np.array_equal(other.parameters, base.parameters)


def test_vary_order_does_not_matter(plant, text):
    a = [parse_vary("m", "30%", plant, "x"), parse_vary("l", "0.9:1.1", plant, "y")]
    pa = parameter_matrix(plant, draw_samples(plant, a, 30, 3), 30)
    pb = parameter_matrix(plant, draw_samples(plant, a[::-1], 30, 3), 30)
    assert np.array_equal(pa, pb)


def test_local_processes_match(plant, text):
    _same(_run(plant, text, chunk_size=40), _run(plant, text, chunk_size=15, workers=2))


def test_dask_local_cluster_matches(plant, text):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = _run(plant, text, chunk_size=15, scheduler=cluster.scheduler_address)
    assert remote.backend.startswith("dask")
    _same(_run(plant, text, chunk_size=40), remote)


def test_unreachable_scheduler_is_bad_input(plant, text):
    pytest.importorskip("dask.distributed")
    with pytest.raises(SpecError, match="cannot reach"):
        _run(plant, text, scheduler="tcp://127.0.0.1:1")


def test_shares_count_every_run_once(plant, text):
    res = _run(plant, text)
    doc = montecarlo_json(res)
    for r in doc["results"]:
        assert sum(r["shares"].values()) == pytest.approx(1.0)
        q = r["metrics"]["settling_time_s"]
        assert q["p5"] <= q["p50"] <= q["p95"]


def test_cli_json_shape_and_out(tmp_path):
    r = CliRunner().invoke(app, ["montecarlo", str(PEND), "--samples", "30", "--vary", "m=20%", "--seed", "1",
                                 "--json", "--out", str(tmp_path), "--t-final", "3"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert (doc["plant"], doc["samples"], doc["seed"]) == ("inverted-pendulum", 30, 1)
    assert [x["controller"] for x in doc["results"]] == ["dtnmpc", "flc"]
    assert set(doc["results"][0]["shares"]) == {"settled", "not_settled", "failed"}
    assert set(doc["results"][0]["metrics"]["overshoot_pct"]) >= {"p5", "p50", "p95"}
    rows = (tmp_path / "inverted-pendulum_montecarlo_scenarios.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 30 and rows[0].startswith("sample,controller,status,grav,l,m")
    assert (tmp_path / "inverted-pendulum_montecarlo.png").stat().st_size > 10000


@pytest.mark.parametrize("args, fragment", [
    (["--samples", "0", "--vary", "m=10%"], "at least 1"),
    (["--samples", "10"], "nothing to vary"),
    (["--samples", "10", "--vary", "q=10%"], "unknown parameter 'q'"),
    (["--samples", "10", "--vary", "m=10"], "cannot read"),
    (["--vary", "m=10%"], "--samples"),
    (["--samples", "1000", "--vary", "m=normal:0.104:0.1"], "of 1000 samples make 'm' <= 0"),
    (["--samples", "10", "--vary", "m=10%", "--workers", "0"], "--workers"),
])
def test_cli_bad_input_exit_2(args, fragment):
    r = CliRunner().invoke(app, ["montecarlo", str(PEND), *args])
    assert r.exit_code == 2, r.output
    assert fragment in r.output
    assert "Traceback" not in r.output


def test_plant_file_montecarlo_table(write_plant):
    text = read_plant_text(PEND) + '\n[montecarlo]\nsamples = 12\nseed = 4\nvary = { m = "5%" }\n'
    r = CliRunner().invoke(app, ["montecarlo", str(write_plant(text)), "--json", "--t-final", "2"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert (doc["samples"], doc["seed"], doc["vary"]) == (12, 4, {"m": "5%"})
