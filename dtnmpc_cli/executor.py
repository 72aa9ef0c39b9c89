"""Running independent tasks: in this process, in local worker processes, or on Dask.

``function(*task)`` is called once per task; results come back in task order,
whatever the backend, so callers get the same numbers for any worker count.
"""

from __future__ import annotations

from typing import Callable, Sequence

from .errors import SpecError

__all__ = ["run_tasks", "check_executor_options"]


def check_executor_options(workers: int | None = None, scheduler: str | None = None) -> None:
    """Refuse a bad worker count or scheduler address.

    Raises
    ------
    SpecError
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SpecError(f"--workers must be a whole number of at least 1, got {workers!r}")
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        raise SpecError(f"--scheduler needs an address such as tcp://HOST:8786, got {scheduler!r}")


def run_tasks(function: Callable, tasks: Sequence[tuple], *, workers: int | None = None,
              scheduler: str | None = None,
              progress: Callable[[int, int], None] | None = None) -> list:
    """Run ``function(*task)`` for each task and return the results in task order.

    Parameters
    ----------
    function : callable
        A module-level function (it is pickled to workers).
    tasks : sequence of tuple
        Picklable arguments of each call.
    workers : int, optional
        Local worker processes (spawned); None or 1: this process.
    scheduler : str, optional
        Address of a running Dask distributed scheduler.
    progress : callable, optional
        ``progress(done, total)`` after each task.

    Raises
    ------
    SpecError
        For bad options, a missing Dask installation or an unreachable scheduler.
    """
    check_executor_options(workers, scheduler)
    tasks = [tuple(t) for t in tasks]
    total = len(tasks)
    results: list = [None] * total

    def report(done):
        if progress is not None:
            progress(done, total)

    if scheduler is not None:
        return _run_dask(function, tasks, scheduler, report)
    if workers is None or workers == 1 or total <= 1:
        for i, task in enumerate(tasks):
            results[i] = function(*task)
            report(i + 1)
        return results
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    ctx = mp.get_context("spawn")  # no fork of a process that may hold threads
    with ProcessPoolExecutor(max_workers=min(workers, total), mp_context=ctx) as pool:
        futures = {pool.submit(function, *task): i for i, task in enumerate(tasks)}
        for done, fut in enumerate(as_completed(futures), start=1):
            results[futures[fut]] = fut.result()
            report(done)
    return results


def _run_dask(function, tasks, address, report) -> list:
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
    results: list = [None] * len(tasks)
    try:
        futures = {client.submit(function, *task, pure=False): i for i, task in enumerate(tasks)}
        for done, fut in enumerate(as_completed(list(futures)), start=1):
            results[futures[fut]] = fut.result()
            report(done)
    finally:
        client.close()
    return results
