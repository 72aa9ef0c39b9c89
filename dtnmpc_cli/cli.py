"""The command line: a thin layer over :mod:`dtnmpc_cli.pipeline`.

This is the only module that prints or imports typer. It parses the command
line, calls one library function, renders the result, and translates our
errors into messages and exit codes: 0 success, 1 a valid plant whose
analysis or run fails, 2 bad input or a bad command line.

Output conventions, the same for every command: stdout carries the command's
result (its table, or with ``--json`` the JSON document and nothing else);
warnings and progress go to stderr. Files written are listed one path per
line, exactly as written (never wrapped, nothing else on the line): on stdout,
or on stderr when ``--json`` holds stdout. ``report``'s result is its files,
so its stdout is exactly that list and its table goes to stderr. Text from the
plant file or the command line is printed literally (never read as markup).

Start-up: importing this module loads typer and the word lists the options
offer, :mod:`dtnmpc_cli.choices` and the controller registry (neither loads
sympy, numpy or pydantic); each command imports the library modules it runs in
its own body, so ``--help`` and the other commands never pay for them.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Optional

import typer

from .choices import ANY_WEIGHTING, INTEGRATORS, REPORT_FORMATS, WEIGHTINGS, Language, Precision, words
from .controllers import EVERY_CONTROLLER, controller_names
from .errors import DtnmpcError, SpecError, name_parameters
from .terminal import ProgressBar as _ProgressBar
from .terminal import escape as _escape
from .terminal import print_json as _print_json
from .terminal import print_paths as _print_paths
from .terminal import stderr, stdout

__all__ = ["app", "main", "check", "simulate", "report", "reproduce", "montecarlo", "export", "basin", "plants",
           "tune", "Terminated"]

if TYPE_CHECKING:  # a type checker sees text; typer, at run time, the choices themselves
    ControllerChoice = str
    WeightingChoice = str
else:
    # ``--controller``: a registered law's name, or every one the plant file configures
    ControllerChoice = Literal[(*controller_names(), EVERY_CONTROLLER)]
    # ``tune --weighting``: a DT-NMPC weighting, or any of them
    WeightingChoice = Literal[(*WEIGHTINGS, ANY_WEIGHTING)]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

#: The flag of each library parameter a message may name (:func:`dtnmpc_cli.errors.parameter`):
#: the library speaks of parameters, the command line of its flags.
FLAGS = {"samples": "--samples", "seed": "--seed", "vary": "--vary", "workers": "--workers",
         "scheduler": "--scheduler", "memory_budget_gib": "--memory-budget", "t_final": "--t-final", "dt": "--dt",
         "controller": "--controller", "grid": "--grid", "out_dir": "--out", "formats": "--format",
         "budget": "--budget", "robust": "--robust", "settling_time_s": "--settling-time",
         "overshoot_pct": "--overshoot", "u_max_abs": "--u-max", "lang": "--lang",
         "precision": "--precision", "weighting": "--weighting", "validate": "--validate",
         "max_minutes": "--max-minutes", "verify_integrator": "--verify-integrator", "write": "--write",
         "set": "--set"}


def _flags(text: str) -> str:
    """A library message with each parameter it names shown as its flag."""
    return name_parameters(text, FLAGS)


#: The typer application: ``dtnmpc`` and ``python -m dtnmpc_cli`` run it.
app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode="rich",
    help=("dtnmpc: discrete-time nonlinear MPC and feedback-linearisation control from one "
          "plain TOML plant file.\n\n"
          "Example: [bold]dtnmpc simulate pendulum --controller both[/]\n\n"
          "Exit codes: [bold]0[/] done; [bold]1[/] the plant or a run failed (check: not controllable, "
          "relative degree not defined, or a reference the laws cannot hold; with --strict any verdict "
          "but ok; simulate/report: a run did not end ok; tune: a spec not met); [bold]2[/] bad input "
          "(the file, a key, a flag), nothing written."),
    context_settings={"help_option_names": ["-h", "--help"]},
)

def _version_callback(value: bool) -> None:
    if value:
        from . import __version__  # start-up time: importlib.metadata only for --version
        sys.stdout.write(f"dtnmpc {__version__}\n")
        raise typer.Exit(EXIT_OK)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", metavar="", is_eager=True, callback=_version_callback,
                                       help="Print the version and exit.")):
    """dtnmpc: discrete-time nonlinear MPC and feedback-linearisation control from one plain TOML plant file."""


def _fail(message: str, code: int) -> typer.Exit:
    stderr.print(f"[bold red]error:[/] {message}", markup=True, highlight=False, soft_wrap=True)
    return typer.Exit(code)


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that cleanup (staged output, temporary files) runs."""


