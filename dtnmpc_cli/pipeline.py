"""The library's front door: one call per command, usable from a notebook.

    >>> from dtnmpc_cli.pipeline import check_plant, simulate_plant
    >>> result = simulate_plant("plants/pendulum.toml")
    >>> [(r.controller, r.metrics.settling_time_s) for r in result.runs]

Each function runs the one-way flow file -> spec -> symbolic plant ->
analysis -> compiled laws -> simulation -> metrics and returns frozen results;
none prints. Bad input raises :class:`~dtnmpc_cli.errors.SpecError`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

# start-up: stability is imported before analysis on purpose. The order sets the call depth at which
# numpy, sympy and scipy.optimize are first imported. CPython 3.11 keeps frames in 16 KiB chunks; a
# call that does not fit in the current chunk maps a new one and unmaps it on return, so at an
# unlucky depth the loops of those libraries' import code map and unmap a chunk thousands of times
# (a page fault and two system calls each). With analysis first, `python -m dtnmpc_cli check` did
# about 2,100 more than with this order (some 25 ms). Count them after reordering these imports:
# strace -f -e trace=munmap -o OUT python -m dtnmpc_cli check plants/pendulum.toml; grep -c ', 16384)' OUT
from .stability import LocalStability, local_stability

# isort: split
from .analysis import Analysis, analyse
from .controllers import EVERY_CONTROLLER, CompiledLaw, controller_names, design, file_tuning
from .controllers.law import DtnmpcDesign
from .errors import AnalysisError, AnalysisRefused, SpecError, parameter
from .formatting import format_complex, format_modulus, format_number
from .metrics import ChannelMetrics, Metrics, channel_metrics, compute_metrics
from .settings import LoadedPlant, PlantSettings
from .setup import (
    check_overrides,
    load_plant,
    loaded_plant,
    resolve_controllers,
    resolve_plant_path,
    shipped_plants,
    simulation_settings,
    with_overrides,
)
from .symbolic import SymbolicPlant

if TYPE_CHECKING:
    from .simulate import Trajectory
    from .studies.tuning import TuneOutcome

__all__ = ["load_plant", "CheckResult", "RunResult", "SimulationResult", "check_plant", "unreachable_state",
           "simulate_plant", "resolve_controllers", "check_overrides", "design", "CONTROLLERS",
           "resolve_plant_path", "shipped_plants", "with_overrides", "AnalysisRefused",
           "simulation_settings", "kh_cancels_note", "sampling_warnings", "simulate_tuned", "export_plant"]

#: The controllers a plant file may configure, in the order they are run and reported (the registry's).
CONTROLLERS = controller_names()


@dataclass(frozen=True, eq=False)
class CheckResult:
    """What ``dtnmpc check`` reports."""

    plant: SymbolicPlant
    settings: PlantSettings
    analysis: Analysis
    laws: dict
    stability: tuple[LocalStability, ...]
    warnings: tuple[str, ...]
    notes: tuple[str, ...] = ()

    @property
    def designed(self) -> bool:
        """Whether laws were designed (False when the analysis refused the plant)."""
        return bool(self.laws)

    @property
    def failure(self) -> str | None:
        """Why the laws cannot do their job (exit status 1), or None.

        The analysis's failure, else a reference equilibrium on the singular set
        (the decoupling term vanishes where the loop must rest), else a reference
        equilibrium that needs an input beyond its limits (the saturated loop cannot
        rest there), else one outside ``[simulation] limits`` or beyond
        ``divergence_limit`` (every run would end ``out_of_bounds`` or ``diverged``).
        """
        if self.analysis.failure is not None:
            return self.analysis.failure
        on_set = [st for st in self.stability if st.on_singular_set]
        if on_set:
            where = ""
            if on_set[0].equilibrium is not None:
                where = " x* = " + _state_text(on_set[0].equilibrium)
            why = "is not finite" if "not finite" in on_set[0].note else "vanishes"
            if self.plant.is_mimo:
                det = self.analysis.decoupling_determinant
                return (f"the law cannot hold the reference: the reference equilibrium{where} lies on the "
                        "singular set (the decoupling matrix's determinant det A(x)"
                        f"{'' if det is None else f' = {det}'} {why} there, so the vector relative degree "
                        "is not defined at the reference)")
            rho = self.analysis.relative_degree
            assert rho is not None  # laws were designed, so the relative degree is defined
            return (f"the law cannot hold the reference: the reference equilibrium{where} lies on the "
                    f"singular set (the decoupling term L_g L_f^{rho - 1} h = {self.analysis.decoupling_term} "
                    f"{why} there, so the relative degree is not defined at the reference)")
        for st in self.stability:
            if st.saturated_at_reference is not None:
                return "the law cannot hold the reference: " + st.saturated_at_reference
        for st in self.stability:
            why = unreachable_state(self.plant, self.settings, st.equilibrium)
            if why:
                return "the law cannot hold the reference: " + why
        if self.laws:  # the same tests on the state every run starts from
            why = unreachable_state(self.plant, self.settings, self.settings.x0, "the initial state x0",
                                    "the run ends")
            if why:
                return "every run fails at once: " + why
        return None

    def __repr__(self) -> str:
        a = self.analysis
        verdict = "ok" if self.failure is None else f"failed: {_short(self.failure)}"
        if self.plant.is_mimo:
            return (f"<CheckResult {self.plant.name!r}: relative degrees {a.relative_degrees}, "
                    f"controllable {a.controllable}, laws {list(self.laws)}, {verdict}, "
                    f"{len(self.warnings)} warning(s)>")
        return (f"<CheckResult {self.plant.name!r}: relative degree {a.relative_degree}, "
                f"controllable {a.controllable}, laws {list(self.laws)}, {verdict}, "
                f"{len(self.warnings)} warning(s)>")


def unreachable_state(plant: SymbolicPlant, settings: PlantSettings, x_star,
                      what: str = "the reference equilibrium x*", ends: str = "every run ends") -> str:
    """Why the loop can never be at ``x_star`` as the simulator runs it, or ``""``.

    A state outside its ``[simulation] limits`` (the bounds are inclusive, as the simulator
    tests them) ends a run ``out_of_bounds``; a state beyond ``divergence_limit`` in
    magnitude ends it ``diverged``. ``what`` names the state in the message (the reference
    equilibrium, or the initial state), ``ends`` says which runs end so.
    """
    if x_star is None:
        return ""
    x = _round_off_to_zero(x_star)
    shown = _state_text(x)
    limits = settings.simulation.limits  # the bounds steps.state_bounds gives the simulator
    for i, name in enumerate(plant.state_names):
        if name not in limits:
            continue
        lo, hi = (float(v) for v in limits[name])
        if not lo <= x[i] <= hi:
            return (f"{what} = {shown} has {name} = {x[i]:.6g} outside "
                    f"simulation.limits.{name} = [{lo:g}, {hi:g}], so {ends} out_of_bounds")
    limit = float(settings.simulation.divergence_limit)
    for name, v in zip(plant.state_names, x):
        if not abs(v) <= limit:
            return (f"{what} = {shown} has |{name}| = {abs(v):.6g} beyond "
                    f"simulation.divergence_limit = {limit:g}, so {ends} diverged")
    return ""


def _round_off_to_zero(x_star) -> list[float]:
    """A state's entries, those within round-off of 0 (a root solved to it) as 0."""
    xs = [float(v) for v in x_star]
    tiny = 1e-12 * (1.0 + max((abs(v) for v in xs), default=0.0))
    return [0.0 if abs(v) <= tiny else v for v in xs]


