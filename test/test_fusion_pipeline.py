"""core.fusion.FusionPipeline, the whole per-frame fusion step without ROS, against
hand-computed cases. Times are integer nanoseconds (stamps and the node clock).

Geometry (W = 160, H = 128): free-space w = (127 - r) / 95; row 32 is w = 1 (FREE), row 110
w = 17/95 = 0.17895, row 124 w = 3/95 = 0.031579. sigmoid(20 (w - beta 0.25)) gives
Lc = 0.19447 for the obstacle row (sigmoid(-1.42105)); the default min_wc_rise (1 /s) lets
min(Wc) rise by 0.05 in 50 ms: 0.22895, Lc = sigmoid(-0.42105) = 0.39627.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from multicam_drive.core.controller import ControllerParams
from multicam_drive.core.fusion import (
    NS,
    FrameRejected,
    FusionConfig,
    FusionPipeline,
)
from multicam_drive.core.indicators import IndicatorParams

W, H = 160, 128
FREE = 32.0
MS = 1_000_000
LC_OBSTACLE = 1.0 / (1.0 + math.exp(-20.0 * (17 / 95 - 0.25)))          # 0.19447
LC_CAPPED = 1.0 / (1.0 + math.exp(-20.0 * (17 / 95 + 0.05 - 0.25)))     # 0.39627
LC_FREE = 1.0 / (1.0 + math.exp(-20.0 * 0.75))                          # sigmoid(15)
# the avoid branch from the first frame under sigma, for the tests of what it does once
# begun (its side, restarts); the dwell before it (avoid_after) is tested on its own
AT_ONCE = FusionConfig(controller=ControllerParams(avoid_after=0.0))


def rows(value: float) -> np.ndarray:
    return np.full(W, float(value), dtype=np.float32)


def obstacle() -> np.ndarray:
    c = rows(FREE)
    c[40:120] = 110.0
    return c


def feed(p: FusionPipeline, stamp: int, center, left=None, right=None, s_p=0.0,
         p_left=0.0, p_right=0.0, sides=('left', 'right'), now: int | None = None):
    """One frame of the three cameras, all stamped ``stamp`` and received at ``now``
    (default: the stamp), then :meth:`FusionPipeline.step`."""
    now = stamp if now is None else now
    for side, r, pr in (('left', left, p_left), ('right', right, p_right)):
        if side in sides:
            p.add_side_rows(side, stamp, rows(FREE) if r is None else r, now)
            p.add_side_probability(side, stamp, pr, now)
    p.add_center_steering(stamp, s_p, now)
    p.add_center_rows(stamp, 'center_camera', center, now)
    return p.step(now)


def test_one_frame_gives_the_indicators_and_algorithm_1_once():
    """Free road, steering 0.2, no odometry (assumed_speed 1): keep branch, steering
    0.2 * L_l with L_l = sigmoid(20 (1 - 0.15)) = sigmoid(17); velocity scale Lc."""
    p = FusionPipeline()
    s = feed(p, 1 * NS, rows(FREE), s_p=0.2)
    assert s is not None and s.frame.stamp == NS and s.frame.frame_id == 'center_camera'
    assert (s.command, s.speed, s.center_only, s.missing) == ('go_forward', 1.0, False, ())
    assert s.indicators.Lc == pytest.approx(LC_FREE, abs=1e-9)
    l_l = 1.0 / (1.0 + math.exp(-17.0))
    assert s.decision.branch == 'keep' and s.decision.side == 'left'
    assert s.decision.steering == pytest.approx(0.2 * l_l, abs=1e-9)
    assert s.decision.velocity_scale == pytest.approx(LC_FREE, abs=1e-9)
    assert p.step(NS + 10 * MS) is None            # one step per center frame
    assert p.fused == 1 and p.last_fused_rx == NS


def test_the_frame_is_decided_with_its_own_center_steering():
    """The next frame's steering arrives before this frame's rows: each frame is decided
    with the steering of its own stamp (keep branch: steering = s_p * L_l, L_l ~ 1)."""
    p = FusionPipeline()
    for side in ('left', 'right'):
        p.add_side_rows(side, 100 * MS, rows(FREE), 100 * MS)
    p.add_center_steering(100 * MS, 0.2, 100 * MS)
    p.add_center_steering(150 * MS, -0.4, 101 * MS)      # a newer frame's steering
    p.add_center_rows(100 * MS, 'c', rows(FREE), 102 * MS)
    s = p.step(102 * MS)
    assert s.frame.stamp == 100 * MS and s.decision.steering == pytest.approx(0.2, abs=1e-6)
    for side in ('left', 'right'):
        p.add_side_rows(side, 150 * MS, rows(FREE), 150 * MS)
    p.add_center_rows(150 * MS, 'c', rows(FREE), 151 * MS)
    s = p.step(151 * MS)
    assert s.frame.stamp == 150 * MS and s.decision.steering == pytest.approx(-0.4, abs=1e-6)


def test_route_command_steers_at_an_intersection_and_expires():
    """turn_left with P(left) 0.9: navigate left, M_l = 0.9, Mc = 1,
    theta_t = atan2(0.9 sin 36.587, 1 + 0.9 cos 36.587) = 17.29 deg -> steering 0.1921.
    Older than command_timeout (2 s) the command is go_forward again: keep, steering 0.
    The paper's navigate branch (nav_bearing 0, nav_follow_net 0): the default's start
    of a turn and its steering are test_navigate_gate.py's."""
    p = FusionPipeline(FusionConfig(controller=ControllerParams(nav_bearing=0.0,
                                                             nav_follow_net=0.0,
                                                             nav_slow=0.0)))
    p.set_command('turn_left', 1 * NS)
    s = feed(p, 1 * NS, rows(FREE), right=rows(90.0), p_left=0.9)
    assert s.command == 'turn_left' and s.indicators.G_l == pytest.approx(0.9)
    assert s.decision.branch == 'navigate' and s.decision.side == 'left'
    assert s.decision.steering == pytest.approx(0.1921, abs=1e-3)
    s = feed(p, 3 * NS, rows(FREE), right=rows(90.0), p_left=0.9)        # 2.0 s: still
    assert s.command == 'turn_left'
    s = feed(p, 3 * NS + 50 * MS, rows(FREE), right=rows(90.0), p_left=0.9)
    assert s.command == 'go_forward' and s.indicators.G_l == 0.0
    assert s.decision.branch == 'keep' and s.decision.steering == 0.0


