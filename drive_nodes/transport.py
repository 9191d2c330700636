"""How camera frames cross between processes: the camera subscriptions and the Fast DDS
profile the frame publishers load.

Fast DDS sends a message larger than its shared-memory segment (512 KB by default) or a UDP
datagram (64 KB) in fragments. A 640x480 rgb8 frame is 900 KB, a 1920x1080 one 6.2 MB; a
best-effort reader that misses one fragment loses the whole frame, and at 30 Hz between
processes it misses most (docs/transport.md has the measured table). Two measures, one per
side of the connection:

* **Subscriber side** (works with any camera driver, whatever its process loads): the camera
  subscriptions are RELIABLE with depth 1 (:data:`multicam_drive.drive_nodes.qos.CAMERA_SUB_QOS`).
  A lost fragment is resent, and the depth-1 reader history still holds only the newest
  frame: a busy node skips the frames that arrived while it worked (never a queue), and
  nothing is lost in transport. A driver that publishes best effort (sensor-data QoS) is
  incompatible with a reliable reader, so :class:`CameraSubscription` switches to best effort
  for it once and says why in one log line. The standard ROS ``qos_overrides`` parameters
  choose the reliability explicitly, e.g.
  ``-p qos_overrides./left/image_raw.subscription.reliability:=best_effort``.
* **Publisher side**: :func:`apply_profile` points Fast DDS at
  ``config/fastdds_large_frames.xml`` (a 32 MB shared-memory segment, so a frame travels
  whole) unless the user chose a profile file. The segment belongs to the writer, so it
  helps only what the process that loads it publishes, for best-effort readers (rviz, a
  recorder); reliable readers get every frame without it. Fast DDS reserves the whole
  segment in /dev/shm when the participant starts (33 MB a process, measured), so only the
  processes that publish camera frames load it: ``run_node(..., large_frames=True)``
  (sim_vehicle) and ``multicam-drive bag play``.
* **The nodes that read a camera driver's full-size frames** (camera_ingest, e2e_policy:
  ``run_node(..., driver_frames=True)``) keep Fast DDS's defaults, shared memory with the
  driver: over UDP alone a 1920x1080 driver at 30 Hz lost frames to them.
* **Every other node** (perception, which reads camera_ingest's 61 KB images,
  route_command, indicator_fusion, drive_controller, ...) runs Fast DDS on UDP only
  (``config/fastdds_udp_only.xml``; with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, for
  which rmw_fastrtps would put shared memory back, ``config/fastdds_udp_localhost.xml`` and
  ``SYSTEM_DEFAULT``: LOCALHOST's discovery without shared memory). A shared-memory writer
  that talked to a SIGKILLed reader delivers little or nothing to the reader's restarted
  successor (through the robot graph: 33 %, 8 %, 0 % of perception's frames over three
  restarts; docs/faults.md), so a restarted node would not drive again; a UDP-only reader
  or writer on either side of a connection makes it UDP, and the restarted node gets every
  message. The cost is the copy through the loopback socket (docs/transport.md).

:class:`CameraSubscription` counts, for the nodes' /diagnostics, the frames that reached the
callback (``arrived``), the frames DDS reported lost on the way (``lost``: 0 with a reliable
reader) and the frames the depth-1 reader overwrote while the node was busy (``skipped``:
the publisher's sequence-number gaps less the lost ones; by design, never a queue).
"""
from __future__ import annotations

import inspect
import os
from collections.abc import Callable, MutableMapping
from pathlib import Path

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSPolicyKind, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions

from multicam_drive.core.sources import SequenceGaps
from multicam_drive.drive_nodes.qos import CAMERA_SUB_QOS
from multicam_drive.share import share_dir

#: Fast DDS reads the first of these that is set (the older name first, as rmw_fastrtps does)
PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
PROFILE_FILE = 'fastdds_large_frames.xml'
#: the profiles of the nodes that publish no camera frames: UDP only, and its LOCALHOST form
UDP_PROFILE_FILE = 'fastdds_udp_only.xml'
UDP_LOCALHOST_PROFILE_FILE = 'fastdds_udp_localhost.xml'
RANGE_VAR = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
#: the RMWs that read a Fast DDS profile (an empty RMW_IMPLEMENTATION is Jazzy's default,
#: rmw_fastrtps_cpp)
FASTDDS_RMWS = ('', 'rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp')


