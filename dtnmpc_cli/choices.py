"""The closed sets of words dtnmpc accepts, each written once.

A plant file's keys that take one of a few words (``simulation.integrator``,
``controllers.dtnmpc.lie``, ``controllers.dtnmpc.weighting``, a disturbance's
``shape``) and the command line's choices (``--integrator``, ``--weighting``,
``--lang``, ``--precision``, ``report --format``) are spelled here and nowhere
else: each set is a :data:`typing.Literal` (what :mod:`dtnmpc_cli.spec`
validates against and what type checkers read) and the tuple of its words,
in the order messages and help texts list them, taken from that Literal.

The controllers' names are not here: the registry
(:mod:`dtnmpc_cli.controllers`) is their one source.

This module imports nothing but :mod:`typing`, so the command line can build
its choices from it at start-up.
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = ["Integrator", "INTEGRATORS", "LieMode", "LIE_MODES", "Weighting", "WEIGHTINGS", "ANY_WEIGHTING",
           "DisturbanceShape", "DISTURBANCE_SHAPES", "Language", "LANGUAGES", "Precision", "PRECISIONS",
           "REPORT_FORMATS", "FIGURE_FORMATS", "words"]

#: ``simulation.integrator``, ``--integrator``: how the plant is integrated over one sampling interval.
Integrator = Literal["backward-euler", "rk45", "radau"]
#: The integrators, in the order messages list them.
INTEGRATORS: tuple[Integrator, ...] = get_args(Integrator)

#: ``controllers.dtnmpc.lie``: the paper's backward-difference Lie derivatives, or the exact ones.
LieMode = Literal["discrete", "exact"]
#: The Lie-derivative modes.
LIE_MODES: tuple[LieMode, ...] = get_args(LieMode)

#: ``controllers.dtnmpc.weighting``, ``tune --weighting``: how the DT-NMPC weight T_hat is made.
Weighting = Literal["paper", "integral", "derivative"]
#: The DT-NMPC weightings.
WEIGHTINGS: tuple[Weighting, ...] = get_args(Weighting)
#: ``tune --weighting any``: search every one of :data:`WEIGHTINGS`.
ANY_WEIGHTING = "any"

#: ``simulation.disturbances[i].shape``.
DisturbanceShape = Literal["step", "pulse", "sine"]
#: The disturbance shapes.
DISTURBANCE_SHAPES: tuple[DisturbanceShape, ...] = get_args(DisturbanceShape)

#: ``export --lang``: the target language of exported laws.
Language = Literal["c", "python"]
#: The export languages.
LANGUAGES: tuple[Language, ...] = get_args(Language)

#: ``export --precision``: the floating-point type of exported C code.
Precision = Literal["double", "single"]
#: The export precisions.
PRECISIONS: tuple[Precision, ...] = get_args(Precision)

#: Formats ``dtnmpc report --format`` can write.
REPORT_FORMATS = ("png", "svg", "pdf", "csv", "json", "md")
#: The formats of ``report --format`` that are figures.
FIGURE_FORMATS = ("png", "svg", "pdf")


def words(choices: tuple[str, ...], last: str = "or") -> str:
    """The choices as a sentence lists them: ``backward-euler, rk45 or radau``.

    Parameters
    ----------
    choices : tuple of str
        At least one.
    last : str
        The word before the last choice.
    """
    if len(choices) == 1:
        return choices[0]
    return f"{', '.join(choices[:-1])} {last} {choices[-1]}"