def _on_sigterm(signum, frame):
    # the first one stops the work; one more while its cleanup runs (a second `kill`) is ignored,
    # so the cleanup finishes and nothing prints a traceback from inside it
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated()


#: Whether :func:`main` paused the garbage collector for start-up (see :func:`_end_startup`).
_collector_paused = False


def _end_startup() -> None:
    """Freeze the start-up heap and resume the garbage collector paused by :func:`main`.

    A command's imports (sympy, numpy, scipy, pydantic) leave about a million
    long-lived objects that no collection can free. Collected as they are
    built, and again at every full pass of the work that follows, they cost a
    ``check`` about a fifth of its time; frozen (``gc.freeze``) they are never
    scanned again, while everything the work allocates is collected as usual.
    Only the console entry point pauses the collector: a library caller's, a
    notebook's or a test's process is left as it is.
    """
    global _collector_paused
    if _collector_paused:
        _collector_paused = False
        gc.freeze()
        gc.enable()


def _run(fn):
    """Call ``fn`` and translate our errors into messages and exit codes.

    Python and numpy warnings are silenced here (unless DTNMPC_DEBUG is set):
    stderr carries our own messages only, never a library's warning or the
    generated source line it points at. SIGTERM is turned into an exception
    for the duration, so it cleans up as Ctrl-C does (exit 143).
    """
    _end_startup()  # the command's imports are done: its work begins
    on_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if on_main else None
    try:
        with warnings.catch_warnings():
            if not os.environ.get("DTNMPC_DEBUG"):
                warnings.simplefilter("ignore")
            return _translate_errors(fn)
    finally:
        if on_main:
            signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


def _translate_errors(fn):
    try:
        return fn()
    except SpecError as exc:
        raise _fail(_escape(exc.format(FLAGS)), EXIT_BAD_INPUT) from None
    except DtnmpcError as exc:  # AnalysisError and the rest: a valid file whose analysis or run fails
        raise _fail(_escape(_flags(str(exc))), EXIT_FAILED) from None
    except KeyboardInterrupt:
        raise _fail("interrupted", 130) from None
    except Terminated:
        raise _fail("terminated", 143) from None
    except (typer.Exit, typer.Abort, SystemExit):
        raise
    except Exception as exc:  # the edge: no traceback for users unless asked
        if os.environ.get("DTNMPC_DEBUG"):
            raise
        raise _fail(f"internal error: {type(exc).__name__}: {_escape(str(exc))} "
                    "(set DTNMPC_DEBUG=1 for a traceback, and please report it)", EXIT_FAILED) from None


def _warn(messages) -> None:
    """Warnings, always on stderr."""
    for w in messages:
        stderr.print(f"[yellow]warning:[/] {_escape(_flags(w))}", soft_wrap=True)


def _resolve_plant(value: Optional[Path]) -> Optional[Path]:
    if value is None:
        return None
    # start-up time: imported when the command runs
    from .output.files import protect_input
    from .plants import resolve_plant_path
    path = resolve_plant_path(value)
    protect_input(path)  # no output of the run may replace the file it reads
    return path


#: ``--set KEY=VALUE``, on every command that runs loops.
SET_OPT = typer.Option([], "--set", metavar="KEY=VALUE",
                       help="Replace a plant-file key for this run, validated as the file is "
                            "(controllers.dtnmpc.lambda=0.01, simulation.x0=[0.5, 0]). Repeatable.")
#: ``--integrator``, on every command that runs loops.
INTEGRATOR_OPT = typer.Option(None, "--integrator", help=f"Override simulation.integrator: {words(INTEGRATORS)}.")


def _overrides(sets: list[str], **keys) -> dict:
    """The file keys a run replaces: its ``--set`` items, then the options that set file keys
    (``simulation.dt=...``, given as keyword ``simulation_dt``; None: not given)."""
    # start-up time: imported when the command runs
    from .setup import parse_set
    overrides = dict(parse_set(item) for item in sets)
    overrides.update({k.replace("_", ".", 1): v for k, v in keys.items() if v is not None})
    if overrides.get("simulation.integrator") not in (None, *INTEGRATORS):
        raise SpecError(f"--integrator {overrides['simulation.integrator']!r} is not one of {', '.join(INTEGRATORS)}")
    return overrides


