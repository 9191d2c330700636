"""The node plumbing: diagnostics statuses (pure), the parameter check behind every node's
set-parameters callback, the reject guard, and the diagnostics Updater over DDS."""
from __future__ import annotations

import pytest
from conftest import spin_until

from multicam_drive.core import diagnostics as diag
from multicam_drive.core.diagnostics import ERROR, OK, STALE, WARN, Status
from multicam_drive.msg_bridges import BridgeError

# ------------------------------------------------------------------- statuses (no ROS)


def test_levels_are_diagnostic_msgs_levels():
    from diagnostic_msgs.msg import DiagnosticStatus as D

    assert [bytes([x]) for x in (OK, WARN, ERROR, STALE)] == [D.OK, D.WARN, D.ERROR, D.STALE]
    with pytest.raises(ValueError, match='level'):
        Status(7, 'x')


def test_merge_takes_the_worst_level_and_says_every_reason_for_it():
    m = diag.merge(Status(OK, 'publishing', {'a': 1}), Status(ERROR, 'no odom', {'b': 2}),
                   Status(WARN, 'slow', {'a': 3}), Status(ERROR, 'no map'))
    assert m == Status(ERROR, 'no odom; no map', {'a': 3, 'b': 2})
    assert diag.merge(Status(OK, 'ok'), Status(OK, 'ok')).message == 'ok'
    with pytest.raises(ValueError):
        diag.merge()


def test_freshness_age_and_timing_values():
    assert diag.freshness(None, 2.0, 'fine', 'no frames') == Status(ERROR, 'no frames')
    assert diag.freshness(2.5, 2.0, 'fine', 'no frames', WARN) == Status(WARN, 'no frames')
    assert diag.freshness(2.0, 2.0, 'fine', 'no frames') == Status(OK, 'fine')
    assert diag.age_text(None) == 'never' and diag.age_text(0.12345) == '0.123'
    assert diag.timing_values([1.0, 4.0, 2.5]) == {
        'infer_ms_mean': '2.500', 'infer_ms_max': '4.000', 'infer_ms_last': '2.500'}
    assert diag.timing_values([], 'x', ('mean',)) == {'x_mean': 'n/a'}
    assert diag.rejected_values({'nan': 2, 'size': 1}) == {'rejected_nan': 2,
                                                            'rejected_size': 1}


# ------------------------------------------------------------------- parameters


def test_check_parameters_refuses_with_the_tables_reason():
    from rclpy.parameter import Parameter

    from multicam_drive.drive_nodes.common import check_parameters
    from multicam_drive.drive_nodes.params import CAMERA_INGEST, INDICATOR_FUSION, by_name

    cam, fus = by_name(CAMERA_INGEST), by_name(INDICATOR_FUSION)
    r = check_parameters(cam, [Parameter('transport', value='h264')], declared=False)
    assert not r.successful
    assert r.reason == "transport: must be one of raw, compressed, got 'h264'"
    r = check_parameters(fus, [Parameter('alpha', value=30.0),
                               Parameter('min_wc_window', value=4)], declared=True)
    assert not r.successful and r.reason == 'min_wc_window: 4 is not lo + a multiple of 2 ' \
                                            '(lo = 1)'
    r = check_parameters(fus, [Parameter('image_height', value=256)], declared=True)
    assert not r.successful and r.reason.startswith('image_height is read-only')
    # at start-up a read-only value is what the params file sets: allowed
    assert check_parameters(fus, [Parameter('image_height', value=256)], False).successful
    assert check_parameters(fus, [Parameter('alpha', value=30.0),
                                  Parameter('use_sim_time', value=True)], True).successful