def _state_text(x_star) -> str:
    """An equilibrium as ``[a, b, ...]`` (6 digits), its entries within round-off of 0 shown as 0."""
    return "[" + ", ".join(f"{v:.6g}" for v in _round_off_to_zero(x_star)) + "]"


def check_plant(source: str | os.PathLike | LoadedPlant, *,
                overrides: Mapping[str, object] | None = None) -> CheckResult:
    """Analyse a plant and, where its relative degree allows, design its laws.

    Parameters
    ----------
    source : path, shipped plant name, or LoadedPlant
        A file, or a plant and its settings (``load_plant(...)``).
    overrides : mapping, optional
        Keys of the file to replace first, see :func:`with_overrides`.

    Returns
    -------
    CheckResult
    """
    plant, settings = _plant(source, overrides)
    analysis = analyse(plant, settings)
    warnings = list(analysis.warnings)
    _add_new(warnings, sampling_warnings(settings))
    laws: dict = {}
    stab: list[LocalStability] = []
    if analysis.failure is None:
        for name in resolve_controllers(settings):
            law, st = _design_and_linearise(analysis, name, None, warnings)
            laws[name] = law
            stab.append(st)
            _add_new(warnings, law.warnings)
    # the note spells out the paper weighting (with "integral" the horizon k_h dt shapes T_hat)
    notes = ((kh_cancels_note(settings),) if not plant.is_mimo and any(
        isinstance(law.design, DtnmpcDesign) and law.design.weighting == "paper" for law in laws.values()) else ())
    return CheckResult(plant, settings, analysis, laws, tuple(stab), tuple(warnings), notes)


