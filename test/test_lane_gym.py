"""The lane-following gym (multicam_drive.sim.lane_gym): reward signs, termination, wrappers,
determinism per seed."""
from __future__ import annotations

import math

import numpy as np
import pytest

from multicam_drive.core import e2e
from multicam_drive.sim import lane_gym as G


def test_reward_prefers_heading_back_to_the_lane_centre_and_speed():
    on = G.lane_reward(0.0, 0.0, 0.5)
    assert on == pytest.approx(1.0 + 0.25 * 0.5)                 # both cosines at their top
    # left of the centre: turning right (negative error) toward it beats driving parallel,
    # and turning further left is worse still
    left = G.POS_SCALE_M
    toward = G.lane_reward(left, -math.radians(45), 0.5)
    assert toward > G.lane_reward(left, 0.0, 0.5) > G.lane_reward(left, math.radians(20), 0.5)
    assert G.lane_reward(-left, math.radians(45), 0.5) == pytest.approx(toward)   # mirrored
    assert G.lane_reward(0.0, 0.0, 1.0) > on > G.lane_reward(0.0, 0.0, 0.0)
    # sideways is a loss, backwards a bigger one (speed counts against it too)
    side, back = G.lane_reward(0.0, math.pi / 2, 0.5), G.lane_reward(0.0, math.pi, 0.5)
    assert back < side < 0.0


def test_wheel_action_mapping():
    assert e2e.wheels_to_twist([0.0, 0.0], 1.0, 1.5) == (0.5, 0.0)
    assert e2e.wheels_to_twist([1.0, 1.0], 1.0, 1.5) == (1.0, 0.0)
    assert e2e.wheels_to_twist([-1.0, 1.0], 1.0, 1.5) == (0.5, 1.5)       # right wheel: left
    assert e2e.wheels_to_twist([5.0, -9.0], 1.0, 1.5) == (0.5, -1.5)      # clipped
    with pytest.raises(ValueError):
        e2e.wheels_to_twist([np.nan, 0.0], 1.0, 1.5)


def test_families_are_loops_without_obstacles():
    for fam in G.FAMILIES:
        w = G.lane_world(3, fam)
        assert all(w.degree(n) in (0, 2) for n in w.adj)
        assert not (w.obstacles or w.pedestrians or w.cars)
    # on the unjittered grid: the ring turns 4 times, the loop through the centre 6 times
    corners = {}
    for fam in G.FAMILIES:
        w = G.lane_world(0, fam, randomize=False)
        corners[fam] = sum(w.kind(n) == 'corner' for n in w.adj if w.degree(n) == 2)
    assert corners == {'easy': 4, 'hard': 6}
    assert len(G.family_edges('easy', 0)) == len(G.family_edges('hard', 0)) == 8


def _drive(env, actions):
    rewards, infos, ends = [], [], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        rewards.append(r)
        infos.append(info)
        ends.append((term, trunc))
        if term or trunc:
            break
    return obs, rewards, infos, ends


def test_observation_determinism_and_termination_off_the_road():
    env = G.make_env('easy', seeds=[1], perturb_start=False, max_steps=400)
    try:
        obs0, info = env.reset(seed=5)
        assert obs0.shape == (84, 84, 3) and obs0.dtype == np.uint8
        assert abs(info['lat_m']) < 0.05 and abs(info['heading_err_rad']) < 0.05
        # straight ahead on a straight lane earns the speed term too
        obs, r, term, trunc, info = env.step([0.0, 0.0])
        assert not term and r > 1.0 and info['on_road']
        # the same seed replays the same episode, pixel for pixel
        again, _ = env.reset(seed=5)
        np.testing.assert_array_equal(again, obs0)
        # right wheel full, left at half: a 1 m circle to the left crosses the left lane,
        # leaves the road, and the episode ends there with the crash reward
        _, rewards, infos, ends = _drive(env, [[0.0, 1.0]] * 300)
        assert ends[-1] == (True, False) and rewards[-1] == G.CRASH_REWARD
        assert not infos[-1]['on_road'] and len(rewards) < 300
        assert any(i['wrong_lane'] for i in infos)          # crossing into the left lane
        nrm = G.Normalise(env)
        x, _ = nrm.reset(seed=5)
        assert x.shape == (3, 84, 84) and x.dtype == np.float32
        np.testing.assert_allclose(x, e2e.rl_normalise(obs0))
    finally:
        env.close()


def test_truncation_and_gym_equals_the_node_preprocessing():
    env = G.LaneFollowEnv('hard', seeds=[2], perturb_start=True, max_steps=5)
    try:
        raw, _ = env.reset(seed=1)
        x = e2e.preprocess('lstm_ppo', [raw])[0]
        np.testing.assert_array_equal(x, e2e.rl_normalise(e2e.rl_observation(raw)))
        ends = [env.step([0.0, 0.0])[2:4] for _ in range(5)]
        assert ends[-1] == (False, True) and not any(any(e) for e in ends[:-1])
    finally:
        env.close()
