"""ALVINN's retina, output code and expectation filter (multicam_drive.core.alvinn) and the
training batch (multicam_drive.models.alvinn): hand-computed numbers."""
from __future__ import annotations

import numpy as np
import pytest

from multicam_drive.core import alvinn, e2e


def test_shift_fills_rows_with_their_last_pixel():
    x = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]])
    np.testing.assert_array_equal(alvinn.shift_columns(x, 2), [[1, 1, 1, 2], [5, 5, 5, 6]])
    np.testing.assert_array_equal(alvinn.shift_columns(x, -1), [[2, 3, 4, 4], [6, 7, 8, 8]])
    np.testing.assert_array_equal(alvinn.shift_columns(x, 0), x)
    # one shift per item of the first axis
    both = alvinn.shift_columns(np.stack([x, x]), np.array([2, -1]))
    np.testing.assert_array_equal(both[0], alvinn.shift_columns(x, 2))
    np.testing.assert_array_equal(both[1], alvinn.shift_columns(x, -1))


@pytest.mark.parametrize('pos', [0.0, 3.3, 14.5, 21.75, 29.0])
def test_gaussian_decodes_to_its_centre(pos):
    g = alvinn.gaussian(pos)
    assert g.shape == (alvinn.UNITS,) and g.max() <= 1.0
    assert alvinn.decode(g) == pytest.approx(pos, abs=0.03)
    # the height is fitted: a weaker bump decodes alike; a smaller second bump is ignored
    assert alvinn.decode(0.3 * g) == pytest.approx(pos, abs=0.03)
    other = 29.0 - pos if abs(29.0 - 2 * pos) > 8 else (pos + 10) % 29
    assert alvinn.decode(g + 0.4 * alvinn.gaussian(other)) == pytest.approx(pos, abs=0.3)


def test_unit_mappings():
    assert alvinn.steering_to_unit(1.0) == 0.0            # sharp left = unit 0, as ALVINN
    assert alvinn.steering_to_unit(-1.0) == 29.0
    assert alvinn.steering_to_unit(0.0) == 14.5
    np.testing.assert_allclose(alvinn.unit_to_steering(alvinn.steering_to_unit(
        [-0.7, 0.2])), [-0.7, 0.2])
    assert alvinn.col_to_unit(31) == 29.0 and alvinn.unit_to_col(29.0) == 31.0
    # 160 px -> 32 columns: image column 2 (centre of 0..4) is retina column 0
    assert alvinn.image_to_retina_col(2.0, 160) == 0.0
    assert alvinn.retina_to_image_col(31.0, 160) == 157.0
    # the law: the decoded bump at unit 7.25 is s = 0.5 -> w = 0.5 * max_yaw_rate
    law = e2e.make_law('alvinn', v_max=1.0, max_yaw_rate=2.0)
    v, w = law.step(alvinn.gaussian(7.25))
    assert v == pytest.approx(0.6) and w == pytest.approx(1.0, abs=0.01)


def test_retina_puts_the_road_at_zero_and_keeps_a_marking_column():
    img = np.full((128, 160, 3), 80, np.uint8)
    img[:, 100:105] = 200                                  # a bright stripe, image cols 100..104
    r = alvinn.retina(img)
    assert r.shape == alvinn.RETINA and r.dtype == np.float32
    assert np.abs(r[:, :20]).max() < 1e-6                  # the median (road) is 0
    # columns 100..104 are exactly retina column 20 (5 px per column)
    assert r[alvinn.LANE_ROW, 20] == pytest.approx(120 / 127.5, abs=1e-5)
    assert abs(r[alvinn.LANE_ROW, 19]) < 1e-6 and abs(r[alvinn.LANE_ROW, 21]) < 1e-6
    # the sky above the crop never enters the retina
    sky = img.copy()
    sky[:alvinn.crop_top(128)] = (0, 0, 255)
    np.testing.assert_array_equal(alvinn.retina(sky), r)
    assert alvinn.crop_top(128) == 51
    assert alvinn.retina_row_center(128, 6) == pytest.approx(51 + 6.5 * 77 / 30 - 0.5)
    batch = e2e.preprocess('alvinn', [img])
    assert batch.shape == (1, 1, 30, 32)
    np.testing.assert_array_equal(batch[0, 0], r)


def test_saliency_removes_the_unexpected_and_keeps_the_expected():
    expected = np.zeros(alvinn.RETINA, np.float32)
    expected[:, 10] = 0.9                                  # the tracked marking
    actual = expected.copy()
    actual[:, 25] = 1.0                                    # a distractor line
    actual[5, 3] = -0.5                                    # a half-surprising shadow pixel
    m = alvinn.saliency(expected, actual)
    assert m[0, 10] == 1.0 and m[0, 25] == 0.0 and m[5, 3] == pytest.approx(0.5)
    f = alvinn.attend(actual, m)
    np.testing.assert_allclose(f[:, 10], 0.9)              # kept
    np.testing.assert_array_equal(f[:, 25], 0.0)           # moved to the background
    assert f[5, 3] == pytest.approx(-0.25)
    s = alvinn.column_surprise(expected, actual)
    assert s[25] == pytest.approx(1.0) and s[10] == 0.0
    assert s[3] == pytest.approx(0.5 / 30)
    cols = alvinn.surprise_to_image_columns(s, 160)
    assert cols.shape == (160,)
    # image columns 125..129 were averaged into retina column 25
    assert cols[125:130] == pytest.approx([1.0] * 5) and cols[124] == 0 and cols[130] == 0


