"""The navigate branch's start (ControllerParams.nav_bearing): a turn begins once the turn
side's best window lies that far off the heading and goes on while M_i > m_eps; 0 is the
paper's rule. Its steering (ControllerParams.nav_follow_net): at least the network's when
that points to the turn side. Decide on constructed indicators, and the held turn through
FusionPipeline."""
from __future__ import annotations

import math

import numpy as np
import pytest

from multicam_drive.core.controller import ControllerParams, decide, turning_of
from multicam_drive.core.fusion import NS, FusionConfig, FusionPipeline
from multicam_drive.core.indicators import compute_indicators

W, H = 160, 128
FREE = 32.0
MS = 1_000_000
PAPER = ControllerParams(nav_bearing=0.0, nav_follow_net=0.0, nav_slow=0.0)
# the paper's start of a turn, the defaults' steering and speed in it
PAPER_START = ControllerParams(nav_bearing=0.0)


def rows(value: float) -> np.ndarray:
    return np.full(W, float(value), dtype=np.float32)


def side_road() -> np.ndarray:
    """A side camera blocked at row 110 except its outer 40 columns: the side road beside
    the robot, best window centre u 19.5 -> 83.4 deg."""
    r = rows(110.0)
    r[:40] = FREE
    return r


def ind(left, right, command='turn_left', p_left=0.9, p_right=0.0):
    return compute_indicators(rows(FREE), left, right, H, command, p_left, p_right, 1.0)


def test_approach_keeps_the_lane_until_the_side_road_is_beside():
    # all of the left camera free (the other lane ahead): best window at the front edge,
    # 36.6 deg < 60 -> keep, steering s_p * L_l; the paper's rule navigates at 0.1921
    i = ind(rows(FREE), rows(90.0))
    assert math.degrees(i.theta_l) == pytest.approx(36.59, abs=0.01) and i.M_l > 0.1
    d = decide(i, -0.2)
    assert d.branch == 'keep' and d.side == 'right'
    assert d.steering == pytest.approx(-0.2 * i.L_r, abs=1e-9)
    p = decide(i, -0.2, PAPER)
    assert p.branch == 'navigate' and p.steering == pytest.approx(0.1921, abs=1e-3)
    # the side road beside: 83.4 deg >= 60 -> the turn begins, the paper's steering
    i = ind(side_road(), rows(90.0))
    d = decide(i, -0.2)
    assert d.branch == 'navigate' and d.side == 'left'
    assert d == decide(i, -0.2, PAPER_START)
    assert turning_of(d) == 'left' and turning_of(decide(ind(rows(FREE), rows(90.0)), 0.0)) \
        is None


def test_a_begun_turn_goes_on_at_any_bearing_and_mirrors():
    i = ind(rows(FREE), rows(90.0))
    d = decide(i, -0.2, turning='left')
    assert d.branch == 'navigate' and d == decide(i, -0.2, PAPER_START)
    # a turn held to the other side does not open this one
    assert decide(i, -0.2, turning='right').branch == 'keep'
    # mirrored: turn_right with the right camera all free, s_p mirrored
    m = ind(rows(90.0), rows(FREE), 'turn_right', 0.0, 0.9)
    dm = decide(m, 0.2)
    assert dm.branch == 'keep' and dm.steering == pytest.approx(-decide(i, -0.2).steering)
    dm = decide(m, 0.2, turning='right')
    assert dm.branch == 'navigate' and dm.steering == pytest.approx(-d.steering, abs=1e-12)
    # the avoid branch (Lc < sigma) is never held back
    blocked = rows(FREE)
    blocked[40:120] = 115.0
    a = compute_indicators(blocked, rows(FREE), rows(100.0), H, 'go_forward', 0, 0, 1.0)
    assert a.Lc < 0.5 and decide(a, 0.0).branch == 'avoid'