def profile_path(name: str = PROFILE_FILE) -> Path:
    """The shipped Fast DDS profile, found where every shipped file is (``share.share_dir``)."""
    return share_dir('config') / name


def profile_env(env: MutableMapping[str, str] | None = None,
                large_frames: bool = True) -> dict[str, str]:
    """The variables that make Fast DDS load the shipped profile in a process started with
    ``env`` (default: this one's): ``large_frames`` the frame publishers' shared-memory
    profile, else UDP only (with LOCALHOST discovery: the loopback profile and
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``, since rmw_fastrtps adds shared memory
    to any profile under LOCALHOST). None when the user chose a profile file (either
    variable set, even to an empty string, which means "Fast DDS defaults"), another RMW is
    selected, the deprecated ROS_LOCALHOST_ONLY=1 is set (it overrides the range), or the
    file is missing."""
    env = os.environ if env is None else env
    if any(v in env for v in PROFILE_VARS):
        return {}
    if env.get('RMW_IMPLEMENTATION', '') not in FASTDDS_RMWS:
        return {}
    if large_frames:
        path = profile_path()
        return {PROFILE_VARS[0]: str(path)} if path.is_file() else {}
    if env.get('ROS_LOCALHOST_ONLY', '') == '1':
        return {}
    if env.get(RANGE_VAR, '') == 'LOCALHOST':
        path = profile_path(UDP_LOCALHOST_PROFILE_FILE)
        return {PROFILE_VARS[0]: str(path), RANGE_VAR: 'SYSTEM_DEFAULT'} \
            if path.is_file() else {}
    path = profile_path(UDP_PROFILE_FILE)
    return {PROFILE_VARS[0]: str(path)} if path.is_file() else {}


def apply_profile(env: MutableMapping[str, str] | None = None,
                  large_frames: bool = True) -> dict[str, str]:
    """Add :func:`profile_env` to ``env`` (default ``os.environ``, before ``rclpy.init``: Fast
    DDS reads the variable when the first participant is created); return what was added."""
    env = os.environ if env is None else env
    added = profile_env(env, large_frames)
    env.update(added)
    return added


def _takes_info(callback: Callable) -> bool:
    """Whether ``callback`` takes (msg, info), as rclpy decides it."""
    try:
        inspect.signature(callback).bind(object(), object())
    except TypeError:
        return False
    return True


class ReceiveCount:
    """One input subscription of a node and the count of what reached it: ``arrived``
    (the callback ran), ``skipped`` (samples overwritten in the reader's history while the
    node was busy: the gaps in the writer's sequence numbers less what DDS reported lost)
    and ``lost`` (DDS's message-lost count). arrived + skipped is what the transport
    delivered, whatever the node then did with it: a node that falls behind under load
    skips, a transport that drops loses, and the two are told apart (soak's delivered
    rate is this figure; docs/faults.md). Under the EventsExecutor, which gives no message
    info, ``skipped`` is None.

    ``callback(msg)``, or ``callback(msg, info)`` to get rclpy's message info too;
    ``options`` go to ``create_subscription`` (the camera readers' QoS overrides)."""

    def __init__(self, node: Node, msg_type, topic: str, callback: Callable,
                 qos: QoSProfile, **options):
        self.node = node
        self.msg_type = msg_type
        self.topic = topic
        self.callback = callback
        #: samples that reached the callback
        self.arrived = 0
        #: samples DDS reported lost (fragments missing, or dropped by the writer first)
        self.lost = 0
        self._gaps = SequenceGaps()
        self._with_info = os.environ.get('MULTICAM_DRIVE_EXECUTOR', '') != 'events'
        self._pass_info = _takes_info(callback)
        self.subscription = node.create_subscription(
            msg_type, topic, self._deliver, qos, event_callbacks=self._events(), **options)
        self.qos = self.subscription.qos_profile

    @property
    def skipped(self) -> int | None:
        """Samples overwritten in the reader while the node was busy (None when the
        executor gives no sequence numbers)."""
        return max(0, self._gaps.missed - self.lost) if self._with_info else None

    @property
    def _deliver(self) -> Callable:
        return self._on_message_info if self._with_info else self._on_message

    def _on_message(self, msg) -> None:
        self.arrived += 1
        self.callback(msg)

    def _on_message_info(self, msg, info) -> None:
        self._gaps.add(info.get('publication_sequence_number') if isinstance(info, dict)
                       else None)
        self.arrived += 1
        if self._pass_info:
            self.callback(msg, info)
        else:
            self.callback(msg)

    def _events(self) -> SubscriptionEventCallbacks:
        return SubscriptionEventCallbacks(message_lost=self._on_lost)

    def _on_lost(self, info) -> None:
        self.lost += int(info.total_count_change)

    def values(self, name: str) -> dict[str, int | str]:
        """``<name>_arrived``, ``<name>_skipped`` and ``<name>_lost`` for /diagnostics."""
        skipped = self.skipped
        return {f'{name}_arrived': self.arrived,
                f'{name}_skipped': 'n/a (events executor)' if skipped is None else skipped,
                f'{name}_lost': self.lost}


