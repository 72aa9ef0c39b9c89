"""The command line: a thin layer over :mod:`dtnmpc_cli.pipeline`.

This is the only module that prints or imports typer. It parses the command
line, calls one library function, renders the result, and translates our
errors into messages and exit codes: 0 success, 1 a valid plant whose
analysis or run fails, 2 bad input or a bad command line.
"""

from __future__ import annotations

import enum
import os
import sys
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console

__all__ = ["app", "main"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode="rich",
    help=("dtnmpc: discrete-time nonlinear MPC and feedback-linearisation control from one "
          "plain TOML plant file.\n\n"
          "Example: [bold]dtnmpc simulate plants/pendulum.toml --controller both[/]"),
    context_settings={"help_option_names": ["-h", "--help"]},
)

stdout = Console(highlight=False, soft_wrap=False)
stderr = Console(stderr=True, highlight=False)


class Controller(str, enum.Enum):
    dtnmpc = "dtnmpc"
    flc = "flc"
    both = "both"


def _fail(message: str, code: int) -> "typer.Exit":
    stderr.print(f"[bold red]error:[/] {message}", markup=True, highlight=False, soft_wrap=True)
    return typer.Exit(code)


def _run(fn):
    """Call ``fn`` and translate our errors into messages and exit codes."""
    from .errors import AnalysisError, DtnmpcError, SpecError
    try:
        return fn()
    except SpecError as exc:
        raise _fail(_escape(exc.format()), EXIT_BAD_INPUT) from None
    except AnalysisError as exc:
        raise _fail(_escape(str(exc)), EXIT_FAILED) from None
    except DtnmpcError as exc:
        raise _fail(_escape(str(exc)), EXIT_FAILED) from None
    except KeyboardInterrupt:
        raise _fail("interrupted", 130) from None
    except (typer.Exit, typer.Abort, SystemExit):
        raise
    except Exception as exc:  # the edge: no traceback for users unless asked
        if os.environ.get("DTNMPC_DEBUG"):
            raise
        raise _fail(f"internal error: {type(exc).__name__}: {_escape(str(exc))} "
                    "(set DTNMPC_DEBUG=1 for a traceback, and please report it)", EXIT_FAILED) from None


def _escape(text: str) -> str:
    from rich.markup import escape
    return escape(text)


def _print_json(doc: dict) -> None:
    from .report import dumps
    sys.stdout.write(dumps(doc) + "\n")
    sys.stdout.flush()


def _warn(warnings) -> None:
    for w in warnings:
        stderr.print(f"[yellow]warning:[/] {_escape(w)}", soft_wrap=True)


PLANT_ARG = typer.Argument(..., metavar="PLANT.toml", help="The plant file (TOML).",
                           show_default=False)


@app.command(epilog="Example: dtnmpc check plants/pendulum.toml   |   "
                    "dtnmpc check plants/flexible_joint.toml --json")
def check(plant: Path = PLANT_ARG,
          json_out: bool = typer.Option(False, "--json", help="Print the JSON document only.")):
    """Validate a plant file and analyse it symbolically.

    Prints the Lie derivatives, relative degree, decoupling term and where it
    vanishes, the Lie brackets, controllability and involutivity, the
    feedback-linearising transformation and both controller designs with the
    eigenvalues of each closed loop at the reference. Exits 1 when the plant
    is valid but not controllable or its relative degree is not defined.
    """
    from .pipeline import check_plant

    def go():
        result = check_plant(plant)
        if json_out:
            _print_json(_report().check_json(result))
            _warn(result.warnings)
        else:
            for part in _report().check_renderables(result):
                stdout.print(part)
        if result.failure is not None:
            if json_out:
                stderr.print(f"[red]failed:[/] {_escape(result.failure)}", soft_wrap=True)
            raise typer.Exit(EXIT_FAILED)
    _run(go)


def _ensure_out(folder: Path) -> None:
    """Refuse an unusable --out before any work; the folder is created when writing."""
    from .files import check_out_dir
    check_out_dir(folder)


def _report():
    from . import report
    return report


