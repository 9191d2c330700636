"""Plumbing shared by every node: parameter declaration with descriptors and ranges, QoS
profiles, throttled per-fault logging, and the standard ``main()``."""
from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterValueException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.signals import SignalHandlerOptions

# Cameras: the sensor-data profile (best effort, shallow: a slow consumer never builds a
# queue). Per-frame results and indicators: small messages, reliable (compatible with any
# subscriber, nothing lost in lock-step runs), shallow. Commands: reliable, depth 1.
SENSOR_QOS = qos_profile_sensor_data
# Camera publishers: reliable is compatible with sensor-data (best effort) and reliable
# subscribers alike; a depth of 5 lets a slow reliable reader (a bag recorder on a loaded
# machine) get a lost fragment resent before the sample is overwritten. Depth-1 readers
# still see only the newest frame, so this adds no latency.
SENSOR_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
RESULT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def declare(node: Node, name: str, default: Any, description: str,
            lo: float | None = None, hi: float | None = None, step: float = 0.0,
            read_only: bool = False) -> Any:
    """Declare a parameter with a descriptor (and a range for numbers); return its value."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if lo is not None and hi is not None:
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi),
                                               step=int(step))]
        elif isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                            to_value=float(hi), step=step)]
    return node.declare_parameter(name, default, desc).value


class FaultLog:
    """One throttled log line per kind of fault, with a count of how many were dropped."""

    def __init__(self, node: Node, period_s: float = 5.0):
        self._node = node
        self._period = period_s
        self._last: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def report(self, kind: str, message: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._last.get(kind, -1e9) >= self._period:
            self._last[kind] = now
            self._node.get_logger().warning(
                f'rejected input [{kind}] (x{self.counts[kind]} so far): {message}')


def _raise_interrupt(signum, frame):  # SIGTERM -> the same clean path as Ctrl-C
    del signum, frame
    raise KeyboardInterrupt


EXECUTOR_ENV = 'MULTICAM_DRIVE_EXECUTOR'


def _spin(node: Node) -> None:
    """Spin ``node``: ``rclpy.spin`` (SingleThreadedExecutor), or with
    ``MULTICAM_DRIVE_EXECUTOR=events`` rclpy's C++ EventsExecutor (rclpy.experimental), which
    costs far less per callback (``multicam-drive bench`` measures both).

    The EventsExecutor catches exceptions raised inside callbacks, so there SIGINT / SIGTERM
    only set a flag, checked between ``spin_once`` calls (at most 0.1 s apart); the node then
    leaves through the same KeyboardInterrupt path (``on_shutdown`` runs)."""
    if os.environ.get(EXECUTOR_ENV, '') != 'events':
        # spin_once with a wall-clock timeout: SIGINT / SIGTERM are handled within 0.1 s even
        # when no timer can fire (use_sim_time while /clock has stopped)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        try:
            while node.context.ok():
                executor.spin_once(timeout_sec=0.1)
        finally:
            executor.remove_node(node)
        return
    from rclpy.experimental import EventsExecutor

    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    try:
        while node.context.ok() and not stop:
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.remove_node(node)
    raise KeyboardInterrupt


def run_node(factory: Callable[[], Node], args: list[str] | None = None,
             on_shutdown: Callable[[Node], None] | None = None,
             help_text: str | None = None,
             fatal: tuple[type[Exception], ...] = ()) -> None:
    """init / spin / try_shutdown, as in ros2/demos.

    rclpy's own signal handlers would shut the context down before we could publish, so
    SIGINT and SIGTERM raise KeyboardInterrupt instead; ``on_shutdown`` then runs while the
    context is still valid (the controller sends its final zero twist there).
    """
    argv = sys.argv[1:] if args is None else args
    user_args = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    if {'-h', '--help'} & set(user_args):
        print(help_text or 'usage: <node> [--ros-args -p name:=value -r from:=to ...]')
        raise SystemExit(0)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    node = None
    try:
        node = factory()
        _spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterException, InvalidParameterValueException, *fatal) as exc:
        # one clear line (which parameter or file, what is allowed), no traceback, exit 2;
        # ``fatal`` names the node's own start-up errors (e.g. a bad model file)
        prog = os.path.basename(sys.argv[0]) if args is None else 'node'
        print(f'{prog}: error: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        raise SystemExit(2) from None
    finally:
        if node is not None:
            if on_shutdown is not None:
                try:
                    on_shutdown(node)
                except Exception:  # noqa: BLE001 - shutdown must finish
                    pass
            node.destroy_node()
        rclpy.try_shutdown()
