"""The wrong-lane split and the avoidance-failure causes (multicam_drive.sim.drive_metrics),
on constructed trajectories and in one simulated episode."""
import math

import numpy as np
import pytest

from multicam_drive.sim import drive_metrics as DM


def straight_lane(length=20.0, step=0.05):
    s = np.arange(0.0, length + 1e-9, step)
    pts = np.stack([s, np.zeros_like(s)], axis=1)
    return pts, np.zeros_like(s), s


def box(x, y, hx=0.25, hy=0.2):
    return np.array([[x + hx, y + hy], [x + hx, y - hy], [x - hx, y - hy], [x - hx, y + hy]]), 0.0


def test_lane_blocked_gap_ahead_alongside_behind_and_off_lane():
    pts, hd, s = straight_lane()
    k = int(np.searchsorted(s, 5.0))                   # the robot's route index, x = 5 m
    # a box on the lane centre 3 m ahead: near side 2.75 m
    assert DM.lane_blocked(pts, hd, s, k, [box(8.0, 0.0)]) == pytest.approx(2.75, abs=0.051)
    # alongside (spans the robot's station): gap 0
    assert DM.lane_blocked(pts, hd, s, k, [box(5.1, 0.0)]) == 0.0
    # just passed, 1.5 m behind (far side 1.25 m back): still passing
    assert DM.lane_blocked(pts, hd, s, k, [box(3.5, 0.0)]) == pytest.approx(-1.25, abs=0.051)
    # too far ahead (6 m) or behind (3.5 m): not passing
    assert DM.lane_blocked(pts, hd, s, k, [box(11.0, 0.0)]) is None
    assert DM.lane_blocked(pts, hd, s, k, [box(1.0, 0.0)]) is None
    # on the other lane (1.25 m left, inner edge 1.05 m): the lane is free
    assert DM.lane_blocked(pts, hd, s, k, [box(7.0, 1.25)]) is None
    # a kerb-side box reaching 0.30 m from the centre line blocks (band 0.35 m); one
    # reaching 0.40 m away does not
    assert DM.lane_blocked(pts, hd, s, k, [box(7.0, -0.5)]) is not None
    assert DM.lane_blocked(pts, hd, s, k, [box(7.0, -0.6)]) is None
    # a pedestrian disc (radius 0.2) 0.5 m right of the centre: reaches 0.3 m, blocks
    assert DM.lane_blocked(pts, hd, s, k, [(np.array([6.0, -0.5]), 0.2)]) == \
        pytest.approx(0.8, abs=0.051)
    # the nearest of two
    assert DM.lane_blocked(pts, hd, s, k, [box(8.0, 0.0), box(6.5, 0.0)]) == \
        pytest.approx(1.25, abs=0.051)


def test_in_junction_square_grown_by_the_margin():
    j = np.array([[10.0, 10.0]])
    assert DM.in_junction(np.array([11.5, 10.0]), j, 1.55)
    assert DM.in_junction(np.array([12.5, 10.0]), j, 1.55)          # within the 1 m margin
    assert not DM.in_junction(np.array([12.6, 10.0]), j, 1.55)
    assert not DM.in_junction(np.array([0.0, 0.0]), np.zeros((0, 2)), 1.55)