def kh_cancels_note(settings: PlantSettings) -> str:
    """Why k_h has no effect on law (20) for a scalar input (both weights carry it)."""
    kh = file_tuning(settings, "dtnmpc").kh
    return ("DT-NMPC: k_h cancels from law (20): T_hat = k_h dt T_y T_y^T and R = k_h R_bar both carry "
            "it, so u = u_d - dt T_y[rho] A (T_y . (M + H u_d)) / (dt T_y[rho]^2 A^2 + lambda R_bar) "
            f"with A = L_g L_f^(rho-1) h; changing kh (here {kh}) changes nothing: tune Ty, lambda "
            "or Rbar instead")


@dataclass(frozen=True, eq=False)
class RunResult:
    """One controller's run."""

    controller: str
    law: CompiledLaw
    trajectory: Trajectory
    metrics: Metrics | ChannelMetrics
    stability: LocalStability

    @property
    def status(self) -> str:
        return self.trajectory.status

    @property
    def message(self) -> str:
        return self.trajectory.message

    @property
    def settled(self) -> bool:
        """Whether the output (every output, for several) entered its 2 % band and stayed there."""
        m = self.metrics
        if isinstance(m, ChannelMetrics):
            return all(o.settling_time_s is not None for o in m.outputs.values())
        return m.settling_time_s is not None

    def __repr__(self) -> str:
        m = self.metrics
        status = self.status if self.status == "ok" else f"{self.status}: {_short(self.message)}"
        if isinstance(m, ChannelMetrics):
            settling = ", ".join(f"{k} " + ("not settled" if v.settling_time_s is None
                                            else f"settling {v.settling_time_s:.4g} s")
                                 for k, v in m.outputs.items())
            return f"<RunResult {self.controller}: {status}, {settling}, {len(self.trajectory.t)} samples>"
        settling = "not settled" if m.settling_time_s is None else f"settling {m.settling_time_s:.4g} s"
        return (f"<RunResult {self.controller}: {status}, {settling}, "
                f"overshoot {format_number(m.overshoot_pct, '.4g', 'None')} %, "
                f"max|u| {format_number(m.u_max_abs, '.4g', 'None')}, "
                f"{len(self.trajectory.t)} samples>")


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """What ``dtnmpc simulate`` reports."""

    plant: SymbolicPlant
    settings: PlantSettings
    analysis: Analysis
    runs: tuple[RunResult, ...]
    warnings: tuple[str, ...] = field(default=())

    @property
    def failed(self) -> bool:
        return any(r.status != "ok" for r in self.runs)

    @property
    def controllers(self) -> tuple[str, ...]:
        """The controllers run, in order."""
        return tuple(r.controller for r in self.runs)

    def run(self, controller: str) -> RunResult:
        """The run of one controller, by name: ``result.run("flc")`` (or ``result["flc"]``).

        Raises
        ------
        KeyError
            Naming the controllers that were run.
        """
        for r in self.runs:
            if r.controller == controller:
                return r
        raise KeyError(f"no run of {controller!r}; runs: {', '.join(self.controllers) or 'none'}")

    def __getitem__(self, controller: str) -> RunResult:
        if isinstance(controller, int):
            return self.runs[controller]
        return self.run(controller)

    def __iter__(self):
        return iter(self.runs)

    def __len__(self) -> int:
        return len(self.runs)

    def __repr__(self) -> str:
        runs = "; ".join(f"{r.controller} {r.status}" for r in self.runs)
        return (f"<SimulationResult {self.plant.name!r}: {runs or 'no runs'}, "
                f"{len(self.warnings)} warning(s)>")


