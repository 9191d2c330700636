"""Shared test fixtures.

Every test process gets its own ROS_DOMAIN_ID and keeps DDS on loopback, so parallel runs
(CI, several developers on one machine) never cross-talk. Node processes started by tests
inherit both.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

_DOMAIN_LOCKS: list = []


def claim_domain(n: int = 1) -> int:
    """The first of ``n`` consecutive domains (10..99) that no other test process on this
    machine holds: each process holds an flock on a file per domain for as long as it runs
    (the kernel drops it when the process ends), so two runs started side by side never share
    one, as two picked by pid modulo 90 can. A test that needs graphs apart from its own (a
    demo's, a benchmark's workers, which take consecutive domains) calls it again: each call
    claims more (``from conftest import claim_domain``)."""
    import fcntl
    import tempfile

    first = os.getpid() % 90
    for i in range(90):
        start = 10 + (first + i) % 90
        if start + n - 1 > 99:
            continue
        held = []
        for domain in range(start, start + n):
            f = open(Path(tempfile.gettempdir()) / f'multicam_drive_test_domain_{domain}.lock',
                     'w')  # noqa: SIM115 - held open (and locked) until the process exits
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                break
            held.append(f)
        if len(held) == n:
            _DOMAIN_LOCKS.extend(held)
            return start
        for f in held:
            f.close()
    raise RuntimeError(f'no {n} free ROS domains left on this machine')


os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(claim_domain())
os.environ.setdefault('MUJOCO_GL', 'egl')
os.environ.setdefault('PYTHONUNBUFFERED', '1')
# Started from a background job (`cmd &` in a script), this process inherits SIGINT ignored,
# and so would every node it starts: Ctrl-C shutdown tests would then see nodes that never
# stop. A handled signal is reset to the default on exec, so the children get SIGINT back.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

BIN = Path(sys.executable).parent


@pytest.fixture
def ros_node() -> Iterator:
    """An rclpy node in the test process (its own context), destroyed afterwards."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f'test_probe_{os.getpid()}', context=ctx)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def matched(*subscriptions) -> bool:
    """Every subscription is matched with a publisher: endpoint matching, which under load
    can lag behind the graph's ``count_publishers`` by seconds."""
    return all(s.get_publisher_count() > 0 for s in subscriptions)


def publish_until(node, publish: Callable[[], None], predicate: Callable[[], bool],
                  timeout: float, period: float = 0.3) -> bool:
    """Call ``publish()`` again every ``period`` s, spinning ``node`` in between, until
    ``predicate()`` is true or ``timeout`` s pass (a reader that matches a writer late, or a
    best-effort one, misses what was sent before)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        publish()
        if spin_until(node, predicate, period):
            return True
    return predicate()


def spin_until(node, predicate: Callable[[], bool], timeout: float) -> bool:
    """Spin ``node`` until ``predicate()`` is true or ``timeout`` seconds pass."""
    import rclpy

    deadline = time.monotonic() + timeout
    executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        while time.monotonic() < deadline:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.01)
        return predicate()
    finally:
        executor.remove_node(node)


class NodeProcess:
    """A node (console script) running as a real process; output captured to a log file."""

    def __init__(self, script: str, args: list[str], log_path: Path,
                 cpus: set[int] | None = None):
        """``cpus``: run the process on these CPUs only. A small Python launcher sets the
        affinity and then execs the node, so every thread the node starts (DDS's included)
        inherits it; preexec_fn would do the same inside this test process, whose DDS
        threads make a fork-then-call unsafe."""
        self.log_path = log_path
        self._log = open(log_path, 'wb')  # noqa: SIM115 - closed in stop()
        cmd = [str(BIN / script), *args]
        if cpus is not None:
            cmd = [sys.executable, '-c', 'import os, sys; os.sched_setaffinity(0, '
                   f'{sorted(cpus)!r}); os.execv(sys.argv[1], sys.argv[1:])', *cmd]
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=os.environ.copy())

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors='replace')

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def start_node(tmp_path) -> Iterator[Callable[..., NodeProcess]]:
    """Start console-script nodes as processes; all are stopped at the end of the test."""
    started: list[NodeProcess] = []

    def _start(script: str, *args: str) -> NodeProcess:
        p = NodeProcess(script, list(args), tmp_path / f'{script}_{len(started)}.log')
        started.append(p)
        return p

    yield _start
    for p in started:
        p.stop()
