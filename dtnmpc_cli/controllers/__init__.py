"""The controllers dtnmpc designs, and a registry of them.

Each controller is described once (:class:`Controller`): its name in plant files
and on the command line, the label and colour reports use, its tuning model
(the pydantic model of its ``[controllers.NAME]`` table), its design function,
and whether it has a virtual input v. Code that treats controllers alike looks
them up here instead of testing for a name.

The design functions take the analysis, the tuning and the sampling time
separately from the plant, so a search can try another tuning without
rebuilding or re-validating the plant::

    from dtnmpc_cli.controllers import controller, tuning_from_mapping
    tuning = tuning_from_mapping(plant, "dtnmpc", {"Ty": 0.5, "lambda": 0.01, "kh": 10, "Rbar": 1})
    law = controller("dtnmpc").design(analysis, tuning, dt=0.01)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from ..errors import AnalysisError, SpecError
from ..spec import DtnmpcTuning, FlcTuning, SimulationSpec
from .dtnmpc import design_dtnmpc
from .flc import design_flc
from .law import DTNMPC_EXPORT, FLC_EXPORT, CompiledLaw, ExportInterface

__all__ = ["Controller", "CONTROLLERS", "controller", "controller_names", "file_tuning",
           "file_settings", "tuning_from_mapping", "design", "design_dtnmpc", "design_flc", "CompiledLaw",
           "has_virtual_input", "controller_label"]


@dataclass(frozen=True)
class Controller:
    """One controller dtnmpc can design.

    Attributes
    ----------
    name : str
        Its key in plant files (``[controllers.NAME]``) and on the command line.
    label : str
        How reports name it.
    colour : str
        Its line colour in figures (hex).
    line_style : str
        Its matplotlib line style.
    tuning_model : type
        The pydantic model of its table.
    design : callable
        ``design(analysis, tuning, dt) -> CompiledLaw``.
    virtual_input : bool
        Whether the law has a virtual input v (reported as ``v_max_abs``).
    export : ExportInterface
        How its exported code is called and documented (:mod:`dtnmpc_cli.codegen`).
    """

    name: str
    label: str
    colour: str
    line_style: str
    tuning_model: type
    design: Callable
    virtual_input: bool
    export: ExportInterface


def _design_flc(analysis, tuning=None, dt=None, **kw) -> CompiledLaw:
    return design_flc(analysis, tuning, **kw)  # the FLC law does not depend on dt


#: The registry, in the order reports show the controllers.
CONTROLLERS: dict[str, Controller] = {
    "dtnmpc": Controller("dtnmpc", "DT-NMPC", "#1f5fa8", "-", DtnmpcTuning, design_dtnmpc, False,
                         DTNMPC_EXPORT),
    "flc": Controller("flc", "FLC", "#c0392b", "--", FlcTuning, _design_flc, True, FLC_EXPORT),
}


def controller_names() -> tuple[str, ...]:
    """The registered controllers' names, in report order."""
    return tuple(CONTROLLERS)


def controller_label(name: str) -> str:
    """How tables and figures name a controller: the registry's label, another name as it is."""
    ctl = CONTROLLERS.get(name)
    return ctl.label if ctl else name


def has_virtual_input(name: str) -> bool:
    """Whether the registered controller ``name`` has a virtual input v (False for an unknown name)."""
    ctl = CONTROLLERS.get(name)
    return bool(ctl and ctl.virtual_input)


def controller(name: str) -> Controller:
    """The registered controller of this name.

    Raises
    ------
    SpecError
        For a name that is not registered, listing the ones that are.
    """
    try:
        return CONTROLLERS[name]
    except (KeyError, TypeError):
        choices = " or ".join(CONTROLLERS)
        raise SpecError(f"unknown controller {name!r}; choose {choices}") from None


def file_tuning(plant, name: str):
    """The tuning the plant file gives a controller (its ``[controllers.NAME]`` table).

    Raises
    ------
    AnalysisError
        When the file has no such table.
    """
    tuning = getattr(plant.spec.controllers, controller(name).name)
    if tuning is None:
        raise AnalysisError(f"the plant file has no [controllers.{name}] table")
    return tuning


def file_settings(plant) -> SimulationSpec:
    """The plant file's ``[simulation]`` settings."""
    return plant.spec.simulation


def tuning_from_mapping(plant, name: str, data: Mapping):
    """A tuning given as a mapping (keys as the file spells them), validated as the file's table is.

    Raises
    ------
    SpecError
        Naming ``controllers.NAME.KEY``, as a bad value in the file would.
    """
    from ..loader import validate_table
    return validate_table(controller(name).tuning_model, dict(data), plant.file, f"controllers.{name}")


def design(analysis, name: str, tuning=None, dt: float | None = None, **kw) -> CompiledLaw:
    """Design one registered controller: ``controller(name).design(analysis, tuning, dt)``.

    Parameters
    ----------
    analysis : Analysis
    name : str
    tuning : the controller's tuning model or mapping, optional
        Default: the plant file's table. A mapping is validated first.
    dt : float, optional
        Sampling time (default: the plant file's).

    Raises
    ------
    SpecError
        For an unknown controller or a bad tuning.
    """
    ctl = controller(name)
    if isinstance(tuning, Mapping):
        tuning = tuning_from_mapping(analysis.plant, name, tuning)
    elif tuning is not None and not isinstance(tuning, ctl.tuning_model):
        raise SpecError(f"the tuning of {name} must be a {ctl.tuning_model.__name__} or a mapping, "
                        f"not {type(tuning).__name__}")
    return ctl.design(analysis, tuning, dt, **kw)