def test_descriptor_carries_range_step_read_only_and_choices():
    from multicam_drive.drive_nodes.common import descriptor
    from multicam_drive.drive_nodes.params import CAMERA_INGEST, INDICATOR_FUSION, by_name

    fus, cam = by_name(INDICATOR_FUSION), by_name(CAMERA_INGEST)
    d = descriptor(fus['min_wc_window'])
    assert (d.integer_range[0].from_value, d.integer_range[0].to_value,
            d.integer_range[0].step) == (1, 15, 2)
    assert not d.read_only and descriptor(fus['image_height']).read_only
    d = descriptor(fus['alpha'])
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == \
        (0.1, 200.0)
    assert descriptor(cam['transport']).additional_constraints == 'one of raw, compressed'


# ------------------------------------------------------------------- reject guard


class _Logger:
    def __init__(self):
        self.lines: list[str] = []

    def warning(self, text):
        self.lines.append(text)


class _Node:
    def __init__(self):
        self.logger = _Logger()

    def get_logger(self):
        return self.logger


def _bridge(x):
    if x < 0:
        raise BridgeError('nan', f'value must be >= 0, got {x}')
    return x * 2


def test_guard_returns_the_value_or_none_with_one_line_per_kind():
    from multicam_drive.drive_nodes.common import FaultLog

    node = _Node()
    faults = FaultLog(node, period_s=60.0)
    rejected = []
    assert faults.guard(_bridge, 3) == 6
    assert faults.guard(_bridge, -1, on_reject=lambda: rejected.append(1)) is None
    assert faults.guard(_bridge, -2, what='odom') is None
    assert faults.guard(_bridge, -3) is None
    assert rejected == [1]
    assert faults.counts == {'nan': 2, 'odom.nan': 1}
    assert node.logger.lines == [
        'rejected input [nan] (x1 so far): value must be >= 0, got -1',
        'rejected input [odom.nan] (x1 so far): value must be >= 0, got -2']

    class Other(ValueError):
        kind = 'source'

    def boom():
        raise Other('unreadable')

    assert faults.guard(boom, also=(Other,)) is None and faults.counts['source'] == 1
    with pytest.raises(ZeroDivisionError):      # only the named faults are inputs' faults
        faults.guard(lambda: 1 / 0)


# ------------------------------------------------------------------- Updater over DDS


def test_updater_publishes_the_status_with_the_rejected_counts(ros_node):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.context import Context

    from multicam_drive.drive_nodes.common import FaultLog
    from multicam_drive.drive_nodes.diagnostics import Updater
    from multicam_drive.drive_nodes.qos import DIAGNOSTICS_QOS

    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('plumbing_probe', namespace='/probe', context=ctx)
    try:
        faults = FaultLog(node)
        faults.guard(_bridge, -1)
        upd = Updater(node, lambda: Status(WARN, 'side camera missing', {'frames': 12}),
                      faults=faults, hardware_id='rig7', period_s=60.0)
        got: list[DiagnosticArray] = []
        ros_node.create_subscription(DiagnosticArray, '/diagnostics', got.append,
                                     DIAGNOSTICS_QOS)
        assert spin_until(ros_node, lambda: upd.pub.get_subscription_count() > 0, 10.0)
        upd.update()
        assert spin_until(ros_node, lambda: bool(got), 10.0)
        [st] = got[0].status
        assert (st.level, st.name, st.message, st.hardware_id) == (
            DiagnosticStatus.WARN, '/probe/plumbing_probe', 'side camera missing', 'rig7')
        assert {kv.key: kv.value for kv in st.values} == {'frames': '12', 'rejected_nan': '1'}
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


# ------------------------------------------------------------------- live fusion constants


