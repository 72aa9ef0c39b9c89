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
from dataclasses import dataclass, field

from .analysis import Analysis, analyse
from .errors import AnalysisError, SpecError
from .laws import CompiledLaw, design_dtnmpc, design_flc
from .loader import load_spec
from .metrics import Metrics, compute_metrics
from .simulate import Trajectory, simulate
from .stability import LocalStability, format_modulus, local_stability
from .symbolic import SymbolicPlant, build_plant

__all__ = ["load_plant", "CheckResult", "RunResult", "SimulationResult", "check_plant",
           "simulate_plant", "resolve_controllers", "check_overrides", "design", "CONTROLLERS"]

CONTROLLERS = ("dtnmpc", "flc")


def load_plant(path: str | os.PathLike) -> SymbolicPlant:
    """Read, validate and parse a plant file."""
    spec = load_spec(path)
    return build_plant(spec, str(path))


def resolve_controllers(plant: SymbolicPlant, choice: str = "both") -> tuple[str, ...]:
    """The controllers to run: ``both`` means every one the file configures.

    Raises
    ------
    SpecError
        When a requested controller has no table in the file.
    """
    present = tuple(c for c in CONTROLLERS if getattr(plant.spec.controllers, c) is not None)
    if choice == "both":
        return present
    if choice not in CONTROLLERS:
        raise SpecError(f"unknown controller {choice!r}; choose dtnmpc, flc or both")
    if choice not in present:
        raise SpecError(f"--controller {choice} was asked for but the file has no "
                        f"[controllers.{choice}] table", file=plant.file, key=f"controllers.{choice}")
    return (choice,)


def design(analysis: Analysis, name: str, dt: float | None = None) -> CompiledLaw:
    """Design one law by name ("dtnmpc" or "flc")."""
    return design_dtnmpc(analysis, dt=dt) if name == "dtnmpc" else design_flc(analysis)


@dataclass(frozen=True, eq=False)
class CheckResult:
    """What ``dtnmpc check`` reports."""

    plant: SymbolicPlant
    analysis: Analysis
    laws: dict
    stability: tuple[LocalStability, ...]
    warnings: tuple[str, ...]
    notes: tuple[str, ...] = ()

    @property
    def failure(self) -> str | None:
        return self.analysis.failure


def check_plant(source: str | os.PathLike | SymbolicPlant) -> CheckResult:
    """Analyse a plant and, where its relative degree allows, design its laws.

    Parameters
    ----------
    source : path or SymbolicPlant

    Returns
    -------
    CheckResult
    """
    plant = source if isinstance(source, SymbolicPlant) else load_plant(source)
    analysis = analyse(plant)
    warnings = list(analysis.warnings)
    laws: dict = {}
    stab: list[LocalStability] = []
    if analysis.failure is None:
        for name in resolve_controllers(plant):
            law, st = _design_and_linearise(analysis, name, None, warnings)
            laws[name] = law
            stab.append(st)
            _add_new(warnings, law.warnings)
    # the note spells out the paper weighting (with "integral" the horizon k_h dt shapes T_hat)
    notes = ((kh_cancels_note(plant),) if "dtnmpc" in laws
             and plant.spec.controllers.dtnmpc.weighting == "paper" else ())
    return CheckResult(plant, analysis, laws, tuple(stab), tuple(warnings), notes)


def kh_cancels_note(plant: SymbolicPlant) -> str:
    """Why k_h has no effect on law (20) for a scalar input (both weights carry it)."""
    kh = plant.spec.controllers.dtnmpc.kh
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
    metrics: Metrics
    stability: LocalStability

    @property
    def status(self) -> str:
        return self.trajectory.status

    @property
    def message(self) -> str:
        return self.trajectory.message


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """What ``dtnmpc simulate`` reports."""

    plant: SymbolicPlant
    analysis: Analysis
    runs: tuple[RunResult, ...]
    warnings: tuple[str, ...] = field(default=())

    @property
    def failed(self) -> bool:
        return any(r.status != "ok" for r in self.runs)


def simulate_plant(source: str | os.PathLike | SymbolicPlant, controller: str = "both", *,
                   t_final: float | None = None, dt: float | None = None,
                   integrator: str | None = None) -> SimulationResult:
    """Design and simulate the requested controllers in closed loop.

    Parameters
    ----------
    source : path or SymbolicPlant
    controller : {"both", "dtnmpc", "flc"}
    t_final, dt : float, optional
        Override the plant file (``dt`` also enters T_hat = k_h dt T_y T_y^T).
    integrator : {"backward-euler", "rk45", "radau"}, optional

    Returns
    -------
    SimulationResult

    Raises
    ------
    SpecError
        Bad input (including bad overrides).
    AnalysisError
        When the plant cannot be controlled (not controllable, relative
        degree undefined at x0).
    """
    plant = source if isinstance(source, SymbolicPlant) else load_plant(source)
    check_overrides(plant, t_final, dt)
    names = resolve_controllers(plant, controller)
    analysis = analyse(plant)
    if analysis.failure is not None:
        raise AnalysisError(analysis.failure)
    warnings = list(analysis.warnings)
    runs = []
    for name in names:
        law, st = _design_and_linearise(analysis, name, dt, warnings, integrator)
        traj = simulate(plant, law, t_final=t_final, dt=dt, integrator=integrator)
        _add_new(warnings, law.warnings)  # after the run: it may add some (quasi-static u_d)
        runs.append(RunResult(name, law, traj, compute_metrics(traj), st))
    return SimulationResult(plant, analysis, tuple(runs), tuple(warnings))


def _design_and_linearise(analysis: Analysis, name: str, dt: float | None, warnings: list,
                          integrator: str | None = None) -> tuple[CompiledLaw, LocalStability]:
    """Design one law and its local stability; warn when the linearised loop is not stable."""
    law = design(analysis, name, dt=dt)
    st = local_stability(analysis.plant, law, dt=dt, integrator=integrator)
    if st.stable is False:
        warnings.append(f"{name}: the closed loop linearised at the reference has an eigenvalue "
                        "with non-negative real part (" + ", ".join(_fmt_complex(e) for e in st.eigenvalues) + ")")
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
    if s.stable is False:
        warnings.append(f"{name}: the designed law is unstable as sampled ({where}): the one-step "
                        f"map at the reference has an eigenvalue of modulus {format_modulus(s.spectral_radius)} >= 1")
    elif s.stable is None:
        warnings.append(f"{name}: stability as sampled ({where}) is {s.note}")
    elif s.note:
        warnings.append(f"{name}: stable as sampled ({where}), but {s.note}")


def _add_new(warnings: list, more) -> None:
    warnings += [w for w in more if w not in warnings]


def check_overrides(plant: SymbolicPlant, t_final, dt) -> None:
    """Refuse --t-final / --dt overrides that are not positive, finite and consistent."""
    import math
    sim = plant.spec.simulation
    for flag, v in (("--t-final", t_final), ("--dt", dt)):
        if v is not None and (not math.isfinite(v) or v <= 0):
            raise SpecError(f"{flag} must be a positive finite number, got {v}")
    tf = sim.t_final if t_final is None else t_final
    step = sim.dt if dt is None else dt
    if tf <= step:
        raise SpecError(f"t_final ({tf}) must be larger than dt ({step}); check --t-final and --dt")
    if tf / step > sim.max_steps:
        raise SpecError(f"t_final/dt = {tf / step:.3g} steps exceeds simulation.max_steps = "
                        f"{sim.max_steps}; raise dt or max_steps")


def _fmt_complex(z: complex) -> str:
    if abs(z.imag) < 1e-12:
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.4g}j"
