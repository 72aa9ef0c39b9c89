"""The command line: exit codes, messages, JSON shapes (typer's CliRunner)."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from bad_plants import CATALOGUE
from conftest import GOOD, PLANTS_DIR, ROOT, readme_commands
from typer.testing import CliRunner

from dtnmpc_cli.cli import app

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("case_id, content, fragment", CATALOGUE, ids=[c[0] for c in CATALOGUE])
def test_bad_plant_files_exit_2_with_place(case_id, content, fragment, write_plant, tmp_path):
    path = write_plant(content)
    before = sorted(os.listdir(tmp_path))
    for command in ("check", "simulate"):
        result = invoke(command, path)
        out = result.output
        assert result.exit_code == 2, (command, out)
        assert "Traceback" not in out
        assert str(path) in out, out
        assert fragment in out, out
    assert sorted(os.listdir(tmp_path)) == before  # no side effect
    assert not Path("/tmp/dtnmpc_pwned").exists()


def test_catalogue_is_large_enough(write_plant):
    assert len(CATALOGUE) >= 20
    ids = [c[0] for c in CATALOGUE]
    assert len(set(ids)) == len(ids), "case ids must be unique"
    # GOOD itself is valid, so each case's exit 2 comes from its own change to it
    assert invoke("check", write_plant(GOOD)).exit_code == 0
    assert all(content != GOOD for _, content, _ in CATALOGUE)
    # the catalogue covers the whole file, TOML syntax (with its line) and every table's keys
    fragments = [f for _, _, f in CATALOGUE]
    assert {"empty", "binary", "UTF-8"} <= set(fragments)
    assert any(re.fullmatch(r":\d+:", f) for f in fragments)
    for table in ("model.", "simulation.", "controllers.dtnmpc.", "controllers.flc", "parameters."):
        assert any(f.startswith(table) for f in fragments), table


def test_toml_syntax_error_names_the_line(write_plant):
    path = write_plant(GOOD.replace("dt = 0.01", "dt = = 0.01"))
    line = GOOD.splitlines().index("dt = 0.01") + 1
    result = invoke("check", path)
    assert result.exit_code == 2
    assert f"{path}:{line}:" in result.output


def test_missing_file_exit_2(tmp_path):
    result = invoke("check", tmp_path / "nope.toml")
    assert result.exit_code == 2
    assert "no such file" in result.output


def test_directory_is_not_a_plant(tmp_path):
    result = invoke("check", tmp_path)
    assert result.exit_code == 2
    assert "not a regular file" in result.output


def test_bad_command_line_exit_2(write_plant):
    path = write_plant(GOOD)
    assert invoke("simulate", path, "--controller", "pid").exit_code == 2
    assert invoke("simulate", path, "--dt", "-1").exit_code == 2
    assert invoke("simulate", path, "--t-final", "0.001").exit_code == 2
    assert invoke("simulate", path, "--integrator", "euler").exit_code == 2
    assert invoke("frobnicate").exit_code == 2


def test_requested_controller_missing_from_file(write_plant):
    path = write_plant(GOOD.replace("[controllers.flc]\ngains = [4.0, 4.0]\n", ""))
    result = invoke("simulate", path, "--controller", "flc")
    assert result.exit_code == 2
    assert "controllers.flc" in result.output
    assert invoke("simulate", path).exit_code == 0  # both = the ones configured


def test_help_shows_examples():
    result = invoke("--help")
    assert result.exit_code == 0
    assert "Example" in result.output
    for command in ("check", "simulate", "report", "reproduce", "montecarlo"):
        r = invoke(command, "--help")
        assert r.exit_code == 0
        assert "Example: dtnmpc " + command in r.output


def test_check_json_shape():
    result = invoke("check", PLANTS_DIR / "pendulum.toml", "--json")
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    for key, kind in [("plant", str), ("states", list), ("input", str), ("relative_degree", int),
                      ("controllable", bool), ("involutive", bool), ("input_state_linearizable", bool),
                      ("lie_derivatives", list), ("decoupling", str), ("singular_set", list),
                      ("warnings", list)]:
        assert isinstance(doc[key], kind), key
    assert doc["plant"] == "inverted-pendulum"
    assert doc["states"] == ["theta", "omega"]
    assert doc["lie_derivatives"] == ["theta", "omega", "-a*sin(theta) - b*omega"]
    assert doc["decoupling"] == "c"


def test_check_exit_1_when_relative_degree_undefined():
    result = invoke("check", PLANTS_DIR / "ball_beam.toml", "--json")
    assert result.exit_code == 1
    doc = json.loads(result.stdout)
    assert doc["relative_degree"] == 3
    assert doc["status"] == "failed"
    assert "vanishes at x0" in doc["failure"]


def test_check_exit_1_when_not_controllable(write_plant):
    # x2 is not reachable: x2' = -x2 regardless of u
    text = GOOD.replace('f = ["x2", "-k*x1 - x2"]', 'f = ["-x1", "-x2"]').replace('g = ["0", "c"]', 'g = ["c", "0"]')
    result = invoke("check", write_plant(text))
    assert result.exit_code == 1
    assert "not controllable" in result.output


def test_simulate_json_shape():
    result = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--json", "--t-final", "3")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["plant"] == "inverted-pendulum"
    assert [r["controller"] for r in doc["results"]] == ["dtnmpc", "flc"]
    for r in doc["results"]:
        assert r["status"] == "ok"
        assert set(r["metrics"]) >= {"settling_time_s", "overshoot_pct", "u_max_abs", "rise_time_s",
                                     "iae", "ise", "effort", "steady_state_error"}
    assert "v_max_abs" in doc["results"][1]["metrics"]
    # the values are the library's (12 significant digits) ...
    from dtnmpc_cli.pipeline import simulate_plant
    lib = simulate_plant(PLANTS_DIR / "pendulum.toml", t_final=3.0)
    for r, run in zip(doc["results"], lib.runs):
        for key, value in run.metrics.as_dict().items():
            if value is None:
                assert r["metrics"].get(key) is None, key  # null, or absent (v_max_abs of DT-NMPC)
            else:
                assert r["metrics"][key] == pytest.approx(value, rel=1e-11, abs=1e-12), key
        assert r["metrics"]["steady_state_error"] == pytest.approx(-run.trajectory.y[-1], rel=1e-11, abs=1e-12)
    # ... and match hand references: DT-NMPC's largest input is u(0) of law (20) at x0 = [pi, 0]
    # (docs/paper-analysis.md sec. 2), FLC's max |v| is |v(0)| = 3 pi (gains [3, 0.7 + b], x0 = [pi, 0])
    c = 1 / (0.104 * 0.98 ** 2)
    u0 = 0.01 * 0.18 * c * math.pi / (0.01 * 0.18 ** 2 * c ** 2 + 0.02 * 0.1)
    assert doc["results"][0]["metrics"]["u_max_abs"] == pytest.approx(u0, rel=1e-9)
    assert doc["results"][1]["metrics"]["v_max_abs"] == pytest.approx(3 * math.pi, rel=1e-11)


def test_simulate_table_side_by_side():
    result = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--controller", "both")
    assert result.exit_code == 0
    assert "DT-NMPC" in result.output and "FLC" in result.output
    assert "settling time" in result.output


def test_simulate_out_writes_csv_and_json(tmp_path):
    out = tmp_path / "res"
    result = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--out", out, "--t-final", "1")
    assert result.exit_code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["inverted-pendulum_dtnmpc_trajectory.csv", "inverted-pendulum_flc_trajectory.csv",
                     "inverted-pendulum_metrics.csv", "inverted-pendulum_metrics.json"]
    lines = (out / "inverted-pendulum_flc_trajectory.csv").read_text().splitlines()
    assert lines[0] == "t,y,r,u,theta,omega,v"
    assert len(lines) == 1 + 101


def test_simulate_failure_exits_1_and_explains(write_plant):
    # the decoupling term cos(x1) vanishes at x1 = pi/2, which FLC drives through
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "cos(x1)"]').replace(
        "x0 = [1.0, 0.0]", "x0 = [0.0, 0.0]").replace("reference = 0.0", "reference = 2.0")
    result = invoke("simulate", write_plant(text), "--controller", "flc")
    assert result.exit_code == 1
    assert "singular" in result.output
    assert "vanished" in result.output


@pytest.mark.slow
def test_python_dash_m_works():
    out = subprocess.run([sys.executable, "-m", "dtnmpc_cli", "check", str(PLANTS_DIR / "pendulum.toml"),
                          "--json"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["relative_degree"] == 2


def test_unusable_out_folder_is_bad_input(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for command in (["simulate"], ["report"], ["montecarlo", "--samples", "3", "--vary", "m=5%"]):
        r = invoke(command[0], PLANTS_DIR / "pendulum.toml", *command[1:], "--out", afile)
        assert r.exit_code == 2, r.output
        assert "a file of that name exists" in r.output
        assert "settling" not in r.stdout  # refused before any run


def test_flag_errors_name_the_flag():
    r = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--t-final", "nan")
    assert r.exit_code == 2
    assert "error: --t-final must be a positive finite number" in r.output


def test_bad_plant_with_out_creates_nothing(tmp_path, write_plant):
    bad = write_plant("name = 1\n", "bad.toml")
    for command in (["simulate"], ["report"], ["montecarlo", "--samples", "3", "--vary", "m=5%"]):
        r = invoke(command[0], bad, *command[1:], "--out", tmp_path / "new" / "deeper")
        assert r.exit_code == 2, r.output
    assert not (tmp_path / "new").exists()


# --- output conventions, shipped plants, literal text, --out hardening, signals -------------------

NYQUIST = GOOD + '''
[[simulation.disturbances]]
target = "input"
shape = "sine"
amplitude = 5.0
frequency_hz = 1e9
'''


def test_version():
    from dtnmpc_cli import __version__
    r = invoke("--version")
    assert r.exit_code == 0 and r.stdout == f"dtnmpc {__version__}\n"


def test_plants_lists_every_shipped_plant_with_its_description():
    import tomllib
    r = invoke("plants", "--json")
    assert r.exit_code == 0, r.output
    rows = {row["name"]: row for row in json.loads(r.stdout)["plants"]}
    assert set(rows) == {p.stem for p in PLANTS_DIR.glob("*.toml")}
    for name, row in rows.items():
        doc = tomllib.loads((PLANTS_DIR / f"{name}.toml").read_text())
        assert row["description"] == doc["description"] and row["plant"] == doc["name"]
    human = invoke("plants")
    assert human.exit_code == 0
    for name in rows:
        assert name in human.stdout


@pytest.mark.parametrize("given", ["pendulum", "pendulum.toml", "plants/pendulum.toml"])
def test_shipped_plant_by_name_from_any_folder(given, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = invoke("check", given, "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["plant"] == "inverted-pendulum"
    r = invoke("simulate", given, "--t-final", "0.5", "--controller", "flc", "--json")
    assert r.exit_code == 0, r.output
    r = invoke("report", given, "--t-final", "0.5", "--format", "csv", "--out", "rep")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "rep" / "inverted-pendulum_metrics.csv").exists()
    assert invoke("check", "no-such-plant").exit_code == 2


@pytest.mark.slow
def test_shipped_plant_by_name_in_a_fresh_process(tmp_path):
    """As after `pip install .`: no plants/ folder in the working directory."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    for given in ("pendulum", "plants/pendulum.toml"):
        out = subprocess.run([sys.executable, "-m", "dtnmpc_cli", "check", given, "--json"],
                             capture_output=True, text=True, cwd=tmp_path, timeout=120, env=env)
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["relative_degree"] == 2


