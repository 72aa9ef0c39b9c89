"""What report and simulate --out write (output.writers): files, formats, atomicity."""

from __future__ import annotations

import os

import pytest
from conftest import PLANTS_DIR
from typer.testing import CliRunner

from dtnmpc_cli.cli import app
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.output.tables import metrics_markdown
from dtnmpc_cli.output.writers import parse_formats, write_report
from dtnmpc_cli.pipeline import simulate_plant


@pytest.fixture(scope="module")
def result():
    return simulate_plant(PLANTS_DIR / "pendulum.toml", t_final=3.0)


@pytest.mark.slow
def test_write_report_files(result, tmp_path):
    paths = write_report(result, tmp_path / "rep", ("png", "svg", "csv", "json", "md"))
    names = sorted(p.name for p in paths)
    assert "inverted-pendulum_response.png" in names and "inverted-pendulum_states.svg" in names
    assert "inverted-pendulum_summary.md" in names
    md = (tmp_path / "rep" / "inverted-pendulum_summary.md").read_text()
    assert "![Output and input](inverted-pendulum_response.png)" in md
    assert metrics_markdown(result) in md
    table = [l for l in md.splitlines() if l.startswith("| ")]
    assert all(l.replace("\\|", "").count("|") == 4 for l in table), table  # metric + 2 controllers
    assert not [p for p in (tmp_path / "rep").iterdir() if p.name.startswith(".")]  # no temp files


def test_interrupted_write_leaves_no_file(tmp_path, monkeypatch):
    import os

    from dtnmpc_cli.output import files

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        files.atomic_write_text(tmp_path / "x.csv", "a,b\n")
    assert list(tmp_path.iterdir()) == []


def test_parse_formats():
    assert parse_formats("png, PDF,csv") == ("png", "pdf", "csv")
    with pytest.raises(SpecError, match="choose from"):
        parse_formats("png,gif")


def test_report_cli_prints_paths(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["report", str(PLANTS_DIR / "pendulum.toml"), "--format", "png,csv",
                                 "--t-final", "2"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "inverted-pendulum-report"  # default folder after the plant
    assert (out / "inverted-pendulum_response.png").exists()
    assert str(out.relative_to(tmp_path) / "inverted-pendulum_response.png") in r.stdout


def test_report_cli_bad_format():
    r = CliRunner().invoke(app, ["report", str(PLANTS_DIR / "pendulum.toml"), "--format", "gif"])
    assert r.exit_code == 2 and "gif" in r.output


def test_a_failing_figure_leaves_no_part_of_its_set(tmp_path, monkeypatch):
    """montecarlo's, basin's and export's files are published together: when the figure (or the
    second file) cannot be written, the folder keeps only what it had."""
    from dtnmpc_cli.output import basin_plots, files, plotting, writers
    from dtnmpc_cli.pipeline import export_plant
    from dtnmpc_cli.studies.basin import basin_map
    from dtnmpc_cli.studies.montecarlo import study
    pend = PLANTS_DIR / "pendulum.toml"
    mc = study(pend, samples=3, vary=["m=10%"], t_final=0.3, controller="flc")
    cells = basin_map(pend, ["theta=-1:1:2"], "flc", t_final=0.3)
    code = export_plant(pend, "c", "flc")

    def broken(*a, **k):
        raise RuntimeError("no figure today")
    for out, run in ((tmp_path / "mc", lambda o: writers.write_montecarlo_outputs(mc, o)),
                     (tmp_path / "basin", lambda o: writers.write_basin_outputs(cells, o))):
        out.mkdir()
        (out / "keep.txt").write_text("mine\n")
        with monkeypatch.context() as mp:
            mp.setattr(plotting, "figure_bytes", broken)
            mp.setattr(basin_plots, "basin_figure_bytes", broken)
            with pytest.raises(RuntimeError):
                run(out)
        assert sorted(os.listdir(out)) == ["keep.txt"], out
    real = files.atomic_write_text
    monkeypatch.setattr(files, "atomic_write_text",
                        lambda path, text: broken() if str(path).endswith(".c") else real(path, text))
    out = tmp_path / "export"
    with pytest.raises(RuntimeError):
        files.write_export(code, out)
    assert not out.exists() or os.listdir(out) == []  # never a header without its source


def test_tune_writes_no_tuned_file_when_its_figures_fail(tmp_path, monkeypatch):
    from dtnmpc_cli.output import plotting

    def broken(*a, **k):
        raise SpecError("cannot write the figure (test)")
    monkeypatch.setattr(plotting, "figure_bytes", broken)
    written, out = tmp_path / "tuned.toml", tmp_path / "figs"
    res = CliRunner().invoke(app, ["tune", str(PLANTS_DIR / "pendulum.toml"), "--controller", "flc", "--budget", "3",
                                   "--write", str(written), "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert not written.exists() and (not out.exists() or os.listdir(out) == [])