def test_attention_filter_state_and_gaps():
    f = alvinn.AttentionFilter(max_gap_s=0.5)
    a = np.zeros(alvinn.RETINA, np.float32)
    a[:, 4] = 1.0
    out, m = f.apply(a, 0)
    assert m is None and np.array_equal(out, a)            # no expectation yet: unchanged
    f.update(np.zeros(alvinn.RETINA), 0)
    out, m = f.apply(a, 100_000_000)                       # 0.1 s later: filtered
    assert m is not None and out[:, 4].max() == 0.0
    assert f.surprise(a, 100_000_000)[4] == pytest.approx(1.0)
    out, m = f.apply(a, 700_000_000)                       # 0.7 s after the expectation
    assert m is None and np.array_equal(out, a) and f.resets == 1
    f.update(np.zeros(alvinn.RETINA), 800_000_000)
    assert f.apply(a, 700_000_000)[1] is None              # stamps ran backwards
    with pytest.raises(ValueError, match='non-finite'):
        f.update(np.full(alvinn.RETINA, np.nan), 0)


def test_run_sequence_feeds_each_expectation_to_the_next_frame():
    seen = []

    def step(x):
        seen.append(x.copy())
        return np.zeros((3, 30)), alvinn.gaussian(5.0), np.zeros(alvinn.RETINA)

    frames = np.zeros((3, *alvinn.RETINA), np.float32)
    frames[:, :, 7] = 1.0
    r = alvinn.run_sequence(step, frames, attention=True)
    assert seen[0][:, 7].max() == 1.0                       # first frame passes
    assert seen[1][:, 7].max() == 0.0 and seen[2][:, 7].max() == 0.0
    assert np.isnan(r['surprise'][0]).all() and r['surprise'][1, 7] == pytest.approx(1.0)
    seen.clear()
    alvinn.run_sequence(step, frames, attention=False)
    assert all(s[:, 7].max() == 1.0 for s in seen)


def test_filter_image_moves_the_crop_to_its_median_colour():
    rng = np.random.default_rng(0)
    img = np.full((128, 160, 3), (90, 90, 90), np.uint8)
    img[60:, 40:45] = 250
    img[:51] = rng.integers(0, 255, (51, 160, 3))
    keep = alvinn.filter_image(img, np.ones(alvinn.RETINA))
    np.testing.assert_array_equal(keep, img)
    gone = alvinn.filter_image(img, np.zeros(alvinn.RETINA))
    np.testing.assert_array_equal(gone[:51], img[:51])      # above the crop: untouched
    assert (gone[51:] == 90).all()


def test_training_batch_translates_inputs_and_targets_together():
    from multicam_drive.models import train_alvinn as m

    class Seq:
        pass

    seq = Seq()
    n = 10
    seq.retina = np.zeros((n, *alvinn.RETINA), np.float32)
    for t in range(n):
        seq.retina[t, :, 10 + t] = 1.0                      # a marking drifting right
    seq.lane_col = 10.0 + np.arange(n)
    seq.steering = np.zeros(n)
    seq.command = np.ones(n, np.int64)
    seq.first, seq.last = np.zeros(n, np.int64), np.full(n, n - 1)
    seq.neighbour = lambda t, dt: np.clip(t + dt, seq.first[t], seq.last[t])
    b = m.make_batch(seq, np.array([3, 3, 3, 3]), np.random.default_rng(1))
    for i in range(4):
        col = int(np.argmax(b['x'][i, 0]))                  # the input's marking column
        lane = alvinn.lane_col_from_units(b['lane'][i])
        assert lane == pytest.approx(col, abs=0.05)         # moved with the image
        k = col - 13
        assert abs(int(np.argmax(b['x1'][i, 0])) - 12 - k) <= 1    # t-1 within +-1 column
        s = alvinn.unit_to_steering(alvinn.decode(b['steer'][i]))
        assert s == pytest.approx(-k * 2 / 31, abs=0.01)    # one unit's worth per column
    # the next-input target: the mean of 25 images (5 frames x 5 shifts), each marking 1/25;
    # frames t+dt at shift k+dk put it at column 10 + t + dt + k + dk, so the 5 pairs of one
    # dt + dk land together: a bump of 1, 2, 3, 4, 5, 4, ... / 25 over 9 columns
    row = b['next'][0, 0]
    assert row.sum() == pytest.approx(1.0, rel=1e-5)
    c = int(np.argmax(b['x'][0, 0])) + 1                    # centred on the next frame's
    np.testing.assert_allclose(row[c - 4:c + 5], np.r_[1:6, 4:0:-1] / 25, atol=1e-6)


def test_triplet_figure_shows_the_most_filtered_frames(tmp_path):
    import cv2

    from multicam_drive.models.alvinn_figure import MIN_APART, SCALE, write_figure

    class Seq:
        pass

    seq = Seq()
    n = 80
    seq.retina = np.zeros((n, *alvinn.RETINA), np.float32)
    for f in (5, 30):                      # a distractor appears in two frames only
        seq.retina[f, :, 20] = 1.0
    seq.episodes = [(0, n)]

    def step(x):                           # expects the empty road
        return np.zeros((3, 30)), np.zeros(30), np.zeros(alvinn.RETINA)

    cams = lambda f: np.full((len(f), 128, 160, 3), 90, np.uint8)  # noqa: E731
    shown = write_figure(tmp_path / 'f.png', step, seq, cams)
    assert shown[:2] == [5, 30] and len(shown) == 4
    assert all(abs(a - b) >= MIN_APART for a in shown for b in shown if a != b)
    img = cv2.imread(str(tmp_path / 'f.png'))
    assert img.shape[0] == 22 + 4 * alvinn.ROWS * SCALE + 3 * 6