def test_warnings_always_on_stderr(write_plant):
    path = write_plant(NYQUIST)
    for args in (["check"], ["check", "--json"], ["simulate", "--t-final", "0.5"],
                 ["simulate", "--t-final", "0.5", "--json"]):
        r = invoke(args[0], path, *args[1:])
        assert r.exit_code == 0, r.output
        assert "Nyquist" in r.stderr and "warning:" in r.stderr, args
        if "--json" in args:
            doc = json.loads(r.stdout)  # the document and nothing else
            assert any("Nyquist" in w for w in doc["warnings"])
        else:
            assert "Nyquist" not in r.stdout and "warning:" not in r.stdout, args


def test_numbers_carry_no_float_noise(tmp_path):
    r = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--json", "--out", tmp_path)
    doc = json.loads(r.stdout)

    def floats(x):
        if isinstance(x, float):
            yield x
        elif isinstance(x, dict):
            for v in x.values():
                yield from floats(v)
        elif isinstance(x, list):
            for v in x:
                yield from floats(v)
    for v in floats(doc):
        assert float(f"{v:.12g}") == v, v  # no 2.5100000000000002
    for res in doc["results"]:
        for key in ("settling_time_s", "rise_time_s"):
            v = res["metrics"][key]
            if v is not None:
                assert repr(v) == repr(round(round(v / res["dt"]) * res["dt"], 10)), (key, v)
    assert doc["results"][0]["metrics"]["settling_time_s"] == 2.51
    csv_text = (tmp_path / "inverted-pendulum_metrics.csv").read_text()
    for cell in csv_text.splitlines()[1].split(",")[2:]:
        if cell:
            assert float(f"{float(cell):.12g}") == float(cell) and len(cell) < 18, cell
    check = json.loads(invoke("check", PLANTS_DIR / "flexible_joint.toml", "--json").stdout)
    assert check["controllers"]["dtnmpc"]["u_d"] == 0.0  # sin(pi) round-off, 1.2e-15
    table = invoke("simulate", PLANTS_DIR / "pendulum.toml").stdout
    assert "2 % of |r-y0|" in table  # the footer never breaks inside the formula


