"""Where batches of independent work run: this process, local worker processes, or Dask.

One entry point, :func:`run_tasks`, runs ``function(*task)`` for a stream of
tasks and returns the results in task order, whatever the backend, so the
numbers cannot depend on it. Three backends:

- this process (``workers`` None or 1, no ``scheduler``);
- ``workers`` local processes (started with ``spawn``: no fork of a process
  that may hold threads); the count is capped at the machine's cores;
- a running Dask distributed scheduler at ``scheduler`` (``tcp://HOST:PORT``;
  needs the optional ``dask`` extra on the client and every worker).

Local workers ignore SIGINT (the parent alone handles Ctrl-C: it cancels the
queued work and stops the workers, so a second Ctrl-C has nothing to wait
for) and exit by themselves when their parent dies (a watchdog thread
polls the parent's process id). At most ``2 x workers`` tasks are in flight,
so a long lazy task stream is consumed in bounded memory.

Errors: :class:`~dtnmpc_cli.errors.SpecError` for a bad worker count or
scheduler address, an unreachable scheduler, or one without workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import re
import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Sized
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from ..errors import SpecError, name_parameters, parameter

__all__ = ["run_tasks", "check_executor_options", "capped_workers", "available_cores", "scheduler_workers",
           "DASK_WORKER_WAIT_S", "SUPPORTED_PROTOCOLS"]

#: Seconds to wait for a Dask scheduler to have at least one worker (and, during
#: a run, for workers to come back after all of them left) before giving up.
DASK_WORKER_WAIT_S = 30.0

#: Seconds to wait when connecting to a Dask scheduler.
DASK_CONNECT_TIMEOUT_S = 5.0

#: Scheduler address protocols we can connect to (TLS needs certificates we do not take, UCX
#: needs a special build of Dask).
SUPPORTED_PROTOCOLS = ("tcp",)

#: How often a local worker checks that its parent is still alive, s.
_WATCHDOG_PERIOD_S = 0.5

_ADDRESS = re.compile(r"^(?:(?P<proto>[A-Za-z][A-Za-z0-9+.-]*)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+)"
                      r":(?P<port>\d{1,5})/?$")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def capped_workers(workers: int | None) -> tuple[int | None, str | None]:
    """The worker count to use and, when it had to be lowered, a warning saying so.

    More processes than cores only add memory (each holds the compiled model and a
    chunk of work) and no speed.
    """
    if workers is None:
        return None, None
    cores = available_cores()
    if workers > cores:
        return cores, (f"{parameter('workers')} {workers} is more than the {cores} core(s) of this machine; "
                       f"using {cores} worker processes")
    return workers, None


def check_executor_options(workers: int | None = None, scheduler: str | None = None) -> None:
    """Validate the backend options before any work starts.

    Parameters
    ----------
    workers : int, optional
        Local worker processes; at least 1.
    scheduler : str, optional
        Dask scheduler address, ``tcp://HOST:PORT`` (or ``HOST:PORT``).

    Raises
    ------
    SpecError
        A worker count below 1 or not an integer, a malformed address, an unsupported
        protocol, or both options together.
    """
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int):
            raise SpecError(f"{parameter('workers')} must be a whole number, got {workers!r}")
        if workers < 1:
            raise SpecError(f"{parameter('workers')} must be at least 1, got {workers}")
    if scheduler is None:
        return
    if workers is not None:
        raise SpecError(f"{parameter('scheduler')} and {parameter('workers')} cannot be used together: with {parameter('scheduler')} the Dask "
                        f"cluster's workers do the work; drop {parameter('workers')} (or drop {parameter('scheduler')} to use "
                        "local processes)")
    _parse_address(scheduler)


def _parse_address(address: object) -> str:
    """Return ``tcp://HOST:PORT`` for a valid address; raise SpecError otherwise."""
    supported = ", ".join(f"{p}://HOST:PORT" for p in SUPPORTED_PROTOCOLS)
    if not isinstance(address, str) or not address.strip():
        raise SpecError(f"{parameter('scheduler')} needs an address such as tcp://HOST:8786, got {address!r}")
    text = address.strip()
    m = _ADDRESS.match(text)
    proto = text.split("://", 1)[0].lower() if "://" in text else "tcp"
    if proto not in SUPPORTED_PROTOCOLS:
        raise SpecError(f"{parameter('scheduler')} {address}: the protocol {proto}:// is not supported; "
                        f"supported: {supported}")
    if m is None:
        raise SpecError(f"{parameter('scheduler')} {address}: not an address of the form {supported}")
    port = int(m.group("port"))
    if not 1 <= port <= 65535:
        raise SpecError(f"{parameter('scheduler')} {address}: the port must be between 1 and 65535")
    return f"tcp://{m.group('host')}:{port}"


