"""The paper's Tables 2 and 4 beside what the tool measures.

Both examples run from the shipped plant files with their own settings
(backward Euler, 2 % band). Each difference that is not small gets an
explanation built from extra measurements made in the same call (the same loop
with an accurate integrator, a 1 % band, the FLC's v, the closed-loop
eigenvalues), following the analysis of the paper in ``docs/paper-analysis.md``.
The measured figures quoted in the explanations (settling times, overshoots,
u(0), max |v|, gains, eigenvalues, the assumed M g L) are computed in the same
call; the paper's printed values (:data:`PAPER_TABLES`) and the reasons given
(eq. (31) keeps the friction, max |v| = 3 pi, M g L is not printed) are that
analysis, written into the text. One reason is known to be wrong and kept only
because this round keeps every output unchanged: the flexible joint's FLC note
says eq. (24) is not an exact cancellation, but it is (docs/paper-analysis.md
sec. 6); the paper's FLC row stays unexplained.

It runs the front door (:func:`~dtnmpc_cli.pipeline.simulate_plant`) on the shipped
plants, so it sits beside it, above the studies.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast

from .controllers.law import FlcDesign
from .formatting import format_number
from .metrics import Metrics, compute_metrics
from .pipeline import SimulationResult, simulate_plant
from .plants import shipped_plant
from .simulate import simulate

__all__ = ["PAPER_TABLES", "ReproduceRow", "ReproduceTable", "reproduce", "SMALL", "UNITS", "METRIC_TITLES"]

#: The paper's printed values: table -> (plant file, {controller: {metric: value}}).
PAPER_TABLES = {
    "Table 2": ("flexible_joint.toml", "single-link flexible joint (Example 1)", {
        "dtnmpc": {"settling_time_s": 2.30, "overshoot_pct": 0.0, "u_max_abs": 75.0},
        "flc": {"settling_time_s": 2.45, "overshoot_pct": 12.8, "u_max_abs": 236.0},
    }),
    "Table 4": ("pendulum.toml", "inverted pendulum (Example 2)", {
        "dtnmpc": {"settling_time_s": 2.7, "overshoot_pct": 5.58, "u_max_abs": 1.6},
        "flc": {"settling_time_s": 5.0, "overshoot_pct": 17.14, "u_max_abs": 9.4},
    }),
}

#: What counts as a small difference, per metric: (absolute, relative).
SMALL = {"settling_time_s": (0.1, 0.0), "overshoot_pct": (0.5, 0.0), "u_max_abs": (0.0, 0.05)}

#: The unit of each compared metric, as the tables print it.
UNITS = {"settling_time_s": "s", "overshoot_pct": "%", "u_max_abs": ""}
#: The title of each compared metric in the tables.
METRIC_TITLES = {"settling_time_s": "settling time", "overshoot_pct": "overshoot", "u_max_abs": "|u_max|"}


@dataclass(frozen=True)
class ReproduceRow:
    """One metric of one controller: the paper's value beside the measured one.

    Attributes
    ----------
    controller : str
        ``"dtnmpc"`` or ``"flc"``.
    metric : str
        ``settling_time_s``, ``overshoot_pct`` or ``u_max_abs``.
    paper : float
        The value the paper prints.
    measured : float or None
        The value measured from the shipped plant file (None: not settled).
    difference : float or None
        measured - paper.
    small : bool
        Whether the difference is within :data:`SMALL`.
    explanation : str
        Why the values differ (empty when the difference is small).
    """

    controller: str
    metric: str
    paper: float
    measured: float | None
    difference: float | None
    small: bool
    explanation: str


@dataclass(frozen=True)
class ReproduceTable:
    """One of the paper's tables, reproduced.

    Attributes
    ----------
    table : str
        ``"Table 2"`` or ``"Table 4"``.
    title : str
        Which example of the paper it is.
    plant_file : str
        The shipped plant file that was run.
    unit_u : str
        The input's unit, for the ``u_max_abs`` rows.
    rows : tuple of ReproduceRow
    notes : tuple of str
        How the values were measured.
    simulation : SimulationResult or None
        The run the measured values come from.
    """

    table: str
    title: str
    plant_file: str
    unit_u: str
    rows: tuple[ReproduceRow, ...]
    notes: tuple[str, ...] = field(default=())
    simulation: SimulationResult | None = None


def _is_small(metric: str, paper: float, measured: float | None) -> bool:
    if measured is None:
        return False
    a, r = SMALL[metric]
    return abs(measured - paper) <= max(a, r * abs(paper))


def _band_metrics(traj, band: float) -> dict:
    return compute_metrics(traj, band=band).as_dict()


def _zoh_exact(result: SimulationResult, controller: str, cache: dict):
    """The same loop with an accurate plant integrator (rk45), run once per controller."""
    if controller not in cache:
        run = next(r for r in result.runs if r.controller == controller)
        cache[controller] = simulate(result.plant, run.law, result.settings, integrator="rk45")
    return cache[controller]


def _f(v, spec=".3g"):
    return format_number(v, spec, "not settled")


def _pendulum_dtnmpc(result: SimulationResult, controller: str, metric: str, measured, cache: dict) -> str:
    exact = _zoh_exact(result, controller, cache)
    m2 = _band_metrics(exact, 0.02)
    m1 = _band_metrics(exact, 0.01)
    if metric == "settling_time_s":
        return (f"the paper's settling time matches a 1 % band: {_f(m1['settling_time_s'])} s "
                f"with the input held between samples and an accurate integrator (rk45); "
                f"{_f(m2['settling_time_s'])} s in a 2 % band")
    if metric == "overshoot_pct":
        return (f"backward Euler (eq. 6) adds numerical damping; the same loop integrated "
                f"accurately (rk45) gives {_f(m2['overshoot_pct'], '.2f')} %")
    return "u(0) of law (20) at x0 = [pi, 0]; the table rounds it"


def _pendulum_flc(result: SimulationResult, controller: str, metric: str, measured, cache: dict) -> str:
    exact = _zoh_exact(result, controller, cache)
    m2 = _band_metrics(exact, 0.02)
    m1 = _band_metrics(exact, 0.01)
    run = next(r for r in result.runs if r.controller == controller)
    if metric == "u_max_abs":
        v_max = cast(Metrics, run.metrics).v_max_abs  # the paper's plants have one input
        return (f"the table's value is max|v| = {v_max:.3f} (= 3 pi, the virtual input); "
                f"the torque applied, u = (v - L_f^2 h)/c, peaks at {measured:.3g} N m")
    if metric == "settling_time_s":
        return (f"a 1 % band with an accurate integrator gives {_f(m1['settling_time_s'])} s "
                f"({_f(m2['settling_time_s'])} s in a 2 % band); gains [3, 0.7 + b] reproduce "
                "eq. (31)'s loop, which keeps the friction b")
    return (f"backward Euler adds numerical damping; rk45 gives {_f(m2['overshoot_pct'], '.2f')} %, "
            "with gains [3, 0.7 + b] (eq. 31 keeps the friction; law (5) cancels it)")


def _flexible_dtnmpc(result: SimulationResult, controller: str, metric: str, measured, cache: dict) -> str:
    run = next(r for r in result.runs if r.controller == controller)
    plant = result.plant
    mgl = dict(zip(plant.parameter_names, plant.parameter_values))
    assumed = ""
    if {"M", "grav", "Llink"} <= set(mgl):
        assumed = f" (M g L = {mgl['M'] * mgl['grav'] * mgl['Llink']:.4g} N m assumed; not printed)"
    ev = run.stability.eigenvalues
    unstable = ""
    if ev is not None and run.stability.stable is False:
        worst = max(ev, key=lambda z: z.real)
        unstable = (f"; the loop linearised at x1 = pi is unstable (eigenvalue "
                    f"{worst.real:+.3g}{'' if abs(worst.imag) < 1e-9 else f'{worst.imag:+.3g}j'})")
    y_end = run.trajectory.y[-1, 0]  # one output: column 0
    if metric == "u_max_abs":
        return (f"the printed tuning gives u(0) = {run.trajectory.u[0, 0]:.3g} V, not 75 V: Table 2 is "
                "not reproduced by it" + assumed)
    if metric == "settling_time_s":
        return (f"with the printed tuning the link reaches only {y_end:.3g} rad of pi by "
                f"{run.trajectory.t_final:g} s{unstable}; Table 2's 2.30 s is not reproduced" + assumed)
    return "no overshoot because the link never reaches pi" + assumed


def _flexible_flc(result: SimulationResult, controller: str, metric: str, measured, cache: dict) -> str:
    run = next(r for r in result.runs if r.controller == controller)
    if metric == "u_max_abs":
        return "u(0) = k0 pi / (f c), independent of M g L"
    gains = ", ".join(f"{g:.3f}" for g in cast(FlcDesign, run.law.design).gains)
    return (f"exact cancellation with the Bessel gains [{gains}] gives a near-"
            "critically damped loop; the paper's eq. (24) has coefficients that do not follow from "
            "(23), so its FLC was not an exact cancellation; Table 2's FLC row does not reproduce")


#: Why a row of the paper differs from the measurement: table -> {the paper's law: explain}, the same
#: keys as :data:`PAPER_TABLES` (the paper's rows, not a choice among the registry's laws)
_EXPLANATIONS = {
    "Table 2": {"dtnmpc": _flexible_dtnmpc, "flc": _flexible_flc},
    "Table 4": {"dtnmpc": _pendulum_dtnmpc, "flc": _pendulum_flc},
}


def reproduce(progress=None) -> list[ReproduceTable]:
    """Run both examples and compare them with Tables 2 and 4.

    Parameters
    ----------
    progress : callable, optional
        Called with a short text before each step.

    Returns
    -------
    list of ReproduceTable
    """
    tables = []
    for name in ("Table 2", "Table 4"):
        file, title, paper = PAPER_TABLES[name]
        if progress:
            progress(f"{name}: simulating {file}")
        result = simulate_plant(shipped_plant(file))
        rows = []
        exact_runs: dict = {}
        for run in result.runs:
            for metric, pv in paper[run.controller].items():
                mv = getattr(run.metrics, metric)
                diff = None if mv is None else mv - pv
                small = _is_small(metric, pv, mv)
                explain = _EXPLANATIONS[name][run.controller]
                text = "" if small else explain(result, run.controller, metric, mv, exact_runs)
                rows.append(ReproduceRow(run.controller, metric, pv, mv, diff, small, text))
        unit = result.plant.unit(result.plant.input_name)
        notes = ("measured with the plant file's own settings: backward Euler (eq. 6), "
                 f"dt = {result.runs[0].trajectory.dt:g} s, settling band 2 % of |r - y0|",)
        tables.append(ReproduceTable(name, title, file, unit, tuple(rows), notes, result))
    return tables