def test_odometry_by_stamp_sets_the_lateral_safety():
    """The left camera's inner half blocked at row 124: min(W1_l) = 3/95, so
    L_l = sigmoid(20 (0.031579 - 0.15)) + (1 - v) = 0.08561 + (1 - v). The frame takes the
    newest odometry stamped at or before it (0.2 m/s: L_l = 0.88561), not a later one
    (0.9 m/s); none within odom_timeout: assumed_speed (here 0.5: L_l = 0.58561)."""
    p = FusionPipeline(FusionConfig(assumed_speed=0.5))
    left = rows(FREE)
    left[80:] = 124.0
    t = 10 * NS
    p.add_odom(t - 30 * MS, 0.9, t - 30 * MS)
    p.add_odom(t - 10 * MS, 0.2, t - 10 * MS)
    p.add_odom(t + 20 * MS, 0.9, t)                  # stamped after the frame
    s = feed(p, t, rows(FREE), left=left, s_p=0.5)
    assert s.speed == 0.2
    assert s.indicators.L_l == pytest.approx(0.88561, abs=1e-5)
    assert s.decision.steering == pytest.approx(0.5 * 0.88561, abs=1e-5)
    s = feed(p, t + NS, rows(FREE), left=left, s_p=0.5)     # newest sample 0.98 s older
    assert s.speed == 0.5 and s.indicators.L_l == pytest.approx(0.58561, abs=1e-5)


def test_center_only_entered_when_a_side_goes_silent_and_left_when_it_returns():
    """side_timeout 0.3 s: the right camera's last result at t = 1.0 s; at 1.35 s the frame
    is fused by the center-only rule (G = 0; W1_l = the center's first quarter), flagged
    once; when the right camera returns the three-camera rule is back, flagged once."""
    p = FusionPipeline(FusionConfig(side_timeout=0.3))
    s = feed(p, 1 * NS, rows(FREE))
    assert not s.center_only and not s.center_only_changed
    s = feed(p, 1 * NS + 350 * MS, rows(FREE), sides=('left',))
    assert s.center_only and s.center_only_changed and s.missing == ('right',)
    assert s.indicators.center_only and s.indicators.G_l == 0.0 == s.indicators.G_r
    assert p.center_only
    s = feed(p, 1 * NS + 400 * MS, rows(FREE), sides=('left',))
    assert s.center_only and not s.center_only_changed
    s = feed(p, 1 * NS + 450 * MS, rows(FREE))
    assert not s.center_only and s.center_only_changed and s.missing == ()
    assert not p.center_only


