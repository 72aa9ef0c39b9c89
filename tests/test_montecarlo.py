"""Monte Carlo studies: reproducibility across chunking and backends, results, bad input (the draws are
tests/test_draws.py, the memory plan tests/test_memory.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import PLANTS_DIR
from typer.testing import CliRunner

from dtnmpc_cli.cli import app
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.loader import read_plant_text
from dtnmpc_cli.output.documents import montecarlo_json
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.studies.draws import draw_samples, parameter_matrix, parse_vary, parse_vary_option
from dtnmpc_cli.studies.montecarlo import run_montecarlo

PEND = PLANTS_DIR / "pendulum.toml"


@pytest.fixture(scope="module")
def loaded():
    return load_plant(PEND)


@pytest.fixture(scope="module")
def plant(loaded):
    return loaded.plant


@pytest.fixture(scope="module")
def plant_settings(loaded):
    return loaded.settings


@pytest.fixture(scope="module")
def text():
    return read_plant_text(PEND)


def _run(plant, plant_settings, text, **kw):
    varies = [parse_vary("m", "30%", plant, "x"), parse_vary("l", "0.9:1.1", plant, "y")]
    return run_montecarlo(plant, plant_settings, text, ["dtnmpc", "flc"], 40, varies, seed=7, t_final=3.0, **kw)


def _same(a, b):
    for sa, sb in zip(a.results, b.results):
        assert np.array_equal(sa.status, sb.status)
        for k in sa.metrics:
            assert np.array_equal(sa.metrics[k], sb.metrics[k], equal_nan=True), k
    assert np.array_equal(a.parameters, b.parameters)


@pytest.mark.slow
def test_same_seed_same_numbers_whatever_the_chunking(plant, plant_settings, text):
    base = _run(plant, plant_settings, text, chunk_size=40)
    _same(base, _run(plant, plant_settings, text, chunk_size=7))
    _same(base, _run(plant, plant_settings, text, chunk_size=3))
    other = run_montecarlo(plant, plant_settings, text, ["dtnmpc"], 40, [parse_vary("m", "30%", plant, "x")], seed=8,
                           t_final=3.0)
    assert not np.array_equal(other.parameters, base.parameters)


def test_vary_order_does_not_matter(plant, plant_settings, text):
    a = [parse_vary("m", "30%", plant, "x"), parse_vary("l", "0.9:1.1", plant, "y")]
    pa = parameter_matrix(plant, plant_settings, draw_samples(plant, a, 30, 3), 30)
    pb = parameter_matrix(plant, plant_settings, draw_samples(plant, a[::-1], 30, 3), 30)
    assert np.array_equal(pa, pb)


@pytest.mark.slow
def test_local_processes_match(plant, plant_settings, text):
    _same(_run(plant, plant_settings, text, chunk_size=40), _run(plant, plant_settings, text, chunk_size=15, workers=2))


@pytest.mark.slow
def test_dask_local_cluster_matches(plant, plant_settings, text):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = _run(plant, plant_settings, text, chunk_size=15, scheduler=cluster.scheduler_address)
    assert remote.backend.startswith("dask")
    _same(_run(plant, plant_settings, text, chunk_size=40), remote)


def test_unreachable_scheduler_is_bad_input(plant, plant_settings, text, monkeypatch):
    pytest.importorskip("dask.distributed")
    from dtnmpc_cli.studies import executor
    monkeypatch.setattr(executor, "DASK_CONNECT_TIMEOUT_S", 0.5)  # refused at once; the wait is all the time
    with pytest.raises(SpecError, match="cannot reach"):
        _run(plant, plant_settings, text, scheduler="tcp://127.0.0.1:1")


def test_shares_count_every_run_once(plant, plant_settings, text):
    res = _run(plant, plant_settings, text)
    doc = montecarlo_json(res)
    for r in doc["results"]:
        assert sum(r["shares"].values()) == pytest.approx(1.0)
        q = r["metrics"]["settling_time_s"]
        assert q["p5"] <= q["p50"] <= q["p95"]


@pytest.mark.slow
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
    # the shares and percentiles are those of the scenarios written to the CSV
    import csv
    table = list(csv.DictReader(rows))
    for res in doc["results"]:
        mine = [t for t in table if t["controller"] == res["controller"]]
        ok = [t for t in mine if t["status"] == "ok"]
        settled = [t for t in ok if t["settling_time_s"] != ""]
        assert res["shares"]["failed"] == pytest.approx(1 - len(ok) / len(mine))
        assert res["shares"]["settled"] == pytest.approx(len(settled) / len(mine))
        assert sum(res["shares"].values()) == pytest.approx(1.0)
        for key in ("overshoot_pct", "u_max_abs"):
            vals = [float(t[key]) for t in ok if t[key] != ""]
            p = res["metrics"][key]
            assert p["n"] == len(vals)
            assert [p["p5"], p["p50"], p["p95"]] == pytest.approx(np.percentile(vals, [5, 50, 95]), rel=1e-9)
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


# ---- identical numbers whatever the workers (the exact reported case) -------------------------

def _json_without_backend(args):
    r = CliRunner().invoke(app, ["montecarlo", str(PEND), *args, "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    backend = doc.pop("backend")
    from dtnmpc_cli.output.documents import dumps
    return dumps(doc), backend


@pytest.mark.slow
def test_one_and_two_workers_give_the_same_json_byte_for_byte():
    args = ["--samples", "1000", "--vary", "m=20%", "--seed", "7"]
    one, b1 = _json_without_backend(args)
    two, b2 = _json_without_backend([*args, "--workers", "2"])
    assert (b1, b2) == ("local", "2 local processes")
    assert one == two


@pytest.mark.slow
def test_compiled_code_is_the_same_in_a_fresh_process_whatever_ran_before(plant, text):
    """A worker that compiles only the FLC (the parent compiled the DT-NMPC first) and runs with
    another hash seed must generate the same code: the fingerprint of everything compiled."""
    import subprocess
    import sys

    from dtnmpc_cli.studies.cache import compiled_law
    mine = compiled_law(text, str(PEND), "flc", None)[2]
    code = ("import sys; from dtnmpc_cli.studies.cache import compiled_law; "
            "from dtnmpc_cli.loader import read_plant_text; "
            f"print(compiled_law(read_plant_text({str(PEND)!r}), {str(PEND)!r}, 'flc', None)[2])")
    for seed in ("1", "12345"):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                             env={**__import__("os").environ, "PYTHONHASHSEED": seed})
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip() == mine


def test_a_worker_with_different_code_refuses(plant, plant_settings, text):
    from dtnmpc_cli.studies.montecarlo import run_chunk
    P = parameter_matrix(plant, plant_settings, draw_samples(plant, [parse_vary("m", "5%", plant, "x")], 3, 0), 3)
    with pytest.raises(RuntimeError, match="compiled different code"):
        run_chunk(text, str(PEND), "flc", P, 1.0, None, fingerprint="0" * 64)


# ---- failed runs never enter the percentiles ------------------------------------------------

CART = PLANTS_DIR / "cart_pendulum.toml"


@pytest.fixture(scope="module")
def cart_study():
    from dtnmpc_cli.studies.montecarlo import study
    return study(CART, samples=300, seed=3, vary=["grav=30%"])


def test_percentiles_are_over_runs_that_did_not_fail(cart_study):
    dt = next(s for s in cart_study.results if s.controller == "dtnmpc")
    failed = int((dt.status != 0).sum())
    assert failed > 30  # the case: many DT-NMPC runs end singular
    doc = montecarlo_json(cart_study)
    res = next(r for r in doc["results"] if r["controller"] == "dtnmpc")
    ok = dt.status == 0
    for key in ("overshoot_pct", "u_max_abs", "iae", "rise_time_s"):
        q = res["metrics"][key]
        vals = dt.metrics[key][ok]
        vals = vals[np.isfinite(vals)]
        assert q["n"] == vals.size <= 300 - failed, key
        np.testing.assert_allclose([q["p5"], q["p50"], q["p95"]], np.percentile(vals, [5, 50, 95]), rtol=0)
    # every metric of one controller counts the same runs when all of them are defined
    assert res["metrics"]["overshoot_pct"]["n"] == res["metrics"]["iae"]["n"] == int(ok.sum())
    assert res["shares"]["failed"] == pytest.approx(failed / 300)


def test_failed_share_over_time_counts_every_failure(cart_study):
    dt = next(s for s in cart_study.results if s.controller == "dtnmpc")
    share = dt.failed_share(dt.t)
    assert share[0] == 0 and np.all(np.diff(share) >= 0)
    assert share[-1] == pytest.approx(float((dt.status != 0).mean()))


def test_table_shows_n_and_figure_is_written(cart_study, tmp_path):
    from rich.console import Console

    from dtnmpc_cli.output.console import montecarlo_renderables
    from dtnmpc_cli.output.writers import write_montecarlo_outputs
    console = Console(record=True, width=200)
    for part in montecarlo_renderables(cart_study):
        console.print(part)
    text = console.export_text()
    dt = next(s for s in cart_study.results if s.controller == "dtnmpc")
    assert f"(n={int((dt.status == 0).sum())})" in text
    paths = write_montecarlo_outputs(cart_study, tmp_path)
    assert paths[-1].stat().st_size > 10000
    assert len(paths[0].read_text().splitlines()) == 1 + 2 * 300


def test_histogram_bins_resist_outliers_and_say_all_equal():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dtnmpc_cli.output.plotting import _histogram
    fig, ax = plt.subplots()
    vals = np.concatenate([np.random.default_rng(0).normal(5, 1, 995), [8000.0] * 5])
    title = _histogram(ax, vals, "C0")
    assert title == "n = 1000, 5 outside"
    counts = [p.get_height() for p in ax.patches]
    assert len(counts) > 5 and max(counts) < 0.5 * 1000  # not one bar holding everything
    assert ax.get_xlim()[1] < 100
    fig2, ax2 = plt.subplots()
    assert _histogram(ax2, np.full(50, 7.15), "C0") == "n = 50, all equal"
    assert not ax2.patches and "all 50 runs: 7.15" in ax2.texts[0].get_text()
    plt.close("all")


# ---- bounded memory, one cap on N, bad command lines -----------------------------------------

ADVERSARIAL = __import__("pathlib").Path(__file__).resolve().parent / "data"


BIG = '''name = "mc-big"
[parameters]
{params}
[model]
states = ["x"]
input = "u"
f = ["-m*x"]
g = ["1"]
h = "x"
[simulation]
dt = 0.01
t_final = {t_final}
x0 = [1.0]
reference = 0.0
[controllers.flc]
bessel_settling_time = 1.0
[montecarlo]
{samples}vary = {{ m = "5%" }}
'''


def _peak_run(path, args, seconds, limit_kib=4_000_000):
    """Run the CLI under ``ulimit -v`` for up to ``seconds``; return (returncode or None, stderr, peak RSS KiB)."""
    import shutil
    import subprocess
    import sys
    import time
    exe = shutil.which("dtnmpc", path=str(__import__("pathlib").Path(sys.executable).parent))
    proc = subprocess.Popen(["bash", "-c", f"ulimit -v {limit_kib}; exec {exe} montecarlo {path} {args}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    peak = 0
    deadline = time.monotonic() + seconds
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            with open(f"/proc/{proc.pid}/status") as fh:
                for line in fh:
                    if line.startswith("VmHWM:"):
                        peak = max(peak, int(line.split()[1]))
        except OSError:
            pass
        time.sleep(0.2)
    code = proc.poll()
    if code is None:
        proc.kill()
    _, err = proc.communicate(timeout=30)
    return code, err.decode(), peak


@pytest.mark.slow
@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="needs /proc")
def test_huge_studies_run_in_bounded_memory_or_are_refused(write_plant):
    """Every documented limit at once (10 million samples, 191 parameters), and a run of 2e6 steps:
    under a 4 GB address-space limit each either runs with a bounded footprint or is refused
    (exit 2, with the estimate), never a MemoryError or a traceback."""
    params = "m = 1.0\n" + "".join(f"p{i} = {1.0 + i}\n" for i in range(190))
    big = write_plant(BIG.format(params=params, t_final=2.0, samples="samples = 10000000\n"), "big.toml")
    code, err, peak = _peak_run(big, "", 7)
    assert code in (None, 2), err
    assert "Traceback" not in err and "MemoryError" not in err
    assert peak < 2_500_000, peak  # KiB: the estimate's 2 GiB budget plus the interpreter
    code, err, _ = _peak_run(big, "--memory-budget 0.5", 60)
    assert code == 2 and "needs an estimated" in err and "--memory-budget" in err, err
    long = write_plant(BIG.format(params="m = 1.0", t_final=20000.0, samples=""), "long.toml")
    code, err, peak = _peak_run(long, "-n 200", 7)
    assert code in (None, 2), err
    assert "Traceback" not in err and "MemoryError" not in err
    assert peak < 1_500_000, peak


@pytest.mark.parametrize("args, fragment", [
    (["--samples", "10", "--vary", "m=5%", "--seed", "-1"], "--seed must be a whole number >= 0"),
    (["--samples", "1000000000", "--vary", "m=5%"], "above the limit of 10000000"),
    (["--samples", "10", "--vary", "m=5%", "--scheduler", "tls://127.0.0.1:1"], "supported: tcp://"),
    (["--samples", "10", "--vary", "m=5%", "--scheduler", "ucx://127.0.0.1:1"], "ucx:// is not supported"),
    (["--samples", "10", "--vary", "m=5%", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"],
     "--scheduler and --workers"),
    (["--samples", "10", "--vary", "m=5%", "--memory-budget", "0"], "--memory-budget"),
    (["--samples", "1000000", "--vary", "m=5%", "--memory-budget", "0.01"], "needs an estimated"),
])
def test_cli_more_bad_input_exit_2(args, fragment):
    r = CliRunner().invoke(app, ["montecarlo", str(PEND), *args])
    assert r.exit_code == 2, r.output
    assert fragment in r.output
    assert "Traceback" not in r.output


def test_workers_beyond_the_cores_warn(monkeypatch):
    from dtnmpc_cli.studies import executor
    monkeypatch.setattr(executor, "available_cores", lambda: 1)
    r = CliRunner().invoke(app, ["montecarlo", str(PEND), "-n", "20", "--vary", "m=5%", "--t-final", "1",
                                 "--workers", "12", "--json"])
    assert r.exit_code == 0, r.output
    assert "--workers 12 is more than the 1 core(s)" in r.stderr
    assert json.loads(r.stdout)["backend"] == "local"


@pytest.mark.slow
def test_scheduler_without_workers_times_out(monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    from dtnmpc_cli.studies import executor
    monkeypatch.setattr(executor, "DASK_WORKER_WAIT_S", 1.0)
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=":0") as cluster:
        r = CliRunner().invoke(app, ["montecarlo", str(PEND), "-n", "20", "--vary", "m=5%",
                                     "--scheduler", cluster.scheduler_address])
    assert r.exit_code == 2, r.output
    assert "has no workers" in r.output


# ---- messages name where the bad input came from ----------------------------------------------

def test_bad_spread_in_the_file_names_the_table_and_the_file(write_plant):
    path = write_plant(read_plant_text(PEND) + '\n[montecarlo]\nsamples = 1000\nvary = { m = "normal:0.104:0.1" }\n')
    r = CliRunner().invoke(app, ["montecarlo", str(path)])
    assert r.exit_code == 2, r.output
    out = " ".join(r.output.split())
    assert f"{path}: montecarlo.vary.m:" in out and "samples make 'm' <= 0" in out
    assert "--vary" not in out
    path2 = write_plant(read_plant_text(PEND) + '\n[montecarlo]\nsamples = 10\nvary = { m = "10" }\n', "b.toml")
    r = CliRunner().invoke(app, ["montecarlo", str(path2)])
    assert r.exit_code == 2 and f"{path2}: montecarlo.vary.m: cannot read" in " ".join(r.output.split())


def test_derived_parameter_gone_negative_names_the_file(write_plant):
    text = '''name = "derived-neg"
[parameters]
s = -1.0
q = "-s"
[model]
states = ["x"]
input = "u"
f = ["-q*x"]
g = ["1"]
h = "x"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0]
reference = 0.0
[controllers.flc]
bessel_settling_time = 1.0
'''
    path = write_plant(text)
    r = CliRunner().invoke(app, ["montecarlo", str(path), "-n", "100", "--vary", "s=-1:1"])
    assert r.exit_code == 2, r.output
    out = " ".join(r.output.split())
    assert f"{path}: parameters.q:" in out and "of 100 samples make 'q' <= 0" in out
    assert "derived" in out and "s (--vary s=-1:1)" in out


def test_reprs_are_short(plant, plant_settings, text):
    res = _run(plant, plant_settings, text)
    assert len(repr(res)) < 400 and "array(" not in repr(res)
    assert len(repr(res.results[0])) < 200


# ---- interrupts: the real command, real signals -------------------------------------------------

def _start_long_cli(write_plant):
    import shutil
    import subprocess
    import sys
    path = write_plant(BIG.format(params="m = 1.0", t_final=2000.0, samples=""), "long.toml")
    exe = shutil.which("dtnmpc", path=str(__import__("pathlib").Path(sys.executable).parent))
    return subprocess.Popen([exe, "montecarlo", str(path), "-n", "40", "--chunk-size", "5", "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


@pytest.mark.slow
@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="needs /proc")
def test_cli_ctrl_c_twice_exits_130_and_leaves_no_workers(write_plant):
    import os
    import signal
    import time

    from conftest import alive, wait_for_workers
    proc = _start_long_cli(write_plant)
    try:
        kids = wait_for_workers(proc, timeout=90)
        time.sleep(2.0)  # inside the chunks
        os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole group
        time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGINT)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=15)
        assert time.monotonic() - t0 < 10
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert b"interrupted" in err and b"Traceback" not in err, err.decode()
    deadline = time.monotonic() + 5
    while any(alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(k) for k in kids)


@pytest.mark.slow
@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="needs /proc")
def test_cli_workers_exit_when_the_command_is_killed(write_plant):
    import os
    import signal
    import time

    from conftest import alive, wait_for_workers
    proc = _start_long_cli(write_plant)
    kids = []
    try:
        kids = wait_for_workers(proc, timeout=90)
        proc.kill()
        proc.wait(timeout=5)
        deadline = time.monotonic() + 5
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(k) for k in kids)
    finally:
        for k in kids:
            if alive(k):
                os.kill(k, signal.SIGKILL)
        proc.communicate(timeout=10)


# ---- long runs: metrics-only chunks give the same study --------------------------------------

@pytest.mark.slow
def test_metrics_only_chunks_give_the_same_study(monkeypatch, cart_study):
    """A budget too small for full trajectories switches the chunks to metrics-only: the same
    statuses, failure times, maxima and times exactly, the sums to 1e-12, the same envelope."""
    from dtnmpc_cli.metrics import METRIC_NAMES
    from dtnmpc_cli.studies import memory
    from dtnmpc_cli.studies import montecarlo as mc
    monkeypatch.setattr(memory, "_CHUNK_WORK_BYTES", 2 ** 20)
    lean = mc.study(CART, samples=300, seed=3, vary=["grav=30%"])
    steps = round(cart_study.settings.simulation.t_final / cart_study.settings.simulation.dt)
    plan = mc.plan_memory(300, 2, steps, len(cart_study.plant.parameter_names))
    assert plan.keep == "metrics" and lean.chunk_size == plan.chunk < 300
    for a, b in zip(cart_study.results, lean.results):
        assert a.controller == b.controller
        assert np.array_equal(a.status, b.status)
        assert a.controller != "dtnmpc" or (a.status != 0).any()  # failed runs are in the comparison
        np.testing.assert_allclose(b.fail_time, a.fail_time, rtol=0, equal_nan=True)
        for key in METRIC_NAMES:
            rtol = 1e-12 if key in ("iae", "ise", "effort", "rms_error") else 0
            np.testing.assert_allclose(b.metrics[key], a.metrics[key], rtol=rtol, atol=0, equal_nan=True,
                                       err_msg=key)
        np.testing.assert_allclose(b.t, a.t, rtol=0)
        np.testing.assert_allclose(b.r, a.r, rtol=0)
        np.testing.assert_allclose(b.y, a.y, rtol=0, equal_nan=True)


def test_progress_moves_within_a_chunk():
    from dtnmpc_cli.studies.montecarlo import study
    seen = []
    study(PEND, samples=4, vary=["m=5%"], controller="dtnmpc", t_final=2.0, progress=seen.append)
    assert len(seen) > 10 and all(0 <= f <= 1 for f in seen) and seen[-1] == 1.0
    assert seen == sorted(seen)


def test_long_studies_get_a_time_estimate_before_they_run(monkeypatch):
    from dtnmpc_cli.studies import montecarlo as mc
    notes = []
    mc.study(PEND, samples=4, vary=["m=5%"], t_final=2.0, notice=notes.append)
    assert notes == []  # a short study: no estimate
    monkeypatch.setattr(mc, "LONG_STUDY_SCENARIO_STEPS", 100)
    mc.study(PEND, samples=4, vary=["m=5%"], t_final=2.0, notice=notes.append)
    assert len(notes) == 1 and "4 x 2 runs of 200 steps" in notes[0] and "estimated about" in notes[0]


# ---- square MIMO plants: per-channel percentiles ---------------------------------------------

def test_cli_montecarlo_on_a_mimo_plant_keys_metrics_by_channel(write_plant, tmp_path):
    from conftest import MIMO_GOOD

    from dtnmpc_cli.batch import simulate_batch
    from dtnmpc_cli.metrics import INPUT_METRIC_NAMES, OUTPUT_METRIC_NAMES, batch_channel_metrics
    path = write_plant(MIMO_GOOD)
    r = CliRunner().invoke(app, ["montecarlo", str(path), "--samples", "6", "--vary", "k=30%", "--seed", "2",
                                 "--t-final", "1.5", "--out", str(tmp_path / "mc")])
    assert r.exit_code == 0, r.output
    assert "x3: IAE" in r.stdout and "u1: effort" in r.stdout  # the table: rows per output and input
    doc = json.loads((tmp_path / "mc" / "test-mimo_montecarlo.json").read_text())
    assert doc["samples"] == 6 and doc["vary"] == {"k": "30%"}
    plant0, plant0_settings = load_plant(path)
    P = parameter_matrix(plant0, plant0_settings, draw_samples(plant0, [parse_vary_option("k=30%", plant0)], 6, 2), 6)
    for item in doc["results"]:
        assert set(item) == {"controller", "shares", "failures", "metrics", "input_metrics"}
        assert set(item["metrics"]) == {"x1", "x3"} and set(item["input_metrics"]) == {"u1", "u2"}
        want_out = [k for k in OUTPUT_METRIC_NAMES if not (k == "v_max_abs" and item["controller"] != "flc")]
        assert list(item["metrics"]["x1"]) == want_out
        assert list(item["input_metrics"]["u2"]) == list(INPUT_METRIC_NAMES)
        # the percentiles are those of the batch's per-channel metrics of the same draws
        from dtnmpc_cli.pipeline import simulation_settings
        from dtnmpc_cli.studies.cache import compiled_law
        plant, law, _ = compiled_law(read_plant_text(path), str(path), item["controller"], None)
        b = simulate_batch(plant, law, P, simulation=simulation_settings(law.settings, t_final=1.5))
        m = batch_channel_metrics(b.t, b.y, b.r, b.u, b.v if law.name == "flc" else None,
                                  complete=b.status == 0, u_ss=b.u_ss, u_limits=b.u_limits)
        ok = b.status == 0
        for j, name in enumerate(["u1", "u2"]):
            vals = m["effort"][ok, j]
            q = item["input_metrics"][name]["effort"]
            assert q["n"] == ok.sum()
            np.testing.assert_allclose([q["p5"], q["p50"], q["p95"]], np.percentile(vals, [5, 50, 95]), rtol=1e-9)
        vals = m["iae"][ok, 1]
        np.testing.assert_allclose(item["metrics"]["x3"]["iae"]["p50"], np.median(vals), rtol=1e-9)
        settled = ok & np.isfinite(m["settling_time_s"]).all(axis=1)
        assert item["shares"]["settled"] == pytest.approx(settled.mean())
    files = sorted(p.name for p in (tmp_path / "mc").iterdir())
    assert files == ["test-mimo_montecarlo.json", "test-mimo_montecarlo.png", "test-mimo_montecarlo_scenarios.csv"]
    header = (tmp_path / "mc" / "test-mimo_montecarlo_scenarios.csv").read_text().splitlines()[0].split(",")
    assert "x1_settling_time_s" in header and "u2_effort" in header
