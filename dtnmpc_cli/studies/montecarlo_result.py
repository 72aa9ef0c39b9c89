"""The result of a Monte Carlo study: per controller, every scenario's status and metrics.

:class:`ControllerStudy` holds one controller's statuses, metrics, failure
times and the decimated envelope of the first scenarios; :class:`MonteCarloResult`
the whole study (the scenarios' parameters are redrawn from the seed, not stored).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ..batch import STATUS_CODES, STATUS_NAMES
from ..settings import PlantSettings
from ..symbolic import SymbolicPlant
from .draws import VarySpec, draw_samples, iter_parameter_chunks, parameter_matrix
from .memory import DEFAULT_CHUNK

__all__ = ["ControllerStudy", "MonteCarloResult"]


def _short(arr) -> str:
    a = np.asarray(arr)
    return f"array{a.shape}"


@dataclass(eq=False, repr=False)
class ControllerStudy:
    """One controller over all scenarios.

    Attributes
    ----------
    controller : str
        ``"dtnmpc"`` or ``"flc"``.
    status : numpy.ndarray of int8, shape (N,)
        Index into :data:`~dtnmpc_cli.batch.STATUS_NAMES` (0 is ``"ok"``).
    metrics : dict of str to numpy.ndarray of shape (N,), or (N, m) for m > 1 inputs
        Every metric of every scenario (for m channels, column i of channel i: output i's
        metrics, input i's metrics); NaN where undefined. Failed runs keep what
        their partial trajectory defines (the CSV shows it); the percentiles leave
        them out.
    fail_time : numpy.ndarray, shape (N,)
        Time of each failure, s (NaN for runs that did not fail).
    t : numpy.ndarray, shape (T,)
        Decimated sample times for the envelope.
    y : numpy.ndarray, shape (K, T), or (K, T, m)
        Decimated outputs of the first K = min(N, ENVELOPE_RUNS) scenarios (NaN after a failure).
    r : numpy.ndarray, shape (T,), or (T, m)
        The reference at ``t``.
    """

    controller: str
    status: np.ndarray
    metrics: dict[str, np.ndarray]
    fail_time: np.ndarray
    t: np.ndarray
    y: np.ndarray
    r: np.ndarray

    def __repr__(self) -> str:
        return (f"ControllerStudy(controller={self.controller!r}, runs={len(self.status)}, "
                f"failed={int((self.status != 0).sum())}, envelope={_short(self.y)})")

    @property
    def ok(self) -> np.ndarray:
        """Runs that did not fail, bool array of shape (N,)."""
        return self.status == STATUS_CODES["ok"]

    @property
    def channels(self) -> int:
        """m, the number of output (and input) channels of each metric."""
        first = next(iter(self.metrics.values()), None)
        return 1 if first is None or np.ndim(first) == 1 else int(np.shape(first)[1])

    def shares(self) -> dict[str, float]:
        """Shares of runs that settled, did not settle and failed (each run counted once).

        With several outputs a run settled when every output settled.
        """
        n = len(self.status)
        ok = self.ok
        finite = np.isfinite(self.metrics["settling_time_s"])
        settled = ok & (finite if finite.ndim == 1 else finite.all(axis=1))
        return {"settled": float(settled.sum()) / n, "not_settled": float((ok & ~settled).sum()) / n,
                "failed": float((~ok).sum()) / n}

    def failures(self) -> dict[str, int]:
        """Number of failed runs per failure status."""
        return {name: int((self.status == code).sum()) for code, name in enumerate(STATUS_NAMES)
                if code and (self.status == code).any()}

    def values(self, key: str, channel: int | None = None) -> np.ndarray:
        """Metric ``key`` over the runs that did not fail and define it, shape (n,).

        ``channel``: which output/input channel, for m > 1 (required there).
        """
        vals = self.metrics[key]
        if vals.ndim == 2:
            if channel is None:
                raise ValueError(f"the study has {vals.shape[1]} channels: give the channel of {key!r}")
            vals = vals[:, channel]
        vals = vals[self.ok]
        return vals[np.isfinite(vals)]

    def percentiles(self, key: str, channel: int | None = None) -> dict | None:
        """p5 / p50 / p95 of metric ``key`` (of output/input ``channel`` for m > 1) over the runs
        that did not fail and define it.

        Returns
        -------
        dict or None
            ``{"p5", "p50", "p95", "n"}`` (``n`` the number of runs used), None when no run counts.
        """
        vals = self.values(key, channel)
        if vals.size == 0:
            return None
        p5, p50, p95 = np.percentile(vals, [5, 50, 95])
        return {"p5": float(p5), "p50": float(p50), "p95": float(p95), "n": int(vals.size)}

    def failed_share(self, t: np.ndarray) -> np.ndarray:
        """Share of all N runs that have failed by each time in ``t`` (shape (T,))."""
        times = np.sort(self.fail_time[np.isfinite(self.fail_time)])
        return np.searchsorted(times, np.asarray(t, dtype=float), side="right") / max(len(self.status), 1)


@dataclass(eq=False, repr=False)
class MonteCarloResult:
    """A whole Monte Carlo study.

    Attributes
    ----------
    plant : SymbolicPlant
        The nominal plant (the controllers' model).
    settings : PlantSettings
        Its file's settings (the simulated plant's parameters the draws vary).
    samples : int
        N, the number of scenarios.
    seed : int
    varies : tuple of VarySpec
        The varied parameters, in the order given.
    results : list of ControllerStudy
        One per controller.
    backend : str
        Where the chunks ran (``local``, ``2 local processes``, ``dask tcp://...``).
    warnings : list of str
        Warnings about the study (a lowered worker count); the parameters they name are
        marked (:func:`dtnmpc_cli.errors.parameter`): :func:`dtnmpc_cli.errors.name_parameters`
        shows them as text, the command line as its flags.
    chunk_size : int
        Scenarios per chunk actually used.
    memory_estimate : int
        Bytes the study was estimated to need before it ran.

    The scenarios' parameters are not stored (they can be large); :attr:`parameters`
    and :attr:`draws` redraw them from the seed.
    """

    plant: SymbolicPlant
    settings: PlantSettings
    samples: int
    seed: int
    varies: tuple[VarySpec, ...]
    results: list[ControllerStudy]
    backend: str = "local"
    warnings: list[str] = field(default_factory=list)
    chunk_size: int = DEFAULT_CHUNK
    memory_estimate: int = 0

    def __repr__(self) -> str:
        return (f"MonteCarloResult(plant={self.plant.name!r}, samples={self.samples}, seed={self.seed}, "
                f"varies=[{', '.join(v.describe() for v in self.varies)}], "
                f"controllers={[r.controller for r in self.results]}, backend={self.backend!r})")

    @property
    def draws(self) -> dict[str, np.ndarray]:
        """The varied parameters of every scenario, {name: shape (N,)} (redrawn from the seed)."""
        return draw_samples(self.plant, self.varies, self.samples, self.seed)

    @property
    def parameters(self) -> np.ndarray:
        """Every parameter of every scenario's plant, shape (N, m) (redrawn from the seed)."""
        return parameter_matrix(self.plant, self.settings, self.draws, self.samples, self.varies)

    def parameter_chunks(self) -> Iterator[tuple[int, int, np.ndarray]]:
        """:func:`iter_parameter_chunks` of this study (bounded memory)."""
        return iter_parameter_chunks(self.plant, self.settings, self.varies, self.samples, self.seed, self.chunk_size)
