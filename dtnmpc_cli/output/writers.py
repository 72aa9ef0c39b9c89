"""What each command writes into ``--out``: the sets of files, each written atomically.

Every command stages its set of files and publishes it whole
(:func:`~dtnmpc_cli.output.files.staged_folder`): a figure that cannot be
written leaves no CSV or JSON of its run behind. Every function returns the
paths it wrote, in order. Figures are imported on use (matplotlib is not
loaded by a command that writes none).

This layer only writes the results it is given: whatever must be run to make
them (the tuned loop's response, say) is run by the front door
(:mod:`dtnmpc_cli.pipeline`) first.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from .. import choices
from ..errors import SpecError, parameter
from .documents import basin_json, dumps, montecarlo_json, simulate_json, tune_json
from .files import atomic_file, atomic_write_bytes, atomic_write_text, staged_folder
from .tables import cells_csv, metrics_csv, scenario_rows, summary_markdown, trajectory_csv

if TYPE_CHECKING:  # annotations only: the output layer is given results, it never makes them
    from ..pipeline import SimulationResult
    from ..studies.basin import BasinResult
    from ..studies.montecarlo import MonteCarloResult
    from ..studies.tuning import TuneOutcome

__all__ = ["REPORT_FORMATS", "FIGURE_FORMATS", "parse_formats", "write_simulation_outputs", "write_report",
           "write_montecarlo_outputs", "write_scenarios_csv", "write_basin_outputs", "write_tune_outputs"]


def write_simulation_outputs(result: SimulationResult, out_dir, formats: Iterable[str] = ("csv", "json")
                             ) -> list[Path]:
    """Write trajectories (CSV) and metrics (CSV, JSON) into ``out_dir``; return the paths.

    The files are staged and published together (:func:`~dtnmpc_cli.output.files.staged_folder`).
    """
    with staged_folder(out_dir) as stage:
        names = _write_simulation_files(result, stage, formats)
    return [Path(out_dir) / n for n in names]


def _write_simulation_files(result: SimulationResult, folder: Path, formats: Iterable[str]) -> list[str]:
    formats = set(formats)
    names = []
    name = result.plant.name
    if "csv" in formats:
        for run in result.runs:
            names.append(atomic_write_text(folder / f"{name}_{run.controller}_trajectory.csv",
                                           trajectory_csv(run.trajectory, result.plant.output_names,
                                                          result.plant.input_names)).name)
        names.append(atomic_write_text(folder / f"{name}_metrics.csv", metrics_csv(result)).name)
    if "json" in formats:
        names.append(atomic_write_text(folder / f"{name}_metrics.json",
                                       dumps(simulate_json(result)) + "\n").name)
    return names


#: Formats ``dtnmpc report`` can write.
REPORT_FORMATS = choices.REPORT_FORMATS
#: The formats of ``report --format`` that are figures.
FIGURE_FORMATS = choices.FIGURE_FORMATS


def parse_formats(text: str) -> tuple[str, ...]:
    """Parse ``png,csv,...``; raise SpecError naming the valid choices."""
    items = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in items if f not in REPORT_FORMATS]
    if bad or not items:
        raise SpecError(f"{parameter('formats')} {text!r}: unknown format(s) {', '.join(bad) or '(none given)'}; "
                        f"choose from {','.join(REPORT_FORMATS)}")
    return tuple(dict.fromkeys(items))


def write_report(result: SimulationResult, out_dir, formats=("png", "csv", "json", "md")) -> list[Path]:
    """Write the figures, CSV, JSON and Markdown summary of ``dtnmpc report``.

    The files are staged and published together (:func:`~dtnmpc_cli.output.files.staged_folder`):
    an interrupted run leaves the folder as it was, and of two runs into one
    folder, one run's whole set stands.

    Returns
    -------
    list of pathlib.Path
        Every file written, in order.
    """
    with staged_folder(out_dir) as stage:
        names = _write_report_files(result, stage, tuple(formats))
    return [Path(out_dir) / n for n in names]


def _write_report_files(result: SimulationResult, out: Path, formats: tuple) -> list[str]:
    paths = _write_simulation_files(result, out, [f for f in formats if f in ("csv", "json")])
    name = result.plant.name
    figures: dict[str, str] = {}
    fig_formats = [f for f in FIGURE_FORMATS if f in formats]
    if fig_formats:
        from . import plotting  # start-up time: matplotlib only when figures are written
        for key, make in (("response", plotting.response_figure), ("states", plotting.states_figure)):
            for fmt in fig_formats:
                fname = f"{name}_{key}.{fmt}"
                paths.append(atomic_write_bytes(out / fname, plotting.figure_bytes(make(result), fmt)).name)
                if fmt in ("png", "svg") and key not in figures:
                    figures[key] = fname
    if "md" in formats:
        paths.append(atomic_write_text(out / f"{name}_summary.md", summary_markdown(result, figures)).name)
    return paths


def write_montecarlo_outputs(result: MonteCarloResult, out_dir) -> list[Path]:
    """Scenario CSV (streamed), the JSON document and the envelope/histogram figure."""
    from . import plotting  # start-up time: matplotlib only when figures are written
    name = result.plant.name
    with staged_folder(out_dir) as stage:
        names = [write_scenarios_csv(result, stage / f"{name}_montecarlo_scenarios.csv").name,
                 atomic_write_text(stage / f"{name}_montecarlo.json", dumps(montecarlo_json(result)) + "\n").name]
        fig = plotting.montecarlo_figure(result)
        names.append(atomic_write_bytes(stage / f"{name}_montecarlo.png", plotting.figure_bytes(fig, "png")).name)
    return [Path(out_dir) / n for n in names]


def write_scenarios_csv(result: MonteCarloResult, path) -> Path:
    """Write :func:`~dtnmpc_cli.output.tables.scenarios_csv` to ``path`` atomically, streaming (bounded memory).

    Raises
    ------
    SpecError
        When the file cannot be written.
    """
    with atomic_file(path, text=True) as fh:
        csv.writer(fh, lineterminator="\n").writerows(scenario_rows(result))
    return Path(path)


def write_basin_outputs(result: BasinResult, out_dir) -> list[Path]:
    """Write the cells CSV, the JSON document and the map figure (PNG), published together.

    Returns
    -------
    list of pathlib.Path
    """
    from .basin_plots import basin_figure_bytes  # start-up time: matplotlib only when figures are written
    name = result.plant.name
    with staged_folder(out_dir) as stage:
        names = [atomic_write_text(stage / f"{name}_basin_cells.csv", cells_csv(result)).name,
                 atomic_write_text(stage / f"{name}_basin.json", dumps(basin_json(result)) + "\n").name,
                 atomic_write_bytes(stage / f"{name}_basin.png", basin_figure_bytes(result, "png")).name]
    return [Path(out_dir) / n for n in names]


def write_tune_outputs(outcome: TuneOutcome, out_dir, response: SimulationResult | None = None) -> list[Path]:
    """What `tune` writes into its output folder: the Pareto figure, the tuned loop's response figure and the JSON.

    Parameters
    ----------
    outcome : TuneOutcome
    out_dir : path-like
    response : SimulationResult, optional
        The tuned loop's runs (:func:`~dtnmpc_cli.pipeline.simulate_tuned`); no response
        figure without them.

    Returns
    -------
    list of pathlib.Path
    """
    from . import plotting  # start-up time: matplotlib only when figures are written
    name = outcome.plant.name
    with staged_folder(out_dir) as stage:
        names = [atomic_write_bytes(stage / f"{name}-tune-pareto.png",
                                    plotting.figure_bytes(plotting.pareto_figure(outcome), "png")).name]
        if response is not None:
            names.append(atomic_write_bytes(stage / f"{name}-tune-response.png",
                                            plotting.figure_bytes(plotting.response_figure(response), "png")).name)
        names.append(atomic_write_text(stage / f"{name}-tune.json", dumps(tune_json(outcome)) + "\n").name)
    return [Path(out_dir) / n for n in names]