@app.command(epilog="Example: dtnmpc simulate plants/pendulum.toml --controller both --out results/")
def simulate(plant: Path = PLANT_ARG,
             controller: Controller = typer.Option(Controller.both, "--controller", "-c",
                                                   help="Which controller(s) to run."),
             t_final: Optional[float] = typer.Option(None, "--t-final", help="Override simulation.t_final, s."),
             dt: Optional[float] = typer.Option(None, "--dt", help="Override simulation.dt, s (also enters T_hat)."),
             integrator: Optional[str] = typer.Option(
                 None, "--integrator", help="Override simulation.integrator: backward-euler, rk45 or radau."),
             json_out: bool = typer.Option(False, "--json", help="Print the JSON document only."),
             out: Optional[Path] = typer.Option(None, "--out", help="Write trajectories (CSV) and metrics (CSV, JSON) here."),
             require_settled: bool = typer.Option(
                 False, "--require-settled", help="Exit 1 when a run does not settle (settling time not defined).")):
    """Design the controllers and simulate them in closed loop.

    Prints the metrics of each controller side by side. A run that ends
    singular or diverged is reported with its status and message, and the
    command exits 1.
    """
    from .errors import SpecError
    from .pipeline import simulate_plant

    def go():
        if integrator is not None and integrator not in ("backward-euler", "rk45", "radau"):
            raise SpecError(f"--integrator {integrator!r} is not one of backward-euler, rk45, radau")
        if out is not None:
            _ensure_out(out)
        with stderr.status("simulating ..."):
            result = simulate_plant(plant, controller.value, t_final=t_final, dt=dt, integrator=integrator)
        rep = _report()
        if json_out:
            _print_json(rep.simulate_json(result))
            _warn(result.warnings)
        else:
            for part in rep.simulate_renderables(result):
                stdout.print(part)
        if out is not None:
            for path in rep.write_simulation_outputs(result, out):
                stderr.print(f"wrote {path}")
        if result.failed:
            raise typer.Exit(EXIT_FAILED)
        unsettled = [r.controller for r in result.runs if r.metrics.settling_time_s is None]
        if require_settled and unsettled:
            stderr.print(f"[red]not settled:[/] {', '.join(unsettled)} (--require-settled)", soft_wrap=True)
            raise typer.Exit(EXIT_FAILED)
    _run(go)


@app.command(epilog="Example: dtnmpc report plants/pendulum.toml --out pendulum-report --format png,pdf,csv,json,md")
def report(plant: Path = PLANT_ARG,
           controller: Controller = typer.Option(Controller.both, "--controller", "-c",
                                                 help="Which controller(s) to run."),
           out: Optional[Path] = typer.Option(None, "--out",
                                              help="Output folder (default: NAME-report, after the plant)."),
           formats: str = typer.Option("png,csv,json,md", "--format",
                                       help="Comma-separated: png, svg, pdf, csv, json, md."),
           t_final: Optional[float] = typer.Option(None, "--t-final", help="Override simulation.t_final, s."),
           dt: Optional[float] = typer.Option(None, "--dt", help="Override simulation.dt, s.")):
    """Simulate and write a report: figures in the paper's layout, CSV, JSON, Markdown.

    Writes the output/reference and input figure (2 % band shaded, legend with
    settling time, overshoot and max |u|), a figure of all states, one CSV
    trajectory per controller, the metrics as CSV and JSON, and a Markdown
    summary that embeds the figures. Prints the paths it wrote.
    """
    from .pipeline import simulate_plant

    def go():
        from .pipeline import load_plant
        rep = _report()
        fmts = rep.parse_formats(formats)
        p = load_plant(plant)
        folder = out if out is not None else Path(f"{p.name}-report")
        _ensure_out(folder)
        with stderr.status("simulating ..."):
            result = simulate_plant(p, controller.value, t_final=t_final, dt=dt)
        with stderr.status("writing the report ..."):
            paths = rep.write_report(result, folder, fmts)
        for part in rep.simulate_renderables(result):
            stderr.print(part)
        for path in paths:
            stdout.print(str(path))
        if result.failed:
            raise typer.Exit(EXIT_FAILED)
    _run(go)