@pytest.mark.slow
def test_stderr_carries_only_our_messages(write_plant):
    """Python and numpy warnings (and the generated source they quote) never reach stderr."""
    script = (
        "import sys, warnings, numpy as np\n"
        "from dtnmpc_cli import pipeline\n"
        "real = pipeline.check_plant\n"
        "def noisy(*a, **k):\n"
        "    warnings.warn('library chatter', RuntimeWarning)\n"
        "    warnings.warn('old api', DeprecationWarning)\n"
        "    np.nanmax(np.array([np.nan]))\n"          # All-NaN slice encountered
        "    np.log(np.array([-1.0]))\n"               # invalid value encountered in log
        "    exec(compile('import warnings\\nwarnings.warn(\"gen\")', '<lambdifygenerated-1>', 'exec'))\n"
        "    return real(*a, **k)\n"
        "pipeline.check_plant = noisy\n"
        "from dtnmpc_cli.cli import main\n"
        "sys.argv = ['dtnmpc', 'check', sys.argv[1]]\n"
        "main()\n")
    out = subprocess.run([sys.executable, "-W", "always", "-c", script, str(write_plant(NYQUIST))],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert lines and all(line.startswith("warning: ") or line.startswith(" ") for line in lines), out.stderr
    for fragment in ("chatter", "old api", "All-NaN", "invalid value", "Warning", "gen", "lambdify"):
        assert fragment not in out.stderr, out.stderr


MARKUP_UNITS = ["[/]", "[red]x", "$\\\\foo$", "$", "[bold]kg[/bold]", "\\\\", "a[/]b$c$"]


@pytest.mark.slow
@pytest.mark.parametrize("unit", MARKUP_UNITS)
def test_user_text_is_printed_literally(unit, write_plant, tmp_path):
    # (an output *name* must be an identifier now; its unit, inherited from x1, carries the text)
    text = GOOD.replace('h = "x1"', f'h = "x1"\noutput = "level"\nunits = {{ u = "{unit}", x1 = "{unit}" }}')
    path = write_plant(text)
    shown = unit.replace("\\\\", "\\")
    for args in (["check"], ["simulate", "--t-final", "0.5"]):
        r = invoke(args[0], path, *args[1:])
        assert r.exit_code == 0, (args, r.output)
    r = invoke("simulate", path, "--t-final", "0.5")
    assert f"max |u|, {shown}" in r.stdout
    out = tmp_path / "rep"
    r = invoke("report", path, "--t-final", "0.5", "--out", out, "--format", "png,svg,csv,json,md")
    assert r.exit_code == 0, r.output
    assert f"max |u|, {shown}" in r.stderr
    for line in r.stdout.splitlines():
        assert Path(line).exists(), line


@pytest.mark.parametrize("name", ["rep[/]", "rep[red]x", "rep$x$", "[bold]", "rep\\[x"])
def test_out_names_with_markup(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = invoke("report", PLANTS_DIR / "pendulum.toml", "--out", name, "--format", "csv", "--t-final", "0.5")
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines and all(Path(line).exists() and line.startswith(name + "/") for line in lines), lines
    r = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--out", name, "--t-final", "0.5", "--json")
    assert r.exit_code == 0, r.output
    json.loads(r.stdout)
    assert all(Path(line).exists() for line in r.stderr.splitlines() if line.startswith(name))


@pytest.mark.slow
def test_written_paths_one_per_line_never_wrapped(tmp_path):
    deep = tmp_path / ("d" * 90) / ("e" * 60)
    script = ("import sys; from dtnmpc_cli.cli import main; sys.argv = ['dtnmpc'] + sys.argv[1:]; main()")
    for args, stream, count in ((["report", "--format", "csv"], "stdout", 3), (["simulate"], "stdout", 4),
                                (["simulate", "--json"], "stderr", 4)):
        out = subprocess.run([sys.executable, "-c", script, args[0], str(PLANTS_DIR / "pendulum.toml"),
                              "--t-final", "0.5", "--out", str(deep), *args[1:]],
                             capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "80"})
        assert out.returncode == 0, out.stderr
        text = getattr(out, stream)
        written = [line for line in text.splitlines() if str(deep) in line]
        assert len(written) == count, text
        assert all(line.startswith(str(deep) + "/") and Path(line).is_file() for line in written), written
        if args[0] == "report":
            assert text.splitlines() == written  # report's stdout is exactly the list


def test_out_too_long_or_dangling_is_refused_up_front(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    os.symlink("/nonexistent/x", "dangling")
    for out in ("n" * 300, "dangling", "dangling/sub"):
        for command in ("simulate", "report"):
            r = invoke(command, PLANTS_DIR / "pendulum.toml", "--out", out)
            assert r.exit_code == 2, (out, command, r.output)
            assert "internal error" not in r.output and "Traceback" not in r.output
            assert "settling" not in r.output  # refused before the run
    assert sorted(os.listdir(tmp_path)) == ["dangling"]


HOOK = '''
import os, sys, time
me, waits = sys.argv[1], sys.argv[2]
marks = os.environ["MARKS"]
plan = dict(item.split(":") for item in waits.split(",") if item)
real_fsync, count = os.fsync, [0]

def fsync(fd):
    real_fsync(fd)
    n = count[0]
    count[0] += 1
    open(os.path.join(marks, f"{me}-{n}"), "w").close()
    need = plan.get(str(n)) or plan.get("*") if n >= int(plan.get("from", "0")) else plan.get(str(n))
    deadline = time.time() + 60
    while need and not os.path.exists(os.path.join(marks, need)) and time.time() < deadline:
        time.sleep(0.02)
os.fsync = fsync
from dtnmpc_cli.cli import main
sys.argv = ["dtnmpc", *sys.argv[3:]]
main()
'''


def _hooked(tmp_path, me, waits, *args):
    script = tmp_path / "hook.py"
    script.write_text(HOOK)
    marks = tmp_path / "marks"
    marks.mkdir(exist_ok=True)
    return subprocess.Popen([sys.executable, str(script), me, waits, *map(str, args)], cwd=tmp_path,
                            env={**os.environ, "MARKS": str(marks)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(path, proc, timeout=120):
    import time
    deadline = time.time() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline
        time.sleep(0.05)


def test_sigterm_during_report_leaves_no_partial_file(tmp_path):
    import signal
    out = tmp_path / "rep"
    out.mkdir()
    (out / "keep.txt").write_text("mine\n")
    # the run stops after writing its second file, until the test terminates it
    proc = _hooked(tmp_path, "A", "1:never", "report", PLANTS_DIR / "pendulum.toml", "--out", out,
                   "--t-final", "1", "--format", "csv,json,md")
    _wait_for(tmp_path / "marks" / "A-1", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated" in err and "Traceback" not in err
    assert sorted(os.listdir(out)) == ["keep.txt"]  # nothing hidden, nothing half-published


@pytest.mark.slow
def test_two_reports_into_one_folder_leave_one_runs_set(tmp_path):
    out = tmp_path / "rep"
    common = ["report", PLANTS_DIR / "pendulum.toml", "--controller", "flc", "--format", "csv,json,md",
              "--out", out]
    # A writes two files, then waits until B has finished; B starts writing after A's second file
    a = _hooked(tmp_path, "A", "2:B-done", *common, "--t-final", "2")
    b = _hooked(tmp_path, "B", "0:A-1", *common, "--t-final", "3")
    _, err_b = b.communicate(timeout=180)
    assert b.returncode == 0, err_b
    (tmp_path / "marks" / "B-done").touch()
    _, err_a = a.communicate(timeout=180)
    assert a.returncode == 0, err_a
    names = sorted(os.listdir(out))
    assert names == ["inverted-pendulum_flc_trajectory.csv", "inverted-pendulum_metrics.csv",
                     "inverted-pendulum_metrics.json", "inverted-pendulum_summary.md"], names
    doc = json.loads((out / "inverted-pendulum_metrics.json").read_text())
    t_final = doc["results"][0]["t_final"]
    last_t = float((out / "inverted-pendulum_flc_trajectory.csv").read_text().splitlines()[-1].split(",")[0])
    assert last_t == pytest.approx(t_final)
    assert f"Simulated for {t_final:g} s" in (out / "inverted-pendulum_summary.md").read_text()
    row = (out / "inverted-pendulum_metrics.csv").read_text().splitlines()[1].split(",")
    assert float(row[2 + 4]) == doc["results"][0]["metrics"]["iae"]  # iae column, same run


REFUSED = {
    # the relative degree is not defined at x0 (the decoupling term 2 B r thetadot is 0 there)
    "ball_beam": (PLANTS_DIR / "ball_beam.toml").read_text(),
    # x0 on the singular set: the decoupling term x1 vanishes at x0 = (0, 0)
    "x0_singular": GOOD.replace('g = ["0", "c"]', 'g = ["0", "x1"]').replace("x0 = [1.0, 0.0]", "x0 = [0.0, 0.0]"),
    # not controllable: x2' = -x2 whatever u
    "uncontrollable": GOOD.replace('f = ["x2", "-k*x1 - x2"]', 'f = ["-x1", "-x2"]').replace(
        'g = ["0", "c"]', 'g = ["c", "0"]'),
}


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_simulate_json_prints_one_document_when_the_analysis_refuses(case, write_plant):
    path = write_plant(REFUSED[case])
    success = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--json", "--t-final", "0.5")
    result = invoke("simulate", path, "--json")
    assert result.exit_code == 1, result.output
    doc = json.loads(result.stdout)  # one document, and nothing else on stdout
    assert set(json.loads(success.stdout)) <= set(doc)  # every key of the success document
    assert doc["results"] == [] and isinstance(doc["warnings"], list)
    assert doc["plant"] == json.loads(invoke("check", path, "--json").stdout)["plant"]
    assert doc["failure"] and doc["failure"] in result.stderr.replace("\n", " ")
    assert str(path) in result.stderr and "cannot simulate" in result.stderr
    assert "Traceback" not in result.output
    plain = invoke("simulate", path)  # without --json: the same error, nothing on stdout
    assert plain.exit_code == 1 and plain.stdout == "" and str(path) in plain.stderr


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_report_refused_exits_1_naming_the_file_and_writes_nothing(case, write_plant, tmp_path):
    path = write_plant(REFUSED[case])
    out = tmp_path / "rep"
    result = invoke("report", path, "--out", out)
    assert result.exit_code == 1, result.output
    assert result.stdout == ""  # its stdout is the list of files written: none
    assert str(path) in result.stderr and "no report written" in result.stderr
    assert not out.exists()


def test_readme_command_table_is_read():
    assert {"check", "simulate", "report", "reproduce", "montecarlo", "export", "basin", "tune",
            "plants"} <= set(readme_commands())


@pytest.mark.parametrize("command", readme_commands())
def test_every_readme_command_has_help_with_an_example(command):
    result = invoke(command, "--help")
    assert result.exit_code == 0, result.output
    assert "Example" in result.output


def _help_examples():
    """(where, example command line) of every Example in `dtnmpc --help` and each command's --help."""
    import re

    import typer.main
    group = typer.main.get_command(app)
    texts = [("dtnmpc --help", group.help or "")]
    texts += [(f"dtnmpc {name} --help", cmd.epilog or "") for name, cmd in group.commands.items()]
    out = []
    for where, text in texts:
        text = re.sub(r"\[/?[a-z ]*\]", "", text)  # rich markup
        for example in re.findall(r"dtnmpc [^|\n]+", text.split("Example", 1)[-1]):
            out.append((where, example.strip()))
    return out


def test_help_examples_name_shipped_plants_by_bare_name_and_work_without_a_checkout(tmp_path, monkeypatch):
    """A pip-installed user has no plants/ folder: every example's PLANT must resolve by name."""
    import typer.main

    from dtnmpc_cli.pipeline import resolve_plant_path, shipped_plants
    group = typer.main.get_command(app)
    takes_plant = {name for name, cmd in group.commands.items()
                   if any(getattr(p, "name", "") == "plant" for p in cmd.params)}
    examples = _help_examples()
    assert {w for w, _ in examples} >= {f"dtnmpc {c} --help" for c in group.commands} | {"dtnmpc --help"}
    monkeypatch.chdir(tmp_path)  # an empty folder: no checkout around
    checked = 0
    for where, example in examples:
        words = example.split()
        if len(words) < 3 or words[1] not in takes_plant:
            continue
        plant = words[2]
        assert "/" not in plant and not plant.endswith(".toml"), (where, example)
        assert plant in shipped_plants(), (where, example)
        assert resolve_plant_path(plant).is_file(), (where, example)
        checked += 1
    assert checked >= len(takes_plant)


def test_version_is_the_package_version():
    """`dtnmpc --version` prints the version that pyproject.toml declares."""
    import tomllib

    from dtnmpc_cli import __version__
    declared = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert declared["project"]["version"] == __version__
    r = CliRunner().invoke(app, ["--version"])
    assert r.exit_code == 0 and r.stdout.strip() == f"dtnmpc {__version__}"


def test_every_subpackage_ships():
    """pyproject finds the packages by pattern: every subpackage (each folder with an __init__.py)
    must match it, or it would be missing after `pip install .` (an editable install hides that)."""
    import tomllib
    from pathlib import Path

    from setuptools import find_packages
    root = Path(__file__).resolve().parents[1]
    pattern = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    shipped = set(find_packages(str(root), include=pattern["include"]))
    found = {".".join(p.parent.relative_to(root).parts) for p in (root / "dtnmpc_cli").rglob("__init__.py")}
    assert "dtnmpc_cli.analysis" in found and "dtnmpc_cli.studies.tuning" in found
    assert found <= shipped, sorted(found - shipped)


def _code_strings(path):
    """String constants of a module that are not docstrings (f-string parts included)."""
    import ast
    tree = ast.parse(path.read_text())
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))
            and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    return [n.value for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs]


def test_flag_names_live_in_the_cli_only():
    """The library speaks of parameters; the command line (cli.py) alone names its flags."""
    import re
    from pathlib import Path
    root = Path(__file__).resolve().parents[1] / "dtnmpc_cli"
    flag = re.compile(r"(?:^|[\s(\[])--[a-z][a-z-]*")
    for path in sorted(root.rglob("*.py")):
        if path.name == "cli.py":
            continue
        hits = [s for s in _code_strings(path) if flag.search(s)]
        assert not hits, f"{path.relative_to(root)} names flags: {hits}"


@pytest.mark.parametrize("call, library, flag", [
    (lambda: __import__("dtnmpc_cli.studies.executor", fromlist=["x"]).check_executor_options(workers=0),
     "workers must be at least 1, got 0", "--workers must be at least 1, got 0"),
    (lambda: __import__("dtnmpc_cli.studies.executor", fromlist=["x"]).check_executor_options(
        workers=2, scheduler="tcp://h:1"), "scheduler and workers cannot be used together",
     "--scheduler and --workers cannot be used together"),
    (lambda: __import__("dtnmpc_cli.studies.montecarlo", fromlist=["x"]).check_seed(-1),
     "seed must be a whole number >= 0", "--seed must be a whole number >= 0"),
    (lambda: __import__("dtnmpc_cli.studies.tuning", fromlist=["x"]).Specs(settling_time_s=-1.0),
     "settling_time_s must be a finite number >= 0", "--settling-time must be a finite number >= 0"),
    (lambda: __import__("dtnmpc_cli.output.writers", fromlist=["x"]).parse_formats("gif"),
     "formats 'gif': unknown format(s) gif", "--format 'gif': unknown format(s) gif"),
])
def test_library_errors_name_parameters_and_the_cli_names_flags(call, library, flag):
    from dtnmpc_cli.cli import FLAGS
    from dtnmpc_cli.errors import SpecError
    with pytest.raises(SpecError) as info:
        call()
    assert str(info.value).startswith(library) and "\x1f" not in str(info.value)
    assert info.value.message.startswith(library)
    assert info.value.format(FLAGS).startswith(flag)
    assert info.value.with_file("f.toml").format(FLAGS) == "f.toml: " + info.value.format(FLAGS)


def test_every_parameter_a_library_message_names_has_a_flag():
    """A parameter marked in output/ or studies/ without an entry in FLAGS would reach users bare."""
    import re
    from pathlib import Path

    from dtnmpc_cli.cli import FLAGS
    root = Path(__file__).resolve().parents[1] / "dtnmpc_cli"
    named = set()
    for path in [*(root / "output").glob("*.py"), *(root / "studies").glob("*.py")]:
        named |= set(re.findall(r"parameter\('(\w+)'\)", path.read_text()))
    named.discard("key")  # Specs marks its own field names, listed below
    named |= {"settling_time_s", "overshoot_pct", "u_max_abs"}
    assert named and named <= set(FLAGS), sorted(named - set(FLAGS))


@pytest.mark.parametrize("args", [
    ("montecarlo", "pendulum", "--samples", "3", "--vary", "m=10%", "--t-final", "0.5", "--json"),
    ("basin", "pendulum", "--grid", "theta=0.9:0.1:3"),  # refused: LOW above HIGH
])
def test_studies_leave_no_blank_line_on_stderr(args):
    """Off a terminal the progress bar shows nothing, and stopping it does not print an empty line."""
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code in (0, 2), result.output
    assert not result.stderr.startswith("\n"), repr(result.stderr[:80])
    if result.exit_code == 2:
        assert result.stderr.startswith("error: "), result.stderr


def test_colon_names_are_shown_as_written_never_as_emoji(tmp_path):
    """rich would turn ':-1:' or ':smile:' in user text into emoji; the consoles do not."""
    r = invoke("basin", "pendulum", "--grid", "theta=1:-1:3")
    assert r.exit_code == 2 and "theta=1:-1:3" in r.output, r.output
    path = tmp_path / "e:smile:x.toml"
    path.write_text((ROOT / "dtnmpc_cli" / "plants" / "pendulum.toml").read_text())
    r = invoke("check", path)
    assert r.exit_code == 0 and "e:smile:x.toml" in r.output.replace("\n", ""), r.output[:300]


@pytest.mark.parametrize("command, flag, choices", [
    ("simulate", "--controller", "registry"), ("export", "--lang", "LANGUAGES"),
    ("export", "--precision", "PRECISIONS"), ("tune", "--weighting", "WEIGHTINGS"),
])
def test_choice_flags_offer_the_registry_and_choices_words(command, flag, choices):
    # the command line repeats no list: --controller is the registry's names plus "both", the
    # others are dtnmpc_cli.choices' tuples (plus "any" for --weighting)
    from dtnmpc_cli import choices as words
    from dtnmpc_cli.controllers import EVERY_CONTROLLER, controller_names
    expected = {"registry": (*controller_names(), EVERY_CONTROLLER), "LANGUAGES": words.LANGUAGES,
                "PRECISIONS": words.PRECISIONS, "WEIGHTINGS": (*words.WEIGHTINGS, words.ANY_WEIGHTING)}[choices]
    result = CliRunner().invoke(app, [command, "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    line = next(x for x in result.output.splitlines() if flag in x)
    assert "<" + "|".join(expected) + ">" in line
    bad = CliRunner().invoke(app, [command, "pendulum", flag, "nonesuch"], env={"COLUMNS": "300"})
    assert bad.exit_code == 2
    assert "is not one of " + ", ".join(repr(w) for w in expected) + "." in bad.output


def test_integrator_flag_is_checked_against_the_integrators():
    from dtnmpc_cli.choices import INTEGRATORS
    result = invoke("simulate", "pendulum", "--integrator", "euler")
    assert result.exit_code == 2
    assert f"is not one of {', '.join(INTEGRATORS)}" in result.output


@pytest.mark.parametrize("plant, strict_exit, level", [
    ("pendulum", 0, "ok"),
    ("quadruple_tank_nonminphase", 1, "unstable"),  # unstable zero dynamics: designed, not working
])
def test_check_strict_exits_1_unless_the_verdict_is_ok(plant, strict_exit, level):
    plain = runner.invoke(app, ["check", plant, "--json"])
    assert plain.exit_code == 0 and json.loads(plain.stdout)["verdict_level"] == level
    strict = runner.invoke(app, ["check", plant, "--json", "--strict"])
    assert strict.exit_code == strict_exit, strict.output
    assert json.loads(strict.stdout)["verdict_level"] == level  # the same document either way
    if strict_exit:
        assert f"verdict {level} (--strict)" in strict.stderr


def test_help_says_what_each_exit_code_means():
    for args in (["--help"], ["check", "--help"]):
        text = " ".join(runner.invoke(app, args).output.split())
        assert "Exit codes" in text and "0" in text and "bad input" in text and "--strict" in text


def test_control_characters_in_paths_never_reach_the_terminal_raw(tmp_path):
    """A plant path or an --out folder with ESC / BEL / CR in its name: error lines and listed
    paths show them as \\xHH, never as the raw bytes a terminal would act on."""
    evil = "p\x1b[2J\x07\r"
    bad = tmp_path / f"{evil}.toml"
    bad.write_text("name = 1\n")
    res = runner.invoke(app, ["check", str(bad)])
    assert res.exit_code == 2
    assert "\x1b" not in res.output and "\x07" not in res.output and "\r" not in res.output
    assert "\\x1b[2J\\x07\\x0d" in res.output
    good = tmp_path / "good.toml"
    good.write_text(GOOD)
    out = tmp_path / f"out{evil}"
    res = runner.invoke(app, ["export", str(good), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "\x1b" not in res.stdout and "\\x1b[2J\\x07\\x0d" in res.stdout
    assert (out / "test_plant_controller.c").exists()  # the files themselves keep their names


def test_a_second_sigterm_during_cleanup_is_ignored(tmp_path):
    import signal

    from dtnmpc_cli import cli
    previous = signal.getsignal(signal.SIGTERM)
    try:
        signal.signal(signal.SIGTERM, cli._on_sigterm)
        with pytest.raises(cli.Terminated):
            os.kill(os.getpid(), signal.SIGTERM)  # the handler runs before the next line
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN  # the cleanup is not interrupted again
        os.kill(os.getpid(), signal.SIGTERM)  # ignored: no second Terminated
    finally:
        signal.signal(signal.SIGTERM, previous)
    # end to end: two signals back to back stop a report with one message and no traceback
    out = tmp_path / "rep"
    proc = _hooked(tmp_path, "A", "1:never", "report", PLANTS_DIR / "pendulum.toml", "--out", out,
                   "--t-final", "1", "--format", "csv,json,md")
    _wait_for(tmp_path / "marks" / "A-1", proc)
    proc.send_signal(signal.SIGTERM)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.count("terminated") == 1 and "Traceback" not in err


@pytest.mark.parametrize("command", ["simulate", "report", "montecarlo", "basin", "tune"])
def test_every_command_that_runs_loops_takes_the_common_options(command):
    text = runner.invoke(app, [command, "--help"]).output
    for flag in ("--dt", "--t-final", "--integrator", "--set"):
        assert flag in text, (command, flag)


def test_set_replaces_a_key_for_the_run_validated_as_the_file_is(tmp_path):
    base = json.loads(runner.invoke(app, ["simulate", "pendulum", "--json", "--controller", "dtnmpc"]).stdout)
    heavy = runner.invoke(app, ["simulate", "pendulum", "--json", "--controller", "dtnmpc",
                                "--set", "controllers.dtnmpc.lambda=1", "--set", "simulation.t_final=4"])
    assert heavy.exit_code == 0, heavy.output
    doc = json.loads(heavy.stdout)
    assert doc["results"][0]["metrics"]["u_max_abs"] < base["results"][0]["metrics"]["u_max_abs"]
    bad = runner.invoke(app, ["simulate", "pendulum", "--set", "controllers.dtnmpc.lambda=-1"])
    assert bad.exit_code == 2 and "controllers.dtnmpc.lambda" in bad.output
    for item in ("nope", "=3"):
        res = runner.invoke(app, ["simulate", "pendulum", "--set", item])
        assert res.exit_code == 2 and "--set" in res.output and "KEY=VALUE" in res.output
    # basin and tune read the replaced keys too
    b = json.loads(runner.invoke(app, ["basin", "pendulum", "--grid", "theta=-1:1:2", "--controller", "flc",
                                       "--set", "simulation.t_final=0.5", "--integrator", "rk45",
                                       "--json"]).stdout)
    assert b["t_final"] == 0.5
    t = runner.invoke(app, ["tune", "pendulum", "--controller", "dtnmpc", "--budget", "2", "--t-final", "1",
                            "--json"])
    assert json.loads(t.stdout)["results"][0]["current"]["metrics"]["settling_time_s"] is None  # 2.51 s in 10 s


@pytest.mark.parametrize("command", ["check", "simulate", "montecarlo", "basin", "tune", "plants", "reproduce"])
def test_boolean_flags_show_no_value_placeholder(command):
    text = runner.invoke(app, [command, "--help"]).output
    ours = [line for line in text.splitlines() if "--json" in line or "--strict" in line or "--require" in line]
    assert ours and not any("<bool>" in line for line in ours)  # (typer's own --help keeps its own)
