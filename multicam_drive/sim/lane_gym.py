"""Lane following as a gymnasium environment (seed 004's Duckietown setup) over ``SimEnv``.

ROS-free. One forward camera (the rig's center camera, rendered alone at the simulator's
160 x 128, then cropped and resized to 84 x 84 by ``core.e2e.rl_observation``, exactly what
``e2e_policy`` feeds the ONNX model), 30 steps per simulated second, and:

- **actions**: two wheel speeds in [-1, 1] (``core.e2e.wheels_to_twist`` -> (v, w) with
  ``V_MAX`` and ``YAW_RATE_MAX``, the node's defaults), the seed's wheel-velocity wrapper;
- **reward** (``lane_reward``, the seed's heading-and-speed form): an orientation term that
  wants the heading to point back at the right lane's centre (a target angle of up to 45 deg
  toward it, reached at ``POS_SCALE_M`` off centre), scored by two leaky cosines (narrow
  10 deg, wide 50 deg) in [-1, 1], plus 0.25 x the speed along the lane / ``V_MAX``;
  ``CRASH_REWARD`` when the episode ends off the road or in a collision;
- **episodes** end (terminated) when the robot's centre leaves the road surface, it
  collides, or it stands still 5 s; truncated after ``max_steps``.

World families (``lane_world``), built with the world generator's roads and rasters and
without obstacles, pedestrians or cars (the seed's task is the lane alone):
``easy``: the grid's outer ring, four straights of ~28 m and four corners (mostly
straight); ``hard``: a loop through the centre node, six 90-degree corners in 8 edges of
~14 m, turning both ways. Each world seed jitters the nodes and repaints the ground, sky and
light; ``hard`` also picks which corner the loop cuts.

``LaneFollowEnv(family='mixed'|'easy'|'hard', seeds=range(8), ...)``: each reset picks a
world of the pool (and a family, for ``mixed``) from the reset seed, a start edge and a
direction (``SimEnv`` no_map), and with ``perturb_start`` a lateral (+-0.35 m) and heading
(+-0.35 rad) offset. ``info`` carries ``lat_m`` (+ = left of the lane centre),
``heading_err_rad``, ``speed``, ``lane_speed``, ``wrong_lane``, ``on_road``, ``events``.
``make_env(...)`` wraps it: ``CropResize`` (84 x 84 uint8 HWC) and optionally ``Normalise``
(float32 CHW in [0, 1]).
"""
from __future__ import annotations

import math
import os

import gymnasium as gym
import numpy as np

os.environ.setdefault('MUJOCO_GL', 'egl')

import mujoco  # noqa: E402

from multicam_drive.core import e2e  # noqa: E402
from multicam_drive.core.camera import MODEL_HEIGHT, MODEL_WIDTH  # noqa: E402
from multicam_drive.sim import world as W  # noqa: E402
from multicam_drive.sim.env import SimEnv  # noqa: E402

FPS = 30
DT = 1.0 / FPS
V_MAX = 1.0                 # m/s at both wheels full (drive_controller's v_max default)
YAW_RATE_MAX = 1.5          # rad/s at one wheel full, one stopped (its max_yaw_rate)
MAX_STEPS = 500             # the seed's episode length
POS_SCALE_M = W.LANE_W / 4  # lateral offset at which the target heading is the full 45 deg
TARGET_ANGLE_DEG = 45.0
NARROW_DEG, WIDE_DEG = 10.0, 50.0
SPEED_WEIGHT = 0.25
CRASH_REWARD = -10.0
FAMILIES = ('easy', 'hard')

# the 3 x 3 grid's node indices (row * 3 + col) round the outer ring
_RING = (0, 1, 2, 5, 8, 7, 6, 3)


def family_edges(family: str, seed: int) -> list[tuple[int, int]]:
    """The road graph of a family: a loop (every node of degree 2, so no junction asks for a
    decision the policy cannot know)."""
    if family == 'easy':
        loop = list(_RING)
    elif family == 'hard':
        cut = (0, 2, 8, 6)[int(seed) % 4]      # which corner the loop cuts through the centre
        k = _RING.index(cut)
        loop = list(_RING[k + 1:] + _RING[:k]) + [4]
    else:
        raise ValueError(f'family must be one of {FAMILIES}, got {family!r}')
    return sorted((min(a, b), max(a, b)) for a, b in zip(loop, loop[1:] + loop[:1]))