def _with_sets(plant: Path, sets: list[str], **keys):
    """The plant file, or, with keys to replace (:func:`_overrides`), the plant and its settings with
    those keys replaced."""
    overrides = _overrides(sets, **keys)
    if not overrides:
        return plant
    # start-up time: imported when the command runs
    from .pipeline import load_plant, with_overrides
    loaded = load_plant(plant)  # a bad file is the file's error
    try:
        return with_overrides(loaded.settings, overrides)
    except SpecError as exc:  # a bad value given on the command line is the command line's
        given = ", ".join(f"{k}={v!r}" for k, v in overrides.items())
        raise SpecError(f"{exc.message} (from the command line: {given})", key=exc.key) from None


PLANT_ARG = typer.Argument(..., metavar="PLANT", callback=_resolve_plant, show_default=False,
                           help="The plant file (TOML), or a shipped plant's name (see `dtnmpc plants`).")


@app.command(epilog="Example: dtnmpc check pendulum   |   "
                    "dtnmpc check flexible_joint --json")
def check(plant: Path = PLANT_ARG,
          json_out: bool = typer.Option(False, "--json", metavar="", help="Print the JSON document only."),
          strict: bool = typer.Option(False, "--strict", metavar="",
                                      help="Exit 1 unless the verdict is ok (stable as sampled, every law).")):
    """Validate a plant file and analyse it symbolically.

    Prints the Lie derivatives, relative degree, decoupling term and where it
    vanishes, the Lie brackets, controllability and involutivity, the
    feedback-linearising transformation and both controller designs with the
    eigenvalues of each closed loop at the reference.

    Exit codes: 0 the laws were designed (whatever the verdict, unless
    --strict); 1 the plant is valid but not controllable, its relative degree
    is not defined, or the laws cannot hold the reference (verdict failed), and
    with --strict also a verdict other than ok (unstable, undecided, not
    computed); 2 bad input.
    """
    # start-up time: imported when the command runs
    from .pipeline import check_plant

    def go():
        result = check_plant(plant)
        if json_out:
            # start-up time: imported when the command runs
            from .output.documents import check_json
            _print_json(check_json(result))
        else:
            # start-up time: imported when the command runs
            from .output.console import check_renderables
            for part in check_renderables(result):
                stdout.print(part)
        _warn(result.warnings)
        if result.failure is not None:
            if json_out:
                stderr.print(f"[red]failed:[/] {_escape(result.failure)}", soft_wrap=True)
            raise typer.Exit(EXIT_FAILED)
        if strict:
            # start-up time: imported when the command runs
            from .output.documents import check_verdict
            level, text = check_verdict(result)
            if level != "ok":
                stderr.print(f"[red]verdict {level} (--strict):[/] {_escape(text)}", soft_wrap=True)
                raise typer.Exit(EXIT_FAILED)
    _run(go)


class _refusal:
    """Around the simulation of a valid file: a failure of the analysis or of the set-up
    (exit 1) names the file on stderr and, with ``--json``, still prints one JSON document
    on stdout, ``{"plant": NAME, "results": [], "warnings": [], "failure": WHY}``."""

    def __init__(self, plant, doing: str, json_out: bool):
        self.plant, self.doing, self.json_out = plant, doing, json_out

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if exc is None or not isinstance(exc, DtnmpcError) or isinstance(exc, SpecError):
            return False
        why = getattr(exc, "failure", None) or str(exc)
        if self.json_out:
            _print_json({"plant": self.plant.name, "results": [], "warnings": [], "failure": why})
        raise _fail(_escape(f"{self.plant.file}: {self.doing}: {why}"), EXIT_FAILED) from None


def _ensure_out(folder: Path) -> None:
    """Refuse an unusable --out before any work; the folder is created when writing."""
    # start-up time: imported when the command runs
    from .output.files import check_out_dir
    check_out_dir(folder)