def test_memory_caps_the_rise_of_min_wc_between_frames():
    """An obstacle frame (min(Wc) = 0.17895, Lc = 0.19447), then a free frame 50 ms later:
    min(Wc) may rise to 0.22895 only (Lc = 0.39627, still the avoid side of sigma 0.5); the
    drop to the obstacle is at once."""
    p = FusionPipeline()
    s = feed(p, 1 * NS, obstacle(), right=rows(100.0))
    assert s.indicators.Lc == pytest.approx(LC_OBSTACLE, abs=1e-6)
    s = feed(p, 1 * NS + 50 * MS, rows(FREE), right=rows(100.0))
    assert s.indicators.min_Wc == pytest.approx(17 / 95 + 0.05, abs=1e-6)
    assert s.indicators.Lc == pytest.approx(LC_CAPPED, abs=1e-6)
    assert s.decision.velocity_scale == pytest.approx(LC_CAPPED, abs=1e-6)
    s = feed(p, 1 * NS + 100 * MS, obstacle(), right=rows(100.0))
    assert s.indicators.Lc == pytest.approx(LC_OBSTACLE, abs=1e-6)


def test_memory_window_3_does_not_hold_a_one_frame_false_obstacle():
    """min_wc_window 3: after free, free, one obstacle frame, the next free frame's cap
    starts from the median of (1, 1, 0.17895) = 1: Lc = sigmoid(15). Window 1 holds it:
    0.22895, Lc = 0.39627."""
    for window, want in ((3, LC_FREE), (1, LC_CAPPED)):
        p = FusionPipeline(FusionConfig(indicators=IndicatorParams(min_wc_window=window)))
        for i, c in enumerate((rows(FREE), rows(FREE), obstacle(), rows(FREE))):
            s = feed(p, NS + i * 50 * MS, c)
        assert s.indicators.Lc == pytest.approx(want, abs=1e-6), window


def _avoid_scene(blocked_left_cols: int) -> dict:
    """Obstacle ahead; the left camera's outer n columns blocked at the bottom row:
    mean(W2_r) - mean(W2_l) = n / 240 (avoid right by the argmax, left if held within
    avoid_hold 0.1)."""
    left = rows(FREE)
    left[:blocked_left_cols] = 127.0
    return dict(center=obstacle(), left=left)


def test_avoid_side_is_held_from_frame_to_frame_and_cleared_by_a_stamp_jump():
    """Frame 1: right camera blocked -> avoid left. Frame 2: lead 0.05 to the right, within
    avoid_hold: left is held. A stamp 5 s back (a bag loop): the pipeline restarts (the
    frame is fused, not dropped as older than the last one), the hold is gone and the
    argmax side (right) is taken; the memory is fresh too (no cap: Lc of the frame)."""
    p = FusionPipeline(AT_ONCE)
    t = 10 * NS
    assert feed(p, t, obstacle(), right=rows(100.0)).decision.side == 'left'
    s = feed(p, t + 50 * MS, **_avoid_scene(12))
    assert s.decision.branch == 'avoid' and s.decision.side == 'left'
    jumped_at = t - 5 * NS
    assert p.add_center_steering(jumped_at, 0.0, t + 100 * MS) == 5 * NS + 50 * MS
    p.add_side_rows('left', jumped_at, _avoid_scene(12)['left'], t + 100 * MS)
    p.add_side_rows('right', jumped_at, rows(FREE), t + 100 * MS)
    assert p.add_center_rows(jumped_at, 'c', obstacle(), t + 100 * MS) is None
    s = p.step(t + 100 * MS)
    assert s is not None and s.frame.stamp == jumped_at and p.stamp_jumps == 1
    assert s.decision.branch == 'avoid' and s.decision.side == 'right'
    s = feed(p, jumped_at + 50 * MS, rows(FREE), now=t + 150 * MS)
    assert s.indicators.Lc == pytest.approx(LC_CAPPED, abs=1e-6)   # capped from the jump


def test_a_small_stamp_step_back_is_not_a_restart():
    """A center frame up to 1 s older than the newest one is dropped by the matcher (it is
    older than the last fused frame), not taken as a restart."""
    p = FusionPipeline()
    feed(p, 10 * NS, rows(FREE))
    assert p.add_center_steering(9 * NS + 100 * MS, 0.0, 10 * NS + 50 * MS) is None
    p.add_center_rows(9 * NS + 100 * MS, 'c', rows(FREE), 10 * NS + 50 * MS)
    assert p.step(10 * NS + 60 * MS) is None and p.stamp_jumps == 0


def test_a_node_clock_that_runs_back_restarts_the_pipeline():
    """A reset simulator: its clock and stamps start again; the held side is cleared."""
    p = FusionPipeline(AT_ONCE)
    feed(p, 20 * NS, obstacle(), right=rows(100.0))
    assert feed(p, 20 * NS + 50 * MS, **_avoid_scene(12)).decision.side == 'left'
    s = feed(p, 50 * MS, **_avoid_scene(12))
    assert s is not None and s.decision.side == 'right'


