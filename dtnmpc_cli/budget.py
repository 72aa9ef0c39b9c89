"""Budgets for symbolic steps whose cost cannot be predicted from their input's size.

sympy's factorisation, elimination and determinant can take minutes and
gigabytes on expressions of thirty operations (a sum of ten reciprocals), so
no size threshold bounds them. :func:`run_bounded` runs such a step under a
budget of CPU time and memory and raises :class:`BudgetExceeded` when the
step uses it up; the caller then reports "not determined" or leaves the
optional result out.

How: in the main thread, the step runs in this process under a CPU-time
interval timer (``ITIMER_PROF``) whose handler also watches the resident
memory; the exception derives from ``BaseException`` so that sympy's own
``except Exception`` clauses cannot swallow it. In other threads (a signal
handler can only be set in the main thread) the step runs in a forked worker
process with ``RLIMIT_CPU`` and ``RLIMIT_AS`` set, killed past a wall-clock
limit. Where neither is available the step is not run at all.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

__all__ = ["BudgetExceeded", "run_bounded", "STEP_CPU_SECONDS", "STEP_MEMORY_BYTES"]

#: CPU time one bounded symbolic step may use, s.
STEP_CPU_SECONDS = 1.0
#: Memory one bounded symbolic step may add to the process, bytes.
STEP_MEMORY_BYTES = 1 << 30
#: How often the in-process watchdog looks at the time and memory used, s of CPU time.
_TICK = 0.02


class BudgetExceeded(BaseException):
    """A bounded step ran out of CPU time or memory (or could not be run bounded).

    A ``BaseException``, like ``KeyboardInterrupt``, so that broad ``except
    Exception`` clauses inside sympy let it through.
    """


_local = threading.local()


def _resident_bytes() -> int | None:
    try:
        with open("/proc/self/statm", "rb") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def run_bounded(fn: Callable[..., Any], *args: Any, cpu_seconds: float = STEP_CPU_SECONDS,
                memory_bytes: int = STEP_MEMORY_BYTES) -> Any:
    """Call ``fn(*args)`` within a budget of CPU time and added memory.

    Parameters
    ----------
    fn : callable
        The step; in a worker process its result must be picklable.
    *args
        Its arguments.
    cpu_seconds : float
        CPU time the step may use.
    memory_bytes : int
        Memory the step may add.

    Returns
    -------
    object
        What ``fn`` returned.

    Raises
    ------
    BudgetExceeded
        When the step used up its budget, or no way to bound it exists here.
    Exception
        Whatever ``fn`` raised.
    """
    if getattr(_local, "active", False):
        return fn(*args)  # already inside a budget, which bounds this step too
    if threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer"):
        return _in_process(fn, args, cpu_seconds, memory_bytes)
    if hasattr(os, "fork"):
        return _in_worker(fn, args, cpu_seconds, memory_bytes)
    raise BudgetExceeded("no way to bound this step on this platform")


def _in_process(fn, args, cpu_seconds, memory_bytes):
    start_cpu = time.process_time()
    start_mem = _resident_bytes()
    state = {"why": None}

    def watchdog(signum, frame):
        if state.get("done"):
            return
        if state["why"] is not None:
            raise BudgetExceeded(state["why"])  # raised again until the step gives up
        if time.process_time() - start_cpu > cpu_seconds:
            state["why"] = f"more than {cpu_seconds:g} s of CPU time"
        else:
            mem = _resident_bytes()
            if start_mem is not None and mem is not None and mem - start_mem > memory_bytes:
                state["why"] = f"more than {memory_bytes >> 20} MiB of memory"
        if state["why"] is not None:
            raise BudgetExceeded(state["why"])

    previous_handler = signal.signal(signal.SIGPROF, watchdog)
    previous_timer = signal.setitimer(signal.ITIMER_PROF, _TICK, _TICK)
    _local.active = True
    try:
        return fn(*args)
    finally:
        state["done"] = True
        signal.setitimer(signal.ITIMER_PROF, 0, 0)
        _local.active = False
        signal.signal(signal.SIGPROF, previous_handler)
        if previous_timer[0] > 0:
            signal.setitimer(signal.ITIMER_PROF, *previous_timer)


def _in_worker(fn, args, cpu_seconds, memory_bytes):
    import resource  # here, not at the top: POSIX only (the caller runs this only where fork exists)
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the worker: bounded by the kernel, reports through the pipe
        try:
            os.close(read_fd)
            cpu = max(1, int(cpu_seconds + 0.999))
            resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
            try:
                with open("/proc/self/statm", "rb") as fh:
                    size = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
                resource.setrlimit(resource.RLIMIT_AS, (size + memory_bytes, size + memory_bytes))
            except (OSError, ValueError):
                pass
            _local.active = True
            try:
                payload = pickle.dumps(("ok", fn(*args)))
            except MemoryError:
                payload = pickle.dumps(("budget", "memory"))
            except Exception as exc:  # noqa: BLE001 - handed to the parent as it was
                try:
                    payload = pickle.dumps(("error", exc))
                except Exception:  # noqa: BLE001
                    payload = pickle.dumps(("error", RuntimeError(repr(exc))))
            view = memoryview(payload)
            while view:
                view = view[os.write(write_fd, view):]
        finally:
            os._exit(0)
    os.close(write_fd)
    chunks = []
    deadline = time.monotonic() + 5 * cpu_seconds + 5  # a starved machine still gets an answer
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BudgetExceeded(f"more than {5 * cpu_seconds + 5:g} s of wall-clock time")
            ready, _, _ = select.select([read_fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(read_fd, 1 << 16)
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(read_fd)
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        os.waitpid(pid, 0)
    if not chunks:
        raise BudgetExceeded(f"more than {cpu_seconds:g} s of CPU time or "
                             f"{memory_bytes >> 20} MiB of memory")
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "ok":
        return value
    if kind == "budget":
        raise BudgetExceeded(f"more than {memory_bytes >> 20} MiB of memory")
    raise value