@app.command(epilog="Example: dtnmpc simulate pendulum --controller both --out results/")
def simulate(plant: Path = PLANT_ARG,
             controller: ControllerChoice = typer.Option(EVERY_CONTROLLER, "--controller", "-c",
                                                   help="Which controller(s) to run."),
             t_final: Optional[float] = typer.Option(None, "--t-final", help="Override simulation.t_final, s."),
             dt: Optional[float] = typer.Option(None, "--dt", help="Override simulation.dt, s (also enters T_hat)."),
             integrator: Optional[str] = INTEGRATOR_OPT,
             sets: list[str] = SET_OPT,
             json_out: bool = typer.Option(False, "--json", metavar="", help="Print the JSON document only."),
             out: Optional[Path] = typer.Option(None, "--out", help="Write trajectories (CSV) and metrics (CSV, JSON) here."),
             require_settled: bool = typer.Option(
                 False, "--require-settled", metavar="", help="Exit 1 when a run does not settle (settling time not defined).")):
    """Design the controllers and simulate them in closed loop.

    Prints the metrics of each controller side by side. A run that ends
    singular or diverged is reported with its status and message, and the
    command exits 1.
    """
    # start-up time: imported when the command runs
    from .pipeline import check_overrides, simulate_plant
    from .setup import loaded_plant

    def go():
        if integrator is not None and integrator not in INTEGRATORS:
            raise SpecError(f"--integrator {integrator!r} is not one of {', '.join(INTEGRATORS)}")
        if out is not None:
            _ensure_out(out)
        p = loaded_plant(_with_sets(plant, sets))
        check_overrides(p.settings, t_final, dt)
        with _refusal(p.plant, "cannot simulate", json_out):
            with stderr.status("simulating ..."):
                result = simulate_plant(p, controller, t_final=t_final, dt=dt, integrator=integrator)
        if json_out:
            # start-up time: imported when the command runs
            from .output.documents import simulate_json
            _print_json(simulate_json(result))
        else:
            # start-up time: imported when the command runs
            from .output.console import simulate_renderables
            for part in simulate_renderables(result):
                stdout.print(part)
        _warn(result.warnings)
        if out is not None:
            # start-up time: imported when the command runs
            from .output.writers import write_simulation_outputs
            _print_paths(write_simulation_outputs(result, out), to_stderr=json_out)
        if result.failed:
            raise typer.Exit(EXIT_FAILED)
        unsettled = [r.controller for r in result.runs if not r.settled]
        if require_settled and unsettled:
            stderr.print(f"[red]not settled:[/] {', '.join(unsettled)} (--require-settled)", soft_wrap=True)
            raise typer.Exit(EXIT_FAILED)
    _run(go)


@app.command(epilog="Example: dtnmpc report pendulum --out pendulum-report --format png,pdf,csv,json,md")
def report(plant: Path = PLANT_ARG,
           controller: ControllerChoice = typer.Option(EVERY_CONTROLLER, "--controller", "-c",
                                                 help="Which controller(s) to run."),
           out: Optional[Path] = typer.Option(None, "--out",
                                              help="Output folder (default: NAME-report, after the plant)."),
           formats: str = typer.Option("png,csv,json,md", "--format",
                                       help=f"Comma-separated: {', '.join(REPORT_FORMATS)}."),
           t_final: Optional[float] = typer.Option(None, "--t-final", help="Override simulation.t_final, s."),
           dt: Optional[float] = typer.Option(None, "--dt", help="Override simulation.dt, s."),
           integrator: Optional[str] = INTEGRATOR_OPT,
           sets: list[str] = SET_OPT):
    """Simulate and write a report: figures in the paper's layout, CSV, JSON, Markdown.

    Writes the output/reference and input figure (2 % band shaded, legend with
    settling time, overshoot and max |u|), a figure of all states, one CSV
    trajectory per controller, the metrics as CSV and JSON, and a Markdown
    summary that embeds the figures. Prints the paths it wrote.
    """
    # start-up time: imported when the command runs
    from .pipeline import check_overrides, simulate_plant
    from .setup import loaded_plant

    def go():
        # start-up time: imported when the command runs
        from .output.console import simulate_renderables
        from .output.writers import parse_formats, write_report
        fmts = parse_formats(formats)
        if out is not None:
            _ensure_out(out)
        p = loaded_plant(_with_sets(plant, sets, simulation_integrator=integrator))
        folder = out if out is not None else Path(f"{p.plant.name}-report")
        _ensure_out(folder)
        check_overrides(p.settings, t_final, dt)
        with _refusal(p.plant, "no report written", False):
            with stderr.status("simulating ..."):
                result = simulate_plant(p, controller, t_final=t_final, dt=dt)
        with stderr.status("writing the report ..."):
            paths = write_report(result, folder, fmts)
        for part in simulate_renderables(result, command="report"):
            stderr.print(part)
        _warn(result.warnings)
        _print_paths(paths)
        if result.failed:
            raise typer.Exit(EXIT_FAILED)
    _run(go)