def test_fusion_constants_change_live_over_the_parameter_service(ros_node, start_node):
    """beta (the longitudinal free-space threshold) set on a running indicator_fusion moves
    the next frames' Lc to what the core computes with the new value; image_height (fixed at
    start-up) is refused."""
    import numpy as np
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Image, JointState

    from multicam_drive.core.indicators import IndicatorParams, compute_indicators
    from multicam_drive.drive_nodes.qos import RESULT_QOS
    from multicam_drive.msg_bridges.results import (
        bottom_pixels_to_msg,
        intersection_to_msg,
        make_header,
        msg_to_indicators,
        steering_to_msg,
    )

    fusion = start_node('indicator_fusion', '--ros-args', '-r', '__ns:=/plumb',
                        '-p', 'min_wc_rise:=0.0')
    topics = ('center/bottom_pixels', 'center/steering', 'left/bottom_pixels',
              'left/intersection', 'right/bottom_pixels', 'right/intersection')
    pubs = {t: ros_node.create_publisher(Image if t.endswith('pixels') else JointState,
                                         f'/plumb/{t}', RESULT_QOS) for t in topics}
    got: list[JointState] = []
    sub = ros_node.create_subscription(JointState, '/plumb/indicators', got.append, RESULT_QOS)
    client = ros_node.create_client(SetParameters, '/plumb/indicator_fusion/set_parameters')
    assert spin_until(ros_node, lambda: all(p.get_subscription_count() for p in pubs.values())
                      and sub.get_publisher_count() and client.service_is_ready(), 20.0), \
        fusion.output()
    center, side = np.full(160, 80.0), np.full(160, 40.0)

    def lc_of_new_frames() -> float:
        got.clear()
        for _ in range(5):
            h = make_header(ros_node.get_clock().now().nanoseconds, 'cam')
            pubs['center/steering'].publish(steering_to_msg(0.0, h))
            for s in ('left', 'right'):
                pubs[f'{s}/bottom_pixels'].publish(bottom_pixels_to_msg(side, h))
                pubs[f'{s}/intersection'].publish(intersection_to_msg(0.0, h))
            pubs['center/bottom_pixels'].publish(bottom_pixels_to_msg(center, h))
            spin_until(ros_node, lambda: False, 0.05)
        assert spin_until(ros_node, lambda: len(got) >= 3, 5.0), fusion.output()
        return msg_to_indicators(got[-1])[1].Lc

    def expected(beta: float) -> float:
        return compute_indicators(center, side, side, 128, speed=1.0,
                                  params=IndicatorParams(beta=beta, min_wc_rise=0.0)).Lc

    assert lc_of_new_frames() == pytest.approx(expected(0.25), abs=1e-6)

    def set_(**values):
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                for k, v in values.items()])
        future = client.call_async(req)
        assert spin_until(ros_node, future.done, 10.0)
        return [(r.successful, r.reason) for r in future.result().results]

    assert set_(beta=0.6) == [(True, '')]
    lc = lc_of_new_frames()
    assert lc == pytest.approx(expected(0.6), abs=1e-6)
    assert abs(expected(0.6) - expected(0.25)) > 0.05       # the change is visible
    [(ok, reason)] = set_(image_height=256)
    assert not ok and 'read-only' in reason, reason
    assert lc_of_new_frames() == pytest.approx(expected(0.6), abs=1e-6)


# ------------------------------------------------------------------- --help from the table