class CameraSubscription(ReceiveCount):
    """One camera subscription (``CAMERA_SUB_QOS``, overridable with ``qos_overrides``),
    counted as every input reader is (:class:`ReceiveCount`: arrived, skipped, lost), that
    falls back to best effort, once, for a publisher that only offers best effort.

    ``callback(msg)``, or ``callback(msg, info)`` to get rclpy's message info too. Under
    the EventsExecutor (``MULTICAM_DRIVE_EXECUTOR=events``), which cannot deliver message
    info, ``skipped`` is None.
    """

    def __init__(self, node: Node, msg_type, topic: str, callback: Callable,
                 qos: QoSProfile = CAMERA_SUB_QOS):
        self._switch_timer = None
        super().__init__(node, msg_type, topic, callback, qos,
                         qos_overriding_options=QoSOverridingOptions.with_default_policies())

    def _events(self) -> SubscriptionEventCallbacks:
        # use_default_callbacks=False: rclpy's own incompatible-QoS warning would repeat
        # ours, without what to do about it
        return SubscriptionEventCallbacks(message_lost=self._on_lost,
                                          incompatible_qos=self._on_incompatible,
                                          use_default_callbacks=False)

    def _on_incompatible(self, info) -> None:
        if (info.last_policy_kind != QoSPolicyKind.RELIABILITY
                or self.qos.reliability != ReliabilityPolicy.RELIABLE):
            self.node.get_logger().error(
                f'{self.subscription.topic_name}: a publisher offers QoS incompatible with '
                f'this subscription ({info.last_policy_kind.name}); nothing from it is '
                'received')
            return
        if self._switch_timer is None:
            # not from inside the subscription's own event handler: the executor is still
            # using it; a timer runs the switch next
            self._switch_timer = self.node.create_timer(0.0, self._fall_back)

    def _fall_back(self) -> None:
        self.node.destroy_timer(self._switch_timer)
        name = self.subscription.topic_name
        qos = QoSProfile(history=self.qos.history, depth=self.qos.depth,
                         reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=self.qos.durability)
        self.node.destroy_subscription(self.subscription)
        # no qos_overriding_options again: their parameters are declared already
        self.subscription = self.node.create_subscription(
            self.msg_type, self.topic, self._deliver, qos, event_callbacks=self._events())
        self.qos = self.subscription.qos_profile
        self.node.get_logger().warning(
            f'{name}: the publisher offers best effort only, so this subscription is best '
            'effort now; frames larger than one Fast DDS fragment are then often lost '
            "(docs/transport.md). Make the driver's image publisher reliable, or start the "
            'driver with FASTRTPS_DEFAULT_PROFILES_FILE set to the shipped '
            f'{PROFILE_FILE}')


def camera_counts(subs: list[CameraSubscription]) -> dict[str, int | str]:
    """The /diagnostics values of a node's camera subscriptions, summed: frames_arrived,
    frames_skipped (overwritten while busy, by design) and lost_in_transport."""
    skipped = [s.skipped for s in subs]
    return {'frames_arrived': sum(s.arrived for s in subs),
            'frames_skipped': ('n/a (events executor)' if None in skipped
                               else sum(skipped)),
            'lost_in_transport': sum(s.lost for s in subs)}