def lane_world(seed: int, family: str, randomize: bool = True) -> W.World:
    """World ``seed`` of ``family``: the generator's jittered nodes, appearance and rasters on
    the family's loop, no obstacles, pedestrians or cars."""
    world = W.make_world(int(seed), 'simple', randomize)
    edges = family_edges(family, seed)
    world.edges = edges
    world.adj = {n: [] for n in range(W.GRID * W.GRID)}
    for a, b in edges:
        world.adj[a].append(b)
        world.adj[b].append(a)
    world.obstacles, world.pedestrians, world.cars, world.buildings = [], [], [], []
    rng = np.random.default_rng([int(seed), 4, FAMILIES.index(family)])
    W._draw_rasters(world, rng, randomize)
    W._place_buildings(world, rng, randomize)
    return world


def _leaky_cos(x: float, slope: float = 0.05) -> float:
    return math.cos(x) if abs(x) < math.pi else -1.0 - slope * (abs(x) - math.pi)


def lane_reward(lat_m: float, heading_err_rad: float, speed: float) -> float:
    """The per-step reward (module docstring): orientation toward the lane centre + speed
    along the lane. ``lat_m`` + = left of the centre, ``heading_err_rad`` + = turned left of
    the lane direction, ``speed`` the forward speed (m/s)."""
    target = -float(np.clip(lat_m / POS_SCALE_M, -1.0, 1.0)) * TARGET_ANGLE_DEG
    err = target - math.degrees(heading_err_rad)
    narrow = 0.5 + 0.5 * _leaky_cos(math.pi * err / NARROW_DEG)
    wide = 0.5 + 0.5 * _leaky_cos(math.pi * err / WIDE_DEG)
    along = speed * math.cos(heading_err_rad)
    return 0.5 * (narrow + wide) + SPEED_WEIGHT * along / V_MAX


class _CenterCamera:
    """The center camera alone, rendered the way ``SimEnv`` renders it (the world's gain and
    sensor noise), with none of the other cameras or the segmentation pass."""

    def __init__(self, env: SimEnv, width: int, height: int):
        self.env = env
        self.renderer = mujoco.Renderer(env.model, height, width)
        self.width, self.height = width, height
        sig = env.world.appearance.noise_sigma if env.randomize else 0.0
        # a bank of noise frames drawn once, as SimEnv does (a fresh draw per frame would
        # cost more than the render)
        self._noise = (np.random.default_rng([env.seed, 13]).normal(
            0.0, sig, (4, height, width, 3)).astype(np.float32) if sig > 0 else None)

    def render(self, rng: np.random.Generator) -> np.ndarray:
        r = self.renderer
        r.update_scene(self.env.data, camera='center')
        img = r.render()
        app = self.env.world.appearance
        if self.env.randomize and (app.gain != 1.0 or self._noise is not None):
            f = img.astype(np.float32) * app.gain
            if self._noise is not None:
                f += self._noise[int(rng.integers(len(self._noise)))]
            img = np.clip(f, 0, 255).astype(np.uint8)
        return img

    def close(self) -> None:
        self.renderer.close()