@app.command(epilog="Example: dtnmpc reproduce --out paper-figures")
def reproduce(out: Optional[Path] = typer.Option(None, "--out", help="Also write both examples' figures here."),
              json_out: bool = typer.Option(False, "--json", help="Print the JSON document only.")):
    """Run the paper's two examples and set Tables 2 and 4 beside the measured values.

    Each row shows the paper's value, the measured one, the difference and,
    where the difference is not small, why (computed in the same run).
    """
    from . import reproduce as repro

    def go():
        if out is not None:
            _ensure_out(out)
        with stderr.status("running the paper's examples ...") as status:
            tables = repro.reproduce(progress=lambda text: status.update(text))
        if json_out:
            _print_json(repro.reproduce_json(tables))
        else:
            for part in repro.reproduce_renderables(tables):
                stdout.print(part)
        if out is not None:
            rep = _report()
            with stderr.status("writing figures ..."):
                for t in tables:
                    for path in rep.write_report(t.simulation, out, ("png", "md")):
                        stderr.print(f"wrote {path}")
    _run(go)


@app.command(epilog="Example: dtnmpc montecarlo plants/pendulum.toml --samples 1000 --vary m=20% "
                    "--vary l=0.95:1.01 --seed 1 --out mc/")
def montecarlo(plant: Path = PLANT_ARG,
               samples: Optional[int] = typer.Option(None, "--samples", "-n",
                                                     help="Number of scenarios (default: montecarlo.samples)."),
               seed: Optional[int] = typer.Option(None, "--seed", help="Random seed (default: montecarlo.seed or 0)."),
               vary: List[str] = typer.Option([], "--vary", metavar="NAME=SPEC",
                                              help="Vary a parameter: m=10% (uniform +-10 %), m=0.09:0.12 "
                                                   "(uniform bounds), m=normal:0.104:0.005. Repeatable."),
               controller: Controller = typer.Option(Controller.both, "--controller", "-c",
                                                     help="Which controller(s) to run."),
               workers: int = typer.Option(1, "--workers", help="Local worker processes."),
               scheduler: Optional[str] = typer.Option(None, "--scheduler",
                                                       help="Address of a running Dask scheduler, tcp://HOST:8786."),
               chunk_size: int = typer.Option(2000, "--chunk-size", help="Scenarios per chunk of work."),
               t_final: Optional[float] = typer.Option(None, "--t-final", help="Override simulation.t_final, s."),
               dt: Optional[float] = typer.Option(None, "--dt", help="Override simulation.dt, s."),
               json_out: bool = typer.Option(False, "--json", help="Print the JSON document only."),
               out: Optional[Path] = typer.Option(None, "--out",
                                                  help="Write every scenario (CSV), the JSON and a figure here.")):
    """Robustness under uncertain plant parameters: many closed-loop runs.

    The controllers keep the nominal model; each scenario's plant draws the
    varied parameters (derived ones follow). Prints p5 / p50 / p95 of every
    metric per controller and the share of runs that settled, did not settle,
    or failed. The same seed gives the same numbers whatever the chunk size or
    the number of workers.
    """
    from .montecarlo import montecarlo_json, study

    def go():
        if out is not None:
            _ensure_out(out)
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
        with Progress(TextColumn("montecarlo"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                      TimeRemainingColumn(), console=stderr, transient=True) as bar:
            task = bar.add_task("runs", total=1.0)
            result = study(plant, samples=samples, seed=seed, vary=vary, controller=controller.value,
                           workers=workers, scheduler=scheduler, chunk_size=chunk_size, t_final=t_final,
                           dt=dt, progress=lambda f: bar.update(task, completed=f))
        rep = _report()
        if json_out:
            _print_json(montecarlo_json(result))
        else:
            for part in rep.montecarlo_renderables(result):
                stdout.print(part)
        if out is not None:
            with stderr.status("writing ..."):
                for path in rep.write_montecarlo_outputs(result, out):
                    stderr.print(f"wrote {path}")
    _run(go)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
