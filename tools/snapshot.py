"""Snapshot every document the commands write, to compare two versions of the code.

A restructure must not change what a user sees. This script runs every command on every
shipped plant and on the plants under ``tools/snapshot_plants`` (which cover the paths the
shipped ones do not: three inputs, time-varying references, limits, disturbances, each
integrator, both Lie modes, each weighting) and keeps stdout, stderr, the exit code and every
file written. ``--compare A B`` then lists the documents that differ (PNGs by their pixels,
the version string ignored).

    python tools/snapshot.py OUT_DIR [--python PATH] [--jobs 2] [--only NAME]
    python tools/snapshot.py --compare BEFORE_DIR AFTER_DIR

Tags: check_json check_text simulate_json simulate_text simulate_rk45 simulate_radau report montecarlo
montecarlo_text basin basin_text export_c export_c_single export_py tune tune_text, and for the
global ones plants_json plants_text reproduce_json tune_specs tune_robust mc_vary basin_grid.
Compare a subset run (--only, --tags) against a full baseline with --compare A B --subset.
"""

from __future__ import annotations

import argparse
import difflib
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SHIPPED = sorted(p.stem for p in (ROOT / "dtnmpc_cli" / "plants").glob("*.toml"))
EXTRA = sorted(HERE.glob("snapshot_plants/*.toml"))

# (tag, arguments after the plant, whether it writes files into --out)
PER_PLANT = [
    ("check_json", ["check", "{p}", "--json"], False),
    ("check_text", ["check", "{p}"], False),
    ("simulate_json", ["simulate", "{p}", "--json", "--out", "{o}"], True),
    ("simulate_text", ["simulate", "{p}"], False),
    ("simulate_rk45", ["simulate", "{p}", "--json", "--integrator", "rk45", "--t-final", "1"], False),
    ("simulate_radau", ["simulate", "{p}", "--json", "--integrator", "radau", "--t-final", "1"], False),
    ("report", ["report", "{p}", "--out", "{o}"], True),
    ("montecarlo", ["montecarlo", "{p}", "-n", "12", "--seed", "3", "--vary", "{v}", "--json", "--out", "{o}"],
     True),
    ("montecarlo_text", ["montecarlo", "{p}", "-n", "8", "--seed", "1", "--vary", "{v}"], False),
    ("basin", ["basin", "{p}", "--grid", "{g1}", "--grid", "{g2}", "--json", "--out", "{o}"], True),
    ("basin_text", ["basin", "{p}", "--grid", "{g1}"], False),
    ("export_c", ["export", "{p}", "--lang", "c", "--out", "{o}"], True),
    ("export_c_single", ["export", "{p}", "--lang", "c", "--precision", "single", "--out", "{o}"], True),
    ("export_py", ["export", "{p}", "--lang", "python", "--out", "{o}"], True),
    ("tune", ["tune", "{p}", "--budget", "24", "--json", "--out", "{o}", "--write", "{o}/tuned.toml"], True),
    ("tune_text", ["tune", "{p}", "--budget", "12", "--controller", "flc"], False),
]
GLOBAL = [
    ("plants_json", ["plants", "--json"]),
    ("plants_text", ["plants"]),
    ("reproduce_json", ["reproduce", "--json"]),
    ("tune_specs", ["tune", "pendulum", "--budget", "40", "--settling-time", "3", "--overshoot", "5",
                    "--json"]),
    ("tune_robust", ["tune", "pendulum", "--budget", "16", "--robust", "m=10%", "--samples", "4", "--json"]),
    ("mc_vary", ["montecarlo", "two_link_arm", "-n", "10", "--vary", "m1=5%", "--json"]),
    ("basin_grid", ["basin", "pendulum", "--grid", "theta=-3:3:7", "--grid", "omega=-2:2:5", "--json"]),
]

# budget so that a basin or tune on a big plant stays short
LIMITS = {"basin": 240, "basin_text": 240, "tune": 240, "tune_text": 240}


def _study_arguments(path: Path) -> dict:
    """A --vary of the file's first parameter and small grids on its first two states."""
    data = tomllib.loads(path.read_text())
    params = list(data.get("parameters", {}))
    states = data["model"]["states"]
    second = states[1] if len(states) > 1 else states[0]
    return {"v": f"{params[0]}=10%" if params else "nothing=10%",
            "g1": f"{states[0]}=-1:1:5", "g2": f"{second}=-0.5:0.5:4"}


