"""The simulated stand-in: MuJoCo worlds from a seed, exact labels, an expert, metrics.

ROS-free core (numpy, OpenCV, MuJoCo). ``MUJOCO_GL`` defaults to ``egl`` before MuJoCo is
imported. The EGL context belongs to the thread that built a ``SimEnv``: create and step it on
one thread (in a node: the spinning thread or one dedicated thread).

API
---
``SimEnv(seed, scenario='simple'|'complex', task='no_map'|'with_map'|'avoid', width=160,
height=128, randomize=True, gps_noise_m=1.0, perturb_start=False, episode=0, render=True,
stereo=False, obstacle_kind='box', obstacle_distance=1.5, distractors=False)``
    One seed's world (``env.world``, see ``world.World``) with the ego robot (0.6 x 0.5 m
    differential drive, limits ``V_MIN..V_MAX`` = -0.5..1.5 m/s, ``W_MAX`` = 2 rad/s,
    ``A_MAX`` = 1.5 m/s^2, ``ALPHA_MAX`` = 6 rad/s^2) and three cameras (camera.py rig).
    The same (seed, scenario, task, episode) always gives the same world and episode.
    ``stereo=True`` also renders the forward stereo pair (camera.py ``stereo_pair``: at the
    center camera, 0.11 m apart, stereo_left at +0.055 m y); off, it costs nothing and the
    three cameras' images are the same either way. ``distractors=True`` draws the seed's
    lane-keeping distractors (``world.distract_world``: extra lane-like lines, bright road
    edges, shadows, patches, two passing cars on the route's opposite lane, a reflection band
    over the lower image); the labels stay the real road's.

``env.reset(episode=None) -> Observation``
``env.step(v_cmd, omega_cmd, dt=0.05) -> Observation``
    REP-103: ``v_cmd`` = linear.x m/s, ``omega_cmd`` = angular.z rad/s, positive = left.
    Lock-stepped: call with the simulated ``dt``; real time: call with the elapsed wall time.
``Observation``: ``images`` {'left','center','right' (+ 'stereo_left','stereo_right'):
    HxWx3 uint8 RGB}, ``bottom`` (3, W)
    int16 in [H/4, H-1], ``intersection`` (3,) uint8, ``steering`` float in [-1, 1],
    ``command`` int (index into ``COMMANDS``), ``route_map`` (50, 50) uint8 0/1,
    ``pose`` (x, y, yaw), ``twist`` (v, omega), ``time`` (sim s), ``done``, ``events``
    (e.g. ``'intervention:collision:static'``), ``labels`` (dict of the four labels);
    rendered frames also carry ``lane_u`` (R,) float32, the center camera column of the road
    centre-line marking at each row of ``env.lane_rows`` (NaN: not visible), and
    ``obstacle_cols`` / ``obstacle_seen`` (3, W) uint8 (an obstacle ends the column's free
    space / is seen in it; ``env.free_space``).
``env.metrics() -> dict``: ``METRIC_KEYS`` = driving_length_m, driving_time_s, interventions,
    missed_intersections, route_completion (None for no_map), collisions_per_km,
    centerline_deviation_m, heading_deviation_deg, wrong_lane_s, min_clearance_m; plus
    ``collisions`` (by type: static, pedestrian, car, building), ``goal_reached``, ``seed``,
    ``scenario``, ``task``, ``distractors``; task avoid adds ``avoided`` (passed without a
    collision), ``obstacle_kind``, ``obstacle_distance_m``.
``env.camera_info(name)`` covers the stereo pair too (its right P has Tx = -fx * 0.11).
``env.camera_info(name) -> dict`` (width, height, fx, fy, cx, cy, k, d, p, distortion_model),
``env.top_down(px_per_m=12) -> RGB`` north-up map with vehicle, obstacles and route,
``env.gps_pose()``, ``env.clearance()``, ``env.moving_obstacles()``, ``env.close()``.

Interventions (collision, > 1 s off the road surface, or |v| < 0.05 m/s for > 5 s) are
counted and the robot is put back on the lane centre; ``with_map`` goes on to the goal (or
its time limit), ``no_map`` ends at the first intervention or after 120 s. Taking a junction
exit other than the route's counts a missed intersection and re-plans to the goal.

Task ``avoid`` (the obstacle test of seed 002, ``world.avoid_course``): the robot starts on a
straight lane stretch (chosen by the seed) with ONE obstacle of ``obstacle_kind`` (box, cone,
barricade, parked_car: the world's static kinds, or pedestrian: a person standing still) on
the lane centre, ``obstacle_distance`` m (1-2) of free gap ahead of its front, and no car,
pedestrian or other obstacle within 4 m; it ends at the first collision (or > 1 s off the road;
standing still is no intervention here), once the robot is 2 m past the obstacle's far side
along the lane, or after 15 s. Every episode of an env is the same course.

Policies (``multicam_drive.sim.expert``): ``Expert(env)`` (privileged lane-centre pure pursuit,
static-obstacle avoidance by lateral offsets, yielding to moving obstacles, route turns) and
``StraightPolicy()`` (which hits the avoid task's obstacle); both ``act(env) -> (v, omega)``.
``DriftInjector`` perturbs commands for recovery data.

CLI: ``multicam-drive sim snapshot|bench|expert-check`` (``sim/cli.py``) and
``multicam-drive dataset`` (``sim/dataset.py``, docs/DATASET.md format).
"""
from __future__ import annotations

import os

os.environ.setdefault('MUJOCO_GL', 'egl')

from multicam_drive.sim.env import COMMANDS, METRIC_KEYS, Observation, SimEnv  # noqa: E402

__all__ = ['COMMANDS', 'METRIC_KEYS', 'Observation', 'SimEnv']