def run_tasks(function: Callable, tasks: Iterable[tuple], *, workers: int | None = None,
              scheduler: str | None = None,
              progress: Callable[[int, int], None] | None = None) -> list:
    """Run ``function(*task)`` for each task and return the results in task order.

    Parameters
    ----------
    function : callable
        A module-level function (it is pickled by reference to worker processes).
    tasks : sequence of tuple
        Picklable positional arguments, one tuple per task. Any iterable with
        ``len()`` works; it is consumed lazily, in order, with at most
        ``2 x workers`` tasks in flight, so a lazily generated stream stays in
        bounded memory.
    workers : int, optional
        None or 1: run in this process. More: that many spawned local processes
        (capped at the cores of the machine, with a ``RuntimeWarning``).
    scheduler : str, optional
        Address of a running Dask distributed scheduler, ``tcp://HOST:PORT``.
    progress : callable, optional
        ``progress(done, total)``, called in this process after each task completes.

    Returns
    -------
    list
        ``function``'s results, in the order of ``tasks``.

    Raises
    ------
    SpecError
        A bad worker count or scheduler address, an unreachable scheduler, or a
        scheduler without workers for :data:`DASK_WORKER_WAIT_S` seconds.
    KeyboardInterrupt
        On Ctrl-C, after the queued work is cancelled and the workers are stopped.
    """
    check_executor_options(workers, scheduler)
    if isinstance(tasks, Sized):
        total = len(tasks)
    else:
        tasks = list(tasks)
        total = len(tasks)

    def report(done: int) -> None:
        if progress is not None:
            progress(done, total)

    if scheduler is not None:
        return _run_dask(_parse_address(scheduler), function, tasks, total, report)
    n, warning = capped_workers(workers)
    if warning is not None:
        warnings.warn(name_parameters(warning), RuntimeWarning, stacklevel=2)
    if n is None or n == 1 or total <= 1:
        out = []
        for i, task in enumerate(tasks, start=1):
            out.append(function(*task))
            report(i)
        return out
    return _run_processes(n, function, tasks, total, report)


# ---- local processes --------------------------------------------------------------------------

