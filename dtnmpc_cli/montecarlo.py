"""Monte Carlo robustness studies: uncertain plant parameters, many closed-loop runs.

The controllers keep the nominal model; each scenario's simulated plant draws
the varied parameters (derived parameters follow). Samples are drawn once,
up front, from the seed, with one random stream per parameter (keyed by its
declaration index), so the numbers do not depend on the batch size, the
number of workers or the order of the ``--vary`` flags. Chunks of scenarios
are simulated by the batch simulator in this process, in local worker
processes (``workers``), or on a Dask distributed cluster (``scheduler``);
results are reassembled in scenario order.

SPEC forms: ``10%`` (uniform within +-10 % of nominal), ``0.09:0.12``
(uniform between the bounds), ``normal:0.104:0.005`` (normal, mean and
standard deviation).
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .batch import STATUS_CODES, STATUS_NAMES, simulate_batch
from .errors import SpecError
from .metrics import METRIC_NAMES, batch_metrics
from .symbolic import SymbolicPlant

__all__ = ["VarySpec", "parse_vary", "draw_samples", "parameter_matrix", "ControllerStudy",
           "MonteCarloResult", "run_montecarlo", "run_chunk", "study", "montecarlo_json", "DEFAULT_SEED",
           "DEFAULT_CHUNK"]

DEFAULT_SEED = 0
DEFAULT_CHUNK = 2000
_ENVELOPE_POINTS = 400

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


@dataclass(frozen=True)
class VarySpec:
    """How one parameter is drawn.

    Attributes
    ----------
    name : str
    kind : {"uniform", "normal"}
    a, b : float
        Bounds (uniform) or mean and standard deviation (normal).
    text : str
        The SPEC as written.
    """

    name: str
    kind: str
    a: float
    b: float
    text: str

    def describe(self) -> str:
        if self.kind == "uniform":
            return f"{self.name} ~ U({self.a:.6g}, {self.b:.6g})"
        return f"{self.name} ~ N({self.a:.6g}, {self.b:.6g}^2)"


def parse_vary(name: str, spec: str, plant: SymbolicPlant, where: str) -> VarySpec:
    """Parse one SPEC for parameter ``name``.

    Parameters
    ----------
    name, spec : str
    plant : SymbolicPlant
    where : str
        Named in error messages (``--vary m=10%`` or ``montecarlo.vary.m``).

    Raises
    ------
    SpecError
    """
    names = plant.parameter_names
    if name not in names:
        raise SpecError(f"unknown parameter {name!r}; the plant's parameters are "
                        f"{', '.join(names) or '(none)'}", key=where, file=plant.file)
    nominal = float(plant.parameter_values[names.index(name)])
    text = spec.strip().replace(" ", "")
    forms = "use 10% (uniform +-10 % of nominal), 0.09:0.12 (uniform bounds) or normal:MEAN:SD"
    m = re.fullmatch(rf"({_NUM})%", text)
    if m:
        pct = float(m.group(1))
        if not (0 < pct < 1e6) or not math.isfinite(pct):
            raise SpecError(f"the spread {spec!r} must be a positive percentage", key=where, file=plant.file)
        half = abs(nominal) * pct / 100.0
        if half == 0:
            raise SpecError(f"{name} is 0, so a percentage spread is empty; use bounds such as -0.1:0.1",
                            key=where, file=plant.file)
        return VarySpec(name, "uniform", nominal - half, nominal + half, spec)
    m = re.fullmatch(rf"({_NUM}):({_NUM})", text)
    if m:
        a, b = float(m.group(1)), float(m.group(2))
        if not (math.isfinite(a) and math.isfinite(b)) or a >= b:
            raise SpecError(f"the bounds {spec!r} need LOW:HIGH with LOW < HIGH", key=where, file=plant.file)
        return VarySpec(name, "uniform", a, b, spec)
    m = re.fullmatch(rf"normal:({_NUM}):({_NUM})", text, flags=re.IGNORECASE)
    if m:
        mu, sd = float(m.group(1)), float(m.group(2))
        if not (math.isfinite(mu) and math.isfinite(sd)) or sd <= 0:
            raise SpecError(f"{spec!r}: the standard deviation must be positive", key=where, file=plant.file)
        return VarySpec(name, "normal", mu, sd, spec)
    raise SpecError(f"cannot read the spread {spec!r}; {forms}", key=where, file=plant.file)


def parse_vary_option(option: str, plant: SymbolicPlant) -> VarySpec:
    """Parse ``NAME=SPEC`` from the command line."""
    if "=" not in option:
        raise SpecError(f"--vary {option!r} needs the form NAME=SPEC, e.g. m=10%")
    name, spec = option.split("=", 1)
    return parse_vary(name.strip(), spec, plant, f"--vary {option}")


def draw_samples(plant: SymbolicPlant, varies: Sequence[VarySpec], samples: int, seed: int
                 ) -> dict[str, np.ndarray]:
    """Draw every varied parameter for all scenarios at once.

    One stream per parameter, seeded by (seed, declaration index), so the draws
    do not depend on how the scenarios are later split.

    Returns
    -------
    dict of str to numpy.ndarray of shape (samples,)
    """
    out = {}
    for v in varies:
        idx = plant.parameter_names.index(v.name)
        rng = np.random.default_rng([int(seed), idx])
        out[v.name] = rng.uniform(v.a, v.b, samples) if v.kind == "uniform" else rng.normal(v.a, v.b, samples)
    return out


def parameter_matrix(plant: SymbolicPlant, draws: dict[str, np.ndarray], samples: int,
                     varies: Sequence[VarySpec] = ()) -> np.ndarray:
    """All parameters of every scenario's plant, shape (samples, m); refuse non-physical draws.

    A draw is refused when a parameter that is positive in the model becomes
    zero or negative (a negative mass), or when any parameter becomes non-finite.

    Raises
    ------
    SpecError
        Naming the parameter and how many samples are affected.
    """
    base = plant.plant_parameter_values
    nominal = plant.parameter_values
    cols = plant.parameter_vector(draws, base=base)
    with np.errstate(all="ignore"):
        P = np.column_stack([np.broadcast_to(np.asarray(c, dtype=float), (samples,)) for c in cols])
    where = {v.name: v.text for v in varies}
    for j, name in enumerate(plant.parameter_names):
        col = P[:, j]
        bad = ~np.isfinite(col)
        if bad.any():
            raise SpecError(f"{int(bad.sum())} of {samples} samples make parameter {name!r} non-finite; "
                            "narrow the spread", key=_where(name, where))
        if nominal[j] > 0:
            neg = col <= 0
            if neg.any():
                raise SpecError(f"{int(neg.sum())} of {samples} samples make {name!r} <= 0 (nominal "
                                f"{nominal[j]:.6g} > 0), which is not physical; narrow the spread",
                                key=_where(name, where))
    return P


def _where(name: str, varies: dict[str, str]) -> str:
    return f"--vary {name}={varies[name]}" if name in varies else f"parameters.{name}"


@dataclass(eq=False)
class ControllerStudy:
    """One controller over all scenarios.

    Attributes
    ----------
    controller : str
    status : numpy.ndarray of int, shape (N,)
    metrics : dict of str to numpy.ndarray of shape (N,)
        NaN where undefined.
    t : numpy.ndarray, shape (T,)
        Decimated sample times for the envelope.
    y : numpy.ndarray, shape (N, T)
    r : numpy.ndarray, shape (T,)
    """

    controller: str
    status: np.ndarray
    metrics: dict
    t: np.ndarray
    y: np.ndarray
    r: np.ndarray

    def shares(self) -> dict[str, float]:
        n = len(self.status)
        ok = self.status == 0
        settled = ok & np.isfinite(self.metrics["settling_time_s"])
        return {"settled": float(settled.sum()) / n, "not_settled": float((ok & ~settled).sum()) / n,
                "failed": float((~ok).sum()) / n}

    def failures(self) -> dict[str, int]:
        return {name: int((self.status == code).sum()) for code, name in enumerate(STATUS_NAMES)
                if code and (self.status == code).any()}

    def percentiles(self, key: str) -> dict | None:
        vals = self.metrics[key]
        vals = vals[np.isfinite(vals)]
        if vals.size == 0:
            return None
        p5, p50, p95 = np.percentile(vals, [5, 50, 95])
        return {"p5": float(p5), "p50": float(p50), "p95": float(p95), "n": int(vals.size)}


@dataclass(eq=False)
class MonteCarloResult:
    plant: SymbolicPlant
    samples: int
    seed: int
    varies: tuple
    draws: dict
    parameters: np.ndarray
    results: list
    backend: str = "local"
    warnings: list = field(default_factory=list)


# ---- the unit of work, the same for every backend -------------------------------------------

_PLANT_CACHE: dict = {}
_LAW_CACHE: dict = {}


def _text_key(plant_text: str, file: str) -> tuple:
    return (hashlib.sha256(plant_text.encode()).hexdigest(), file)


def _prime(plant_text: str, file: str, plant: SymbolicPlant, analysis) -> None:
    """Let this process reuse an already parsed and analysed plant."""
    _PLANT_CACHE.clear()
    _LAW_CACHE.clear()
    _PLANT_CACHE[_text_key(plant_text, file)] = (plant, analysis)


def _compiled(plant_text: str, file: str, controller: str, dt: float | None):
    from .pipeline import design
    pkey = _text_key(plant_text, file)
    if pkey not in _PLANT_CACHE:
        from .analysis import analyse
        from .loader import spec_from_text
        from .symbolic import build_plant
        plant = build_plant(spec_from_text(plant_text, file), file)
        _PLANT_CACHE.clear()  # one plant per process at a time
        _LAW_CACHE.clear()
        _PLANT_CACHE[pkey] = (plant, analyse(plant))
    plant, analysis = _PLANT_CACHE[pkey]
    lkey = (pkey, controller, dt)
    if lkey not in _LAW_CACHE:
        _LAW_CACHE[lkey] = design(analysis, controller, dt=dt)
    return plant, _LAW_CACHE[lkey]


def run_chunk(plant_text: str, file: str, controller: str, parameters: np.ndarray,
              t_final: float | None, dt: float | None, progress=None) -> dict:
    """Simulate one chunk of scenarios and reduce it to metrics.

    A plain function of plain data, so that it pickles to worker processes and
    Dask workers: the plant file's text travels, not a path.

    Returns
    -------
    dict
        ``status`` (n,), ``metrics`` {name: (n,)}, ``t`` (T,), ``y`` (n, T), ``r`` (T,).
    """
    plant, law = _compiled(plant_text, file, controller, dt)
    traj = simulate_batch(plant, law, parameters, t_final=t_final, dt=dt, progress=progress)
    metrics = batch_metrics(traj.t, traj.y, traj.r, traj.u, traj.v if controller == "flc" else None,
                            complete=traj.status == STATUS_CODES["ok"], u_ss=traj.u_ss,
                            u_limits=traj.u_limits)
    stride = max(1, math.ceil(len(traj.t) / _ENVELOPE_POINTS))
    return {"status": traj.status, "metrics": metrics, "t": traj.t[::stride], "y": traj.y[:, ::stride],
            "r": traj.r[::stride]}


def _combine(controller: str, parts: list[dict]) -> ControllerStudy:
    return ControllerStudy(
        controller=controller,
        status=np.concatenate([p["status"] for p in parts]),
        metrics={k: np.concatenate([p["metrics"][k] for p in parts]) for k in parts[0]["metrics"]},
        t=parts[0]["t"], y=np.concatenate([p["y"] for p in parts]), r=parts[0]["r"])


def run_montecarlo(plant: SymbolicPlant, plant_text: str, controllers: Sequence[str], samples: int,
                   varies: Sequence[VarySpec], seed: int = DEFAULT_SEED, *, workers: int = 1,
                   scheduler: str | None = None, chunk_size: int = DEFAULT_CHUNK,
                   t_final: float | None = None, dt: float | None = None,
                   progress: Callable[[float], None] | None = None,
                   analysis=None) -> MonteCarloResult:
    """Run a Monte Carlo study.

    Parameters
    ----------
    plant : SymbolicPlant
        The parsed plant (for validation and sampling).
    plant_text : str
        The plant file's text (sent to workers).
    controllers : sequence of str
    samples : int
    varies : sequence of VarySpec
    seed : int
    workers : int
        Local worker processes (1: this process).
    scheduler : str, optional
        Address of a running Dask distributed scheduler (``tcp://host:8786``).
    chunk_size : int
        Scenarios per chunk.
    progress : callable, optional
        ``progress(fraction_done)``.
    analysis : Analysis, optional
        The plant's analysis, if the caller has it (saves redoing it here).

    Returns
    -------
    MonteCarloResult
    """
    if samples < 1:
        raise SpecError(f"--samples must be at least 1, got {samples}")
    if workers < 1:
        raise SpecError(f"--workers must be at least 1, got {workers}")
    if chunk_size < 1:
        raise SpecError(f"the chunk size must be at least 1, got {chunk_size}")
    if analysis is not None:
        _prime(plant_text, plant.file, plant, analysis)
    draws = draw_samples(plant, varies, samples, seed)
    P = parameter_matrix(plant, draws, samples, varies)
    bounds = [(i, min(i + chunk_size, samples)) for i in range(0, samples, chunk_size)]
    tasks = [(c, lo, hi) for c in controllers for lo, hi in bounds]
    total = len(tasks)
    parts: dict = {}
    backend = "local"

    def report(done):
        if progress is not None:
            progress(done / total)

    if scheduler is not None:
        backend = f"dask {scheduler}"
        parts = _run_dask(scheduler, plant_text, plant.file, tasks, P, t_final, dt, report)
    elif workers > 1 and total > 1:
        backend = f"{workers} local processes"
        parts = _run_processes(workers, plant_text, plant.file, tasks, P, t_final, dt, report)
    else:
        for i, (c, lo, hi) in enumerate(tasks):
            cb = None
            if progress is not None:
                cb = (lambda k, K, i=i: progress((i + k / max(K, 1)) / total))
            parts[(c, lo)] = run_chunk(plant_text, plant.file, c, P[lo:hi], t_final, dt, cb)
            report(i + 1)
    results = [_combine(c, [parts[(c, lo)] for lo, _ in bounds]) for c in controllers]
    return MonteCarloResult(plant, samples, seed, tuple(varies), draws, P, results, backend)


def _run_processes(workers, text, file, tasks, P, t_final, dt, report) -> dict:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    out = {}
    ctx = mp.get_context("spawn")  # no fork of a process that may hold threads
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futs = {pool.submit(run_chunk, text, file, c, P[lo:hi], t_final, dt): (c, lo) for c, lo, hi in tasks}
        for done, fut in enumerate(as_completed(futs), start=1):
            out[futs[fut]] = fut.result()
            report(done)
    return out


def _run_dask(address, text, file, tasks, P, t_final, dt, report) -> dict:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise SpecError("--scheduler needs the optional Dask extra: pip install 'dtnmpc[dask]' "
                        "(or pip install '.[dask]' from a checkout)") from None
    try:
        client = Client(address, timeout=5)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SpecError(f"cannot reach the Dask scheduler at {address!r}: {exc} "
                        "(give an address such as tcp://HOST:8786)") from None
    out = {}
    try:
        futs = {}
        for c, lo, hi in tasks:
            f = client.submit(run_chunk, text, file, c, P[lo:hi], t_final, dt, pure=False)
            futs[f] = (c, lo)
        for done, fut in enumerate(as_completed(list(futs)), start=1):
            out[futs[fut]] = fut.result()
            report(done)
    finally:
        client.close()
    return out


def study(path, samples: int | None = None, seed: int | None = None, vary: Sequence[str] = (),
          controller: str = "both", *, workers: int = 1, scheduler: str | None = None,
          chunk_size: int = DEFAULT_CHUNK, t_final: float | None = None, dt: float | None = None,
          progress: Callable[[float], None] | None = None) -> MonteCarloResult:
    """A Monte Carlo study of a plant file, as ``dtnmpc montecarlo`` runs it.

    Parameters
    ----------
    path : str or path-like
        The plant file.
    samples, seed : int, optional
        Default: the file's ``[montecarlo]`` table (seed 0 when neither gives one).
    vary : sequence of str
        ``NAME=SPEC`` items; they extend or override the file's ``montecarlo.vary``.
    controller : {"both", "dtnmpc", "flc"}
    workers, scheduler, chunk_size, t_final, dt, progress
        As for :func:`run_montecarlo`.

    Raises
    ------
    SpecError
        Bad input (exit 2 on the command line).
    AnalysisError
        When the plant cannot be controlled.
    """
    from .analysis import analyse
    from .errors import AnalysisError
    from .loader import read_plant_text, spec_from_text
    from .pipeline import check_overrides, resolve_controllers
    from .symbolic import build_plant
    text = read_plant_text(path)  # read once: the text validated is the text the workers get
    plant = build_plant(spec_from_text(text, str(path)), str(path))
    check_overrides(plant, t_final, dt)
    mc = plant.spec.montecarlo
    n = samples if samples is not None else mc.samples
    if n is None:
        raise SpecError("give --samples N (or montecarlo.samples in the plant file)")
    if n < 1:
        raise SpecError(f"--samples must be at least 1, got {n}")
    specs = {name: parse_vary(name, s, plant, f"montecarlo.vary.{name}") for name, s in mc.vary.items()}
    for option in vary:
        v = parse_vary_option(option, plant)
        specs[v.name] = v
    if not specs:
        raise SpecError("nothing to vary: give --vary NAME=SPEC (e.g. m=10%) or a [montecarlo] vary table")
    names = resolve_controllers(plant, controller)
    analysis = analyse(plant)
    if analysis.failure is not None:
        raise AnalysisError(analysis.failure)
    s = seed if seed is not None else (mc.seed if mc.seed is not None else DEFAULT_SEED)
    return run_montecarlo(plant, text, names, n, list(specs.values()), s, workers=workers,
                          scheduler=scheduler, chunk_size=chunk_size, t_final=t_final, dt=dt,
                          progress=progress, analysis=analysis)


def montecarlo_json(result: MonteCarloResult) -> dict:
    """The ``montecarlo --json`` document (the contract's shape, plus a few keys)."""
    res = []
    for study in result.results:
        res.append({
            "controller": study.controller,
            "shares": study.shares(),
            "failures": study.failures(),
            "metrics": {k: study.percentiles(k) for k in METRIC_NAMES
                        if not (k == "v_max_abs" and study.controller != "flc")},
        })
    return {"plant": result.plant.name, "samples": result.samples, "seed": result.seed,
            "vary": {v.name: v.text for v in result.varies}, "backend": result.backend, "results": res}


def scenarios_csv(result: MonteCarloResult) -> str:
    """Every scenario's parameters and metrics, one row per scenario and controller."""
    import csv
    import io
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(result.plant.parameter_names)
    w.writerow(["sample", "controller", "status", *names, *METRIC_NAMES])
    for study in result.results:
        for i in range(result.samples):
            w.writerow([i, study.controller, STATUS_NAMES[study.status[i]],
                        *[repr(float(v)) for v in result.parameters[i]],
                        *["" if not np.isfinite(study.metrics[k][i]) else repr(float(study.metrics[k][i]))
                          for k in METRIC_NAMES]])
    return buf.getvalue()
