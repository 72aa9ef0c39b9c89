"""Region-of-attraction maps: honest cells, reproducible for any worker count, bad grids refused."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import GOOD, PLANTS_DIR
from numpy.testing import assert_allclose, assert_array_equal
from typer.testing import CliRunner

from dtnmpc_cli.cli import app
from dtnmpc_cli.errors import AnalysisError, SpecError
from dtnmpc_cli.output.documents import basin_json
from dtnmpc_cli.output.tables import cells_csv, csv_columns
from dtnmpc_cli.pipeline import load_plant, simulate_plant
from dtnmpc_cli.spec import SimulationSpec
from dtnmpc_cli.studies.basin import (
    DEFAULT_CHUNK,
    MAX_COUNT,
    MIN_CHUNK,
    BasinResult,
    basin_map,
    chunk_bounds,
    chunk_size_for,
    decoupling_vanishes,
    parse_grid,
)

runner = CliRunner()
PENDULUM = PLANTS_DIR / "pendulum.toml"
CART = PLANTS_DIR / "cart_pendulum.toml"
TWO_TANK = PLANTS_DIR / "two_tank.toml"


def with_x0(text: str, x0) -> str:
    """The plant text with its x0 line replaced by exact floats."""
    line = "x0 = [" + ", ".join(repr(float(v)) for v in x0) + "]"
    out, n = re.subn(r"^x0\s*=.*$", line, text, count=1, flags=re.M)
    assert n == 1
    return out


def single_run_verdicts(text: str, x0, t_final, tmp_path) -> dict:
    """What `dtnmpc simulate` gives for the file with that x0: {controller: (status, settling time)}."""
    path = tmp_path / "cell.toml"
    path.write_text(with_x0(text, x0))
    try:
        res = simulate_plant(path, t_final=t_final)
    except AnalysisError as exc:
        assert "vanishes at x0" in str(exc)
        return {"refused": True}
    return {r.controller: (r.status, r.metrics.settling_time_s, r.metrics) for r in res.runs}


# ---- honest cells -----------------------------------------------------------------------------

@pytest.mark.parametrize("file, grid, t_final", [
    (PENDULUM, ["theta=-pi:pi:13", "omega=-8:8:11"], 4.0),
    (CART, ["theta=-pi:pi:41"], 3.0),
    (CART, ["theta=-2:2:9", "omega=-6:6:7"], 3.0),
    (TWO_TANK, ["h1=0.1:0.9:9", "h2=0.1:0.9:5"], 30.0),
])
def test_cells_are_what_simulate_gives_for_that_x0(file, grid, t_final, tmp_path):
    text = file.read_text()
    m = basin_map(file, grid, t_final=t_final)
    X0 = m.cell_states()
    rng = np.random.default_rng(11)
    picks = rng.choice(m.cells, size=6, replace=False)
    if len(m.axes) == 1:  # include the cells on the singular set theta = +-pi/2 (indices 10, 30)
        picks = np.concatenate([picks, [10, 30]])
    for flat in picks:
        cell = np.unravel_index(flat, m.shape)
        ref = single_run_verdicts(text, X0[flat], t_final, tmp_path)
        for r in m.results:
            word = r.status_words()[cell]
            if "refused" in ref:  # the analysis refuses that x0: the map says singular at t = 0
                assert word == "singular", (flat, X0[flat])
                assert r.fail_time[cell] == 0.0
                assert math.isnan(r.settling_time[cell])
                continue
            status, ts, metrics = ref[r.controller]
            assert word == status, (r.controller, X0[flat])
            settled = bool(r.settled[cell])
            assert settled == (status == "ok" and ts is not None), (r.controller, X0[flat])
            if settled:
                assert_allclose(r.settling_time[cell], ts, rtol=0, atol=1e-9)
                os_ref = np.nan if metrics.overshoot_pct is None else metrics.overshoot_pct  # None: no step
                assert_allclose(r.metrics["overshoot_pct"][cell], os_ref, rtol=1e-9, atol=1e-9, equal_nan=True)
                assert_allclose(r.metrics["u_max_abs"][cell], metrics.u_max_abs, rtol=1e-9, atol=1e-12)
            # every metric simulate reports (None there: NaN in the map)
            ref_all = metrics.as_dict()
            assert set(ref_all) <= set(r.metrics), sorted(set(ref_all) - set(r.metrics))
            for key, want in ref_all.items():
                got = r.metrics[key][cell]
                if want is None:
                    assert math.isnan(got), (r.controller, X0[flat], key, got)
                else:
                    assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=f"{r.controller} {X0[flat]} {key}")


def test_initial_state_on_the_singular_set_is_singular_at_t0_for_any_plant(tmp_path):
    # decoupling c*cos(x1) vanishes at x1 = +-pi/2, where floating point gives 6e-17, not 0
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "c*cos(x1)"]')
    path = tmp_path / "p.toml"
    path.write_text(text)
    m = basin_map(path, ["x1=-pi:pi:5", "x2=-1:1:3"], t_final=1.0)
    x1 = m.cell_states()[:, 0].reshape(m.shape)
    on_set = np.isclose(np.abs(x1), math.pi / 2)
    assert on_set.sum() == 6
    for r in m.results:
        assert (r.status_words()[on_set] == "singular").all()
        assert (r.fail_time[on_set] == 0.0).all()
        assert np.isnan(r.metrics["u_max_abs"][on_set]).all()
        assert not (r.status_words()[~on_set] == "singular").all()
    p = tmp_path / "on.toml"
    p.write_text(with_x0(text, [math.pi / 2, 0.0]))
    with pytest.raises(AnalysisError, match="vanishes at x0"):
        simulate_plant(p)


def test_singular_rule_is_the_analysis_rule_at_x0():
    # cart pendulum: -cos(theta)/l vanishes at +-pi/2 only (cos(pi/2) is 6e-17 in floating point)
    plant, plant_settings = load_plant(CART)
    from dtnmpc_cli.analysis import analyse
    a = analyse(plant, plant_settings)
    theta = np.array([-math.pi / 2, -1.0, 0.0, 1.5, math.pi / 2, math.pi / 2 + 1e-6, 3.0])
    X0 = np.column_stack([theta, np.zeros_like(theta)])
    assert_array_equal(decoupling_vanishes(plant, a, X0), [True, False, False, False, True, False, False])


@pytest.mark.skipif("limits" not in SimulationSpec.model_fields,
                    reason="[simulation] limits (out_of_bounds) is not in this branch's plant-file spec yet")
def test_leaving_the_limits_is_out_of_bounds(tmp_path):
    text = PENDULUM.read_text().replace('reference = 0.0', 'reference = 0.0\nlimits = { omega = [-6.0, 6.0] }')
    path = tmp_path / "lim.toml"
    path.write_text(text)
    m = basin_map(path, ["theta=-pi:pi:9", "omega=-8:8:9"], t_final=3.0)
    omega = m.cell_states()[:, 1].reshape(m.shape)
    for r in m.results:
        words = r.status_words()
        assert (words[np.abs(omega) > 6.0] == "out_of_bounds").all()
        assert "out_of_bounds" in r.failures()


# ---- reproducibility --------------------------------------------------------------------------

def _same(a: BasinResult, b: BasinResult) -> None:
    assert [r.controller for r in a.results] == [r.controller for r in b.results]
    for ra, rb in zip(a.results, b.results):
        assert_array_equal(ra.status, rb.status)
        assert_array_equal(ra.fail_time, rb.fail_time)
        for k in ra.metrics:
            assert_array_equal(ra.metrics[k], rb.metrics[k])  # bit for bit, NaN where NaN


@pytest.mark.slow
def test_bit_identical_for_any_chunking_and_worker_count():
    grid = ["theta=-pi:pi:17", "omega=-8:8:9"]
    one = basin_map(CART, grid, t_final=2.0)
    _same(one, basin_map(CART, grid, t_final=2.0, chunk_size=7))
    # a parsed plant (its validated spec travels) on two spawned workers, small chunks
    _same(one, basin_map(load_plant(CART), grid, t_final=2.0, workers=2, chunk_size=40))
    assert "2 local processes" in basin_json(basin_map(CART, "theta=0:1:3", t_final=1.0, workers=2)).get(
        "backend")


@pytest.mark.slow
def test_chunks_follow_the_memory_plan_and_leave_the_map_unchanged(monkeypatch):
    """Chunks shrink as runs grow (montecarlo's plan), the cells stay bit-identical."""
    import dtnmpc_cli.studies.basin as basin_mod
    import dtnmpc_cli.studies.memory as mc
    from dtnmpc_cli.studies.basin import plan_map_memory
    plant, plant_settings = load_plant(CART)
    steps = int(round(2.0 / float(plant_settings.simulation.dt)))
    per_cell = (steps + 1) * 8 * mc._TRAJECTORY_ARRAYS + plant.n * 24
    grid = ["theta=-pi:pi:17", "omega=-8:8:9"]
    one = basin_map(CART, grid, t_final=2.0)
    sizes = []
    real = basin_mod.run_cells

    def spy(src, file, c, X0, tf, *fingerprint):
        sizes.append(len(X0))
        return real(src, file, c, X0, tf, *fingerprint)
    monkeypatch.setattr(basin_mod, "run_cells", spy)
    monkeypatch.setattr(mc, "_CHUNK_WORK_BYTES", 10 * per_cell)
    assert plan_map_memory(plant, plant_settings, 153, 2, 2.0) == 10
    small = basin_map(CART, grid, t_final=2.0, chunk_size=2048)  # the plan caps a given chunk size too
    assert max(sizes) <= 10 and sum(sizes) == 2 * 153
    _same(one, small)
    # a 10 s run at dt = 1 ms: no longer 2048 cells per chunk
    monkeypatch.undo()
    long_run, long_run_settings = load_plant(CART)
    chunk = plan_map_memory(long_run, long_run_settings, 101 * 101, 2, 10.0 * float(long_run_settings.simulation.dt) / 1e-3)
    assert chunk * (10.0 / 1e-3) * 8 * mc._TRAJECTORY_ARRAYS <= mc._CHUNK_WORK_BYTES * 1.01


def test_map_beyond_the_memory_budget_is_refused_before_any_run(monkeypatch):
    import dtnmpc_cli.studies.basin as basin_mod

    def never(*a, **k):  # pragma: no cover - must not run
        raise AssertionError("ran")
    monkeypatch.setattr(basin_mod, "run_cells", never)
    with pytest.raises(SpecError, match=r"estimated .* GiB .* above the memory budget of 0.01 GiB"):
        basin_map(CART, ["theta=-pi:pi:1001"], t_final=20.0, memory_budget_gib=0.01)


# ---- the documents ----------------------------------------------------------------------------

def test_json_shape_and_orientation():
    m = basin_map(CART, ["theta=-1:1:3", "omega=-2:2:4"], t_final=2.0)
    doc = json.loads(json.dumps(basin_json(m), allow_nan=False))
    assert doc["plant"] == "cart-pendulum"
    assert [a["state"] for a in doc["axes"]] == ["theta", "omega"]
    assert_allclose(doc["axes"][0]["values"], [-1, 0, 1])
    assert_allclose(doc["axes"][1]["values"], np.linspace(-2, 2, 4))
    for res, r in zip(doc["results"], m.results):
        assert set(res) >= {"controller", "shares", "status", "settling_time_s"}
        assert set(res["shares"]) == {"settled", "not_settled", "failed"}
        assert sum(res["shares"].values()) == pytest.approx(1.0)
        assert len(res["status"]) == 3 and all(len(row) == 4 for row in res["status"])
        for i in range(3):
            for j in range(4):
                # [i][j] is (axes[0].values[i], axes[1].values[j]); x0 of that cell:
                tr_status = r.status_words()[i, j]
                assert res["status"][i][j] == tr_status
                ts = res["settling_time_s"][i][j]
                assert (ts is None) == (not r.settled[i, j])
    # the cell (theta = 1, omega = -2) is the one simulated from that x0
    X0 = m.cell_states().reshape(3, 4, 2)
    assert_allclose(X0[2, 0], [1.0, -2.0])


def test_one_axis_gives_flat_lists_and_the_others_stay_at_x0():
    m = basin_map(PENDULUM, "omega=-1:1:5", controller="dtnmpc", t_final=3.0)
    doc = basin_json(m)
    assert [r["controller"] for r in doc["results"]] == ["dtnmpc"]
    assert len(doc["results"][0]["status"]) == 5 and isinstance(doc["results"][0]["status"][0], str)
    assert_allclose(m.cell_states()[:, 0], math.pi)  # theta stays at the file's x0
    assert "pendulum" in repr(m) and "omega[5]" in repr(m) and len(repr(m)) < 200


def test_shares_count_every_cell_once_and_percentiles_carry_n():
    m = basin_map(CART, "theta=-pi:pi:41", t_final=3.0)
    for r in m.results:
        c = r.counts()
        assert sum(c.values()) == 41
        assert c["failed"] == sum(r.failures().values())
        q = r.settling_percentiles()
        assert q["n"] == c["settled"]
        assert q["p5"] <= q["p50"] <= q["p95"]


def test_csv_has_every_cell_per_controller():
    m = basin_map(CART, ["theta=-1:1:3", "omega=-2:2:4"], t_final=2.0)
    lines = cells_csv(m).strip().splitlines()
    assert lines[0].startswith("index_0,index_1,theta,omega,controller,status,fail_time_s,settling_time_s")
    assert len(lines) == 1 + 12 * len(m.results)


@pytest.mark.parametrize("states, grids", [
    (["i", "j"], ["i=-1:1:3", "j=-2:2:2"]),
    (["i", "j"], ["j=-1:1:3", "i=-2:2:2"]),
    (["i", "j"], ["i=-1:1:3"]),
    (["index_0", "status"], ["status=-1:1:3", "index_0=-2:2:2"]),
])
def test_csv_column_names_are_distinct_whatever_the_states_are_called(states, grids, write_plant):
    """A state called like a grid index or a fixed column never duplicates a column name."""
    import csv
    import io
    a, b = states
    text = (GOOD.replace('states = ["x1", "x2"]', f'states = ["{a}", "{b}"]')
            .replace('"x2", "-k*x1 - x2"', f'"{b}", "-k*{a} - {b}"').replace('h = "x1"', f'h = "{a}"'))
    m = basin_map(write_plant(text), grids, t_final=0.5)
    rows = list(csv.reader(io.StringIO(cells_csv(m))))
    header = rows[0]
    assert header == csv_columns(m)
    assert len(header) == len(set(header)), header
    assert header[:len(grids)] == [f"index_{k}" for k in range(len(grids))]
    # the value columns are the gridded states' values, in the --grid order
    X0 = m.cell_states()
    for k, ax in enumerate(m.axes):
        col = header[len(grids) + k]
        assert col == ax.state or col == "state_" + ax.state
        assert_allclose([float(r[len(grids) + k]) for r in rows[1:1 + m.cells]], X0[:, ax.index])


# ---- chunks and progress ----------------------------------------------------------------------

def test_chunk_size_gives_every_worker_chunks_within_the_batch_limits():
    for cells in (1, 3, 63, 64, 100, 1353, 2048, 10201, 1002001):
        for workers in (None, 1, 2):
            size = chunk_size_for(cells, workers)
            assert MIN_CHUNK <= size <= DEFAULT_CHUNK
            bounds = chunk_bounds(cells, size)
            assert bounds[0][0] == 0 and bounds[-1][1] == cells
            assert all(hi0 == lo1 for (_, hi0), (lo1, _) in zip(bounds, bounds[1:]))
            lens = [hi - lo for lo, hi in bounds]
            assert max(lens) <= size and max(lens) - min(lens) <= 1
            enough = cells >= 4 * (workers or 1) * MIN_CHUNK
            if enough:  # at least 4 chunks per worker (capped at the cores: 2 here or fewer)
                assert len(bounds) >= 4 * min(workers or 1, 2) or size == DEFAULT_CHUNK
    # the finding's map: 33 x 41 cells on 2 workers is cut for both, not run as one chunk
    assert len(chunk_bounds(33 * 41, chunk_size_for(33 * 41, 2))) >= 2 * min(2, __import__("os").cpu_count())


@pytest.mark.slow
def test_progress_counts_cells_and_moves_with_two_workers():
    grid = ["theta=-pi:pi:9", "omega=-8:8:15"]  # 135 cells: below one 2048-cell chunk
    seen = []
    two = basin_map(CART, grid, t_final=0.5, workers=2, progress=lambda d, t: seen.append((d, t)))
    total = 135 * 2
    assert seen[0] == (0, total) and seen[-1] == (total, total)
    assert len(seen) > 3 and all(t == total for _, t in seen)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)
    assert "2 local processes" in two.backend
    _same(two, basin_map(CART, grid, t_final=0.5))  # bit-identical in this process, default chunks


