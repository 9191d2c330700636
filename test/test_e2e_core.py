"""The e2e policies' pure core (multicam_drive.core.e2e): hand-computed numbers."""
from __future__ import annotations

import numpy as np
import pytest

from multicam_drive.core import e2e


def test_specs_match_the_table_and_sim_commands():
    from multicam_drive.core.indicators import COMMANDS
    assert e2e.COMMANDS == COMMANDS
    assert tuple(e2e.SPECS) == e2e.POLICIES
    assert [e2e.SPECS[n].k for n in e2e.POLICIES] == [1, 2, 2, 2, 5, 30, 30, 2, 2, 2, 2]
    assert e2e.POLICIES == e2e.SUPERVISED_POLICIES + e2e.RL_POLICIES
    assert [len(e2e.SPECS[n].state) for n in e2e.RL_POLICIES] == [0, 1, 2, 2]
    assert e2e.SPECS['mve2e'].cameras == ('left', 'center', 'right')
    assert e2e.SPECS['dave'].input_shape == (6, 58, 149)
    with pytest.raises(ValueError, match='unknown e2e policy'):
        e2e.spec('alvin')


def test_bilinear_resize_half_pixel():
    x = np.array([[[0.0], [10.0]]])                      # H=1, W=2, C=1
    out = e2e.resize_bilinear(x, 1, 4)[0, :, 0]
    np.testing.assert_allclose(out, [0.0, 2.5, 7.5, 10.0])
    down = e2e.resize_bilinear(np.arange(4.0).reshape(1, 4, 1), 1, 2)[0, :, 0]
    np.testing.assert_allclose(down, [0.5, 2.5])          # centres at 0.5 and 2.5


@pytest.mark.parametrize('name', e2e.POLICIES)
def test_preprocess_shapes_and_batch_equals_single(name):
    sp = e2e.SPECS[name]
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (2, len(sp.cameras), 128, 160, 3), dtype=np.uint8)
    batch = e2e.preprocess_batch(name, frames)
    assert batch.shape == (2, *sp.input_shape) and batch.dtype == np.float32
    one = e2e.preprocess(name, list(frames[1]))
    np.testing.assert_array_equal(one[0], batch[1])
    with pytest.raises(ValueError):
        e2e.preprocess(name, [frames[0, 0]] * (len(sp.cameras) + 1))


def test_preprocess_known_pixel_values():
    red = np.zeros((128, 160, 3), np.uint8)
    red[..., 0] = 255
    yuv = e2e.preprocess('pilotnet', [red])[0]
    np.testing.assert_allclose(yuv[:, 10, 20], [0.299, -0.14713, 0.615], atol=1e-6)
    # pilotnet keeps rows H/4 .. H-1 only: a white top quarter disappears
    top = np.zeros((128, 160, 3), np.uint8)
    top[:32] = 255
    assert np.abs(e2e.preprocess('pilotnet', [top])).max() == 0.0
    gray = np.full((128, 160, 3), (100, 150, 200), np.uint8)
    y = (0.299 * 100 + 0.587 * 150 + 0.114 * 200) / 255
    np.testing.assert_allclose(e2e.preprocess('dronet', [gray])[0, 0, 5, 7], y, atol=1e-6)
    # dronet: 128x160 -> 200x250, centre crop 200: the 10 leftmost source columns fall outside
    left = np.zeros((128, 160, 3), np.uint8)
    left[:, :10] = 255
    assert e2e.preprocess('dronet', [left]).max() == 0.0
    img = np.zeros((128, 160, 3), np.uint8)
    img[0, 0] = (255, 0, 128)
    x = e2e.preprocess('five_action', [img])[0]
    np.testing.assert_allclose(x[:, 0, 0], [1.0, -1.0, 128 / 127.5 - 1], atol=1e-6)
    assert x[0, 1, 1] == -1.0
    dave = e2e.preprocess('dave', [red, gray])[0]
    np.testing.assert_allclose(dave[[0, 3], 4, 4], [0.299, y], atol=1e-6)


