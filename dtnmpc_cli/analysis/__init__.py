"""Symbolic analysis of a square control-affine plant of m >= 1 inputs (paper sec. 2).

Lie derivatives, the (vector) relative degree, iterated Lie brackets, controllability and
involutivity, the singular set, the zero dynamics, and the feedback-linearising transformation
of eqs. (5), (23)-(25). A plant of one input is the case m = 1 of the same path.

sympy decides zero-ness of trigonometric expressions unreliably, so every "is this identically
zero" and every rank is decided numerically at random states (with the nominal parameters) and,
for ranks, also computed symbolically with that numeric zero test; disagreements are reported.

Modules, from the bottom up:

- :mod:`.lie`: Lie derivatives and brackets, the tidy step of every derivative, size limits;
- :mod:`.zero_test`: the sampler, the scaled numeric zero test, numeric and symbolic ranks;
- :mod:`.decoupling`: the (vector) relative degree and the decoupling matrix A(x);
- :mod:`.singular_set`: where det A(x) or the controllability determinant vanish;
- :mod:`.controllability`: bracket ranks, distributions, involutivity;
- :mod:`.zero_dynamics`: linearisation at the reference, transmission zeros, minimum phase;
- :mod:`.plant_analysis`: the :class:`Analysis` record and :func:`analyse`.

This package exports what other layers use; constants live in (and are imported from) their modules.
"""

from __future__ import annotations

from .controllability import controllability_ranks
from .decoupling import decoupling_matrix, relative_degree
from .lie import brackets, expanded_size, lie_bracket, lie_derivative, tidy_derivative
from .plant_analysis import Analysis, analyse
from .singular_set import singular_conditions
from .zero_dynamics import transmission_zeros
from .zero_test import (
    Sampler,
    equilibrate,
    evaluate_with_scale,
    finite_scale,
    is_identically_zero,
    matrix_at,
    numeric_rank,
    rank_at,
    ranks_at,
)

__all__ = ["Analysis", "analyse", "lie_derivative", "lie_bracket", "brackets", "tidy_derivative",
           "expanded_size", "relative_degree", "decoupling_matrix", "Sampler", "is_identically_zero",
           "numeric_rank", "evaluate_with_scale", "finite_scale", "matrix_at", "rank_at", "ranks_at",
           "equilibrate", "singular_conditions", "controllability_ranks", "transmission_zeros"]
