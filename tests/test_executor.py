"""The executor: the same results in task order on every backend, option checks, interrupts."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from conftest import alive, wait_for_workers

from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.studies import executor
from dtnmpc_cli.studies.executor import check_executor_options, run_tasks


def square_plus(x, y):
    return x * x + y


def fails_on_three(x):
    if x == 3:
        raise ValueError("three")
    return x


TASKS = [(i, 0.5 * i) for i in range(9)]
EXPECTED = [square_plus(*t) for t in TASKS]


def test_in_process_in_order_with_progress():
    seen = []
    assert run_tasks(square_plus, TASKS, progress=lambda d, t: seen.append((d, t))) == EXPECTED
    assert seen == [(i, 9) for i in range(1, 10)]


def test_processes_return_in_task_order():
    seen = []
    assert run_tasks(square_plus, TASKS, workers=2, progress=lambda d, t: seen.append(d)) == EXPECTED
    assert seen == list(range(1, 10))


def test_lazy_stream_is_consumed_with_bounded_lookahead():
    pulled = []

    class Stream:
        def __len__(self):
            return 20

        def __iter__(self):
            for i in range(20):
                pulled.append(i)
                yield (i, 0)

    done_when_pulled = []
    out = run_tasks(square_plus, Stream(), workers=2,
                    progress=lambda d, t: done_when_pulled.append((d, len(pulled))))
    assert out == [i * i for i in range(20)]
    # never more than 2 x workers tasks ahead of the finished ones
    assert all(p - d <= 4 for d, p in done_when_pulled)


def test_a_failing_task_raises_in_the_caller():
    with pytest.raises(ValueError, match="three"):
        run_tasks(fails_on_three, [(i,) for i in range(6)], workers=2)


@pytest.mark.parametrize("kwargs, fragment", [
    ({"workers": 0}, "at least 1"),
    ({"workers": -3}, "at least 1"),
    ({"workers": 2.5}, "whole number"),
    ({"workers": 2, "scheduler": "tcp://127.0.0.1:8786"}, "--scheduler and --workers"),
    ({"workers": 1, "scheduler": "tcp://127.0.0.1:8786"}, "--scheduler and --workers"),
    ({"scheduler": "tls://127.0.0.1:1"}, "tls:// is not supported; supported: tcp://HOST:PORT"),
    ({"scheduler": "ucx://127.0.0.1:1"}, "ucx:// is not supported"),
    ({"scheduler": "inproc://x"}, "inproc:// is not supported"),
    ({"scheduler": "tcp://127.0.0.1"}, "not an address"),
    ({"scheduler": "tcp://127.0.0.1:99999"}, "between 1 and 65535"),
    ({"scheduler": ""}, "needs an address"),
])
def test_bad_options_are_spec_errors(kwargs, fragment):
    from dtnmpc_cli.cli import FLAGS  # the library names parameters, the command line its flags
    with pytest.raises(SpecError) as info:
        check_executor_options(**kwargs)
    assert fragment in info.value.format(FLAGS)
    assert "--" not in str(info.value)
    with pytest.raises(SpecError):
        run_tasks(square_plus, TASKS, **kwargs)


def test_good_addresses_pass():
    for address in ("tcp://127.0.0.1:8786", "127.0.0.1:8786", "tcp://[::1]:8786", "tcp://sched.example:1"):
        check_executor_options(scheduler=address)


def test_workers_beyond_the_cores_are_capped(monkeypatch):
    monkeypatch.setattr(executor, "available_cores", lambda: 2)
    from dtnmpc_cli.cli import FLAGS
    from dtnmpc_cli.errors import name_parameters
    n, note = executor.capped_workers(12)
    assert (n, name_parameters(note, FLAGS)) == (2, "--workers 12 is more than the 2 core(s) of this machine; "
                                                    "using 2 worker processes")
    assert name_parameters(note).startswith("workers 12 is more")
    assert executor.capped_workers(2) == (2, None)
    with pytest.warns(RuntimeWarning, match="more than the 2 core"):
        assert run_tasks(square_plus, TASKS, workers=12) == EXPECTED


def test_unreachable_scheduler(monkeypatch):
    pytest.importorskip("dask.distributed")
    monkeypatch.setattr(executor, "DASK_CONNECT_TIMEOUT_S", 0.5)  # refused at once; the wait is all the time
    with pytest.raises(SpecError, match="cannot reach"):
        run_tasks(square_plus, TASKS, scheduler="tcp://127.0.0.1:1")


@pytest.mark.slow
def test_dask_matches_and_a_scheduler_without_workers_times_out(monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert run_tasks(square_plus, TASKS, scheduler=cluster.scheduler_address) == EXPECTED
    monkeypatch.setattr(executor, "DASK_WORKER_WAIT_S", 1.5)
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        t0 = time.monotonic()
        with pytest.raises(SpecError, match="has no workers"):
            run_tasks(square_plus, TASKS, scheduler=cluster.scheduler_address)
        assert time.monotonic() - t0 < 20


# ---- interrupts and orphans: real processes, real signals ------------------------------------

SLOW = textwrap.dedent("""
    import sys, time
    from dtnmpc_cli.studies.executor import run_tasks

    def slow(i):
        time.sleep(60)
        return i

    if __name__ == "__main__":
        print("started", flush=True)
        try:
            run_tasks(slow, [(i,) for i in range(8)], workers=2)
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            sys.exit(130)
""")


def _start(tmp_path, script=SLOW):
    path = tmp_path / "slow_main.py"
    path.write_text(script)
    return subprocess.Popen([sys.executable, str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=tmp_path, start_new_session=True)


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc")
def test_two_ctrl_c_stop_everything_quickly(tmp_path):
    proc = _start(tmp_path)
    try:
        kids = wait_for_workers(proc)
        time.sleep(1.0)  # the workers are inside the task
        # Ctrl-C in a terminal reaches the whole foreground process group
        os.killpg(proc.pid, signal.SIGINT)
        time.sleep(0.3)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, (out, err)
    assert b"interrupted" in out
    assert b"Traceback" not in err, err.decode()
    deadline = time.monotonic() + 5
    while any(alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(k) for k in kids)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc")
def test_workers_exit_when_the_parent_is_killed(tmp_path):
    proc = _start(tmp_path)
    kids = []
    try:
        kids = wait_for_workers(proc)
        proc.kill()
        proc.wait(timeout=5)
        deadline = time.monotonic() + 5
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(k) for k in kids)
    finally:
        for k in kids:
            if alive(k):
                os.kill(k, signal.SIGKILL)
        proc.stdout.close()
        proc.stderr.close()


class _FakeClient:
    """Stands in for a dask.distributed.Client connected to a scheduler with ``n`` workers."""

    def __init__(self, n):
        self.n, self.closed = n, False

    def wait_for_workers(self, count, timeout=None):
        if self.n < count:
            raise TimeoutError("no workers")

    def nthreads(self):
        return {f"tcp://10.0.0.{i}:1": 2 for i in range(self.n)}

    def close(self):
        self.closed = True


@pytest.mark.parametrize("n", [1, 3, 16])
def test_scheduler_workers_asks_the_scheduler_and_closes_the_client(monkeypatch, n):
    fake = _FakeClient(n)
    seen = []
    monkeypatch.setattr(executor, "_connect", lambda address: seen.append(address) or fake)
    assert executor.scheduler_workers("10.0.0.1:8786") == n
    assert seen == ["tcp://10.0.0.1:8786"] and fake.closed


def test_scheduler_workers_without_workers_is_a_spec_error(monkeypatch):
    fake = _FakeClient(0)
    monkeypatch.setattr(executor, "_connect", lambda address: fake)
    with pytest.raises(SpecError, match="has no workers"):
        executor.scheduler_workers("tcp://10.0.0.1:8786")
    assert fake.closed


def test_scheduler_workers_refuses_a_bad_address_before_connecting(monkeypatch):
    monkeypatch.setattr(executor, "_connect", lambda address: pytest.fail("connected"))
    with pytest.raises(SpecError, match="not supported"):
        executor.scheduler_workers("tls://10.0.0.1:8786")


@pytest.mark.parametrize("reply, words", [(None, "sent nothing"), (b"\xff" * 64, "Dask scheduler")])
def test_a_server_that_is_not_a_scheduler_is_bad_input_in_bounded_time(monkeypatch, reply, words):
    """A --scheduler address that accepts TCP but stays silent hung for minutes; one that answers with
    other bytes ended in an internal MemoryError. Both: exit 2 within the connect timeout."""
    pytest.importorskip("dask.distributed")
    import socket
    import threading

    from typer.testing import CliRunner

    from dtnmpc_cli.cli import app
    from dtnmpc_cli.studies import executor
    monkeypatch.setattr(executor, "DASK_CONNECT_TIMEOUT_S", 0.5)
    server = socket.create_server(("127.0.0.1", 0))
    held = []

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            held.append(conn)
            if reply:
                conn.sendall(reply)
    threading.Thread(target=serve, daemon=True).start()
    port = server.getsockname()[1]
    start = time.monotonic()
    try:
        res = CliRunner().invoke(app, ["montecarlo", "pendulum", "-n", "5", "--vary", "m=10%",
                                       "--scheduler", f"tcp://127.0.0.1:{port}"])
    finally:
        server.close()
        for c in held:
            c.close()
    assert res.exit_code == 2, res.output
    assert words in " ".join(res.output.split()) and "internal error" not in res.output
    assert time.monotonic() - start < 30
