"""Result / indicator / command / velocity bridges: round trips and specific errors."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import Twist, TwistStamped
from sensor_msgs.msg import JointState

from multicam_drive.core.controller import decide
from multicam_drive.core.indicators import compute_indicators
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.control import msg_to_velocity, velocity_to_msg
from multicam_drive.msg_bridges.results import (
    INDICATOR_FIELDS,
    bottom_pixels_to_msg,
    command_to_msg,
    indicators_to_msg,
    make_header,
    msg_to_bottom_pixels,
    msg_to_command,
    msg_to_indicators,
    msg_to_intersection,
    msg_to_steering,
    read_header,
    steering_to_msg,
)

H = 128


def test_bottom_pixels_round_trip_keeps_stamp_and_frame():
    rows = np.linspace(32, 127, 160)
    msg = bottom_pixels_to_msg(rows, make_header(1_700_000_000_123_456_789, 'cam_l'))
    assert (msg.encoding, msg.height, msg.width, msg.step) == ('32FC1', 1, 160, 640)
    stamp, back = msg_to_bottom_pixels(msg, H)
    assert stamp.ns == 1_700_000_000_123_456_789 and stamp.frame_id == 'cam_l'
    np.testing.assert_allclose(back, rows.astype(np.float32))


def test_bottom_pixels_big_endian_is_read():
    rows = np.full(8, 40.0)
    msg = bottom_pixels_to_msg(rows, make_header(0))
    msg.is_bigendian = 1
    msg.data = rows.astype('>f4').tobytes()
    np.testing.assert_allclose(msg_to_bottom_pixels(msg, H)[1], rows)


@pytest.mark.parametrize('mutate,kind,text', [
    (lambda m: setattr(m, 'encoding', 'mono8'), 'encoding', "got 'mono8'"),
    (lambda m: setattr(m, 'height', 2), 'shape', 'height must be 1, got 2'),
    (lambda m: setattr(m, 'step', 10), 'step', 'step 10 is smaller'),
    (lambda m: setattr(m, 'data', bytes(m.data[:100])), 'size', 'has 100 bytes, needs 640'),
    (lambda m: setattr(m, 'data', np.full(160, np.inf, '<f4').tobytes()), 'nan', 'column 0'),
    (lambda m: setattr(m, 'data', np.full(160, 128.0, '<f4').tobytes()), 'range',
     'outside [0, image_height-1 = 127]'),
    (lambda m: setattr(m.header.stamp, 'nanosec', 1_500_000_000), 'stamp', 'nanosec'),
])
def test_bottom_pixels_errors_name_field_and_value(mutate, kind, text):
    msg = bottom_pixels_to_msg(np.full(160, 40.0), make_header(5))
    mutate(msg)
    with pytest.raises(BridgeError) as err:
        msg_to_bottom_pixels(msg, H)
    assert err.value.kind == kind
    assert text in str(err.value)


def test_scalar_and_command_bridges():
    h = make_header(7, 'c')
    assert msg_to_steering(steering_to_msg(-0.25, h))[1] == -0.25
    with pytest.raises(BridgeError, match='outside'):
        msg_to_steering(steering_to_msg(1.5, h))
    with pytest.raises(BridgeError, match="name\\[0\\] must be 'p_intersection'"):
        msg_to_intersection(steering_to_msg(0.5, h))
    with pytest.raises(BridgeError, match='finite') as err:
        msg_to_steering(steering_to_msg(math.nan, h))
    assert err.value.kind == 'nan'
    assert msg_to_command(command_to_msg('turn_right', 0.8, h))[1:] == ('turn_right', 0.8)
    with pytest.raises(BridgeError) as err:
        msg_to_command(JointState(name=['turn_around'], position=[1.0]))
    assert err.value.kind == 'command' and "'turn_around'" in str(err.value)
    with pytest.raises(BridgeError) as err:
        command_to_msg('left', 1.0, h)
    assert err.value.kind == 'command'
    with pytest.raises(BridgeError, match='same non-zero length'):
        msg_to_command(JointState(name=['turn_left'], position=[]))


def test_indicators_round_trip():
    c = np.full(160, 32.0)
    c[40:120] = 110.0
    ind = compute_indicators(c, np.full(160, 32.0), np.full(160, 100.0), H, speed=0.5)
    d = decide(ind, 0.1)
    msg = indicators_to_msg(ind, d, make_header(9, 'center'))
    assert tuple(msg.name) == INDICATOR_FIELDS
    stamp, ind2, d2 = msg_to_indicators(msg)
    assert stamp.ns == 9 and ind2 == ind
    assert (d2.branch, d2.side) == ('avoid', 'left')
    assert d2.steering == pytest.approx(d.steering) and d2.ratios == pytest.approx(d.ratios)
    msg.name = list(msg.name)[:-1]
    msg.position = list(msg.position)[:-1]
    with pytest.raises(BridgeError, match='missing or misplaced'):
        msg_to_indicators(msg)


@pytest.mark.parametrize('key, value', [('steering', 1.5), ('steering', -1.01),
                                        ('velocity_scale', 1.2), ('velocity_scale', -0.1)])
def test_indicators_decision_out_of_range_is_rejected(key, value):
    """The controller drives the decision's steering and velocity scale: a value outside
    [-1, 1] / [0, 1] is a bad message (kind 'range'), not a command to clip."""
    ind = compute_indicators(np.full(160, 32.0), np.full(160, 32.0), np.full(160, 32.0), H)
    msg = indicators_to_msg(ind, decide(ind, 0.1), make_header(9, 'center'))
    pos = list(msg.position)
    pos[INDICATOR_FIELDS.index(key)] = value
    msg.position = pos
    with pytest.raises(BridgeError, match=f'indicators.{key} = ') as exc:
        msg_to_indicators(msg)
    assert exc.value.kind == 'range'


def test_velocity_bridge():
    assert msg_to_velocity(velocity_to_msg(0.5, -0.2)) == (0.5, -0.2)
    ts = velocity_to_msg(0.3, 0.1, make_header(3, 'base_link'))
    assert isinstance(ts, TwistStamped) and msg_to_velocity(ts) == pytest.approx((0.3, 0.1))
    t = Twist()
    t.linear.x = math.inf
    with pytest.raises(BridgeError, match='linear.x must be finite'):
        msg_to_velocity(t)
    assert read_header(make_header(2_000_000_001)).sec == pytest.approx(2.000000001)