def _arrays(steering, speed=None, command=None, bottom=None):
    n = len(steering)
    return {'steering': np.asarray(steering, np.float32),
            'speed': np.asarray(speed if speed is not None else [1.0] * n, np.float32),
            'command': np.asarray(command if command is not None else [1] * n, np.int8),
            'bottom': bottom if bottom is not None else np.full((n, 3, 160), 32, np.int16),
            'images': np.zeros((n, 3, 128, 160, 3), np.uint8)}


def test_five_action_labels():
    s = [0.1, 0.3, -0.3, 0.3, -0.3, 0.05, 0.15]
    v = [0.9, 0.9, 0.9, 0.1, 0.05, 0.0, 0.5]
    got = e2e.labels('five_action', _arrays(s, v))['target']
    names = [e2e.ACTIONS[i] for i in got]
    assert names == ['forward', 'forward_left', 'forward_right', 'rotate_left', 'rotate_right',
                     'forward', 'forward_left']


def test_collision_label_from_bottom_rows():
    # 128 rows: the 1.0 m ground row on the optical axis is 97.43; row 127 is 0.65 m away
    b = np.full((5, 3, 160), 32, np.int16)          # all free to the horizon
    b[1, 1, 80] = 127                                # near obstacle, middle third
    b[2, 1, 10] = 127                                # near, but in the left third
    b[3, 1, 60:100] = 97                             # just beyond 1 m
    b[4, 1, 60:100] = 99                             # just inside 1 m
    b[0, 0, :] = 127                                 # left camera: not used
    col = e2e.labels('dronet', _arrays([0.0] * 5, bottom=b))['target'][:, 1]
    np.testing.assert_array_equal(col, [0, 1, 0, 0, 1])


def test_dave_and_regression_targets():
    a = _arrays([0.3, -0.2], speed=[0.8, 0.4], command=[0, 2])
    np.testing.assert_allclose(e2e.labels('dave', a)['target'], [[0.3, 0.0], [0.0, 0.2]])
    np.testing.assert_allclose(e2e.labels('mve2e', a)['target'], [[0.3, 0.8], [-0.2, 0.4]])
    np.testing.assert_allclose(e2e.labels('pilotnet', a)['target'], [[0.3], [-0.2]])
    np.testing.assert_array_equal(e2e.labels('pilotnet', a)['command'], [0, 2])


def test_mirror():
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (2, 3, 4, 5, 3), dtype=np.uint8)
    m = e2e.mirror_frames('mve2e', frames)
    # the new left camera is the old right camera, flipped
    np.testing.assert_array_equal(m[:, 0, :, 0], frames[:, 2, :, 4])
    np.testing.assert_array_equal(m[:, 1, :, 1], frames[:, 1, :, 3])
    np.testing.assert_array_equal(e2e.mirror_frames('mve2e', m), frames)
    one = e2e.mirror_frames('pilotnet', frames[:, 1:2])
    np.testing.assert_array_equal(one[:, 0, :, 0], frames[:, 1, :, 4])
    np.testing.assert_array_equal(e2e.mirror_command([0, 1, 2]), [2, 1, 0])
    np.testing.assert_array_equal(e2e.mirror_targets('five_action', np.arange(5)),
                                  [0, 2, 1, 4, 3])
    np.testing.assert_allclose(e2e.mirror_targets('dave', np.array([[0.3, 0.0]])), [[0.0, 0.3]])
    np.testing.assert_allclose(e2e.mirror_targets('dronet', np.array([[0.3, 1.0]])), [[-0.3, 1]])
    np.testing.assert_allclose(e2e.mirror_targets('mve2e', np.array([[-0.2, 0.7]])),
                               [[0.2, 0.7]])
    # labels of mirrored data == mirrored labels (five-action, dave)
    a = _arrays([0.3, -0.5, 0.05], speed=[0.9, 0.1, 0.9])
    for name in ('five_action', 'dave', 'pilotnet'):
        direct = e2e.labels(name, {**a, 'steering': -a['steering']})['target']
        np.testing.assert_allclose(e2e.mirror_targets(name, e2e.labels(name, a)['target']),
                                   direct)