@app.command(epilog="Example: dtnmpc reproduce --out paper-figures")
def reproduce(out: Optional[Path] = typer.Option(None, "--out", help="Also write both examples' figures here."),
              json_out: bool = typer.Option(False, "--json", metavar="", help="Print the JSON document only.")):
    """Run the paper's two examples and set Tables 2 and 4 beside the measured values.

    Each row shows the paper's value, the measured one, the difference and,
    where the difference is not small, why (computed in the same run).
    """
    # start-up time: imported when the command runs
    from . import reproduce as repro
    from .output.console import reproduce_renderables
    from .output.documents import reproduce_json
    from .output.writers import write_report

    def go():
        if out is not None:
            _ensure_out(out)
        with stderr.status("running the paper's examples ...") as status:
            tables = repro.reproduce(progress=lambda text: status.update(text))
        if json_out:
            _print_json(reproduce_json(tables))
        else:
            for part in reproduce_renderables(tables):
                stdout.print(part)
        if out is not None:
            with stderr.status("writing figures ..."):
                paths = [path for t in tables for path in write_report(t.simulation, out, ("png", "md"))]
            _print_paths(paths, to_stderr=json_out)
    _run(go)


@app.command(epilog="Example: dtnmpc montecarlo pendulum --samples 1000 --vary m=20% "
                    "--vary l=0.95:1.01 --seed 1 --out mc/")
def montecarlo(plant: Path = PLANT_ARG,
               samples: Optional[int] = typer.Option(None, "--samples", "-n",
                                                     help="Number of scenarios, at most 10000000 "
                                                          "(default: montecarlo.samples)."),
               seed: Optional[int] = typer.Option(None, "--seed", help="Random seed >= 0 (default: montecarlo.seed or 0)."),
               vary: list[str] = typer.Option([], "--vary", metavar="NAME=SPEC",
                                              help="Vary a parameter: m=10% (uniform +-10 %), m=0.09:0.12 "
                                                   "(uniform bounds), m=normal:0.104:0.005. Repeatable."),
               controller: ControllerChoice = typer.Option(EVERY_CONTROLLER, "--controller", "-c",
                                                     help="Which controller(s) to run."),
               workers: Optional[int] = typer.Option(None, "--workers",
                                                     help="Local worker processes (default: this process; "
                                                          "capped at the number of cores)."),
               scheduler: Optional[str] = typer.Option(None, "--scheduler",
                                                       help="Address of a running Dask scheduler, tcp://HOST:8786 "
                                                            "(not with --workers)."),
               chunk_size: int = typer.Option(2000, "--chunk-size",
                                              help="Largest number of scenarios per chunk of work."),
               memory_budget: float = typer.Option(2.0, "--memory-budget", metavar="GIB",
                                                   help="Refuse a study estimated to need more memory, GiB."),
               t_final: Optional[float] = typer.Option(None, "--t-final", help="Override simulation.t_final, s."),
               dt: Optional[float] = typer.Option(None, "--dt", help="Override simulation.dt, s."),
               integrator: Optional[str] = INTEGRATOR_OPT,
               sets: list[str] = SET_OPT,
               json_out: bool = typer.Option(False, "--json", metavar="", help="Print the JSON document only."),
               out: Optional[Path] = typer.Option(None, "--out",
                                                  help="Write every scenario (CSV), the JSON and a figure here.")):
    """Robustness under uncertain plant parameters: many closed-loop runs.

    The controllers keep the nominal model; each scenario's plant draws the
    varied parameters (derived ones follow). Prints p5 / p50 / p95 of every
    metric per controller over the runs that did not fail (with their number
    n) and the share of runs that settled, did not settle, or failed. The same
    seed gives the same numbers whatever the chunk size or the number of
    workers. Ctrl-C stops the workers and exits 130.
    """
    # start-up time: imported when the command runs
    from .output.console import montecarlo_renderables
    from .output.documents import montecarlo_json
    from .studies.montecarlo import study

    def go():
        if out is not None:
            _ensure_out(out)
        bar = _ProgressBar("montecarlo", "percent")
        try:
            result = study(_with_sets(plant, sets, simulation_integrator=integrator), samples=samples, seed=seed, vary=vary, controller=controller,
                           workers=workers, scheduler=scheduler, chunk_size=chunk_size, t_final=t_final,
                           dt=dt, progress=lambda f: bar.update(f, 1.0),
                           memory_budget_gib=memory_budget,
                           notice=lambda text: stderr.print(_escape(text), soft_wrap=True))
        except KeyboardInterrupt:
            # the workers are stopped; a further Ctrl-C must not break the exit with a traceback
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            raise
        finally:
            bar.stop()
        _warn(result.warnings)
        if json_out:
            _print_json(montecarlo_json(result))
        else:
            for part in montecarlo_renderables(result):
                stdout.print(part)
        if out is not None:
            with stderr.status("writing ..."):
                # start-up time: imported when the command runs
                from .output.writers import write_montecarlo_outputs
                paths = write_montecarlo_outputs(result, out)
            _print_paths(paths, to_stderr=json_out)
    _run(go)