def test_parse_grid_accepts_constant_expressions():
    plant, plant_settings = load_plant(PENDULUM)
    ax = parse_grid(" theta = -pi/2 : 2*pi : 5 ", plant)
    assert ax.state == "theta" and ax.index == 0
    assert_allclose(ax.values, np.linspace(-math.pi / 2, 2 * math.pi, 5))
    with pytest.raises(SpecError) as info:  # the library names the parameter, the command line its flag
        parse_grid(f"theta=0:1:{MAX_COUNT + 1}", plant)
    from dtnmpc_cli.cli import FLAGS
    assert "--grid" in info.value.format(FLAGS) and "--grid" not in str(info.value)


# ---- the command line -------------------------------------------------------------------------

def test_cli_prints_shares_failures_and_percentiles_and_writes_outputs(tmp_path):
    out = tmp_path / "maps"
    r = runner.invoke(app, ["basin", str(CART), "--grid", "theta=-pi:pi:21", "--grid", "omega=-3:3:5",
                            "--t-final", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "settled" in r.stdout and "not settled" in r.stdout and "singular" in r.stdout
    assert "n = " in r.stdout
    written = [line for line in r.stdout.splitlines() if line.startswith(str(out))]
    names = sorted(p.split("/")[-1] for p in written)
    assert names == ["cart-pendulum_basin.json", "cart-pendulum_basin.png", "cart-pendulum_basin_cells.csv"]
    assert (out / "cart-pendulum_basin.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads((out / "cart-pendulum_basin.json").read_text())
    assert len(doc["results"][0]["status"]) == 21
    assert not list(out.glob(".*tmp"))


def test_cli_json_only_on_stdout_and_exit_0_even_when_nothing_settles(tmp_path):
    r = runner.invoke(app, ["basin", str(PENDULUM), "--grid", "theta=1:2:3", "--t-final", "0.5", "--json",
                            "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert all(res["shares"]["settled"] == 0.0 for res in doc["results"])
    assert len(list((tmp_path / "o").iterdir())) == 3


@pytest.mark.parametrize("args, words", [
    (["--grid", "phi=0:1:3"], "unknown state 'phi'"),
    (["--grid", "theta=0:1:1"], "COUNT must be from 2 to 1001"),
    (["--grid", "theta=0:1:1002"], "COUNT must be from 2 to 1001"),
    (["--grid", "theta=0:1:2.5"], "not a whole number"),
    (["--grid", "theta=1:1:5"], "LOW (1) must be below HIGH (1)"),
    (["--grid", "theta=2:-pi:5"], "must be below HIGH"),
    (["--grid", "theta=0:1e999:5"], "not finite"),
    (["--grid", "theta=nan:1:5"], "unknown name 'nan'"),
    (["--grid", "theta=x:1:5"], "LOW and HIGH are numbers or constant expressions (pi allowed)"),
    (["--grid", "theta=0:inf:5"], "unknown name 'inf'"),
    (["--grid", "theta=__import__('os').system('x'):1:5"], "not allowed"),
    (["--grid", "theta=0:1"], "STATE=LOW:HIGH:COUNT"),
    (["--grid", "theta0:1:3"], "STATE=LOW:HIGH:COUNT"),
    (["--grid", "theta=0:1:3:4"], "STATE=LOW:HIGH:COUNT"),
    (["--grid", "theta=0:1:3", "--grid", "theta=0:2:3"], "gridded twice"),
    (["--grid", "theta=0:1:3", "--grid", "omega=0:1:3", "--grid", "theta=0:1:3"], "one or two axes"),
    ([], "give one or two grids"),
    (["--grid", "theta=0:1:3", "--workers", "0"], "--workers"),
    (["--grid", "theta=0:1:3", "--t-final", "-1"], "--t-final"),
])
def test_bad_grids_exit_2_naming_the_flag_and_write_nothing(args, words, tmp_path):
    out = tmp_path / "never"
    r = runner.invoke(app, ["basin", str(PENDULUM), *args, "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert words in r.output
    if "--workers" not in words and "--t-final" not in words:
        assert "--grid" in r.output
    assert "Traceback" not in r.output
    assert "known names" not in r.output
    assert not out.exists()


@pytest.mark.slow
def test_map_without_figures_never_imports_matplotlib_and_figures_keep_global_rcparams(tmp_path):
    code = ("import sys; from dtnmpc_cli.studies.basin import basin_map; from dtnmpc_cli.output.documents import basin_json; "
            f"m = basin_map({str(CART)!r}, 'theta=0:1:3', t_final=1.0); basin_json(m); "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'; "
            "import matplotlib; before = dict(matplotlib.rcParams); "
            "from dtnmpc_cli.output.writers import write_basin_outputs; "
            f"write_basin_outputs(m, {str(tmp_path)!r}); "
            "assert dict(matplotlib.rcParams) == before, 'rcParams changed'; print('fine')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "fine" in r.stdout


def test_a_dask_scheduler_gives_the_same_map():
    distributed = pytest.importorskip("dask.distributed", reason="the optional Dask extra is not installed")
    grid = ["theta=-pi:pi:9", "omega=-3:3:5"]
    here = basin_map(CART, grid, t_final=1.0)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        there = basin_map(CART, grid, t_final=1.0, scheduler=cluster.scheduler_address, chunk_size=10)
    _same(here, there)
    assert there.backend.startswith("dask ")


@pytest.mark.parametrize("n", [1, 2, 8, 40])
def test_chunks_behind_a_scheduler_follow_its_worker_count(monkeypatch, n):
    """No assumed cluster size: the scheduler is asked (here a fake client with n workers)."""
    import dtnmpc_cli.studies.executor as executor

    class Fake:
        def wait_for_workers(self, count, timeout=None):
            pass

        def nthreads(self):
            return {f"w{i}": 1 for i in range(n)}

        def close(self):
            pass
    monkeypatch.setattr(executor, "_connect", lambda address: Fake())
    cells = 101 * 101
    expected = min(DEFAULT_CHUNK, max(MIN_CHUNK, -(-cells // (4 * n))))
    assert chunk_size_for(cells, scheduler="tcp://10.0.0.1:8786") == expected


# ---- square MIMO plants -----------------------------------------------------------------------

def _mimo_plant(g4="1"):
    """conftest's MIMO_GOOD, with A(x) = [[1, 0.5], [0, g4]] (g4 = "x3": singular where x3 = 0)."""
    from conftest import MIMO_GOOD, plant_from_text
    return plant_from_text(MIMO_GOOD.replace('["0", "1"]]', f'["0", "{g4}"]]'))


def test_mimo_cells_are_what_the_single_run_gives_for_that_x0():

    from dtnmpc_cli.analysis import analyse
    from dtnmpc_cli.controllers import design
    from dtnmpc_cli.metrics import channel_metrics
    from dtnmpc_cli.simulate import simulate
    plant, plant_settings = _mimo_plant("x3")
    m = basin_map((plant, plant_settings), ["x1=-2:2:3", "x3=0.25:1.25:3"], t_final=4.0)
    analysis = analyse(plant, plant_settings)
    X0 = m.cell_states()
    for r in m.results:
        law = design(analysis, r.controller)
        for flat in range(m.cells):
            cell = np.unravel_index(flat, m.shape)
            tr = simulate(plant, law, x0=X0[flat], t_final=4.0)
            ref = channel_metrics(tr)
            assert r.status_words()[cell] == tr.status, (r.controller, X0[flat])
            ts = [ref.outputs[name].settling_time_s for name in plant.output_names]
            settled = tr.status == "ok" and all(t is not None for t in ts)
            assert bool(r.settled[cell]) == settled, (r.controller, X0[flat], ts)
            if settled:  # the cell's settling time is its slowest output's
                assert_allclose(r.settling_time[cell], max(ts), rtol=0, atol=1e-12)
            for name in plant.output_names:
                for key, want in ref.outputs[name].as_dict().items():
                    got = r.metrics.get(f"{name}_{key}")
                    if got is None:
                        continue  # input metrics of an output entry: kept per input below
                    want = np.nan if want is None else want
                    assert_allclose(got[cell], want, rtol=1e-12, atol=1e-12, equal_nan=True, err_msg=key)
            for name in plant.input_names:
                for key, want in ref.inputs[name].items():
                    want = np.nan if want is None else want
                    assert_allclose(r.metrics[f"{name}_{key}"][cell], want, rtol=1e-12, atol=1e-12,
                                    equal_nan=True, err_msg=f"{name} {key}")
    counts = m.result("flc").counts()
    assert counts["settled"] > 0 and sum(counts.values()) == m.cells


def test_mimo_cells_where_the_decoupling_matrix_is_singular_are_singular_at_t0():
    from dtnmpc_cli.analysis import analyse
    plant, plant_settings = _mimo_plant("x3")
    a = analyse(plant, plant_settings)
    X0 = np.tile(plant_settings.x0, (5, 1))
    X0[:, 2] = [-1.0, -1e-20, 0.0, 1e-3, 1.0]
    # det A = x3: rank 1 at x3 = 0 only; 1e-20 is far below the rank tolerance once the rows are scaled
    assert_array_equal(decoupling_vanishes(plant, a, X0), [False, False, True, False, False])
    m = basin_map((plant, plant_settings), ["x3=-1:1:5"], t_final=4.0)
    x3 = m.cell_states()[:, 2]
    for r in m.results:
        words = r.status_words()
        assert words[x3 == 0.0].tolist() == ["singular"]
        assert r.fail_time[x3 == 0.0].tolist() == [0.0]
    # FLC from x3 = -1 tracks x3 -> 0.2 and so must cross x3 = 0, where det A = x3 changes sign
    flc = m.result("flc")
    assert flc.status_words()[x3 == -1.0].tolist() == ["singular"]
    assert 0.0 < flc.fail_time[x3 == -1.0][0] < 4.0


def test_cli_basin_on_a_mimo_plant(tmp_path):
    path = tmp_path / "mimo.toml"
    from conftest import MIMO_GOOD
    path.write_text(MIMO_GOOD)
    r = runner.invoke(app, ["basin", str(path), "--grid", "x1=-1:1:3", "--t-final", "1", "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert [a["state"] for a in doc["axes"]] == ["x1"]
    assert {res["controller"] for res in doc["results"]} == {"dtnmpc", "flc"}
    for res in doc["results"]:
        assert len(res["status"]) == 3 and abs(sum(res["shares"].values()) - 1.0) < 1e-12


def test_mimo_cell_where_a_is_singular_up_to_round_off_is_singular_at_t0(write_plant):
    # the kinematic arm: A(x) singular where sin(q2) = 0. At q2 = pi, sin(pi) = 1.2e-16 makes one row of
    # A rounding noise, which equilibration scaled up to a full-rank matrix: the cell ran and "diverged"
    # at t = 0.01 where simulate from that x0 refuses the file (A(x0) singular)
    from test_stability import ARM_KINEMATIC
    path = write_plant(ARM_KINEMATIC.replace("REF", "[1.9, 0.3]"), "arm.toml")
    flc = basin_map(path, ["q2=-pi:pi:5"], controller="flc").result("flc")
    status = flc.status_words().tolist()
    assert status[0] == status[2] == status[4] == "singular", status  # q2 = -pi, 0, pi
    assert flc.fail_time[[0, 2, 4]].tolist() == [0.0, 0.0, 0.0]
    assert status[1] == status[3] == "ok"


def test_a_law_with_a_steady_input_warns_when_the_equilibrium_nearest_x0_depends_on_x0(write_plant):
    """h = x1^2 = 1 has two equilibria, x1 = +1 and x1 = -1: a map over x1 in [-1.5, 1.5] reaches both, and
    DT-NMPC's u_d (the registry's steady_input) is that of the one nearest the file's x0 (x1 = +1); FLC has none."""
    text = """name = "two-equilibria"
[model]
states = ["x1", "x2"]
input = "u"
output = "y"
f = ["x2", "-x1"]
g = ["0", "1"]
h = "x1**2"
[simulation]
dt = 0.01
t_final = 0.5
x0 = [0.5, 0.0]
reference = 1.0
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
[controllers.flc]
bessel_settling_time = 1.0
"""
    path = write_plant(text)
    both = basin_map(path, ["x1=-1.5:1.5:3"])
    notes = [w for w in both.warnings if "nearest x0 depends on x0" in w]
    assert len(notes) == 1 and "from x0 = [-1.5, 0] it is [-1, " in notes[0] and ", not [1, " in notes[0]
    assert "every cell uses the DT-NMPC designed for the file's x0" in notes[0]
    flc = basin_map(path, ["x1=-1.5:1.5:3"], controller="flc")
    assert not [w for w in flc.warnings if "nearest x0 depends on x0" in w]
