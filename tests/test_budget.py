"""run_bounded: steps that exceed their CPU or memory budget stop, in the main thread and others."""

from __future__ import annotations

import threading
import time

import pytest
import sympy as sp

from dtnmpc_cli.budget import BudgetExceeded, run_bounded

x = sp.Symbol("x")


def slow_factor():
    # the determinant of 03f: a sum of reciprocals in many symbols, minutes in sympy's factor.
    # From an empty cache and in symbols no other test has used (fresh Dummies): an earlier
    # factor, interrupted or not, leaves partial results in sympy's caches (clear_cache does not
    # reach all of them, and a forked worker inherits them), and from there the rest once fit in
    # the budget (the box held the factor's result in CI; a full local run failed once more)
    from sympy.core.cache import clear_cache
    clear_cache()
    xd, *ad = sp.symbols("x a0:12", cls=sp.Dummy)
    return sp.factor(sum(1 / (xd + ai) for ai in ad))


def spin():
    while True:
        pass


def swallowing_spin():
    # sympy catches Exception in places; the budget must not be swallowed by that
    while True:
        try:
            sum(range(1000))
        except Exception:  # noqa: BLE001
            pass


def grow():
    blocks = []
    while True:
        blocks.append(b"x" * (1 << 22))


def in_thread(fn):
    box = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001
            box["error"] = exc
    t = threading.Thread(target=run)
    t.start()
    t.join(120)
    assert not t.is_alive()
    return box


@pytest.mark.slow
@pytest.mark.parametrize("step", [slow_factor, spin, swallowing_spin])
@pytest.mark.parametrize("where", ["main", "thread"])
def test_step_over_its_cpu_budget_stops(step, where):
    start = time.perf_counter()
    call = lambda: run_bounded(step, cpu_seconds=0.5)  # noqa: E731
    if where == "main":
        with pytest.raises(BudgetExceeded):
            call()
    else:
        box = in_thread(call)
        assert isinstance(box.get("error"), BudgetExceeded), box  # the box says what came back instead
    assert time.perf_counter() - start < 60  # wall clock on a loaded machine; CPU is 0.5 s


@pytest.mark.parametrize("where", ["main", "thread"])
def test_step_over_its_memory_budget_stops(where):
    call = lambda: run_bounded(grow, cpu_seconds=30, memory_bytes=200 << 20)  # noqa: E731
    if where == "main":
        with pytest.raises(BudgetExceeded):
            call()
    else:
        assert isinstance(in_thread(call).get("error"), BudgetExceeded)


@pytest.mark.parametrize("where", ["main", "thread"])
def test_results_and_errors_come_back(where):
    ok = lambda: run_bounded(sp.factor, x ** 2 - 1)  # noqa: E731
    bad = lambda: run_bounded(lambda: 1 / 0)  # noqa: E731
    if where == "main":
        assert ok() == (x - 1) * (x + 1)
        with pytest.raises(ZeroDivisionError):
            bad()
    else:
        assert in_thread(ok)["value"] == (x - 1) * (x + 1)
        assert isinstance(in_thread(bad)["error"], ZeroDivisionError)


def test_no_timer_left_behind():
    import signal
    run_bounded(sp.factor, x ** 2 - 1)
    assert signal.getitimer(signal.ITIMER_PROF) == (0.0, 0.0)
    assert signal.getsignal(signal.SIGPROF) in (signal.SIG_DFL, None, signal.SIG_IGN)