def _worker_init(parent_pid: int) -> None:
    """In each local worker: leave Ctrl-C to the parent, and exit when the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            time.sleep(_WATCHDOG_PERIOD_S)
            if os.getppid() != parent_pid:  # re-parented: the parent died
                os._exit(1)

    threading.Thread(target=watch, name="dtnmpc-parent-watchdog", daemon=True).start()


def _run_processes(workers: int, function: Callable, tasks: Iterable[tuple], total: int,
                   report: Callable[[int], None]) -> list:
    results: list[Any] = [None] * total
    ctx = mp.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                               initargs=(os.getpid(),))
    pending: dict = {}
    it = iter(enumerate(tasks))
    done = 0
    try:
        exhausted = False
        while True:
            while not exhausted and len(pending) < 2 * workers:
                try:
                    i, task = next(it)
                except StopIteration:
                    exhausted = True
                    break
                pending[pool.submit(function, *task)] = i
            if not pending:
                break
            finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in finished:
                results[pending.pop(fut)] = fut.result()
                done += 1
                report(done)
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)
    return results


def _stop_pool(pool) -> None:
    """Stop the workers now (Ctrl-C, an error, or a failed task); queued work ends with the pool."""
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None  # a 2nd Ctrl-C waits
    try:
        # No fut.cancel() / cancel_futures here: the pool's manager thread then marks every
        # pending future broken, and on Python 3.11 a future cancelled before that makes it
        # raise InvalidStateError in its thread (a traceback on stderr).
        processes = list(getattr(pool, "_processes", {}).values())
        for p in processes:
            if p.is_alive():
                p.terminate()
        pool.shutdown(wait=False)
        deadline = time.monotonic() + 3.0
        for p in processes:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(1.0)
    finally:
        if in_main:
            signal.signal(signal.SIGINT, previous)


# ---- Dask -------------------------------------------------------------------------------------

def _connect(address: str):
    """A Dask client connected to the scheduler at ``address`` (``tcp://HOST:PORT``).

    Raises
    ------
    SpecError
        Without the optional Dask extra, or when the scheduler cannot be reached.
    """
    try:
        from dask.distributed import Client  # lazy: an optional extra, and slow start-up
    except ImportError:
        raise SpecError(f"{parameter('scheduler')} needs the optional Dask extra: pip install 'dtnmpc[dask]' "
                        "(or pip install '.[dask]' from a checkout)") from None
    _probe_scheduler(address)
    try:
        return Client(address, timeout=DASK_CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise SpecError(f"cannot reach the Dask scheduler at {address!r}: {exc} "
                        "(give the address of a running scheduler, e.g. tcp://HOST:8786)") from None


def _probe_scheduler(address: str) -> None:
    """Refuse, within :data:`DASK_CONNECT_TIMEOUT_S`, a TCP address that is not a Dask scheduler.

    A scheduler writes its handshake as soon as a connection is accepted; a server that
    accepts and stays silent would keep the client waiting for ever (the client's own
    timeout covers the connection, not the handshake). Other protocols are left to the client.

    Raises
    ------
    SpecError
        When nothing listens there, or what listens sends nothing in time.
    """
    import re  # start-up time: only a --scheduler run connects
    import socket  # start-up time: only a --scheduler run connects
    m = re.fullmatch(r"(?:tcp://)?\[?([^\[\]/]+?)\]?:(\d+)/?", address.strip())
    if m is None:
        return
    host, port = m.group(1), int(m.group(2))
    try:
        with socket.create_connection((host, port), timeout=DASK_CONNECT_TIMEOUT_S) as sock:
            sock.settimeout(DASK_CONNECT_TIMEOUT_S)
            first = sock.recv(1)
    except TimeoutError:
        raise SpecError(f"the server at {address!r} accepted the connection but sent nothing in "
                        f"{DASK_CONNECT_TIMEOUT_S:g} s: it is not a Dask scheduler (give the address of a "
                        "running scheduler, e.g. tcp://HOST:8786)") from None
    except OSError as exc:
        raise SpecError(f"cannot reach the Dask scheduler at {address!r}: {exc.strerror or exc} "
                        "(give the address of a running scheduler, e.g. tcp://HOST:8786)") from None
    if not first:
        raise SpecError(f"the server at {address!r} closed the connection at once: it is not a Dask "
                        "scheduler (give the address of a running scheduler, e.g. tcp://HOST:8786)")


def scheduler_workers(scheduler: str) -> int:
    """The number of workers the Dask scheduler at ``scheduler`` has now (waiting for the first one).

    Parameters
    ----------
    scheduler : str
        ``tcp://HOST:PORT`` (or ``HOST:PORT``).

    Returns
    -------
    int
        At least 1.

    Raises
    ------
    SpecError
        As :func:`run_tasks` for a bad or unreachable scheduler, or one without workers for
        :data:`DASK_WORKER_WAIT_S` seconds.
    """
    address = _parse_address(scheduler)
    client = _connect(address)
    try:
        _wait_for_workers(client, address)
        return max(1, _n_workers(client))
    finally:
        client.close()


def _run_dask(address: str, function: Callable, tasks: Iterable[tuple], total: int,
              report: Callable[[int], None]) -> list:
    client = _connect(address)
    from dask.distributed import wait  # lazy: an optional extra, and slow start-up
    results: list[Any] = [None] * total
    pending: dict = {}
    try:
        _wait_for_workers(client, address)
        it = iter(enumerate(tasks))
        exhausted = False
        done = 0
        idle_since = None
        while True:
            limit = 2 * max(1, _n_workers(client))
            while not exhausted and len(pending) < limit:
                try:
                    i, task = next(it)
                except StopIteration:
                    exhausted = True
                    break
                pending[client.submit(function, *task, pure=False)] = i
            if not pending:
                break
            try:
                finished, _ = wait(list(pending), timeout=1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:  # distributed.wait raises on a timeout
                finished = set()
            if not finished:
                # every worker left during the run: do not wait for ever
                if _n_workers(client) == 0:
                    idle_since = idle_since or time.monotonic()
                    if time.monotonic() - idle_since > DASK_WORKER_WAIT_S:
                        raise SpecError(f"the Dask scheduler at {address} lost all its workers and none "
                                        f"came back within {DASK_WORKER_WAIT_S:g} s")
                else:
                    idle_since = None
                continue
            for fut in finished:
                results[pending.pop(fut)] = fut.result()
                done += 1
                report(done)
    except BaseException:
        try:
            client.cancel(list(pending))
        except Exception:  # the client may already be broken
            pass
        raise
    finally:
        client.close()
    return results


def _n_workers(client) -> int:
    try:
        return len(client.nthreads())
    except Exception:
        return 0


def _wait_for_workers(client, address: str) -> None:
    try:
        client.wait_for_workers(1, timeout=DASK_WORKER_WAIT_S)
    except (TimeoutError, OSError) as exc:
        if isinstance(exc, OSError) and not isinstance(exc, TimeoutError):
            raise SpecError(f"lost the connection to the Dask scheduler at {address}: {exc}") from None
        raise SpecError(f"the Dask scheduler at {address} has no workers (waited {DASK_WORKER_WAIT_S:g} s); "
                        f"start some with `dask worker {address}`") from None
