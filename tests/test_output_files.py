"""Atomic writers: permissions as open() gives them, staged publication, --out checks."""

from __future__ import annotations

import os
import stat

import pytest

from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.output import files


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask():
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(mask: int) -> None:
        os.umask(mask)
    yield set_mask
    os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002, 0o000])
def test_new_files_honour_the_umask(tmp_path, umask, mask):
    umask(mask)
    assert files.current_umask() == mask
    a = files.atomic_write_text(tmp_path / "a.csv", "x\n")
    b = files.atomic_write_bytes(tmp_path / "b.png", b"\x89PNG")
    with files.staged_folder(tmp_path / "out") as stage:
        files.atomic_write_text(stage / "c.json", "{}\n")
    expected = 0o666 & ~mask
    assert mode(a) == mode(b) == mode(tmp_path / "out" / "c.json") == expected
    # what open() would have given, for comparison
    with open(tmp_path / "plain", "w"):
        pass
    assert mode(tmp_path / "plain") == expected


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_replacing_a_file_keeps_its_mode(tmp_path, umask, mask):
    umask(mask)
    for old_mode in (0o644, 0o600, 0o664):
        target = tmp_path / f"m{old_mode:o}.csv"
        target.write_text("old\n")
        os.chmod(target, old_mode)
        files.atomic_write_text(target, "new\n")
        assert mode(target) == old_mode and target.read_text() == "new\n"
        os.chmod(target, old_mode)
        with files.staged_folder(tmp_path) as stage:
            files.atomic_write_text(stage / target.name, "staged\n")
        assert mode(target) == old_mode and target.read_text() == "staged\n"


def test_staged_folder_publishes_all_or_nothing(tmp_path):
    out = tmp_path / "out"
    with files.staged_folder(out) as stage:
        files.atomic_write_text(stage / "one.csv", "1\n")
        files.atomic_write_text(stage / "two.csv", "2\n")
        assert not (out / "one.csv").exists()  # nothing visible before the end
    assert sorted(p.name for p in out.iterdir()) == ["one.csv", "two.csv"]
    for exc in (RuntimeError, KeyboardInterrupt):
        with pytest.raises(exc):
            with files.staged_folder(out) as stage:
                files.atomic_write_text(stage / "one.csv", "changed\n")
                raise exc()
        assert sorted(p.name for p in out.iterdir()) == ["one.csv", "two.csv"]  # no stage left
        assert (out / "one.csv").read_text() == "1\n"


def test_out_dir_name_too_long_is_bad_input(tmp_path):
    for bad in (tmp_path / ("n" * 300), tmp_path / ("n" * 300) / "x", tmp_path / "/".join(["d" * 200] * 25)):
        with pytest.raises(SpecError, match="longer than|too long"):
            files.check_out_dir(bad)


def test_dangling_symlink_out_is_refused(tmp_path):
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "nonexistent" / "x")
    for bad in (link, link / "sub"):
        with pytest.raises(SpecError, match="symbolic link"):
            files.check_out_dir(bad)
    with pytest.raises(SpecError, match="symbolic link"):
        files.ensure_dir(link)
    good = tmp_path / "real"
    good.mkdir()
    (tmp_path / "good_link").symlink_to(good)
    assert files.check_out_dir(tmp_path / "good_link" / "new")


@pytest.mark.parametrize("text", [False, True])
def test_atomic_file_streams_with_the_umask_and_leaves_nothing_on_error(tmp_path, umask, text):
    umask(0o022)
    target = tmp_path / "out.csv"
    with files.atomic_file(target, text=text) as fh:
        fh.write("a,b\n" if text else b"a,b\n")
    assert target.read_bytes() == b"a,b\n" and mode(target) == 0o644
    with pytest.raises(RuntimeError):
        with files.atomic_file(tmp_path / "never.csv", text=text) as fh:
            fh.write("x" if text else b"x")
            raise RuntimeError("interrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_every_file_of_a_montecarlo_study_honours_the_umask(tmp_path, umask):
    """The streamed scenarios CSV gets the same permissions as the JSON and figure beside it."""
    from conftest import PLANTS_DIR
    from typer.testing import CliRunner

    from dtnmpc_cli.cli import app
    umask(0o022)
    r = CliRunner().invoke(app, ["montecarlo", str(PLANTS_DIR / "pendulum.toml"), "-n", "8", "--vary", "m=5%",
                                 "--t-final", "1", "--controller", "flc", "--out", str(tmp_path / "mc")])
    assert r.exit_code == 0, r.output
    written = [p for p in (tmp_path / "mc").iterdir()]
    assert any(p.suffix == ".csv" for p in written)
    assert {p.name: mode(p) for p in written} == {p.name: 0o644 for p in written}


def test_outputs_never_replace_the_plant_file_or_a_special_file(tmp_path):
    """A written name equal to the plant file's, in the plant's own folder, is refused (the plant file
    kept, nothing of the set published); so is a FIFO as a --write target (it stays a FIFO)."""
    from conftest import GOOD
    from typer.testing import CliRunner

    from dtnmpc_cli.cli import app
    plant = tmp_path / "test_plant_controller.h"  # the name export writes for this plant's header
    plant.write_text(GOOD)
    res = CliRunner().invoke(app, ["export", str(plant), "--out", str(tmp_path)])
    assert res.exit_code == 2, res.output
    assert "the plant file this run reads" in " ".join(res.output.split())
    assert plant.read_text() == GOOD and not (tmp_path / "test_plant_controller.c").exists()
    good = tmp_path / "good.toml"
    good.write_text(GOOD)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    res = CliRunner().invoke(app, ["tune", str(good), "--budget", "2", "--write", str(fifo)])
    assert res.exit_code == 2, res.output
    assert "a FIFO" in res.output and stat.S_ISFIFO(os.stat(fifo).st_mode)
