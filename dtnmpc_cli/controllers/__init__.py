"""The controllers dtnmpc designs, and a registry of them.

Each controller is described once (:class:`Controller`): its name in plant files
and on the command line, the label and colour reports use, its tuning model
(the pydantic model of its ``[controllers.NAME]`` table), its design function,
and whether it has a virtual input v. Code that treats controllers alike looks
them up here instead of testing for a name; adding a law is adding its entry to
:data:`CONTROLLERS` (with its tuning model in :mod:`dtnmpc_cli.spec` and its
design module here).

The registry itself is plain data, importable without sympy, numpy or pydantic
(the command line builds its ``--controller`` choices from it at start-up); the
tuning models and design functions are named ``"module:name"`` and imported on
first use, as are :class:`~dtnmpc_cli.controllers.law.CompiledLaw` and the
design functions this package re-exports.

The design functions take the analysis, the tuning and the sampling time
separately from the plant, so a search can try another tuning without
rebuilding or re-validating the plant::

    from dtnmpc_cli.controllers import controller, tuning_from_mapping
    tuning = tuning_from_mapping(plant, "dtnmpc", {"Ty": 0.5, "lambda": 0.01, "kh": 10, "Rbar": 1})
    law = controller("dtnmpc").design(analysis, tuning, dt=0.01)
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..errors import AnalysisError, SpecError

if TYPE_CHECKING:  # annotations only: importing the registry loads neither sympy nor numpy
    from ..analysis import Analysis
    from ..settings import PlantSettings
    from ..symbolic import SymbolicPlant
    from .law import CompiledLaw, ExportInterface

__all__ = ["Controller", "CONTROLLERS", "EVERY_CONTROLLER", "controller", "controller_names", "file_tuning",
           "tuning_from_mapping", "design", "design_dtnmpc", "design_flc", "CompiledLaw",
           "has_virtual_input", "controller_label"]


def _resolve(reference: str) -> Any:
    """The object ``"package.module:name"`` names, imported on first use."""
    module, _, name = reference.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class Controller:
    """One controller dtnmpc can design.

    The light part (name, label, colour, line style, virtual input) is plain data, so
    the command line reads it at start-up; the heavy parts (the tuning model, a pydantic
    model, and the design function, which needs sympy and numpy) are named by
    ``"module:name"`` and imported when first used.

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
    virtual_input : bool
        Whether the law has a virtual input v (reported as ``v_max_abs``).
    steady_input : bool
        Whether the design holds a steady-state input u_d, that of the reference
        equilibrium nearest x0 (so the law depends on x0 through it).
    tuning_model_ref : str
        ``"module:name"`` of the pydantic model of its table.
    design_ref : str
        ``"module:name"`` of its design function, ``f(analysis, tuning=None, dt=None, **kw)``
        when ``sampled``, else ``f(analysis, tuning=None, **kw)``.
    sampled : bool
        Whether the law depends on the sampling time dt (the design function takes it).
    export_ref : str
        ``"module:name"`` of its :class:`~dtnmpc_cli.controllers.law.ExportInterface`:
        how its exported code is called and documented (:mod:`dtnmpc_cli.codegen`).
    """

    name: str
    label: str
    colour: str
    line_style: str
    virtual_input: bool
    tuning_model_ref: str
    design_ref: str
    sampled: bool = True
    steady_input: bool = False
    export_ref: str = ""

    @property
    def export(self) -> ExportInterface:
        """How its exported code is called and documented (:attr:`export_ref`, imported on use)."""
        interface: ExportInterface = _resolve(self.export_ref)
        return interface

    @property
    def tuning_model(self) -> type:
        """The pydantic model of the controller's ``[controllers.NAME]`` table."""
        model: type = _resolve(self.tuning_model_ref)
        return model

    @property
    def design(self) -> Callable[..., CompiledLaw]:
        """``design(analysis, tuning=None, dt=None, **kw) -> CompiledLaw``."""
        function = _resolve(self.design_ref)
        if self.sampled:
            return function

        def unsampled(analysis: Analysis, tuning: Any = None, dt: float | None = None, **kw: Any) -> CompiledLaw:
            return function(analysis, tuning, **kw)  # the law does not depend on dt
        return unsampled


#: The registry, in the order reports show the controllers. Adding a law is adding its entry here
#: (and its table to :class:`dtnmpc_cli.spec.ControllersSpec`).
CONTROLLERS: dict[str, Controller] = {
    "dtnmpc": Controller("dtnmpc", "DT-NMPC", "#1f5fa8", "-", virtual_input=False,
                         tuning_model_ref="dtnmpc_cli.spec:DtnmpcTuning",
                         design_ref="dtnmpc_cli.controllers.dtnmpc:design_dtnmpc", steady_input=True,
                         export_ref="dtnmpc_cli.controllers.law:DTNMPC_EXPORT"),
    "flc": Controller("flc", "FLC", "#c0392b", "--", virtual_input=True,
                      tuning_model_ref="dtnmpc_cli.spec:FlcTuning",
                      design_ref="dtnmpc_cli.controllers.flc:design_flc", sampled=False,
                      export_ref="dtnmpc_cli.controllers.law:FLC_EXPORT"),
}

#: The ``--controller`` choice (and the library's ``controller=`` value) that means every
#: controller the plant file configures.
EVERY_CONTROLLER = "both"

#: What this package serves on first use (start-up time: they import sympy and numpy).
_LAZY = {"CompiledLaw": "dtnmpc_cli.controllers.law:CompiledLaw",
         "design_dtnmpc": "dtnmpc_cli.controllers.dtnmpc:design_dtnmpc",
         "design_flc": "dtnmpc_cli.controllers.flc:design_flc"}


def __getattr__(name: str) -> Any:
    """``CompiledLaw``, ``design_dtnmpc`` and ``design_flc``, imported on first use.

    Importing the registry stays free of sympy and numpy (the command line reads its
    names at start-up); the law record and the design functions come with their modules.
    """
    if name in _LAZY:
        value = _resolve(_LAZY[name])
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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


def file_tuning(settings: PlantSettings, name: str) -> Any:
    """The tuning the plant file gives a controller (its ``[controllers.NAME]`` table).

    Raises
    ------
    AnalysisError
        When the file has no such table.
    """
    tuning = getattr(settings.controllers, controller(name).name)
    if tuning is None:
        raise AnalysisError(f"the plant file has no [controllers.{name}] table")
    return tuning


def tuning_from_mapping(plant: SymbolicPlant, name: str, data: Mapping) -> Any:
    """A tuning given as a mapping (keys as the file spells them), validated as the file's table is.

    Raises
    ------
    SpecError
        Naming ``controllers.NAME.KEY``, as a bad value in the file would.
    """
    from ..loader import validate_table  # start-up time: pydantic, only when a mapping is validated
    return validate_table(controller(name).tuning_model, dict(data), plant.file, f"controllers.{name}")


def design(analysis: Analysis, name: str, tuning: Any = None, dt: float | None = None, **kw: Any) -> CompiledLaw:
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