@app.command(epilog="Example: dtnmpc export pendulum --lang c --out firmware/   |   "
                    "dtnmpc export flexible_joint --lang python")
def export(plant: Path = PLANT_ARG,
           lang: Language = typer.Option("c", "--lang", help="c (C99, <math.h> only) or python (math only)."),
           controller: ControllerChoice = typer.Option(EVERY_CONTROLLER, "--controller", "-c",
                                                 help="Which law(s) to export."),
           precision: Precision = typer.Option("double", "--precision",
                                               help="C arithmetic: double, or single (float) for a single-precision FPU."),
           out: Optional[Path] = typer.Option(None, "--out",
                                              help="Output folder (default: NAME-export, after the plant).")):
    """Export the designed laws as code for the target: P_controller.h/.c or P_controller.py.

    The code computes the same numbers as the simulator (the decoupling
    test, the discrete Lie derivatives' guards, the input limits and the
    reference are compiled in). Prints the paths it wrote. Exits 1 when the
    plant has no law to export (relative degree not defined).
    """
    # start-up time: imported when the command runs
    from .output.files import write_export
    from .pipeline import export_plant

    def go():
        if lang == "python" and precision == "single":
            raise SpecError("--precision single is for --lang c (Python floats are double)")
        # start-up time: imported when the command runs
        from .pipeline import load_plant
        p = load_plant(plant)
        folder = out if out is not None else Path(f"{p.plant.name}-export")
        _ensure_out(folder)
        code = export_plant(p, lang, controller, precision)
        _warn(code.warnings)
        _print_paths(write_export(code, folder))
    _run(go)


@app.command(epilog="Example: dtnmpc basin pendulum --grid theta=-pi:pi:101 "
                    "--grid omega=-8:8:101 --out basin/")
