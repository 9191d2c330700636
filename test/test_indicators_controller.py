"""The indicator and controller core against hand-computed cases (docs/method.md sections 4-5).

Geometry used by the hand computations (W = 160, H = 128): fx = 80 / tan 30 deg = 138.564,
cx = 79.5; free-space w = (127 - r) / 95; the top-quarter line is row 32 (w = 1). A fully free
left camera puts the W3_l window (width 40) at its front end, columns 120..159, centre
u = 139.5: theta_l = 60 + atan((79.5 - 139.5) / 138.564) = 60 - 23.413 = 36.587 deg.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from multicam_drive.core.controller import (
    CommandShaper,
    ControllerParams,
    DriveSupervisor,
    ShaperParams,
    TargetSupervisor,
    decide,
    hold_of,
)
from multicam_drive.core.indicators import (
    FreeSpaceMemory,
    IndicatorParams,
    compute_indicators,
    free_space,
    sigmoid,
    sliding_window,
)

W, H = 160, 128
THETA_FRONT_L = math.radians(60.0 - math.degrees(math.atan(60.0 / (80 / math.tan(math.pi / 6)))))


def rows(value: float) -> np.ndarray:
    return np.full(W, float(value))


FREE = 32.0


# docs/method.md's worked cases are for the paper's Wc, the middle half of the center camera; the
# package's default is the whole camera (test_center_window_spans_the_robots_path)
METHOD = IndicatorParams(center_window=0.5)
# and the paper's navigate branch, entered wherever M_i > m_eps (test_navigate_gate.py has
# the default's start of a turn)
PAPER_CONTROLLER = ControllerParams(nav_bearing=0.0, nav_follow_net=0.0,
                                    nav_slow=0.0)


def step(center, left, right, command='go_forward', p_left=0.0, p_right=0.0, speed=1.0,
         s_p=0.0, params=METHOD):
    ind = compute_indicators(center, left, right, H, command, p_left, p_right, speed, params)
    return ind, decide(ind, s_p, PAPER_CONTROLLER)


def test_free_space_normalisation():
    # r = 32 (top-quarter line) -> 1; r = 127 (bottom row) -> 0; r = 79.5 -> 0.5; above the
    # top-quarter line clips to 1
    np.testing.assert_allclose(free_space([32, 127, 79.5, 0], H), [1.0, 0.0, 0.5, 1.0])


def test_theta_of_free_left_camera_is_front_edge():
    assert math.degrees(THETA_FRONT_L) == pytest.approx(36.587, abs=1e-3)
    ind, _ = step(rows(FREE), rows(FREE), rows(FREE))
    assert ind.theta_l == pytest.approx(THETA_FRONT_L, abs=1e-9)
    assert ind.theta_r == pytest.approx(-THETA_FRONT_L, abs=1e-9)


def test_sliding_window_prefers_largest_mean_then_front():
    bearings = np.arange(5, dtype=float)[::-1] + 1.0  # front = last position
    w = np.array([0, 1, 1, 0, 0, 1, 1], dtype=float)  # windows of 3: means .67 .67 .33 .33 .67
    mean, bearing = sliding_window(w, 3, bearings)
    assert mean == pytest.approx(2 / 3)
    assert bearing == 1.0  # the tie at positions 0, 1, 4 goes to the front (smallest |b|)


def test_clear_road_keeps_lane_with_network_steering():
    # all free, go_forward: Lc = sig(20 * 0.75) = 0.9999997, L = 1, M_l = M_r = 0 -> keep
    ind, d = step(rows(FREE), rows(FREE), rows(FREE), s_p=0.2)
    assert d.branch == 'keep'
    assert ind.Lc == pytest.approx(sigmoid(15.0))
    assert d.steering == pytest.approx(0.2)
    assert d.velocity_scale == pytest.approx(1.0, abs=1e-6)


def _obstacle_ahead():
    c = rows(FREE)
    c[40:120] = 110.0  # w = 17/95 = 0.17895
    return c


def test_obstacle_ahead_left_freer_turns_left():
    # min(Wc) = 0.17895 -> Lc = sig(20 * (0.17895 - 0.25)) = sig(-1.4211) = 0.19447
    # M_l = 1 * (1 - Lc) * 1 = 0.80553; W2 means: left 0.8632 > right 0.3860 -> avoid left
    # Mc = 0.17895 * 0.19447 = 0.034801
    # theta_t = atan2(0.80553 sin 36.587, 0.034801 + 0.80553 cos 36.587) = 35.15 deg
    ind, d = step(_obstacle_ahead(), rows(FREE), rows(100.0))
    assert ind.Lc == pytest.approx(0.19447, abs=1e-4)
    assert ind.mean_W2_l == pytest.approx((160 + 40 + 40 * 17 / 95) / 240, abs=1e-9)
    assert d.branch == 'avoid' and d.side == 'left'
    expected = math.atan2(0.80553 * math.sin(THETA_FRONT_L),
                          0.034801 + 0.80553 * math.cos(THETA_FRONT_L)) / (math.pi / 2)
    assert expected == pytest.approx(0.3906, abs=1e-3)
    assert d.steering == pytest.approx(expected, abs=1e-4)
    assert d.velocity_scale == pytest.approx(0.19447, abs=1e-4)
    assert sum(d.ratios) == pytest.approx(1.0)
    assert d.ratios[2] == 0.0 and d.ratios[0] > 0.9


def test_obstacle_ahead_with_the_default_full_width_window():
    # the package default Wc = all 160 center columns: min(Wc) and so Lc are unchanged,
    # mean(Wc) = (80 * 17/95 + 80) / 160 = 0.58947 -> Mc = 0.58947 * 0.19447 = 0.11464
    # theta_t = atan2(0.80553 sin 36.587, 0.11464 + 0.80553 cos 36.587) = 32.23 deg
    ind, d = step(_obstacle_ahead(), rows(FREE), rows(100.0), params=IndicatorParams())
    assert IndicatorParams().center_window == 1.0
    assert ind.Lc == pytest.approx(0.19447, abs=1e-4)
    assert ind.mean_Wc == pytest.approx((80 * 17 / 95 + 80) / 160, abs=1e-12)
    assert d.branch == 'avoid' and d.side == 'left'
    assert d.steering == pytest.approx(math.atan2(
        0.80553 * math.sin(THETA_FRONT_L),
        0.11464 + 0.80553 * math.cos(THETA_FRONT_L)) / (math.pi / 2), abs=1e-4)
    assert d.steering == pytest.approx(0.3581, abs=1e-3)


def test_obstacle_ahead_right_freer_turns_right():
    _, d = step(_obstacle_ahead(), rows(100.0), rows(FREE))
    assert d.branch == 'avoid' and d.side == 'right'
    assert d.steering == pytest.approx(-0.3906, abs=1e-3)


def test_intersection_turn_left_steers_toward_left_bearing():
    # Lc = 1 -> navigate: M_l = 1 * 0.9 * 1 = 0.9, Mc = 1
    # theta_t = atan2(0.9 sin 36.587, 1 + 0.9 cos 36.587) = 17.29 deg -> steering 0.1921
    ind, d = step(rows(FREE), rows(FREE), rows(90.0), 'turn_left', p_left=0.9)
    assert d.branch == 'navigate' and d.side == 'left'
    assert ind.G_l == 0.9 and ind.G_r == 0.0
    assert ind.M_l == pytest.approx(0.9, abs=1e-6)
    assert d.steering == pytest.approx(0.1921, abs=1e-3)
    assert d.steering * 90.0 == pytest.approx(math.degrees(ind.theta_l) / 2, abs=1.5)
    assert d.velocity_scale == pytest.approx(1.0, abs=1e-6)


def test_intersection_side_road_only_steers_harder():
    # only the side road is open: the left camera is blocked except its outer columns
    left = rows(110.0)
    left[:40] = FREE  # window 0..39, centre u = 19.5 -> theta = 60 + atan(60/138.56) = 83.4
    _, d_open = step(rows(FREE), rows(FREE), rows(90.0), 'turn_left', p_left=0.9)
    ind, d_side = step(rows(FREE), left, rows(90.0), 'turn_left', p_left=0.9, speed=0.2)
    assert math.degrees(ind.theta_l) == pytest.approx(83.41, abs=0.01)
    assert d_side.branch == 'navigate'
    assert d_side.steering > d_open.steering


def test_turn_command_with_low_p_intersection_keeps_lane():
    # M_l = 1 * 0.05 * 1 = 0.05 < m_eps = 0.1 -> keep
    _, d = step(rows(FREE), rows(FREE), rows(90.0), 'turn_left', p_left=0.05, s_p=-0.3)
    assert d.branch == 'keep'
    assert d.steering == pytest.approx(-0.3 * compute_indicators(
        rows(FREE), rows(FREE), rows(90.0), H, 'turn_left', 0.05, 0.0, 1.0).L_r)


def test_blocked_everywhere_stops():
    # w = 7/95 = 0.07368: Lc = sig(20 * (0.07368 - 0.25)) = sig(-3.526) = 0.02857
    _, d = step(rows(120.0), rows(120.0), rows(120.0), speed=0.3)
    assert d.velocity_scale == pytest.approx(0.02857, abs=1e-4)


def test_slow_speed_raises_lateral_safety():
    # inner half of the left camera blocked at row 124: w = 3/95 = 0.03158
    # sig(20 * (0.03158 - 0.15)) = sig(-2.3684) = 0.08566; + (1 - v)
    left = rows(FREE)
    left[80:] = 124.0
    ind_fast, d_fast = step(rows(FREE), left, rows(FREE), speed=0.9, s_p=0.5)
    assert ind_fast.L_l == pytest.approx(0.08566 + 0.1, abs=1e-4)
    assert d_fast.steering == pytest.approx(0.5 * 0.18566, abs=1e-4)
    ind_slow, d_slow = step(rows(FREE), left, rows(FREE), speed=0.2, s_p=0.5)
    assert ind_slow.L_l == pytest.approx(0.88566, abs=1e-4)
    ind_stop, _ = step(rows(FREE), left, rows(FREE), speed=0.0, s_p=0.5)
    assert ind_stop.L_l == 1.0
    assert d_slow.steering > d_fast.steering


def test_center_only_rule_uses_center_halves_and_no_turns():
    c = rows(FREE)
    c[:40] = 120.0  # left quarter blocked -> W1_l min = 7/95
    ind = compute_indicators(c, None, None, H, 'turn_left', 0.99, 0.99, 1.0)
    assert ind.center_only
    assert ind.G_l == 0.0 and ind.G_r == 0.0
    assert ind.min_W1_l == pytest.approx(7 / 95)
    assert ind.mean_W2_l == pytest.approx((40 * 7 / 95 + 40) / 80)
    assert 0.0 <= ind.theta_l <= math.radians(30.0)
    assert -math.radians(30.0) <= ind.theta_r <= 0.0


def test_unknown_command_is_rejected():
    with pytest.raises(ValueError, match='unknown route command'):
        compute_indicators(rows(FREE), rows(FREE), rows(FREE), H, 'turn_around')


row_arrays = arrays(np.float64, W, elements=st.floats(0.0, H - 1.0))


@settings(max_examples=300, deadline=None)
@given(c=row_arrays, lft=row_arrays, r=row_arrays,
       command=st.sampled_from(['turn_left', 'go_forward', 'turn_right']),
       pl=st.floats(0, 1), pr=st.floats(0, 1), v=st.floats(0, 2), s_p=st.floats(-1, 1))
def test_outputs_always_in_range(c, lft, r, command, pl, pr, v, s_p):
    ind, d = step(c, lft, r, command, pl, pr, v, s_p)
    for name in ('Lc', 'L_l', 'L_r', 'Mc', 'M_l', 'M_r', 'mean_Wc', 'mean_W3_l'):
        assert 0.0 <= getattr(ind, name) <= 1.0, name
    assert math.radians(30) - 1e-9 <= ind.theta_l <= math.radians(90) + 1e-9
    assert -math.radians(90) - 1e-9 <= ind.theta_r <= -math.radians(30) + 1e-9
    assert -1.0 <= d.steering <= 1.0
    assert 0.0 <= d.velocity_scale <= 1.0
    assert sum(d.ratios) == pytest.approx(1.0)
    assert all(x >= 0 for x in d.ratios)


MIRROR = {'turn_left': 'turn_right', 'turn_right': 'turn_left', 'go_forward': 'go_forward'}


@settings(max_examples=300, deadline=None)
@given(c=row_arrays, lft=row_arrays, r=row_arrays,
       command=st.sampled_from(['turn_left', 'go_forward', 'turn_right']),
       pl=st.floats(0, 1), pr=st.floats(0, 1), v=st.floats(0, 2), s_p=st.floats(-1, 1))
def test_mirrored_inputs_mirror_the_steering(c, lft, r, command, pl, pr, v, s_p):
    assume(s_p != 0.0)
    _, d = step(c, lft, r, command, pl, pr, v, s_p)
    _, m = step(c[::-1].copy(), r[::-1].copy(), lft[::-1].copy(), MIRROR[command], pr, pl, v,
                -s_p)
    assert m.steering == pytest.approx(-d.steering, abs=1e-9)
    assert m.velocity_scale == pytest.approx(d.velocity_scale, abs=1e-12)
    assert m.branch == d.branch


def test_shaper_limits_rate_and_magnitude():
    sh = CommandShaper(ShaperParams(v_max=1.0, max_yaw_rate=1.5, max_accel=1.0, max_decel=2.0,
                                    max_yaw_accel=6.0))
    v, w = sh.shape(5.0, 9.0, 0.1)    # +0.1 m/s, +0.6 rad/s per 0.1 s
    assert (v, w) == pytest.approx((0.1, 0.6))
    for _ in range(30):
        v, w = sh.shape(5.0, 9.0, 0.1)
    assert (v, w) == pytest.approx((1.0, 1.5))  # clamped at v_max and max_yaw_rate
    v, _ = sh.shape(0.0, 0.0, 0.1)    # braking at 2 m/s^2
    assert v == pytest.approx(0.8)
    v, _ = sh.shape(1.0, 0.0, 10.0)   # a long gap is capped at 0.25 s
    assert v == pytest.approx(1.0)
    assert sh.shape(0.0, 0.0, 0.25)[0] == pytest.approx(0.5)



NS = 1_000_000_000


def test_limits_step_over_the_frames_time_when_the_clock_lags():
    """Under sim time a frame can arrive before the /clock message of its own step: the node
    clock has not moved, the frame stamps say 50 ms passed. The command moves as far as 50 ms
    allow (not a zero step), and never more than ``timeout`` of frame time."""
    params = ShaperParams(max_accel=1.0, max_decel=2.0, max_yaw_accel=6.0)
    sup = DriveSupervisor(params, timeout=0.5, enabled=True)
    ref = CommandShaper(params)
    d = _free(0.2)
    sup.set_decision(d, 10.0, stamp=10 * NS)
    assert sup.tick(10.0, fresh_input=True)[:2] == pytest.approx(ref.shape(1.0, 0.3, 0.0))
    sup.set_decision(d, 10.0, stamp=10 * NS + NS // 20)          # the clock still reads 10.0
    v, w, _ = sup.tick(10.0, fresh_input=True)
    assert (v, w) == pytest.approx(ref.shape(1.0, 0.3, 0.05)) and v == pytest.approx(0.05)
    sup.set_decision(d, 10.1, stamp=10 * NS + NS // 10)          # the clock caught up: 0.1 s
    assert sup.tick(10.1, fresh_input=True)[0] == pytest.approx(0.15)
    sup.set_decision(d, 10.1, stamp=40 * NS)                      # a far jump: <= timeout
    assert sup.tick(10.1, fresh_input=True)[0] == pytest.approx(0.15 + 0.25)  # shaper's cap
    sup.set_enabled(False)
    sup.tick(10.2)
    sup.set_enabled(True)
    sup.set_decision(d, 10.2, stamp=41 * NS)       # after a stop the ramp starts from rest
    assert sup.tick(10.2, fresh_input=True)[0] == pytest.approx(0.0)

def _ind(**kw):
    ind, _ = step(rows(FREE), rows(FREE), rows(FREE), **kw)
    return ind


def _free(s_p: float = 0.2):
    """Algorithm 1's decision on a free road with the network steering ``s_p``: keep,
    steering s_p (L_l = 1), velocity scale Lc = 1."""
    return decide(_ind(), s_p)


def test_supervisor_stale_estop_enable():
    sup = DriveSupervisor(ShaperParams(max_accel=100.0), timeout=0.5, enabled=False)
    sup.set_decision(_free(), 10.0)
    assert sup.command(10.0)[2] == 'disabled'
    sup.set_enabled(True)
    sup.command(10.05)
    v, w, state = sup.command(10.1)
    # v = Lc * v_max = 1, w = 0.2 * max_yaw_rate 1.5 = 0.3 (6 rad/s^2 * 0.05 s allows 0.3)
    assert state == 'driving' and v == pytest.approx(1.0) and w == pytest.approx(0.3)
    v, w, state = sup.command(10.61)            # input 0.61 s old > timeout 0.5
    assert (v, w, state) == (0.0, 0.0, 'stale')
    sup.set_decision(_free(), 10.7)
    sup.set_estop(True)
    assert sup.command(10.7) == (0.0, 0.0, 'estop')
    sup.set_estop(False)
    assert sup.command(10.75)[2] == 'driving'
    # clock jumps back (sim reset): every input is dropped
    assert sup.command(1.0) == (0.0, 0.0, 'stale')


def test_supervisor_max_stamp_age_stops_on_a_late_backlog():
    """A backlog that arrives now but was stamped 0.65 s ago is fresh by arrival (timeout
    0.5) and stale by stamp with max_stamp_age 0.3; off (0) it drives, as before."""
    ns = 1_000_000_000
    for age_limit, want in ((0.0, 'driving'), (0.3, 'stale'), (1.0, 'driving')):
        sup = DriveSupervisor(ShaperParams(max_accel=100.0), timeout=0.5, enabled=True,
                              max_stamp_age=age_limit)
        sup.set_decision(_free(), 20.0, stamp=int(19.35 * ns))
        assert sup.command(20.0)[2] == want, age_limit
    # fresh stamps drive; the frame ageing past the limit stops at the next tick
    sup = DriveSupervisor(ShaperParams(max_accel=100.0), timeout=0.5, enabled=True,
                          max_stamp_age=0.3)
    sup.set_decision(_free(), 30.0, stamp=30 * ns)
    assert sup.command(30.0)[2] == 'driving' and not sup.stale(30.29)
    assert sup.stale(30.31) and sup.command(30.31) == (0.0, 0.0, 'stale')


def _ticks(sup, t0: float, n: int, fresh: bool = False, period: float = 0.05) -> list:
    return [sup.tick(t0 + i * period, fresh) for i in range(n)]


def test_tick_disabled_sends_one_zero_then_leaves_cmd_vel_alone():
    """Disabled (from the start, or after driving) and e-stopped: one zero on entering the
    state, then None on every watchdog tick and every fresh input, so teleop or nav2 can
    drive the same cmd_vel. Enabled with a fresh input: the shaped command, limited from
    rest over one tick (max_accel 1 m/s^2 * 0.05 s), not over the silent 2 s."""
    sup = DriveSupervisor(ShaperParams(), timeout=0.5, enabled=False)
    assert sup.tick(0.0) == (0.0, 0.0, 'disabled')       # entering 'disabled' at start
    assert _ticks(sup, 0.05, 40) == [None] * 40          # 2 s of watchdog: silent
    sup.set_decision(_free(), 2.05)
    assert sup.tick(2.05, fresh_input=True) is None      # inputs too, while disabled
    sup.set_enabled(True)
    sup.set_decision(_free(), 2.1)
    assert sup.tick(2.1, fresh_input=True) == pytest.approx((0.05, 0.3, 'driving'))
    sup.set_decision(_free(), 2.15)
    assert sup.tick(2.15, fresh_input=True) == pytest.approx((0.1, 0.3, 'driving'))
    assert sup.tick(2.2) is None                         # the watchdog never drives
    sup.set_enabled(False)
    assert sup.tick(2.2) == (0.0, 0.0, 'disabled')
    assert _ticks(sup, 2.25, 20) == [None] * 20
    # e-stop while disabled is a new state: one zero, then silence, until released
    sup.set_estop(True)
    assert sup.tick(3.3) == (0.0, 0.0, 'estop')
    sup.set_decision(_free(), 3.35)
    assert _ticks(sup, 3.35, 20, fresh=True) == [None] * 20
    sup.set_estop(False)
    sup.set_enabled(True)
    sup.set_decision(_free(), 4.4)
    assert sup.tick(4.4, fresh_input=True)[2] == 'driving'


def test_tick_stale_while_enabled_sends_zeros_on_every_tick():
    """Stale input while enabled: a zero on every tick (the robot must stop and stay
    stopped), and with zero_while_disabled disabled / e-stopped do the same."""
    sup = DriveSupervisor(timeout=0.5, enabled=True)
    assert _ticks(sup, 0.0, 5) == [(0.0, 0.0, 'stale')] * 5       # no input yet
    sup.set_decision(_free(), 1.0)
    assert sup.tick(1.0, fresh_input=True)[2] == 'driving'
    assert sup.tick(1.5) is None                                    # 0.5 s: still fresh
    assert _ticks(sup, 1.51, 3) == [(0.0, 0.0, 'stale')] * 3
    loud = DriveSupervisor(timeout=0.5, enabled=False, zero_while_disabled=True)
    assert _ticks(loud, 0.0, 4) == [(0.0, 0.0, 'disabled')] * 4
    loud.set_estop(True)
    assert _ticks(loud, 1.0, 3, fresh=True) == [(0.0, 0.0, 'estop')] * 3


def test_target_supervisor_same_safety_for_the_e2e_policies():
    """e2e_policy's (v, w) under the controller's safety: disabled and e-stop give zero, a
    target older than ``timeout`` by arrival or (max_stamp_age 0.3) by its frame stamp gives
    zero, a fresh one is driven through the output limits (accel 1 m/s^2: 0.05 m/s in 50 ms)."""
    ns = 1_000_000_000
    sup = TargetSupervisor(ShaperParams(), timeout=0.5, enabled=False, max_stamp_age=0.3)
    sup.set_target(0.8, 0.4, 10.0, stamp=10 * ns)
    assert sup.command(10.0) == (0.0, 0.0, 'disabled')
    assert sup.tick(10.0) == (0.0, 0.0, 'disabled') and sup.tick(10.05) is None
    sup.set_enabled(True)
    sup.command(10.0)
    sup.set_target(0.8, 0.4, 10.05, stamp=int(10.05 * ns))
    v, w, state = sup.command(10.05)
    assert state == 'driving' and v == pytest.approx(0.05) and w == pytest.approx(0.3)
    sup.set_estop(True)
    assert sup.command(10.1) == (0.0, 0.0, 'estop')
    sup.set_estop(False)
    assert sup.command(10.56) == (0.0, 0.0, 'stale')          # nothing new for 0.51 s
    sup.set_target(0.8, 0.4, 11.0, stamp=int(10.6 * ns))      # a late frame: 0.4 s old
    assert sup.command(11.0) == (0.0, 0.0, 'stale')
    off = TargetSupervisor(ShaperParams(), timeout=0.5, enabled=True)   # 0: stamps ignored
    off.set_target(0.8, 0.4, 11.0, stamp=int(10.6 * ns))
    assert off.command(11.0)[2] == 'driving'


def test_indicator_params_change_thresholds():
    c = rows(FREE)
    c[40:120] = 100.0  # w = 27/95 = 0.284: above beta 0.25, below beta 0.4
    a = compute_indicators(c, rows(FREE), rows(FREE), H)
    b = compute_indicators(c, rows(FREE), rows(FREE), H, params=IndicatorParams(beta=0.4))
    assert a.Lc > 0.5 > b.Lc


def test_center_window_spans_the_robots_path():
    # an obstacle at row 110 (w = 17/95 = 0.17895) in center columns 20..39 only: bearings
    # atan((79.5 - u) / 138.564) = 23.2..15.9 deg, inside the full camera (30 deg) but outside
    # the paper's middle half (columns 40..119, 16.1 deg). At the range it is seen (row 110:
    # 0.5 / tan(12.81 + atan(46.5 / 138.564)) = 0.82 m) 16.1 deg is 0.24 m to the side, inside
    # the 0.25 m half width of the simulated robot: the middle-half window drives into it.
    c = rows(FREE)
    c[20:40] = 110.0
    method = compute_indicators(c, rows(FREE), rows(FREE), H,
                                params=IndicatorParams(center_window=0.5))
    assert method.min_Wc == 1.0 and method.Lc == pytest.approx(sigmoid(15.0), abs=1e-12)
    full = compute_indicators(c, rows(FREE), rows(FREE), H,
                              params=IndicatorParams(center_window=1.0))
    assert full.min_Wc == pytest.approx(17 / 95)
    assert full.Lc == pytest.approx(sigmoid(20 * (17 / 95 - 0.25)), abs=1e-12)   # 0.19447
    assert full.mean_Wc == pytest.approx((140 + 20 * 17 / 95) / 160)
    # 0.75: columns 20..139, which still hold the obstacle
    assert compute_indicators(c, rows(FREE), rows(FREE), H,
                              params=IndicatorParams(center_window=0.75)).min_Wc == \
        pytest.approx(17 / 95)


def test_free_space_memory_caps_the_rise_of_min_wc_not_its_drop():
    """One frame in which the net misses a seen obstacle must not lift Lc from "stop" to
    "full speed" (docs/method.md, Departures). Obstacle at row 110 across the center camera:
    min(Wc) = 17/95 = 0.17895, Lc = sigmoid(20 (0.17895 - 0.25)) = 0.19450."""
    assert IndicatorParams().min_wc_rise == 1.0     # the default; the cases below use 0.5
    assert IndicatorParams().min_wc_window == 1     # the default; the cases below use 3
    mem = FreeSpaceMemory(0.5, window=3)
    blocked = rows(FREE)
    blocked[:] = 110.0
    assert mem.cap(0.0) is None                        # nothing seen yet: no cap
    seen = compute_indicators(blocked, rows(FREE), rows(FREE), H, min_wc_cap=mem.cap(0.0))
    mem.update(0.0, seen.min_Wc)
    assert seen.Lc == pytest.approx(0.19450, abs=1e-5)
    # the next frame (50 ms) misses it: per frame Lc = sigmoid(15) = 1.0, capped
    # min(Wc) = 0.17895 + 0.5 * 0.05 = 0.20395, Lc = sigmoid(-0.9211) = 0.28475
    miss = compute_indicators(rows(FREE), rows(FREE), rows(FREE), H, min_wc_cap=mem.cap(0.05))
    assert compute_indicators(rows(FREE), rows(FREE), rows(FREE), H).Lc > 0.999
    assert miss.min_Wc == pytest.approx(17 / 95 + 0.025)
    assert miss.Lc == pytest.approx(0.28475, abs=1e-5)
    assert miss.mean_Wc == 1.0                         # only the min is held
    mem.update(0.05, miss.min_Wc)
    # a clear road for 0.2 s more: 0.20395 + 0.1 = 0.30395, Lc = sigmoid(1.079) = 0.74630
    for t in (0.1, 0.15, 0.2, 0.25):
        ind = compute_indicators(rows(FREE), rows(FREE), rows(FREE), H, min_wc_cap=mem.cap(t))
        mem.update(t, ind.min_Wc)
    assert ind.Lc == pytest.approx(0.74630, abs=1e-5)
    # a drop passes at once: the obstacle back at t = 0.3 s and 0.35 s
    for t in (0.3, 0.35):
        back = compute_indicators(blocked, rows(FREE), rows(FREE), H, min_wc_cap=mem.cap(t))
        assert back.min_Wc == pytest.approx(17 / 95)
        mem.update(t, back.min_Wc)
    # seen in two of the last three frames: held, the rise from the newer of the two
    assert mem.cap(0.4) == pytest.approx(17 / 95 + 0.025)
    # a gap of over 1 s (a camera back after a stop) or a stamp going back starts afresh
    assert mem.cap(1.36) is None and mem.cap(0.34) is None
    assert mem.cap(1.35) == pytest.approx(17 / 95 + 0.5)
    mem.reset()
    assert mem.cap(0.4) is None
    with pytest.raises(ValueError):
        FreeSpaceMemory(0.5, window=2)
    off = FreeSpaceMemory(0.0)                         # 0: the paper's per-frame rule
    off.update(0.0, 0.0)
    assert off.cap(0.05) is None
    with pytest.raises(ValueError):
        FreeSpaceMemory(-0.1)


def test_free_space_memory_window_3_does_not_hold_a_one_frame_false_obstacle():
    """A column or two of the net at the bottom row for one frame (the closed loop of seed 108
    With Map complex: rows 127 where the labels say 74-86) drops min(Wc) to 0 for that frame
    only. With min_wc_window 3 the median of the last three frames is the free road, so the
    next frame is not capped; seen in two frames in a row it is held. Window 1 (the default)
    holds it after one. Two columns: one alone is dropped before (drop_column_spikes)."""
    free = compute_indicators(rows(FREE), rows(FREE), rows(FREE), H)
    spike = rows(FREE)
    spike[109:111] = 127.0                             # two columns at the bottom row
    one = compute_indicators(spike, rows(FREE), rows(FREE), H)
    assert one.min_Wc == 0.0 and one.Lc < 0.01        # that frame itself: avoid, slow
    for window, drops, want in ((3, 1, 1.0), (3, 2, 0.025), (1, 1, 0.025), (5, 2, 1.0),
                                (5, 3, 0.025)):
        mem = FreeSpaceMemory(0.5, window=window)
        t = 0.0
        for _ in range(5):                             # a free road
            mem.update(t, free.min_Wc)
            t += 0.05
        for _ in range(drops):                         # the spike, ``drops`` frames in a row
            mem.update(t, compute_indicators(spike, rows(FREE), rows(FREE), H,
                                             min_wc_cap=mem.cap(t)).min_Wc)
            t += 0.05
        nxt = compute_indicators(rows(FREE), rows(FREE), rows(FREE), H, min_wc_cap=mem.cap(t))
        assert nxt.min_Wc == pytest.approx(want), (window, drops)


def _avoid_case(blocked_left_cols: int):
    # obstacle ahead; the left camera's outer ``n`` columns blocked at the bottom row (w = 0):
    # mean(W2_r) - mean(W2_l) = n / 240 (both sides share the center halves' sums)
    left = rows(FREE)
    left[:blocked_left_cols] = 127.0
    return compute_indicators(_obstacle_ahead(), left, rows(FREE), H)


@pytest.mark.parametrize('n, held, expected', [
    (12, None, 'right'),      # lead 0.05: the paper's per-frame argmax
    (12, 'left', 'left'),     # lead 0.05 <= avoid_hold 0.1: the held side stays
    (12, 'right', 'right'),
    (23, 'left', 'left'),     # lead 0.0958
    (25, 'left', 'right'),    # lead 0.1042 > 0.1: the freer side wins
])
def test_avoid_branch_holds_its_side_within_avoid_hold(n, held, expected):
    ind = _avoid_case(n)
    assert ind.mean_W2_r - ind.mean_W2_l == pytest.approx(n / 240)
    d = decide(ind, 0.0, hold=held)
    assert d.branch == 'avoid' and d.side == expected
    # the steering is that side's (vector sum toward theta of the chosen side)
    assert (d.steering > 0) == (expected == 'left')
    # avoid_hold 0 is the paper's rule whatever is held
    assert decide(ind, 0.0, ControllerParams(avoid_hold=0.0), hold=held).side == 'right'


def test_hold_is_ignored_outside_the_avoid_branch():
    # clear road: keep branch, the network's side, whatever the previous frame held
    ind, d = step(rows(FREE), rows(FREE), rows(FREE), s_p=-0.3)
    assert decide(ind, -0.3, hold='left') == d and d.branch == 'keep' and d.side == 'right'
    assert hold_of(d) is None
    _, d = step(_obstacle_ahead(), rows(FREE), rows(100.0))
    assert hold_of(d) == 'left'


def test_supervisor_drives_the_decision_it_is_given():
    """The controller acts on fusion's decision and never decides again: the held avoid side
    (left, within avoid_hold) is driven although the argmax of the same indicators is right.
    w = steering * max_yaw_rate; v = Lc * v_max (the rate limits do not bind here)."""
    ind = _avoid_case(12)
    held, argmax = decide(ind, 0.0, hold='left'), decide(ind, 0.0)
    assert (held.side, argmax.side) == ('left', 'right')
    sup = DriveSupervisor(ShaperParams(max_accel=1e6, max_yaw_accel=1e6), timeout=0.5,
                          enabled=True)
    for t, d in ((1.0, held), (1.05, held), (1.1, argmax)):
        sup.set_decision(d, t)
        v, w, _ = sup.tick(t, fresh_input=True)
        if t > 1.0:                                     # the first step has dt 0
            assert (v, w) == pytest.approx((ind.Lc, d.steering * 1.5))
    assert held.steering > 0 > argmax.steering


def test_one_column_spike_at_the_bumper_is_dropped_two_columns_are_kept():
    """drop_column_spikes on hand-made rows (H 128: the bottom quarter starts at row 96)."""
    from multicam_drive.core.indicators import drop_column_spikes

    rows = np.full(160, 48.0, dtype=np.float32)
    one = rows.copy()
    one[30] = 127.0                                   # seed 108's false obstacle
    assert drop_column_spikes(one, 128, 20)[30] == 48.0
    edge = rows.copy()
    edge[0] = 127.0                                   # an edge column: its one neighbour
    assert drop_column_spikes(edge, 128, 20)[0] == 48.0
    two = rows.copy()
    two[30:32] = 127.0                                # two columns: an obstacle, kept
    np.testing.assert_array_equal(drop_column_spikes(two, 128, 20), two)
    far = rows.copy()
    far[30] = 90.0                                    # above 3H/4: a thin far post, kept
    np.testing.assert_array_equal(drop_column_spikes(far, 128, 20), far)
    small = rows.copy()
    small[30] = 100.0
    small[29] = small[31] = 85.0                      # 15 rows below: not a spike at 20
    np.testing.assert_array_equal(drop_column_spikes(small, 128, 20), small)
    step = rows.copy()
    step[30] = 127.0
    step[31] = 100.0                                  # 27 below the right one, 79 the left
    assert drop_column_spikes(step, 128, 20)[30] == 100.0   # the nearer neighbour's
    np.testing.assert_array_equal(drop_column_spikes(one, 128, 0), one)   # 0 = off
    # through the indicators: the spike no longer makes min(Wc) 0 and Lc "blocked"
    free = free_space(rows, 128).min()
    on = compute_indicators(one, rows, rows, 128)
    off = compute_indicators(one, rows, rows, 128, params=IndicatorParams(column_spike=0))
    assert on.min_Wc == pytest.approx(free) and off.min_Wc == 0.0
    side = compute_indicators(rows, one, rows, 128)   # a side camera's spike as well
    assert side.min_W1_l == pytest.approx(compute_indicators(rows, rows, rows, 128).min_W1_l)


def test_another_rig_reads_free_space_at_the_simulated_rigs_distances():
    """to_reference_rows: ground 1.2 m ahead lies on row 87.5 of the simulated camera (0.5 m,
    60 deg) and on row 60.8 of one at 0.30 m and 70 deg (config/rig_shifted.yaml), where w
    would read 0.70 instead of 0.42. Read at the reference's distances, Lc and the branch are
    the simulated rig's; the rig's own rows (reference_rig False, the paper) are not."""
    from multicam_drive.core.camera import PinholeCamera
    from multicam_drive.core.indicators import to_reference_rows
    from multicam_drive.core.rig import load_rig

    ref = PinholeCamera()
    cams = load_rig('config/rig_shifted.yaml').models(W, H)
    low = cams['center']
    assert (low.mount_height_m, round(low.hfov_deg, 6)) == (0.30, 70.0)
    assert low.row_of_ground_distance(1.2) == pytest.approx(60.75, abs=0.01)
    assert ref.row_of_ground_distance(1.2) == pytest.approx(87.47, abs=0.01)
    for d in (0.8, 1.2, 2.0, 4.0, 10.0):
        assert to_reference_rows(np.array([low.row_of_ground_distance(d)]), low)[0] == \
            pytest.approx(ref.row_of_ground_distance(d), abs=1e-3), d
    # the horizon stays the horizon; ground nearer than the reference's last row is its last
    np.testing.assert_allclose(to_reference_rows(np.array([32.0, 20.0, 110.0, 127.0]), low),
                               [32.0, 32.0, 127.0, 127.0], atol=1e-4)
    # the simulated camera maps onto itself, bit for bit
    r = np.arange(32, 128, dtype=np.float32)
    np.testing.assert_array_equal(to_reference_rows(r, ref), r)

    # an obstacle 0.8 m ahead across the center camera (row 111.7 / 73.8), sides free: the
    # low rig's Lc is the simulated rig's 0.14, the avoid branch; with its own rows (w 0.56)
    # Lc is 0.998 and the robot drives on at full speed
    near_low, near_ref = low.row_of_ground_distance(0.8), ref.row_of_ground_distance(0.8)
    free = np.full(W, 32.0)
    sim = compute_indicators(np.full(W, near_ref), free, free, H, speed=0.5)
    rig = compute_indicators(np.full(W, near_low), free, free, H, speed=0.5, cameras=cams)
    own = compute_indicators(np.full(W, near_low), free, free, H, speed=0.5, cameras=cams,
                             params=IndicatorParams(reference_rig=False))
    assert rig.Lc == pytest.approx(sim.Lc, abs=1e-4) and sim.Lc == pytest.approx(0.143, abs=1e-3)
    assert own.Lc > 0.99
    assert decide(rig, 0.0, ControllerParams()).branch == 'avoid'
    assert decide(own, 0.0, ControllerParams()).branch == 'keep'


def test_a_wider_lens_takes_lc_over_the_simulated_cameras_bearings_only():
    """reference_columns: the 70 deg center camera of config/rig_shifted.yaml sees beyond the
    simulated 60 deg one's +-30 deg. Ground near the robot out there (its own lane's kerb) is
    not in Lc when rows are read on the simulated rig; with the rig's own rows and columns
    (reference_rig False) it is, and holds the robot in the avoid branch on a free road."""
    import math

    from multicam_drive.core.camera import PinholeCamera
    from multicam_drive.core.indicators import reference_columns
    from multicam_drive.core.rig import load_rig

    cams = load_rig('config/rig_shifted.yaml').models(W, H)
    low, ref = cams['center'], PinholeCamera()
    cols = reference_columns(low, 0)
    bearing = np.degrees(np.abs(np.arctan((low.cx - np.arange(W)) / low.fx)))
    edge = math.degrees(abs(ref.bearing_rad(-0.5)))
    assert edge == pytest.approx(30.0, abs=1e-6)
    assert (bearing[cols] <= edge + 1e-9).all() and (bearing[~cols] > edge).all()
    assert 0 < (~cols).sum() < W // 4 and cols[W // 2]
    # the simulated camera keeps its own window, whatever center_window takes
    for c0 in (0, W // 4):
        want = np.zeros(W, bool)
        want[c0:W - c0] = True
        np.testing.assert_array_equal(reference_columns(ref, c0), want)
    # a free road 4 m ahead, the kerb 0.4 m away in the outer columns only
    rows = np.full(W, low.row_of_ground_distance(4.0))
    rows[~cols] = low.row_of_ground_distance(0.4)
    free = np.full(W, 32.0)
    on_ref = compute_indicators(rows, free, free, H, speed=0.5, cameras=cams)
    own = compute_indicators(rows, free, free, H, speed=0.5, cameras=cams,
                             params=IndicatorParams(reference_rig=False))
    clear = compute_indicators(np.full(W, low.row_of_ground_distance(4.0)), free, free, H,
                               speed=0.5, cameras=cams)
    assert on_ref.Lc == pytest.approx(clear.Lc) and on_ref.Lc > 0.99
    assert own.Lc < 0.5
    assert decide(on_ref, 0.0, ControllerParams()).branch == 'keep'
    assert decide(own, 0.0, ControllerParams()).branch == 'avoid'