def test_a_turn_steers_at_least_as_hard_as_the_network_toward_its_side():
    # the side road beside: theta_t alone gives the paper's steering (~+0.19..0.4)
    i = ind(side_road(), rows(90.0))
    paper = decide(i, 0.0, PAPER).steering
    assert 0.1 < paper < 0.6
    # the network steers harder toward the turn side: its steering is taken
    assert decide(i, 0.8).steering == pytest.approx(0.8, abs=1e-12)
    assert decide(i, 0.8, ControllerParams(nav_follow_net=0.5)).steering == \
        pytest.approx(max(paper, 0.4), abs=1e-12)
    # weaker toward the side, or away from it (the lane runs on across a left turn): theta_t
    for s_p in (paper / 2.0, -0.9):
        assert decide(i, s_p).steering == pytest.approx(paper, abs=1e-12)
    # the paper's rule ignores the network in the navigate branch
    assert decide(i, 0.8, PAPER).steering == pytest.approx(paper, abs=1e-12)
    # mirrored: turn_right, the right side road beside
    m = ind(rows(90.0), side_road()[::-1].copy(), 'turn_right', 0.0, 0.9)
    dm = decide(m, -0.8)
    assert dm.branch == 'navigate' and dm.side == 'right'
    assert dm.steering == pytest.approx(-0.8, abs=1e-12)
    assert decide(m, 0.9).steering == pytest.approx(-paper, abs=1e-12)
    # the avoid branch is unchanged: the network's steering does not enter it
    blocked = rows(FREE)
    blocked[40:120] = 115.0
    a = compute_indicators(blocked, rows(FREE), rows(100.0), H, 'go_forward', 0, 0, 1.0)
    assert decide(a, 0.9) == decide(a, 0.9, PAPER)



def test_a_turn_slows_with_its_steering_and_nothing_else_does():
    i = ind(side_road(), rows(90.0))
    assert i.Lc == pytest.approx(1.0, abs=1e-6)
    for s_p in (0.0, 0.8):
        d = decide(i, s_p)
        assert d.branch == 'navigate'
        assert d.velocity_scale == pytest.approx(i.Lc * (1.0 - 0.5 * abs(d.steering)), abs=1e-12)
    # the network's 0.8 into the turn: 0.6 of full speed; the paper's: Lc
    assert decide(i, 0.8).velocity_scale == pytest.approx(0.6, abs=1e-6)
    assert decide(i, 0.8, PAPER).velocity_scale == pytest.approx(i.Lc, abs=1e-12)
    assert decide(i, 0.8, ControllerParams(nav_slow=1.0)).velocity_scale == \
        pytest.approx(0.2, abs=1e-6)
    # keep (the approach) and avoid drive at Lc whatever they steer
    k = decide(ind(rows(FREE), rows(90.0)), -0.9)
    assert k.branch == 'keep' and k.velocity_scale == pytest.approx(1.0, abs=1e-6)
    blocked = rows(FREE)
    blocked[40:120] = 115.0
    a = compute_indicators(blocked, rows(FREE), rows(100.0), H, 'go_forward', 0, 0, 1.0)
    da = decide(a, 0.0)
    assert da.branch == 'avoid' and abs(da.steering) > 0.1
    assert da.velocity_scale == pytest.approx(a.Lc, abs=1e-12)


def feed(p: FusionPipeline, stamp: int, left, p_left: float, s_p: float = 0.0):
    for side, r, pr in (('left', left, p_left), ('right', rows(90.0), 0.0)):
        p.add_side_rows(side, stamp, r, stamp)
        p.add_side_probability(side, stamp, pr, stamp)
    p.add_center_steering(stamp, s_p, stamp)
    p.add_center_rows(stamp, 'center_camera', rows(FREE), stamp)
    return p.step(stamp)