def basin(plant: Path = PLANT_ARG,
          grid: list[str] = typer.Option([], "--grid", metavar="STATE=LOW:HIGH:COUNT",
                                         help="Grid a state: theta=-pi:pi:101 (LOW/HIGH numbers or constant "
                                              "expressions such as pi/2; COUNT 2..1001). Once or twice."),
          controller: ControllerChoice = typer.Option(EVERY_CONTROLLER, "--controller", "-c",
                                                help="Which controller(s) to map."),
          t_final: Optional[float] = typer.Option(None, "--t-final", help="Override simulation.t_final, s."),
          dt: Optional[float] = typer.Option(None, "--dt", help="Override simulation.dt, s (also enters T_hat)."),
          integrator: Optional[str] = INTEGRATOR_OPT,
          sets: list[str] = SET_OPT,
          workers: Optional[int] = typer.Option(None, "--workers", help="Local worker processes (default: this process; not with --scheduler)."),
          scheduler: Optional[str] = typer.Option(None, "--scheduler",
                                                  help="Address of a running Dask scheduler, tcp://HOST:8786."),
          json_out: bool = typer.Option(False, "--json", metavar="", help="Print the JSON document only."),
          out: Optional[Path] = typer.Option(None, "--out",
                                             help="Write the map figure (PNG), every cell (CSV) and the JSON here.")):
    """Region of attraction: from which initial states does each controller settle?

    Grids one or two states (the others stay at the file's x0) and runs every
    cell in closed loop. Prints per controller the share of cells that
    settled, did not settle, or failed (with the failure words), and the
    settling-time percentiles over the settled cells. Exits 0 when the map
    was made, whatever share settled. The same map for any --workers.
    """
    # start-up time: imported when the command runs
    from .output.console import basin_renderables
    from .output.documents import basin_json
    from .studies.basin import basin_map

    def go():
        if out is not None:
            _ensure_out(out)
        bar = _ProgressBar("basin", "cells")
        try:
            source = _with_sets(plant, sets, simulation_dt=dt, simulation_integrator=integrator)
            result = basin_map(source, grid, controller, t_final=t_final, workers=workers,
                               scheduler=scheduler, progress=bar.update)
        finally:
            bar.stop()
        if json_out:
            _print_json(basin_json(result))
        else:
            for part in basin_renderables(result):
                stdout.print(part)
        _warn(result.warnings)
        if out is not None:
            with stderr.status("writing ..."):
                # start-up time: imported when the command runs
                from .output.writers import write_basin_outputs
                paths = write_basin_outputs(result, out)
            _print_paths(paths, to_stderr=json_out)
    _run(go)


@app.command(epilog="Example: dtnmpc plants   |   dtnmpc check pendulum")
def plants(json_out: bool = typer.Option(False, "--json", metavar="", help="Print the JSON document only.")):
    """List the shipped plants: the name to give any command, and what each shows.

    A shipped plant works by name from any folder (`dtnmpc check pendulum`,
    also `pendulum.toml` or `plants/pendulum.toml`); a file of that name in
    the current folder wins.
    """
    def go():
        # start-up time: imported when the command runs
        import tomllib

        # start-up time: imported when the command runs (the plant files only: no sympy to list them)
        from .plants import shipped_plants
        rows = []
        for name, path in shipped_plants().items():
            try:
                doc = tomllib.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                doc = {}
            rows.append({"name": name, "plant": doc.get("name", ""),
                         "description": str(doc.get("description", "")), "file": str(path)})
        if json_out:
            _print_json({"plants": rows})
            return
        # start-up time: imported when the command runs
        from rich.table import Table
        t = Table(title="shipped plants (dtnmpc check NAME)", title_justify="left")
        t.add_column("name", style="bold", no_wrap=True)
        t.add_column("description")
        for row in rows:
            t.add_row(_escape(row["name"]), _escape(row["description"]))
        stdout.print(t)
    _run(go)


@app.command(epilog="Example: dtnmpc tune flexible_joint --controller dtnmpc --settling-time 3 "
                    "--overshoot 0.5 --u-max 75 --write tuned.toml")