class LaneFollowEnv(gym.Env):
    """The base environment: observation the center camera's HxWx3 uint8 RGB; action the two
    wheels in [-1, 1] (module docstring)."""

    metadata = {'render_modes': ['rgb_array'], 'render_fps': FPS}

    def __init__(self, family: str = 'mixed', seeds=range(8), perturb_start: bool = True,
                 max_steps: int = MAX_STEPS, width: int = MODEL_WIDTH,
                 height: int = MODEL_HEIGHT, randomize: bool = True):
        if family not in FAMILIES + ('mixed',):
            raise ValueError(f'family must be one of {FAMILIES + ("mixed",)}, got {family!r}')
        self.family = family
        self.seeds = [int(s) for s in seeds]
        if not self.seeds:
            raise ValueError('seeds: at least one world seed')
        self.perturb_start = bool(perturb_start)
        self.max_steps = int(max_steps)
        self.width, self.height = int(width), int(height)
        self.randomize = bool(randomize)
        self.observation_space = gym.spaces.Box(0, 255, (self.height, self.width, 3), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._worlds: dict[tuple[str, int], tuple[SimEnv, _CenterCamera]] = {}
        self.sim: SimEnv | None = None
        self.camera: _CenterCamera | None = None
        self._rng = np.random.default_rng(0)
        self.world_key: tuple[str, int] | None = None

    # ------------------------------------------------------------------ worlds
    def _world(self, family: str, seed: int) -> tuple[SimEnv, _CenterCamera]:
        key = (family, seed)
        if key not in self._worlds:
            sim = SimEnv(seed, 'simple', 'no_map', render=False, gps_noise_m=0.0,
                         perturb_start=self.perturb_start, randomize=self.randomize,
                         world=lane_world(seed, family, self.randomize),
                         width=self.width, height=self.height)
            self._worlds[key] = (sim, _CenterCamera(sim, self.width, self.height))
        return self._worlds[key]

    def lane_pose(self) -> tuple[float, float, bool]:
        """(lateral offset m, + = left of the right lane's centre; heading error rad, + =
        left; on a straight piece of the lane) at the route point nearest the robot."""
        sim = self.sim
        route = sim.route
        if route is not self._route:
            self._route = route
            self._k = int(np.argmin(np.linalg.norm(route.pts - [sim.x, sim.y], axis=1)))
        lo, hi = max(self._k - 40, 0), min(self._k + 200, len(route.pts))
        d = np.linalg.norm(route.pts[lo:hi] - [sim.x, sim.y], axis=1)
        self._k = k = lo + int(np.argmin(d))
        rp, hd = route.pts[k], float(route.heading[k])
        lat = -(sim.x - rp[0]) * math.sin(hd) + (sim.y - rp[1]) * math.cos(hd)
        err = (sim.yaw - hd + math.pi) % (2 * math.pi) - math.pi
        return float(lat), float(err), bool(route.edge_of[k] >= 0)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        opts = options or {}
        family = opts.get('family') or (self.family if self.family != 'mixed'
                                        else FAMILIES[int(self._rng.integers(2))])
        world_seed = int(opts.get('world_seed', self.seeds[int(self._rng.integers(
            len(self.seeds)))]))
        episode = int(opts.get('episode', self._rng.integers(1 << 30)))
        self.sim, self.camera = self._world(family, world_seed)
        self.world_key = (family, world_seed)
        self.sim.reset(episode=episode)
        self._img_rng = np.random.default_rng([world_seed, episode, 5])
        self._route, self._k = None, 0
        self.steps = 0
        lat, err, straight = self.lane_pose()
        info = {'lat_m': lat, 'heading_err_rad': err, 'family': family,
                'world_seed': world_seed, 'episode': episode}
        return self.camera.render(self._img_rng), info

    def step(self, action):
        v, w = e2e.wheels_to_twist(np.nan_to_num(np.asarray(action, np.float64)), V_MAX,
                                   YAW_RATE_MAX)
        sim = self.sim
        obs = sim.step(v, w, DT, render=False)
        self.steps += 1
        lat, err, straight = self.lane_pose()
        on_road = bool(sim.world.on_road(np.array([sim.x, sim.y])))
        collided = any(e.startswith('intervention:collision') for e in obs.events)
        terminated = (not on_road) or collided or bool(sim.done)
        speed = float(sim.v)
        reward = CRASH_REWARD if terminated else lane_reward(lat, err, speed)
        truncated = not terminated and self.steps >= self.max_steps
        info = {'lat_m': lat, 'heading_err_rad': err, 'speed': speed,
                'lane_speed': speed * math.cos(err), 'on_road': on_road,
                'wrong_lane': bool(straight and lat > W.LANE_W / 2), 'events': obs.events,
                'v_cmd': v, 'w_cmd': w}
        return self.camera.render(self._img_rng), float(reward), terminated, truncated, info

    def render(self):
        return self.camera.render(self._img_rng) if self.camera is not None else None

    def close(self):
        for sim, cam in self._worlds.values():
            cam.close()
            sim.close()
        self._worlds.clear()


class CropResize(gym.ObservationWrapper):
    """The seed's crop + resize wrappers in one: ``core.e2e.rl_observation`` (uint8 84x84x3)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(0, 255, (e2e.RL_SIDE, e2e.RL_SIDE, 3),
                                                np.uint8)

    def observation(self, observation):
        return e2e.rl_observation(observation)


class Normalise(gym.ObservationWrapper):
    """The seed's normalisation wrapper: float32 CHW in [0, 1] (``core.e2e.rl_normalise``),
    the ONNX input."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (3, e2e.RL_SIDE, e2e.RL_SIDE),
                                                np.float32)

    def observation(self, observation):
        return e2e.rl_normalise(observation)


def make_env(family: str = 'mixed', seeds=range(8), normalise: bool = False,
             **kw) -> gym.Env:
    """``LaneFollowEnv`` with the observation wrappers (uint8 84x84x3, or normalised)."""
    env = CropResize(LaneFollowEnv(family, seeds, **kw))
    return Normalise(env) if normalise else env