def _jobs(out: Path, only: str | None):
    plants = [(name, name, ROOT / "dtnmpc_cli" / "plants" / f"{name}.toml") for name in SHIPPED]
    plants += [(p.stem, str(p), p) for p in EXTRA]
    for label, ref, path in plants:
        if only and only not in label:
            continue
        extra = _study_arguments(path)
        for tag, args, writes in PER_PLANT:
            d = out / label / tag
            yield d, [a.format(p=ref, o=str(d / "files"), **extra) for a in args], writes, LIMITS.get(tag, 300)
    if not only:
        for tag, args in GLOBAL:
            yield out / "_global" / tag, args, False, 300


def _run(job, python: str) -> str:
    d, args, writes, limit = job
    d.mkdir(parents=True, exist_ok=True)
    if writes:
        (d / "files").mkdir(exist_ok=True)
    # this tree's package, whatever is installed
    env = dict(os.environ, COLUMNS="100", NO_COLOR="1", TERM="dumb", PYTHONPATH=str(ROOT))
    try:
        p = subprocess.run([python, "-m", "dtnmpc_cli", *args], capture_output=True, text=True, timeout=limit, env=env,
                           cwd=str(ROOT), stdin=subprocess.DEVNULL)
        (d / "stdout").write_text(p.stdout)
        (d / "stderr").write_text(p.stderr)
        (d / "rc").write_text(f"{p.returncode}\n")
        return f"{p.returncode} {' '.join(args)}"
    except subprocess.TimeoutExpired:
        (d / "rc").write_text("timeout\n")
        return f"timeout {' '.join(args)}"


_VERSION = re.compile(r"\b0\.\d+\.\d+(\.dev\d+)?\b")
_TMP = re.compile(r"/tmp/[^\s\"']*")


def _text(path: Path, root: Path) -> str:
    s = path.read_text(errors="replace")
    s = s.replace(str(root), "<snap>")
    return _VERSION.sub("<version>", s)


def _pixels(path: Path) -> str:
    import matplotlib.image as mpimg  # only for PNG comparison
    return hashlib.sha256(mpimg.imread(str(path)).tobytes()).hexdigest()


def compare(a: Path, b: Path, show: int = 20, subset: bool = False) -> int:
    fa = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    if subset:  # AFTER ran some plants and tags only: compare those runs
        ran = {rel.parts[:2] for rel in fb}
        fa = {rel for rel in fa if rel.parts[:2] in ran}
    differing = []
    for rel in sorted(fa | fb):
        if rel not in fa or rel not in fb:
            differing.append((rel, "only in " + ("after" if rel in fb else "before"), []))
            continue
        pa, pb = a / rel, b / rel
        if rel.suffix == ".png":
            if _pixels(pa) != _pixels(pb):
                differing.append((rel, "pixels differ", []))
            continue
        ta, tb = _text(pa, a), _text(pb, b)
        if ta != tb:
            diff = list(difflib.unified_diff(ta.splitlines(), tb.splitlines(), lineterm="", n=1))
            differing.append((rel, f"{len(diff)} diff lines", diff))
    for rel, why, diff in differing:
        print(f"DIFF {rel}: {why}")
        for line in diff[2:2 + show]:
            print("    " + line[:200])
    print(f"{len(fa | fb)} files compared, {len(differing)} differing")
    return 1 if differing else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", nargs="?")
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    ap.add_argument("--python", default=sys.executable,
                    help="the interpreter that runs this tree's dtnmpc_cli (python -m dtnmpc_cli)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", help="plants whose name contains this")
    ap.add_argument("--tags", help="comma-separated command tags (check_json, export_c, ...): only these")
    ap.add_argument("--subset", action="store_true", help="with --compare: only the runs AFTER holds")
    ap.add_argument("--show", type=int, default=20, help="diff lines shown per file")
    ns = ap.parse_args()
    if ns.compare:
        return compare(Path(ns.compare[0]), Path(ns.compare[1]), ns.show, ns.subset)
    if not ns.out:
        ap.error("OUT_DIR or --compare")
    out = Path(ns.out).resolve()
    if out.exists():
        shutil.rmtree(out)
    jobs = list(_jobs(out, ns.only))
    if ns.tags:
        keep = set(ns.tags.split(","))
        jobs = [j for j in jobs if j[0].name in keep]
    with ThreadPoolExecutor(ns.jobs) as pool:
        for i, line in enumerate(pool.map(lambda j: _run(j, ns.python), jobs), 1):
            print(f"[{i}/{len(jobs)}] {line}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