def test_every_node_help_lists_its_tables_parameters():
    """``<node> --help`` ends with the node's table: every parameter, its default, range or
    choices, and whether it may change while running."""
    import subprocess

    from conftest import BIN

    from multicam_drive.drive_nodes.params import TABLES, help_text

    scripts = ('camera_ingest', 'perception', 'route_command', 'indicator_fusion',
               'drive_controller', 'e2e_policy', 'demo_recorder', 'route_map_from_path',
               'sim_vehicle')
    for script in scripts:
        r = subprocess.run([str(BIN / script), '--help'], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, (script, r.stderr)
        table = r.stdout.split('Parameters (name, default, allowed, live')[-1]
        for p in TABLES[script]:
            [row] = [ln for ln in table.splitlines() if ln.split()[:1] == [p.name]]
            assert repr(p.default) in row and (' live ' in row) == p.dynamic, (script, row)
    text = help_text('doc', TABLES['drive_controller'])
    assert any(ln.split()[:4] == ['v_max', '1.0', '[0,', '5]'] and ln.split()[4] == 'live'
               for ln in text.splitlines()), text


def test_sequence_gaps_count_lost_samples_and_restart_on_a_lower_number():
    from multicam_drive.core.sources import SequenceGaps

    g = SequenceGaps()
    for seq in (1, 2, 5, None, 0, 6, 10):     # 3, 4 and 7, 8, 9 lost; None / 0 unknown
        g.add(seq)
    assert g.missed == 5
    for seq in (1, 2, 4):                      # a restarted publisher: 3 lost, no negative gap
        g.add(seq)
    assert g.missed == 6


def test_frame_dt_is_the_stamp_step_capped_and_restarts_on_a_jump_back():
    from multicam_drive.core.e2e import MAX_FRAME_DT, frame_dt

    assert frame_dt(None, 5_000_000_000, 0.05) == (0.05, False)
    assert frame_dt(5_000_000_000, 5_100_000_000, 0.05) == (pytest.approx(0.1), False)
    assert frame_dt(5_000_000_000, 9_000_000_000, 0.05) == (MAX_FRAME_DT, False)
    assert frame_dt(5_000_000_000, 5_000_000_000, 0.05) == (0.05, False)
    assert frame_dt(5_000_000_000, 1_000_000_000, 0.05) == (0.05, True)


def test_guard_kind_names_an_exception_without_one():
    from multicam_drive.drive_nodes.common import FaultLog

    node = _Node()
    faults = FaultLog(node)

    def bad():
        raise ValueError('policy outputs must be finite')

    assert faults.guard(bad, also=(ValueError,), kind='model') is None
    assert faults.counts == {'model': 1}
    assert node.logger.lines == ['rejected input [model] (x1 so far): policy outputs must '
                                 'be finite']


def test_perception_range_max_changes_live(ros_node, start_node):
    """range_max set on a running perception is the next scans' range_max; a negative one
    is refused and changes nothing."""
    import numpy as np
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Image, LaserScan

    from multicam_drive.drive_nodes.qos import CAMERA_PUB_QOS, SENSOR_QOS
    from multicam_drive.msg_bridges.image import numpy_to_image
    from multicam_drive.msg_bridges.results import make_header

    node = start_node('perception', '--ros-args', '-r', '__ns:=/plive')
    pub = ros_node.create_publisher(Image, '/plive/image', CAMERA_PUB_QOS)
    scans: list[LaserScan] = []
    sub = ros_node.create_subscription(LaserScan, '/plive/scan', scans.append, SENSOR_QOS)
    client = ros_node.create_client(SetParameters, '/plive/perception/set_parameters')
    assert spin_until(ros_node, lambda: pub.get_subscription_count() and
                      sub.get_publisher_count() and client.service_is_ready(), 30.0), \
        node.output()
    img = np.random.default_rng(0).integers(0, 255, (128, 160, 3), dtype=np.uint8)

    def next_range_max() -> float:
        scans.clear()
        for _ in range(20):
            pub.publish(numpy_to_image(img, 'rgb8', make_header(
                ros_node.get_clock().now().nanoseconds, 'center_camera')))
            if spin_until(ros_node, lambda: bool(scans), 0.5):
                break
        assert scans, node.output()
        return scans[-1].range_max

    def set_(**values):
        future = client.call_async(SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
        assert spin_until(ros_node, future.done, 10.0)
        return [(r.successful, r.reason) for r in future.result().results]

    assert next_range_max() == pytest.approx(30.0)
    assert set_(range_max=5.0) == [(True, '')]
    assert next_range_max() == pytest.approx(5.0)
    [(ok, reason)] = set_(range_max=-1.0)
    assert not ok and 'range_max' in reason, reason
    assert next_range_max() == pytest.approx(5.0)