def test_split_of_a_constructed_trajectory_sums_to_the_total():
    """A 30 s drive at 20 Hz: 2 s in the wrong lane passing a box, 1.5 s in a junction,
    0.75 s drifting, and wrong-lane steps that are both passing and in a junction count
    once, as passing."""
    dt = 0.05
    n = 600
    wrong = np.zeros(n, bool)
    blocked = np.zeros(n, bool)
    junction = np.zeros(n, bool)
    wrong[100:140] = True
    blocked[90:150] = True            # the box is near for longer than the robot is out
    junction[300:330] = True
    wrong[300:330] = True
    wrong[400:415] = True             # drift
    blocked[500:520] = True           # blocked but in its lane: no wrong-lane time
    junction[130:135] = True          # passing wins over junction
    out = DM.split_wrong_lane(dt, wrong, blocked, junction)
    assert out['wrong_lane_passing_s'] == pytest.approx(2.0)
    assert out['wrong_lane_junction_s'] == pytest.approx(1.5)
    assert out['wrong_lane_drift_s'] == pytest.approx(0.75)
    assert out['wrong_lane_s'] == pytest.approx(wrong.sum() * dt)
    assert out['wrong_lane_passing_s'] + out['wrong_lane_junction_s'] + \
        out['wrong_lane_drift_s'] == pytest.approx(out['wrong_lane_s'])
    causes = [DM.wrong_lane_cause(w, b, j) for w, b, j in zip(wrong, blocked, junction)]
    assert causes.count('passing') == 40 and causes.count('junction') == 30
    assert causes.count('drift') == 15 and causes.count(None) == n - 85
    # rounding keeps the parts summing to the rounded total
    r = DM.rounded_split({'passing': 0.1004, 'junction': 0.1004, 'drift': 0.1004})
    assert sum(r.values()) == pytest.approx(round(0.3012, 3), abs=1e-12)
    # a remainder that rounds to -0.0 reads as 0.0
    r = DM.rounded_split({'passing': 3.85, 'junction': 2.5, 'drift': 0.0})
    assert math.copysign(1.0, r['wrong_lane_drift_s']) == 1.0


def avoid_trace(swerve_at_gap=None, side=1, lat_amp=0.9, collide_at=None, near=2.0):
    """The robot front from s 0 to 5 m at 0.02 m a step; a swerve to ``side`` starting at
    ``swerve_at_gap`` m before the obstacle's near side ``near``."""
    s = np.arange(0.0, 5.0, 0.02)
    lat = np.zeros_like(s)
    yaw = np.zeros_like(s)
    if swerve_at_gap is not None:
        on = near - swerve_at_gap
        ramp = np.clip((s - on) / 1.0, 0.0, 1.0)
        lat = side * lat_amp * ramp
        yaw = side * np.where((s > on) & (s < on + 1.0), 0.6, 0.0)
    hit = np.zeros_like(s, bool)
    if collide_at is not None:
        hit[int(np.searchsorted(s, collide_at))] = True
    return s, lat, yaw, hit


@pytest.mark.parametrize('trace, avoided, cause', [
    (dict(swerve_at_gap=1.2), True, None),
    (dict(), False, 'seen_late'),                                   # never steered
    (dict(swerve_at_gap=0.3, collide_at=2.0), False, 'seen_late'),
    (dict(swerve_at_gap=1.2, side=-1, collide_at=2.3), False, 'wrong_side'),
    (dict(swerve_at_gap=1.2, collide_at=2.4), False, 'lost_while_passing'),
    (dict(swerve_at_gap=1.2, lat_amp=0.2, collide_at=1.7), False, 'too_little'),
    (dict(swerve_at_gap=1.2), False, 'stopped'),
])
def test_avoid_failure_causes(trace, avoided, cause):
    s, lat, yaw, hit = avoid_trace(**trace)
    room_l, room_r = DM.room_beside(-0.25, 0.25, 1.875, -0.625)     # 1.625 m vs 0.375 m
    assert (room_l, room_r) == pytest.approx((1.625, 0.375))
    out = DM.avoid_failure(s, lat, yaw, hit, 2.0, room_l, room_r, avoided)
    assert out['cause'] == cause
    if trace.get('swerve_at_gap') is not None:
        # the onset: the heading turns 0.6 rad (> SWERVE_YAW_RAD) from the first step of the
        # ramp, one 0.02 m step past its start
        assert out['swerve_gap_m'] == pytest.approx(trace['swerve_at_gap'], abs=0.03)
        assert out['swerve_side'] == trace.get('side', 1)


def test_heading_error_wraps():
    assert DM.heading_error(math.pi - 0.1, -math.pi + 0.1) == pytest.approx(-0.2)
    assert DM.heading_error(0.3, 0.1) == pytest.approx(0.2)


