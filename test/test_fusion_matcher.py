"""FrameMatcher: stamp matching, waiting, approximate matches, fallback, clock jumps."""
import numpy as np

from multicam_drive.core.fusion import FrameMatcher, OdomHistory, fresh

R = np.zeros(4)


def feed_center(m, stamp, now, rows=R, steer=0.1):
    m.add_center_rows(stamp, 'c', rows, now)
    m.add_center_steering(stamp, steer, now)


def feed_side(m, side, stamp, now, p=0.5):
    m.add_side_rows(side, stamp, R + (1 if side == 'left' else 2), now)
    m.add_side_probability(side, stamp, p, now)


def test_exact_match_emits_once_with_both_sides():
    m = FrameMatcher(tolerance=5, side_timeout=100, sync_wait=10)
    feed_side(m, 'left', 1000, 0, p=0.7)
    feed_side(m, 'right', 1003, 0, p=0.2)
    feed_center(m, 1001, 1)
    f = m.poll(1)
    assert f is not None and not f.center_only and not f.approximate
    assert (f.p_left, f.p_right, f.steering) == (0.7, 0.2, 0.1)
    assert f.left[0] == 1 and f.right[0] == 2
    assert m.poll(2) is None  # the same frame is never emitted twice


def test_center_needs_rows_and_steering_of_one_stamp():
    m = FrameMatcher(tolerance=5, side_timeout=100, sync_wait=10)
    feed_side(m, 'left', 1000, 0)
    feed_side(m, 'right', 1000, 0)
    m.add_center_rows(1000, 'c', R, 0)
    m.add_center_steering(990, 0.3, 0)
    assert m.poll(1) is None
    m.add_center_steering(1000, 0.3, 1)
    assert m.poll(1).steering == 0.3


def test_waits_for_late_side_then_goes_approximate():
    m = FrameMatcher(tolerance=5, side_timeout=100, sync_wait=10)
    feed_side(m, 'left', 900, 0)
    feed_side(m, 'right', 1000, 0)
    feed_center(m, 1000, 0)
    assert m.poll(5) is None          # left is 100 away: wait up to sync_wait
    f = m.poll(11)
    assert f is not None and f.approximate and m.approximate_count == 1


def test_side_silent_longer_than_timeout_gives_center_only():
    m = FrameMatcher(tolerance=5, side_timeout=50, sync_wait=10)
    feed_side(m, 'left', 1000, 0)
    feed_side(m, 'right', 1000, 0)
    feed_side(m, 'right', 1100, 100)
    feed_center(m, 1100, 100)
    f = m.poll(100)
    assert f is not None and f.center_only and f.left is None and f.p_left == 0.0


def test_old_center_frames_are_ignored_and_clock_jump_resets():
    m = FrameMatcher(tolerance=5, side_timeout=100, sync_wait=10)
    feed_side(m, 'left', 1000, 0)
    feed_side(m, 'right', 1000, 0)
    feed_center(m, 1000, 1)
    assert m.poll(1) is not None
    feed_center(m, 999, 2)
    assert m.poll(2) is None          # older than what was already fused
    feed_center(m, 5, 0)              # receive clock went backwards: state cleared
    assert m.poll(0) is not None and m.poll(0) is None


def test_inexact_match_waits_for_a_closer_side_frame():
    m = FrameMatcher(tolerance=50, side_timeout=1000, sync_wait=100)
    for t in (850, 900, 950):                 # left runs at a 50 period; 950 is within
        feed_side(m, 'left', t, 0, p=0.1)     # tolerance of 1000, but frame 1000 is due
    feed_side(m, 'right', 1000, 0)
    feed_center(m, 1000, 0)
    assert m.poll(10) is None                 # left's own frame 1000 may still come
    feed_side(m, 'left', 1000, 20, p=0.9)
    f = m.poll(20)
    assert f is not None and f.p_left == 0.9 and not f.approximate


def test_inexact_match_is_used_when_nothing_closer_can_come():
    m = FrameMatcher(tolerance=50, side_timeout=1000, sync_wait=100)
    feed_side(m, 'left', 880, 0, p=0.1)
    feed_side(m, 'left', 930, 0, p=0.2)
    feed_side(m, 'left', 980, 0, p=0.3)
    feed_side(m, 'left', 1030, 0, p=0.4)      # newer than the center: no better match later
    feed_side(m, 'right', 1000, 0)
    feed_center(m, 1000, 0)
    f = m.poll(1)
    assert f is not None and f.p_left == 0.3  # 980 is nearer than 1030


def test_unsynchronised_side_a_little_older_is_used_at_once():
    m = FrameMatcher(tolerance=20, side_timeout=1000, sync_wait=100)
    for t in (934, 967, 1000):               # 33-unit period, 5 older than the center:
        feed_side(m, 'left', t, 0)           # its next frame (1033) would be farther
        feed_side(m, 'right', t + 3, 0)
    feed_center(m, 1005, 0)
    assert m.poll(1) is not None


def test_fresh_keeps_a_value_only_inside_its_timeout():
    assert fresh('turn_left', 10, 12, 2, 'go_forward') == 'turn_left'     # 2 old, limit 2
    assert fresh('turn_left', 10, 12.5, 2, 'go_forward') == 'go_forward'  # too old
    assert fresh('turn_left', 10, 9, 2, 'go_forward') == 'go_forward'     # clock went back
    assert fresh('turn_left', None, 0, 2, 'go_forward') == 'go_forward'   # never arrived


def test_odometry_is_matched_to_the_frame_by_stamp():
    """Stamps 100, 150, 200 (speeds 0.1, 0.2, 0.3), received at 101, 151, 201; timeout 100."""
    h = OdomHistory()
    assert h.speed_for(150, 150, 100, 9.0) == 9.0                # nothing yet: the default
    for t, v in ((100, 0.1), (150, 0.2), (200, 0.3)):
        h.add(t, v, t + 1)
    # a frame stamped 150 fused late (now 260: the sample of 200 is the newest arrival)
    # gets the sample of its own stamp, and one stamped 199 the sample of 150
    assert h.speed_for(150, 260, 100, 9.0) == 0.2
    assert h.speed_for(199, 260, 100, 9.0) == 0.2
    assert h.speed_for(240, 260, 100, 9.0) == 0.3
    # no sample within 100 before the frame: odometry on another clock -> the newest
    # arrival while it is fresh (201, now 260), the default once it is not
    assert h.speed_for(50, 260, 100, 9.0) == 0.3
    assert h.speed_for(5000, 260, 100, 9.0) == 0.3
    assert h.speed_for(5000, 302, 100, 9.0) == 9.0
    # a frame far after the last sample (odometry stopped): stale -> the default
    assert h.speed_for(400, 400, 100, 9.0) == 9.0
    # the node clock went back (sim reset): the old samples are not fresh
    assert h.speed_for(5000, 20, 100, 9.0) == 9.0