def test_fusion_holds_a_begun_turn_from_frame_to_frame():
    """turn_left: the other lane ahead (keep), the side road beside (the turn begins), the
    robot turning so the best window moves to the front (the turn goes on), P(intersection)
    gone (keep), and a new approach, more than nav_turn_hold after the turn's last navigate
    frame, is held back again."""
    p = FusionPipeline()
    t = 10 * NS
    p.set_command('turn_left', t)
    hold = ControllerParams().nav_turn_hold
    later = int((hold + 0.1) * NS) // (50 * MS)     # frames of 50 ms past the hold
    branches = [feed(p, t + k * 50 * MS, left, pl, -0.1).decision.branch
                for k, (left, pl) in zip([0, 1, 2, 3, 4, 4 + later],
                                         [(rows(FREE), 0.9), (side_road(), 0.9),
                                          (rows(FREE), 0.9), (rows(FREE), 0.9),
                                          (rows(FREE), 0.05), (rows(FREE), 0.9)])]
    assert branches == ['keep', 'navigate', 'navigate', 'navigate', 'keep', 'keep']


def test_fusion_resumes_a_turn_after_a_dip_within_nav_turn_hold():
    """P(intersection) dips for a frame mid-turn (the keep branch takes it); within
    nav_turn_hold of the last navigate frame the turn resumes at a bearing under
    nav_bearing, later it does not (a new approach), and 0 keeps the frame-to-frame rule."""
    def run(hold: float, gap_frames: int) -> list[str]:
        p = FusionPipeline(FusionConfig(controller=ControllerParams(nav_turn_hold=hold)))
        t = 10 * NS
        p.set_command('turn_left', t)
        seq = [(side_road(), 0.9)] + [(rows(FREE), 0.05)] * gap_frames + [(rows(FREE), 0.9)]
        return [feed(p, t + k * 50 * MS, left, pl, -0.1).decision.branch
                for k, (left, pl) in enumerate(seq)]

    # a 0.1 s dip (two frames at 20 Hz), then the side camera's P back at 0.9
    assert run(0.5, 2) == ['navigate', 'keep', 'keep', 'navigate']
    assert run(0.0, 2) == ['navigate', 'keep', 'keep', 'keep']
    # a dip longer than the hold: the next frame is a new approach, held back by nav_bearing
    assert run(0.5, 12) == ['navigate'] + ['keep'] * 13
    # the stamps, not the frame count, measure the hold: 0.5 s is 10 frames of 50 ms
    assert run(0.5, 9)[-1] == 'navigate' and run(0.5, 10)[-1] == 'keep'


def test_an_avoid_entered_from_a_recent_turn_holds_the_turns_side():
    """Mid-turn the corner ahead drops Lc under sigma: the avoid branch's sides tie within
    avoid_hold, and within nav_turn_hold it keeps the turn's side instead of the argmax."""
    corner = rows(FREE)
    corner[20:140] = 112.0         # the kerb across the middle of the center camera

    def avoid_side(hold: float) -> tuple[str, str]:
        p = FusionPipeline(FusionConfig(controller=ControllerParams(nav_turn_hold=hold)))
        t = 10 * NS
        p.set_command('turn_left', t)
        first = feed(p, t, side_road(), 0.9, 0.0).decision
        stamp = t + 50 * MS
        # the right camera a little freer than the left: mean(W2) favours the right
        for side, r in (('left', rows(70.0)), ('right', rows(66.0))):
            p.add_side_rows(side, stamp, r, stamp)
            p.add_side_probability(side, stamp, 0.9 if side == 'left' else 0.0, stamp)
        p.add_center_steering(stamp, 0.0, stamp)
        p.add_center_rows(stamp, 'center_camera', corner, stamp)
        d = p.step(stamp)
        i = d.indicators
        assert i.Lc < 0.5 and 0 < i.mean_W2_r - i.mean_W2_l <= 0.1, i
        return first.branch, (d.decision.branch, d.decision.side)

    assert avoid_side(0.5) == ('navigate', ('avoid', 'left'))
    assert avoid_side(0.0) == ('navigate', ('avoid', 'right'))
