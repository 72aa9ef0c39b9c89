"""Cost of one call of the exported C law against the compiled Python law.

Run: python benchmarks/bench_export.py [--calls N] [--plants pendulum,flexible_joint,...]

For each plant and controller, the C law is exported (`dtnmpc export`'s code
path), and a small generated driver, compiled with the same strict flags,
calls it N times (default 10^6) inside C over the states of the simulated
closed loop (the state and the previous sample, as a control loop sees
them), timed by C's clock(); the best of 5 repeats is kept. In the same run,
the law the simulator uses (CompiledLaw.function("math"), Python) and the
exported Python module are timed over the same states. Target: the C law at
most 200 ns per call for the pendulum and the flexible joint.

Square MIMO plants (``--mimo-plants``, default the two-link arm and the
quadruple tank): the time of `dtnmpc export --lang c`'s work (load, analyse,
design both laws, generate; in this process, first thing for the plant)
against the same for the single-input pendulum, and each C law's cost per
call against the law the simulator runs (compiled pieces + numeric assembly),
over the states of its own simulated loop, in the same run.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from dtnmpc_cli import codegen  # noqa: E402  (the package: export_laws, compile_c, load_*_laws)
from dtnmpc_cli.analysis import analyse  # noqa: E402
from dtnmpc_cli.output.files import write_export  # noqa: E402
from dtnmpc_cli.pipeline import design, export_plant, load_plant, resolve_controllers  # noqa: E402
from dtnmpc_cli.simulate import simulate  # noqa: E402

TARGET_NS = 200.0
TARGET_PLANTS = ("pendulum", "flexible_joint")

DRIVER = r'''
#include <stdio.h>
#include <time.h>
#include "%(P)s_controller.h"

static const double XS[%(K)d][%(P)s_NX] = {%(xs)s};
%(xps_decl)s

int main(void)
{
    const long calls = %(N)ld;
    double best = 1e300, acc = 0.0;
    int rep;
    for (rep = 0; rep < 5; ++rep) {
        long k;
        clock_t start = clock();
        for (k = 0; k < calls; ++k) {
            const int i = (int)(k %% %(K)d);
            double u[%(P)s_NU] = {0.0};
            %(call)s
            acc += u[0];
        }
        {
            const double ns = 1e9 * (double)(clock() - start) / CLOCKS_PER_SEC / (double)calls;
            if (ns < best) best = ns;
        }
    }
    printf("%%.3f %%.17g\n", best, acc);
    return 0;
}
'''


def c_ns_per_call(code: codegen.ExportedCode, controller: str, xs, xps, calls: int, folder: Path) -> float:
    write_export(code, folder)
    prefix = code.prefix
    rows = lambda arr: ",".join("{" + ",".join(repr(float(v)) for v in row) + "}" for row in arr)  # noqa: E731
    if controller == "dtnmpc":
        call = f"acc += {prefix}_dtnmpc(0.01 * (double)i, XS[i], XPS[i], {prefix}_U_D, u);"
    else:
        call = f"acc += {prefix}_flc(0.01 * (double)i, XS[i], u);"
    driver = folder / f"bench_{controller}.c"
    xps_decl = (f"static const double XPS[{len(xs)}][{prefix}_NX] = {{{rows(xps)}}};"
                if controller == "dtnmpc" else "")
    driver.write_text(DRIVER % {"P": prefix, "K": len(xs), "xs": rows(xs), "xps_decl": xps_decl,
                                "N": calls, "call": call})
    exe = folder / f"bench_{controller}"
    cc = codegen.find_c_compiler()
    cmd = [cc, *codegen.STRICT_CFLAGS, "-o", str(exe), str(driver), str(folder / f"{prefix}_controller.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[:2000]}")
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    return float(out[0])


def py_ns_per_call(fn, samples, calls: int) -> float:
    best = float("inf")
    k = len(samples)
    for _ in range(3):
        start = time.perf_counter()
        for j in range(calls):
            fn(*samples[j % k])
        best = min(best, (time.perf_counter() - start) / calls * 1e9)
    return best


def mimo_rows(names, calls: int, python_calls: int, tmp: Path) -> None:
    """Export time and C against Python cost per call for square plants (pendulum: baseline)."""
    import numpy as np
    print("\nsquare MIMO plants: export time (load, analyse, design, generate) and cost per call")
    print(f"{'plant':24s} {'m':>2s} {'export s':>9s} {'law':7s} {'C ns/call':>10s} "
          f"{'simulator law ns/call':>22s} {'ratio':>7s}")
    for name in ["pendulum", *names]:
        path = ROOT / "dtnmpc_cli" / "plants" / f"{name}.toml"
        start = time.perf_counter()
        code = export_plant(path, "c")
        export_s = time.perf_counter() - start
        plant, plant_settings = load_plant(path)
        analysis = analyse(plant, plant_settings)
        for controller in resolve_controllers(plant_settings):
            law = design(analysis, controller)
            run = simulate(plant, law, t_final=min(float(plant_settings.simulation.t_final),
                                                   200 * float(plant_settings.simulation.dt)))
            xs, xps = run.x[1:], run.x[:-1]
            one = codegen.export_laws(plant, plant_settings, [law], "c")
            c_ns = c_ns_per_call(one, controller, xs, xps, calls, tmp / f"mimo_{name}_{controller}")
            ud = [float(v) for v in np.ravel(law.u_d)]
            samples = [(0.01 * i, *x, *xp, *ud) for i, (x, xp) in enumerate(zip(xs, xps))]
            py_ns = py_ns_per_call(law.function("math"), samples, python_calls)
            print(f"{name:24s} {plant.m:2d} {export_s:9.2f} {controller:7s} {c_ns:10.1f} "
                  f"{py_ns:22.1f} {py_ns / c_ns:6.0f}x")
        del code


def drift(name: str, tmp: Path) -> None:
    """Float law against the double law: along the double run, and in its own closed loop."""
    import numpy as np

    from dtnmpc_cli.metrics import compute_metrics
    plant, plant_settings = load_plant(ROOT / "dtnmpc_cli" / "plants" / f"{name}.toml")
    analysis = analyse(plant, plant_settings)
    for controller in resolve_controllers(plant_settings):
        law = design(analysis, controller)
        ref = simulate(plant, law)
        code = codegen.export_laws(plant, plant_settings, [law], "c", "single")
        folder = tmp / f"single_{name}_{controller}"
        write_export(code, folder)
        lib = codegen.compile_c(folder / f"{code.prefix}_controller.c", folder / "lib.so")
        call = codegen.load_c_laws(lib, code.prefix, plant.n, "single")[controller]
        dev = 0.0
        for k in range(1, len(ref.t) - 1):
            rc, (u,) = call(ref.t[k], list(ref.x[k]), list(ref.x[k - 1]), [law.u_d])
            dev = max(dev, abs(u - ref.u[k, 0]) if rc == 0 else float("inf"))
        peak = float(np.max(np.abs(ref.u[:-1])))
        form = codegen.law_form(law, plant_settings.x0)
        run = simulate(plant, codegen.ExternalLaw(law, call, form.dec_x0))
        run.v[:] = ref.v[:len(run.v)] if len(run.v) <= len(ref.v) else run.v  # v is internal to the C law
        m = min(len(run.y), len(ref.y))
        dy = float(np.max(np.abs(run.y[:m] - ref.y[:m])))
        ts = [compute_metrics(r).settling_time_s for r in (ref, run)]
        fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
        print(f"{name:16s} {controller:7s} {dev:15.3g} {dev / peak:10.2g} {dy:20.3g} "
              f"{fmt(ts[0]) + ' / ' + fmt(ts[1]):>26s}" + ("" if run.status == "ok" else f" ({run.status})"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=1_000_000)
    ap.add_argument("--python-calls", type=int, default=100_000)
    ap.add_argument("--plants", default="pendulum,flexible_joint,cart_pendulum,two_tank,tora")
    ap.add_argument("--mimo-plants", default="two_link_arm,quadruple_tank_minphase")
    args = ap.parse_args()
    if codegen.find_c_compiler() is None:
        raise SystemExit("no C compiler found (set CC)")
    failed = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.mimo_plants:
            mimo_rows(args.mimo_plants.split(","), args.calls, args.python_calls, Path(tmp))
        print(f"\n{'plant':16s} {'law':7s} {'C ns/call':>10s} {'compiled Python law':>20s} "
              f"{'exported .py':>13s} {'ratio':>7s}")
        for name in args.plants.split(","):
            plant, plant_settings = load_plant(ROOT / "dtnmpc_cli" / "plants" / f"{name}.toml")
            analysis = analyse(plant, plant_settings)
            for controller in resolve_controllers(plant_settings):
                law = design(analysis, controller)
                run = simulate(plant, law)
                xs = run.x[1:]
                xps = run.x[:-1]
                code = codegen.export_laws(plant, plant_settings, [law], "c")
                folder = Path(tmp) / f"{name}_{controller}"
                c_ns = c_ns_per_call(code, controller, xs, xps, args.calls, folder)
                fn = law.function("math")
                samples = [(0.01 * i, *x, *xp, law.u_d) for i, (x, xp) in enumerate(zip(xs, xps))]
                py_ns = py_ns_per_call(fn, samples, args.python_calls)
                py_code = codegen.export_laws(plant, plant_settings, [law], "python")
                write_export(py_code, folder)
                mod = codegen.load_python_laws(folder / f"{code.prefix}_controller.py", code.prefix)
                raw = getattr(mod["_module"], f"{code.prefix}_{controller}")
                if controller == "dtnmpc":
                    psamples = [(0.01 * i, x, xp, (law.u_d,)) for i, (x, xp) in enumerate(zip(xs, xps))]
                else:
                    psamples = [(0.01 * i, x) for i, x in enumerate(xs)]
                psamples = [(s[0], *[list(map(float, a)) if hasattr(a, "__len__") else a for a in s[1:]])
                            for s in psamples]
                mod_ns = py_ns_per_call(raw, psamples, args.python_calls)
                print(f"{name:16s} {controller:7s} {c_ns:10.1f} {py_ns:20.1f} {mod_ns:13.1f} "
                      f"{py_ns / c_ns:6.0f}x")
                if name in TARGET_PLANTS and c_ns > TARGET_NS:
                    failed.append(f"{name} {controller}: {c_ns:.1f} ns")
        print("\nsingle precision (--precision single) against double, shipped plants:")
        print(f"{'plant':16s} {'law':7s} {'max|du| on run':>15s} {'of max|u|':>10s} "
              f"{'closed loop max|dy|':>20s} {'settling s (double/float)':>26s}")
        for name in args.plants.split(","):
            drift(name, Path(tmp))
    print(f"target: C law <= {TARGET_NS:g} ns per call for {', '.join(TARGET_PLANTS)}: "
          + ("met" if not failed else "NOT met (" + "; ".join(failed) + ")"))
    if failed:
        sys.exit(1)


if __name__ == "__main__":
    main()