def simulate_plant(source: str | os.PathLike | LoadedPlant, controller: str = EVERY_CONTROLLER, *,
                   t_final: float | None = None, dt: float | None = None,
                   integrator: str | None = None,
                   overrides: Mapping[str, object] | None = None) -> SimulationResult:
    """Design and simulate the requested controllers in closed loop.

    Parameters
    ----------
    source : path, shipped plant name, or LoadedPlant
        A file, or a plant and its settings (``load_plant(...)``).
    controller : {"both", "dtnmpc", "flc"}
    t_final, dt : float, optional
        Override the plant file (``dt`` also enters T_hat = k_h dt T_y T_y^T).
    integrator : {"backward-euler", "rk45", "radau"}, optional
    overrides : mapping, optional
        Any keys of the file, e.g. ``{"controllers.dtnmpc.lambda": 0.01}``,
        see :func:`with_overrides`. All overrides are validated as the file
        is, and a bad one raises the same SpecError (file, key path, message).

    Returns
    -------
    SimulationResult

    Raises
    ------
    SpecError
        Bad input (including bad overrides).
    AnalysisRefused
        (an AnalysisError) When the plant cannot be controlled (not
        controllable, relative degree undefined at x0); it names the file.
    """
    plant, settings = _plant(source, overrides)
    simulation = simulation_settings(settings, t_final=t_final, dt=dt, integrator=integrator)
    names = resolve_controllers(settings, controller)
    analysis = analyse(plant, settings)
    if analysis.failure is not None:
        raise AnalysisRefused(plant.file, plant.name, analysis.failure)
    warnings = list(analysis.warnings)
    _add_new(warnings, sampling_warnings(settings, dt))
    from .simulate import simulate  # start-up time: a check never simulates
    runs = []
    for name in names:
        law, st = _design_and_linearise(analysis, name, dt, warnings, integrator)
        traj = simulate(plant, law, settings, simulation=simulation, unstable_at_reference=st.unstable_at_reference)
        _add_new(warnings, traj.warnings)  # the run's own (a quasi-static u_d that had to hold)
        metrics = (compute_metrics(traj) if plant.m == 1
                   else channel_metrics(traj, plant.output_names, plant.input_names))
        runs.append(RunResult(name, law, traj, metrics, st))
    return SimulationResult(plant, settings, analysis, tuple(runs), tuple(warnings))


def simulate_tuned(outcome: TuneOutcome, source_text: str, file: str,
                   overrides: Mapping[str, object] | None = None) -> SimulationResult | None:
    """The closed loop of a search's tunings: the plant file with the tuned tables, simulated.

    Parameters
    ----------
    outcome : TuneOutcome
        What :func:`~dtnmpc_cli.studies.tuning.tune_plant` returned.
    source_text : str
        The plant file's text, the one the search read.
    file : str
        The plant file's name (messages name it).
    overrides : mapping, optional
        Keys replaced for the run, as the search had them (:func:`with_overrides`).

    Returns
    -------
    SimulationResult or None
        The runs of every controller the search tuned (the tuned one alone when it tuned one);
        None when it tuned none.
    """
    from .studies.tuning import tuned_plant  # start-up time: only tune loads the study
    chosen = [r.controller for r in outcome.results if r.tuning is not None]
    if not chosen:
        return None
    plant = tuned_plant(source_text, file, outcome)
    # the run's other changes still apply; a change of a tuned table does not: the tuning replaces it
    kept = {k: v for k, v in (overrides or {}).items()
            if not any(k == f"controllers.{c}" or k.startswith(f"controllers.{c}.") for c in chosen)}
    return simulate_plant(plant, chosen[0] if len(chosen) == 1 else EVERY_CONTROLLER, overrides=kept or None)


def _plant(source, overrides) -> LoadedPlant:
    loaded = loaded_plant(source)
    return with_overrides(loaded.settings, overrides) if overrides else loaded