def tune(plant: Path = PLANT_ARG,
         controller: ControllerChoice = typer.Option(EVERY_CONTROLLER, "--controller", "-c",
                                               help="Which controller(s) to tune."),
         settling_time: Optional[float] = typer.Option(None, "--settling-time", help="Spec: settling time (2 % band) <= S, s."),
         overshoot: Optional[float] = typer.Option(None, "--overshoot", help="Spec: overshoot <= PCT, %."),
         u_max: Optional[float] = typer.Option(None, "--u-max", help="Spec: max |u| <= U."),
         weighting: Optional[WeightingChoice] = typer.Option(
             None, "--weighting", help="DT-NMPC weighting searched (default: the file's); any = all three."),
         robust: list[str] = typer.Option([], "--robust", metavar="NAME=SPEC",
                                          help="Robust tuning: vary a parameter (10%, 0.09:0.12, normal:MEAN:SD); "
                                               "the specs must hold at the 95th percentile. Repeatable."),
         samples: Optional[int] = typer.Option(None, "--samples", "-n", help="Drawn plants of --robust (default 20)."),
         seed: int = typer.Option(0, "--seed", help="Seed of the search design (and of --robust draws)."),
         budget: int = typer.Option(2000, "--budget", help="Candidate loops to simulate per controller."),
         verify_integrator: str = typer.Option(
             "rk45", "--verify-integrator",
             help=f"Accurate integrator the answer (and each Pareto point) is re-run with, {words(INTEGRATORS)}; "
                  "it must meet the specs there too."),
         validate: Optional[int] = typer.Option(
             None, "--validate", help="--robust: fresh plants the answer is validated on (default 1000); "
                                      "its p95 must meet the specs."),
         max_minutes: float = typer.Option(60.0, "--max-minutes",
                                           help="Refuse a search estimated longer than this, before it runs."),
         t_final: Optional[float] = typer.Option(None, "--t-final", help="Override simulation.t_final, s."),
         dt: Optional[float] = typer.Option(None, "--dt", help="Override simulation.dt, s (also enters T_hat)."),
         integrator: Optional[str] = INTEGRATOR_OPT,
         sets: list[str] = SET_OPT,
         json_out: bool = typer.Option(False, "--json", metavar="", help="Print the JSON document only."),
         out: Optional[Path] = typer.Option(None, "--out", help="Write the Pareto and tuned-response figures and the JSON here."),
         write: Optional[Path] = typer.Option(None, "--write", metavar="FILE",
                                              help="Write a copy of the plant file with the tuned table(s).")):
    """Search the controller tuning that meets the specs.

    Among the tunings that meet every given spec (a spec left out is not
    constrained) and whose sampled-data loop is stable at the reference, it
    returns the one with the least IAE (integral of |y - r|). The candidates
    run as lanes of one batch simulation: a seeded space-filling screen, then
    shrinking boxes around the best. Prints the best tuning beside the file's
    and a Pareto set (settling time against max |u| at the overshoot spec).
    Exits 1 when a requested controller has no tuning meeting every spec (the
    nearest point is printed, with the specs it misses).
    """

    def go():
        # start-up time: imported when the command runs
        from .loader import read_plant_text
        from .output.console import tune_renderables
        from .output.documents import tune_json
        from .output.files import atomic_write_text, check_write_target
        from .output.writers import write_tune_outputs
        from .pipeline import simulate_tuned
        from .studies.tuning import Specs, tune_plant, tuned_file_text
        specs = Specs(settling_time, overshoot, u_max)
        if budget < 1:
            raise SpecError(f"--budget must be at least 1, got {budget}")
        if samples is not None and samples < 1:
            raise SpecError(f"--samples must be at least 1, got {samples}")
        if write is not None:
            check_write_target(plant, write)
            if sets or t_final is not None or dt is not None or integrator is not None:
                raise SpecError("--write writes the plant file with the tuned tables only, so the run's --set, "
                                "--dt, --t-final or --integrator would not be in it and the file would not meet "
                                "the specs as tuned: put those changes into the plant file first, or leave out "
                                "--write")
        if out is not None:
            _ensure_out(out)
        text = read_plant_text(plant)
        keys = {"simulation_t_final": t_final, "simulation_dt": dt, "simulation_integrator": integrator}
        overrides = _overrides(sets, **keys)
        source = _with_sets(plant, sets, **keys)
        with stderr.status("tuning ..."):
            outcome = tune_plant(source, controller, specs, weighting=weighting, budget=budget, seed=seed,
                                 robust=robust, samples=samples, verify_integrator=verify_integrator,
                                 validate=validate, max_minutes=max_minutes)
        if json_out:
            _print_json(tune_json(outcome))
        else:
            for part in tune_renderables(outcome):
                stdout.print(part)
        _warn(outcome.warnings)
        written = []
        if out is not None:  # the figures first: a figure that fails leaves no tuned file behind
            with stderr.status("writing figures ..."):
                response = simulate_tuned(outcome, text, str(plant), overrides or None)
                written.extend(write_tune_outputs(outcome, out, response))
        if write is not None:
            written.insert(0, atomic_write_text(write, tuned_file_text(text, outcome.results, outcome.specs)))
        _print_paths(written, to_stderr=json_out)
        if not outcome.all_feasible:
            raise typer.Exit(EXIT_FAILED)
    _run(go)


def main() -> None:
    """Console-script entry point."""
    global _collector_paused
    # figures are rendered off-screen whatever backend the user's environment names
    os.environ.setdefault("MPLBACKEND", "Agg")
    # no collection during start-up: _run freezes what the imports built, then resumes it
    gc.disable()
    _collector_paused = True
    try:
        app()
    finally:
        _end_startup()


if __name__ == "__main__":  # pragma: no cover
    main()
