"""Plumbing shared by every node: parameters from the node's table, the reject guard
(throttled per-fault logging) and the standard ``main()``. QoS profiles are in
:mod:`multicam_drive.drive_nodes.qos`, /diagnostics in
:mod:`multicam_drive.drive_nodes.diagnostics`, the tables in
:mod:`multicam_drive.drive_nodes.params`.

A node::

    from multicam_drive.drive_nodes.params import ROUTE_COMMAND
    self.p = declare_params(self, ROUTE_COMMAND, on_change=self.on_params)
    self.p.threshold                      # the value now (updated on every accepted change)
    self.faults = FaultLog(self)
    value = self.faults.guard(bridge, msg)   # None when rejected (one throttled line)
    ...
    def main(args=None):
        run_node(RouteCommand, args, help_text=__doc__)
"""
from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterValueException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from multicam_drive.drive_nodes.params import Param, Table, by_name
from multicam_drive.drive_nodes.transport import apply_profile
from multicam_drive.msg_bridges import BridgeError


def descriptor(p: Param) -> ParameterDescriptor:
    """The ROS descriptor of a table entry: description, read_only unless dynamic, the
    range of a number, the choices of a string (as additional_constraints)."""
    desc = ParameterDescriptor(description=p.description, read_only=p.read_only)
    if p.choices:
        desc.additional_constraints = f'one of {", ".join(p.choices)}'
    if p.lo is not None and p.hi is not None and not isinstance(p.default, bool):
        if isinstance(p.default, int):
            desc.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi),
                                               step=int(p.step))]
        elif isinstance(p.default, float):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(p.lo), to_value=float(p.hi), step=float(p.step))]
    return desc


class ParameterError(ValueError):
    """A start-up parameter value the node's table refuses: ``run_node`` prints it as one
    line (the parameter, what is allowed) and exits 2."""


class Params:
    """A node's parameter values by attribute (``p.v_max``); kept current by
    :func:`declare_params` on every accepted change."""

    def __init__(self, values: dict[str, Any]):
        self.__dict__['_values'] = values

    def __getattr__(self, name: str) -> Any:
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name, value):
        raise AttributeError('parameters change through the parameter service only')


def check_parameters(table: dict[str, Param], params: list[Parameter],
                     declared: bool) -> SetParametersResult:
    """The set-parameters check: every value against its table entry (type, range, step,
    choices); after start-up (``declared``) a read-only one is refused too. Names outside
    the table (use_sim_time, ...) are left to rclpy."""
    for prm in params:
        spec = table.get(prm.name)
        if spec is None or prm.type_ == Parameter.Type.NOT_SET:
            continue
        if declared and spec.read_only:
            return SetParametersResult(
                successful=False, reason=f'{prm.name} is read-only: set it at start-up '
                '(--ros-args -p or a params file)')
        err = spec.check(prm.value)
        if err:
            return SetParametersResult(successful=False, reason=f'{prm.name}: {err}')
    return SetParametersResult(successful=True)


def declare_params(node: Node, table: Table,
                   on_change: Callable[[dict[str, Any]], None] | None = None) -> Params:
    """Declare every entry of ``table`` on ``node`` and return the values.

    The node's set-parameters callback checks each new value against the table (so a bad
    start-up value fails ``declare`` with the table's reason, and a bad run-time one is
    refused with it); after a change is accepted the values are updated and ``on_change``
    gets ``{name: new value}`` of the entries that changed, to apply them to the core."""
    spec = by_name(table)
    values: dict[str, Any] = {}
    state = {'declared': False, 'refused': ''}

    def validate(params: list[Parameter]) -> SetParametersResult:
        result = check_parameters(spec, params, state['declared'])
        state['refused'] = result.reason
        return result

    node.add_on_set_parameters_callback(validate)
    for p in table:
        try:
            values[p.name] = node.declare_parameter(p.name, p.default, descriptor(p)).value
        except InvalidParameterValueException as exc:
            # rclpy's message wraps the reason in its own text; give the table's one alone.
            # A value outside the descriptor's range is refused by rclpy before our callback
            # runs, so the table is asked about the value given on the command line then.
            given = getattr(node, '_parameter_overrides', {}).get(p.name)
            reason = state['refused'] or (
                f'{p.name}: {spec[p.name].check(given.value)}' if given is not None
                and spec[p.name].check(given.value) else f'{p.name}: {exc}')
            raise ParameterError(reason) from None
    state['declared'] = True

    def applied(params: list[Parameter]) -> None:
        changed = {prm.name: prm.value for prm in params
                   if prm.name in spec and values.get(prm.name) != prm.value}
        values.update(changed)
        if changed and on_change is not None:
            on_change(changed)

    node.add_post_set_parameters_callback(applied)
    return Params(values)


class FaultLog:
    """Rejected inputs: one throttled log line per kind of fault (with a count of how many
    so far), and the counts (``counts``, in /diagnostics as ``rejected_<kind>``).

    ``guard(fn, *args)`` is the one way a node converts input: ``fn(*args)``, or None after
    a :class:`BridgeError` (or one of ``also``, each with a ``kind``) was reported, under
    ``<what>.<kind>`` when ``what`` names the input (a node with two inputs that share
    kinds) and under ``kind`` when given (an ``also`` exception without one);
    ``on_reject`` (e.g. send a zero command) runs after the report."""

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

    def guard(self, fn: Callable[..., Any], *args: Any, also: tuple[type[Exception], ...] = (),
              what: str = '', kind: str | None = None,
              on_reject: Callable[[], None] | None = None) -> Any:
        try:
            return fn(*args)
        except (BridgeError, *also) as exc:
            kind = kind or getattr(exc, 'kind', type(exc).__name__)
            self.report(f'{what}.{kind}' if what else kind, str(exc))
            if on_reject is not None:
                on_reject()
            return None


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
             fatal: tuple[type[Exception], ...] = (),
             large_frames: bool = False, driver_frames: bool = False) -> None:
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
    # the shipped Fast DDS profile unless the user chose one, read when rclpy.init creates
    # the participant (drive_nodes.transport says why): a node that publishes camera frames
    # (large_frames) gets whole frames over shared memory; one that reads a camera driver's
    # full-size frames (driver_frames) keeps Fast DDS's defaults, shared memory with the
    # driver; every other one runs UDP only, so it keeps delivering to, and receiving from,
    # a node restarted after a SIGKILL
    if large_frames or not driver_frames:
        apply_profile(large_frames=large_frames)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    node = None
    try:
        node = factory()
        _spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterException, InvalidParameterValueException, ParameterError,
            *fatal) as exc:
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