def sampling_warnings(settings: PlantSettings, dt: float | None = None) -> list[str]:
    """Warnings about what sampling every ``dt`` hides: sine disturbances at or above Nyquist.

    The disturbance is evaluated at the samples t_k = k dt (and held), so a sine
    of frequency f >= 1/(2 dt) appears at its alias |f - round(f dt)/dt| (0 Hz:
    no effect at all).

    Returns
    -------
    list of str
    """
    step = float(settings.simulation.dt if dt is None else dt)
    nyquist = 0.5 / step
    out = []
    for i, d in enumerate(settings.simulation.disturbances):
        if d.shape != "sine" or d.frequency_hz is None:
            continue
        f = float(d.frequency_hz)
        if f >= nyquist:
            fs = 1.0 / step
            alias = abs(f - fs * round(f / fs))
            alias = 0.0 if alias <= 1e-9 * max(f, 1.0) else alias
            seen = "has no effect at the samples" if alias == 0.0 else f"appears at {alias:.4g} Hz"
            out.append(f"simulation.disturbances[{i}]: the sine's frequency {f:.4g} Hz is at or above "
                       f"the Nyquist frequency 1/(2 dt) = {nyquist:.4g} Hz; sampled every dt it is "
                       f"aliased and {seen}; lower frequency_hz or dt")
    return out


def _design_and_linearise(analysis: Analysis, name: str, dt: float | None, warnings: list,
                          integrator: str | None = None) -> tuple[CompiledLaw, LocalStability]:
    """Design one law and its local stability; warn when the linearised loop is not stable."""
    law = design(analysis, name, dt=dt)
    st = local_stability(analysis.plant, law, analysis.settings, dt=dt, integrator=integrator)
    if st.stable is False and st.eigenvalues is not None:  # a verdict comes with its eigenvalues
        warnings.append(f"{name}: the closed loop linearised at the reference has an eigenvalue "
                        "with non-negative real part (" + ", ".join(format_complex(e) for e in st.eigenvalues) + ")")
    _sampled_warnings(name, st, warnings)
    return law, st


def _sampled_warnings(name: str, st: LocalStability, warnings: list) -> None:
    """Warn when the sampled loop is unstable, or when linearisation cannot decide either loop."""
    s = st.sampled
    if st.stable is None and st.eigenvalues is not None:
        warnings.append(f"{name}: continuous-time stability at the reference is {st.note}")
    if s is None or s.eigenvalues is None:
        return
    where = f"dt = {s.dt:g} s, {s.integrator}"
    if s.stable is False and s.spectral_radius is not None:  # a verdict comes with its radius
        warnings.append(f"{name}: the designed law is unstable as sampled ({where}): the one-step "
                        f"map at the reference has an eigenvalue of modulus {format_modulus(s.spectral_radius)} >= 1")
    elif s.stable is None:
        warnings.append(f"{name}: stability as sampled ({where}) is {s.note}")
    elif s.note:
        warnings.append(f"{name}: stable as sampled ({where}), but {s.note}")


def _add_new(warnings: list, more) -> None:
    warnings += [w for w in more if w not in warnings]


def _short(text: str, limit: int = 80) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def export_plant(source, lang: str = "c", controller: str = EVERY_CONTROLLER,
                 precision: str = "double"):
    """Load a plant file, design its laws and generate their code (:func:`dtnmpc_cli.codegen.export_laws`).

    Parameters
    ----------
    source : path, shipped plant name, or LoadedPlant
    lang : {"c", "python"}
    controller : {"both", "dtnmpc", "flc"}
    precision : {"double", "single"}

    Returns
    -------
    ExportedCode

    Raises
    ------
    SpecError
        Bad input.
    AnalysisError
        When the relative degree is not defined (no law exists) or a law
        cannot be exported.
    """
    # start-up time: check and simulate import this module and never need code export
    from .codegen import LANGUAGES, export_laws
    if lang not in LANGUAGES:
        raise SpecError(f"{parameter('lang')} {lang!r} is not one of {', '.join(LANGUAGES)}")
    plant, settings = loaded_plant(source)
    names = resolve_controllers(settings, controller)
    analysis = analyse(plant, settings)
    if analysis.failure is not None:
        raise AnalysisError(f"{plant.file}: no law to export: {analysis.failure}")
    laws = [design(analysis, name) for name in names]
    return export_laws(plant, settings, laws, lang, precision)