def test_camera_widths_that_differ_reject_the_frame_only():
    p = FusionPipeline()
    p.add_side_rows('left', NS, np.full(80, FREE, dtype=np.float32), NS)
    p.add_side_rows('right', NS, rows(FREE), NS)
    p.add_center_steering(NS, 0.0, NS)
    p.add_center_rows(NS, 'c', rows(FREE), NS)
    with pytest.raises(FrameRejected, match='camera widths differ') as exc:
        p.step(NS)
    assert exc.value.kind == 'width' and p.fused == 0
    assert feed(p, NS + 50 * MS, rows(FREE)) is not None and p.fused == 1


def test_configure_applies_new_thresholds_and_restarts_a_changed_memory():
    """sigma 0.1 (below Lc 0.19447): the obstacle frame is no longer the avoid branch but
    navigate (M_l > m_eps); a new min_wc_rise starts the memory afresh (no cap)."""
    p = FusionPipeline(AT_ONCE)
    assert feed(p, NS, obstacle(), right=rows(100.0)).decision.branch == 'avoid'
    cfg = p.config
    p.configure(replace(cfg, controller=replace(cfg.controller, sigma=0.1)))
    s = feed(p, NS + 50 * MS, obstacle(), right=rows(100.0))
    assert s.decision.branch == 'navigate'
    p.configure(replace(p.config, indicators=IndicatorParams(min_wc_rise=2.0)))
    s = feed(p, NS + 100 * MS, rows(FREE), right=rows(100.0))
    assert s.indicators.Lc == pytest.approx(LC_FREE, abs=1e-9)


# rows 104 and 100: w = 23/95 and 27/95, Lc = sigmoid(20 (w - 0.25))
# (0.46060 / 0.66468), a rise of 4/95 < the 0.05 the memory allows in 50 ms: Lc crosses
# sigma 0.5 frame to frame as it does behind a car that drives about as fast as the robot
LC_UNDER = 1.0 / (1.0 + math.exp(-20.0 * (23 / 95 - 0.25)))
LC_OVER = 1.0 / (1.0 + math.exp(-20.0 * (27 / 95 - 0.25)))


def _branches(p: FusionPipeline, center_rows: list[float], t0: int = 10 * NS) -> list[str]:
    return [feed(p, t0 + k * 50 * MS, rows(r), right=rows(100.0)).decision.branch
            for k, r in enumerate(center_rows)]


def test_avoid_begins_once_lc_has_stayed_under_sigma_for_avoid_after():
    """Lc 0.46 from the first frame: avoid_after 0.3 s keeps the lane (at speed Lc) for the
    frames at 0 .. 0.25 s and avoids from 0.30 s; 0 avoids at once (the paper)."""
    assert LC_UNDER == pytest.approx(0.46060, abs=1e-5)
    p = FusionPipeline()
    assert ControllerParams().avoid_after == 0.3
    steps = [feed(p, 10 * NS + k * 50 * MS, rows(104.0), right=rows(100.0)) for k in range(8)]
    assert [s.decision.branch for s in steps] == ['keep'] * 6 + ['avoid'] * 2
    assert steps[0].indicators.Lc == pytest.approx(LC_UNDER, abs=1e-6)
    assert steps[0].decision.velocity_scale == pytest.approx(LC_UNDER, abs=1e-6)
    assert steps[6].decision.side == 'left'        # the right camera is the blocked one
    assert _branches(FusionPipeline(AT_ONCE), [104.0] * 3) == ['avoid'] * 3


def test_lc_that_crosses_sigma_frame_to_frame_follows_instead_of_avoiding():
    """Two seconds of Lc 0.46 / 0.66 alternating: never avoid (the paper: every other
    frame); a pass once begun is not broken by one frame over sigma; a dwell broken by a
    frame over sigma starts again."""
    flicker = [104.0, 100.0] * 20
    assert LC_OVER == pytest.approx(0.66468, abs=1e-5)
    assert set(_branches(FusionPipeline(), flicker)) == {'keep'}
    assert _branches(FusionPipeline(AT_ONCE), flicker) == ['avoid', 'keep'] * 20
    # begun (7 frames under sigma), one frame over, under again: avoid at once
    assert _branches(FusionPipeline(), [104.0] * 7 + [100.0, 104.0]) == \
        ['keep'] * 6 + ['avoid', 'keep', 'avoid']
    # 5 frames under (0.25 s), one over, then the dwell counts from its next frame
    assert _branches(FusionPipeline(), [104.0] * 5 + [100.0] + [104.0] * 7) == \
        ['keep'] * 12 + ['avoid']


def test_the_dwell_starts_afresh_after_a_restart():
    """A reset simulator (clock and stamps start again) restarts the pipeline: an avoid
    begun before it does not carry over, and the dwell counts from the first frame after."""
    p = FusionPipeline()
    assert _branches(p, [104.0] * 7)[-1] == 'avoid'
    assert _branches(p, [104.0] * 7, t0=2 * NS) == ['keep'] * 6 + ['avoid']