def test_episode_in_the_other_lane_splits_its_wrong_lane_time():
    """The expert driving 1.25 m left of its path (in the other lane) through a simple world
    with obstacles: every second of wrong-lane time has one cause and the parts sum to the
    total; some of it is passing the obstacles it drives past, some in junctions."""
    from multicam_drive.sim.env import SimEnv
    from multicam_drive.sim.expert import Expert

    env = SimEnv(100, 'simple', 'with_map', render=False, gps_noise_m=0.0)
    env.reset(0)
    ex = Expert()
    ex.offset = 1.25
    codes = []
    while not env.done and env.t < 25.0:
        env.step(*ex.act(env), 0.05)
        codes.append(env.lane_state[1])
    m = env.metrics()
    parts = [m[f'wrong_lane_{c}_s'] for c in DM.WRONG_LANE_CAUSES]
    assert m['wrong_lane_s'] > 10.0
    assert sum(parts) == pytest.approx(m['wrong_lane_s'], abs=1e-9)
    assert m['wrong_lane_passing_s'] > 2.0
    assert m['wrong_lane_junction_s'] > 2.0 and m['wrong_lane_drift_s'] > 2.0
    # the per-step codes agree with the totals (0.05 s a step)
    for c in DM.WRONG_LANE_CAUSES:
        assert codes.count(DM.CAUSE_CODES[c]) * 0.05 == pytest.approx(
            m[f'wrong_lane_{c}_s'], abs=0.002)


def test_report_lane_table_figure_and_avoid_failures(tmp_path):
    """The lane-keeping table and figure: a cell with the split shows its mean parts, one
    recorded before the split its total only; avoidance failures are counted by cause."""
    from multicam_drive.tools import benchmark_report as br
    from multicam_drive.tools import evaluate

    split = [{'wrong_lane_s': 3.0, 'wrong_lane_passing_s': 2.0, 'wrong_lane_junction_s': 0.5,
              'wrong_lane_drift_s': 0.5, 'centerline_deviation_m': 0.1},
             {'wrong_lane_s': 1.0, 'wrong_lane_passing_s': 0.0, 'wrong_lane_junction_s': 0.0,
              'wrong_lane_drift_s': 1.0, 'centerline_deviation_m': 0.2}]
    old = [{'wrong_lane_s': 4.0, 'centerline_deviation_m': 0.3}] * 2
    avoid = [{'avoided': True}, {'avoided': False, 'avoid_failure': 'seen_late'},
             {'avoided': False, 'avoid_failure': 'wrong_side'}, {'avoided': False}]
    rep = {'config': {'policies': ['ours', 'sv'], 'tasks': ['with_map'],
                      'scenarios': ['simple']},
           'results': {'ours': {'with_map': {'simple': evaluate.aggregate(split)}},
                       'sv': {'with_map': {'simple': evaluate.aggregate(old)}}},
           'avoidance': {'ours': {'box': evaluate.avoidance_summary(avoid)}}}
    assert rep['avoidance']['ours']['box']['failures'] == \
        {'seen_late': 1, 'wrong_side': 1, 'unknown': 1}
    lines = br.lane_table(rep, 'with_map', 'simple').splitlines()
    assert lines[2] == '| ours | 2.00 ± 1.41 | 1.00 | 0.25 | 0.75 | 0.150 ± 0.071 | 2/2 |'
    assert lines[3] == ('| sv | 4.00 ± 0.00 | total only | total only | total only '
                        '| 0.300 ± 0.000 | 0/2 |')
    assert '| ours | 3 | 1 | 1 | 0 | 0 | 0 | 1 |' in br.avoidance_failure_table(rep)
    assert br.lane_keeping_png(rep, tmp_path / 'lane.png')
    assert (tmp_path / 'lane.png').stat().st_size > 5000
    md = br.markdown(rep)
    assert '## Lane keeping' in md and '### with_map, simple' in md