def test_three_bin():
    np.testing.assert_array_equal(e2e.three_bin([0.5, 0.05, -0.2, 0.1, -0.1]), [1, 0, -1, 0, 0])
    np.testing.assert_array_equal(e2e.three_bin([0.25], thr=0.3), [0])


def test_dronet_law_first_steps():
    law = e2e.make_law('dronet', v_max=1.0, max_yaw_rate=1.5)
    v, w = law.step(np.array([0.4, 0.0]), 0.05)      # p = 0.5
    assert v == pytest.approx(0.35) and w == pytest.approx(0.3)
    v, w = law.step(np.array([0.4, 0.0]), 0.05)
    assert v == pytest.approx(0.3 * 0.35 + 0.35) and w == pytest.approx(0.45)
    v, w = law.step(np.array([-2.0, 3.0]), 0.05)     # 1 - p = 0.047 < 0.1 -> stop
    assert v == 0.0 and w == pytest.approx(0.5 * 0.45 - 0.75)   # s clipped to -1
    law.reset()
    v, _ = law.step(np.array([0.0, -50.0]), 0.1)      # p = 0, two nominal steps' gain
    assert v == pytest.approx(1 - 0.3 ** 2)


def test_other_laws():
    v, w = e2e.make_law('pilotnet', v_max=1.0, max_yaw_rate=1.5).step(np.array([2.0]), 0.05)
    assert (v, w) == (pytest.approx(0.6), pytest.approx(1.5))
    v, w = e2e.make_law('mve2e').step(np.array([-0.5, 1.7]), 0.05)
    assert (v, w) == (pytest.approx(1.0), pytest.approx(-0.75))
    assert e2e.make_law('mve2e').step(np.array([0.0, -0.3]))[0] == 0.0
    v, w = e2e.make_law('dave', v_max=0.5).step(np.array([0.3, 0.1]))
    assert (v, w) == (pytest.approx(0.3), pytest.approx(0.3))
    law = e2e.make_law('five_action', v_max=2.0, max_yaw_rate=1.0)
    assert law.step(np.array([0, 0, 0, 5.0, 0])) == (0.0, pytest.approx(0.7))
    assert law.step(np.array([0, 0, 1.0, 0, 0])) == (pytest.approx(1.0), pytest.approx(-0.4))
    with pytest.raises(ValueError):
        law.step(np.array([0, 0, np.nan, 0, 0]))
    with pytest.raises(ValueError):
        e2e.make_law('dave').step(np.array([0.1]))


def test_branch():
    out = np.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(e2e.branch(out, None), [2.0, 3.0])
    np.testing.assert_array_equal(e2e.branch(out, 2), [4.0, 5.0])
    with pytest.raises(ValueError):
        e2e.branch(out, 3)


def test_policy_state_forgets_on_gap_backwards_reset_and_bad_state():
    zeros = {'h': np.zeros((1, 2), np.float32)}
    ps = e2e.PolicyState(zeros, max_gap_s=0.5)
    assert ps.current(1_000_000_000)['h'].sum() == 0
    ps.update({'h': np.ones((1, 2))}, 1_000_000_000)
    assert ps.current(1_400_000_000)['h'].sum() == 2          # 0.4 s later: kept
    ps.update({'h': np.full((1, 2), 2.0)}, 1_400_000_000)
    assert ps.current(2_000_000_000)['h'].sum() == 0          # 0.6 s gap: forgotten
    ps.update({'h': np.ones((1, 2))}, 2_000_000_000)
    assert ps.current(1_900_000_000)['h'].sum() == 0          # stamps backwards
    assert ps.resets == 2
    ps.update({'h': np.ones((1, 2))}, 2_000_000_000)
    ps.reset()
    assert ps.current(2_050_000_000)['h'].sum() == 0
    for bad in ({'h': np.full((1, 2), np.nan)}, {'h': np.ones((2, 2))}, {}):
        ps.update({'h': np.ones((1, 2))}, 3_000_000_000)
        with pytest.raises(ValueError, match="'h'"):
            ps.update(bad, 3_050_000_000)
        assert ps.current(3_050_000_000)['h'].sum() == 0      # a bad state steers nothing
