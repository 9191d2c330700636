"""SimEnv: one seed's MuJoCo world, the ego vehicle, exact labels and episode metrics.

ROS-free. One ``mujoco.Renderer`` renders the three cameras (RGB + segmentation); the EGL
context belongs to the thread that built the env, so create and step it on one thread.
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field

os.environ.setdefault('MUJOCO_GL', 'egl')

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from multicam_drive.core.camera import (  # noqa: E402
    CAMERA_NAMES,
    MOUNT_HEIGHT_M,
    STEREO_BASELINE_M,
    STEREO_NAMES,
    PinholeCamera,
    rig,
    stereo_pair,
)
from multicam_drive.core.rig import Rig  # noqa: E402
from multicam_drive.core.route_map import (  # noqa: E402, F401 - the sim's route map API
    AHEAD_M,
    BEHIND_M,
    MAP_EGO_ROW,
    MAP_SCALE,
    MAP_SIZE,
    draw_route_map,
    window,
)
from multicam_drive.sim import drive_metrics as DM  # noqa: E402
from multicam_drive.sim import world as W  # noqa: E402
from multicam_drive.sim.domain import camera_effects  # noqa: E402

COMMANDS = ('turn_left', 'go_forward', 'turn_right')
TASKS = ('no_map', 'with_map', 'avoid')
METRIC_KEYS = ('driving_length_m', 'driving_time_s', 'interventions', 'missed_intersections',
               'route_completion', 'collisions_per_km', 'centerline_deviation_m',
               'heading_deviation_deg', 'wrong_lane_s', 'min_clearance_m')

# vehicle limits (AgileX Scout mini class, kinematic differential drive)
V_MAX = 1.5          # m/s forward
V_MIN = -0.5         # m/s reverse
W_MAX = 2.0          # rad/s
A_MAX = 1.5          # m/s^2
ALPHA_MAX = 6.0      # rad/s^2
EGO_HALF_H = 0.24    # m: the collision box spans 0.03-0.51 m, body up to the camera mast
# labels
STEER_YAW_RATE = 1.5     # steering label = pure-pursuit yaw rate at 1 m/s / this (rad/s)
STEER_LOOKAHEAD = 1.2    # m
LABEL_AVOID_MARGIN = 0.2  # m, the expert's clearance past static obstacles
COMMAND_DISTANCE = 6.0   # m of route before a turn at which the command switches
TURN_AHEAD_M = 2.5       # m before a turning node (junction box + 1.25 m): see turn_ahead_label
FOOTPRINT_RANGE = 8.0    # m, ground footprint of a camera for intersection labels
# interventions
OFFROAD_S = 1.0
STUCK_S = 5.0
NO_MAP_LIMIT_S = 120.0
AVOID_LIMIT_S = 15.0
PASSING_WAIT_S = 6.0     # s a passing car waits before an obstacle in its lane (distractors)

# segmentation classes
C_SKY, C_GROUND, C_BUILDING, C_STATIC, C_PED, C_CAR, C_EGO = -1, 0, 1, 2, 3, 4, 5
CLASS_NAMES = {C_BUILDING: 'building', C_STATIC: 'static', C_PED: 'pedestrian', C_CAR: 'car'}


@dataclass
class Observation:
    """What one step returns. Images are HxWx3 uint8 RGB keyed by camera name (left, center,
    right; plus stereo_left, stereo_right with ``stereo=True``)."""

    images: dict[str, np.ndarray]
    bottom: np.ndarray            # (3, W) int16, rows in [H/4, H-1]
    intersection: np.ndarray      # (3,) uint8
    steering: float               # expert lane-keeping steering label in [-1, 1], + = left
    command: int                  # index into COMMANDS
    route_map: np.ndarray         # (50, 50) uint8 0/1
    pose: np.ndarray              # (3,) x, y, yaw
    twist: np.ndarray             # (2,) v, omega
    time: float
    done: bool
    events: list[str] = field(default_factory=list)   # interventions/collisions this step
    turn_ahead: int = 0           # 1: the route turns within TURN_AHEAD_M (turn_ahead_label)
    # rendered frames only (SimEnv.lane_labels, SimEnv.free_space): the center camera's
    # lane-marking column per row of SimEnv.lane_rows (NaN: not visible), and per camera
    # column whether an obstacle ends the free space / is seen below the horizon
    lane_u: np.ndarray | None = None          # (R,) float32
    obstacle_cols: np.ndarray | None = None   # (3, W) uint8 0/1
    obstacle_seen: np.ndarray | None = None   # (3, W) uint8 0/1

    @property
    def labels(self) -> dict:
        return {'bottom': self.bottom, 'intersection': self.intersection,
                'steering': self.steering, 'command': self.command,
                'turn_ahead': self.turn_ahead}


def _renderable(cams: dict[str, PinholeCamera]) -> dict[str, PinholeCamera]:
    """The rig's cameras, if MuJoCo can render them: square pixels, principal point centred
    (a MuJoCo camera has one field of view and no offset)."""
    for name, c in cams.items():
        if c.intrinsics is not None and not (
                math.isclose(c.fx, c.fy, rel_tol=1e-9)
                and math.isclose(c.cx, (c.width - 1) / 2.0, abs_tol=1e-9)
                and math.isclose(c.cy, (c.height - 1) / 2.0, abs_tol=1e-9)):
            raise ValueError(f'{name} camera: the simulator renders ideal pinholes only '
                             f'(fx = fy, centred principal point); got fx {c.fx:g}, fy '
                             f'{c.fy:g}, cx {c.cx:g}, cy {c.cy:g}')
    return cams


class SimEnv:
    """A drivable world from ``seed`` with a three-camera differential-drive robot.

    ``stereo=True`` adds the forward stereo pair (camera.py ``stereo_pair``); off, it costs
    nothing. ``task='avoid'`` uses ``obstacle_kind`` (world.AVOID_KINDS: box, cone, barricade,
    parked_car, pedestrian) and ``obstacle_distance`` (within ``obstacle_distance_range``,
    the test's 1-2 m by default), see ``world.avoid_course``.
    ``cameras``: the three cameras' rig (``core.rig.Rig``, e.g. a rig file); None = the
    simulated rig. MuJoCo renders ideal pinholes only (square pixels, centred principal
    point), so a rig with a calibrated off-centre K is refused.
    See the package docstring (``multicam_drive.sim``) for the full API.
    """

    def __init__(self, seed: int, scenario: str = 'simple', task: str = 'with_map',
                 width: int = 160, height: int = 128, randomize: bool = True,
                 gps_noise_m: float = 1.0, perturb_start: bool = False, episode: int = 0,
                 render: bool = True, world: W.World | None = None, stereo: bool = False,
                 obstacle_kind: str = 'box', obstacle_distance: float = 1.5,
                 cameras: Rig | None = None, distractors: bool = False,
                 obstacle_distance_range: tuple[float, float] = W.AVOID_DISTANCE_RANGE,
                 domain: str = 'default'):
        if task not in TASKS:
            raise ValueError(f'task must be one of {TASKS}, got {task!r}')
        self.seed, self.scenario, self.task = int(seed), scenario, task
        self.width, self.height = int(width), int(height)
        self.randomize = randomize
        self.gps_noise_m = float(gps_noise_m)
        self.perturb_start = perturb_start
        self.episode = episode
        self.do_render = render
        self.world = world if world is not None else W.make_world(self.seed, scenario, randomize,
                                                                   domain)
        if world is not None and world.domain != domain and domain != 'default':
            raise ValueError(f'domain {domain!r}: the given world is drawn in domain '
                             f'{world.domain!r} (make_world(..., domain=))')
        self.distractors = bool(distractors)
        if self.distractors and self.world.reflection is None:
            # a given world gets the seed's distractors too (in place), once
            W.distract_world(self.world, W.distractor_rng(self.seed))
        self.course: W.AvoidCourse | None = None
        if task == 'avoid':
            self.world, self.course = W.avoid_course(self.world, obstacle_kind,
                                                     obstacle_distance, randomize,
                                                     obstacle_distance_range)
        self.stereo = bool(stereo)
        self.camera_names = CAMERA_NAMES + (STEREO_NAMES if self.stereo else ())
        three = rig(self.width, self.height) if cameras is None else \
            _renderable(cameras.models(self.width, self.height))
        self.cams: dict[str, PinholeCamera] = {**three, **stereo_pair(self.width, self.height)}
        self._car_paths = [W.lane_path(self.world, c.nodes) for c in self.world.cars]
        # passing cars: the path s each waits at before an obstacle, how long it has waited
        # there, its path round the obstacle
        self._car_stop: dict[int, float] = {}
        self._car_wait: dict[int, float] = {}
        self._car_swerve: dict[int, np.ndarray] = {}
        self._car_pts = []
        for cp in self._car_paths:
            off = W.avoidance_offsets(cp, self.world.obstacles, 0.25, 0.1)
            self._car_pts.append(W.offset_points(cp, off))
        self._build_model()
        self._precompute_rays()
        self.renderer = None
        if render:
            self.renderer = _RigRenderer(self.model, self.width, self.height,
                                         self.camera_names, len(CAMERA_NAMES))
        self.reset()

    # ------------------------------------------------------------------ model
    def _build_model(self) -> None:
        w = self.world
        app = w.appearance
        tmp = tempfile.mkdtemp(prefix='mcd_sim_')
        tex_path = os.path.join(tmp, 'ground.png')
        # MuJoCo maps image row 0 to +y (north): flip the south-first raster
        cv2.imwrite(tex_path, cv2.cvtColor(w.texture[::-1], cv2.COLOR_RGB2BGR))
        sky = (0.55, 0.7, 0.9, 0.85, 0.9, 0.95)
        if self.randomize:
            g = np.random.default_rng([w.seed, 11])
            top = np.clip(np.array([0.45, 0.6, 0.85]) + g.uniform(-0.2, 0.1)
                          + g.uniform(-0.05, 0.05, 3), 0, 1)
            sky = (*top, *np.clip(top + 0.2, 0, 1))

        def rgba(c):
            return f'{c[0]:.3f} {c[1]:.3f} {c[2]:.3f} {c[3]:.3f}'

        xml = [f'''<mujoco model="multicam_world_{w.seed}">
<compiler angle="radian"/>
<option timestep="0.05" gravity="0 0 0"/>
<statistic extent="30" center="{w.size / 2} {w.size / 2} 0"/>
<visual>
  <global offwidth="{len(self.camera_names) * self.width}" offheight="{self.height}"/>
  <quality shadowsize="0" offsamples="0"/>
  <headlight ambient="{app.ambient:.3f} {app.ambient:.3f} {app.ambient:.3f}"
    diffuse="{app.headlight:.3f} {app.headlight:.3f} {app.headlight:.3f}" specular="0 0 0"/>
  <map znear="0.002" zfar="4"/>
</visual>
<default><geom contype="1" conaffinity="1" friction="0 0 0"/></default>
<asset>
  <texture name="sky" type="skybox" builtin="gradient" rgb1="{sky[0]:.3f} {sky[1]:.3f} {sky[2]:.3f}"
    rgb2="{sky[3]:.3f} {sky[4]:.3f} {sky[5]:.3f}" width="32" height="32"/>
  <texture name="ground" type="2d" file="{tex_path}"/>
  <material name="ground" texture="ground" texrepeat="1 1" texuniform="false" specular="0"
    shininess="0" reflectance="0"/>
</asset>
<worldbody>
  <light directional="true" castshadow="false" pos="0 0 10"
    dir="{app.light_dir[0]:.3f} {app.light_dir[1]:.3f} {app.light_dir[2]:.3f}"
    diffuse="{app.light_diffuse:.3f} {app.light_diffuse:.3f} {app.light_diffuse:.3f}"
    specular="0 0 0"/>
  <geom name="ground" type="plane" size="{w.size / 2} {w.size / 2} 5"
    pos="{w.size / 2} {w.size / 2} 0" material="ground" contype="0" conaffinity="0"/>
''']
        for i, b in enumerate(w.buildings):
            xml.append(f'  <geom name="bld{i}" type="box" size="{b.hx} {b.hy} {b.hz}" '
                       f'pos="{b.x} {b.y} {b.hz}" rgba="{rgba(b.rgba)}"/>\n')
        for i, ob in enumerate(w.obstacles):
            xml.append(f'  <body name="obs{i}" pos="{ob.x} {ob.y} 0" euler="0 0 {ob.yaw}">\n')
            for j, (typ, size, pos, col) in enumerate(ob.parts):
                sz = ' '.join(f'{v:.4f}' for v in size if v) if typ != 'box' else \
                    ' '.join(f'{v:.4f}' for v in size)
                xml.append(f'    <geom name="obs{i}_{j}" type="{typ}" size="{sz}" '
                           f'pos="{pos[0]:.4f} {pos[1]:.4f} {pos[2]:.4f}" rgba="{rgba(col)}"/>\n')
            xml.append('  </body>\n')
        for i, p in enumerate(w.pedestrians):
            hb = (p.height - 0.25) / 2
            xml.append(f'''  <body name="ped{i}" mocap="true" pos="{p.a[0]} {p.a[1]} 0">
    <geom name="ped{i}_body" type="capsule" size="{p.radius:.3f} {max(hb - p.radius, 0.05):.3f}"
      pos="0 0 {hb:.3f}" rgba="{rgba(p.rgba)}"/>
    <geom name="ped{i}_head" type="sphere" size="0.11" pos="0 0 {p.height - 0.11:.3f}"
      rgba="0.85 0.7 0.55 1"/>
  </body>
''')
        for i, c in enumerate(w.cars):
            hl, hw = c.half
            xml.append(f'''  <body name="car{i}" mocap="true" pos="0 0 0">
    <geom name="car{i}_body" type="box" size="{hl} {hw} {c.height * 0.35:.3f}"
      pos="0 0 {c.height * 0.35 + 0.06:.3f}" rgba="{rgba(c.rgba)}"/>
    <geom name="car{i}_cab" type="box" size="{hl * 0.5:.3f} {hw * 0.9:.3f} {c.height * 0.2:.3f}"
      pos="{-hl * 0.1:.3f} 0 {c.height * 0.9:.3f}" rgba="0.15 0.2 0.25 1"/>
  </body>
''')
        cams = []
        for name in CAMERA_NAMES:
            c = self.cams[name]
            yaw, pitch = math.radians(c.yaw_deg), c.pitch_rad
            xa = (math.sin(yaw), -math.cos(yaw), 0.0)
            ya = (math.sin(pitch) * math.cos(yaw), math.sin(pitch) * math.sin(yaw),
                  math.cos(pitch))
            pos = f'{c.offset_xy[0]:g} {c.offset_xy[1]:g} {c.mount_height_m}'
            cams.append(f'    <camera name="{name}" pos="{pos}" fovy="{c.vfov_deg:.6f}" '
                        f'xyaxes="{xa[0]:.9f} {xa[1]:.9f} 0 {ya[0]:.9f} {ya[1]:.9f} '
                        f'{ya[2]:.9f}"/>\n')
        for name in STEREO_NAMES if self.stereo else ():
            c = self.cams[name]
            ya = (math.sin(c.pitch_rad), 0.0, math.cos(c.pitch_rad))
            cams.append(f'    <camera name="{name}" pos="0 {c.offset_xy[1]:.4f} '
                        f'{MOUNT_HEIGHT_M}" fovy="{c.vfov_deg:.6f}" '
                        f'xyaxes="0 -1 0 {ya[0]:.9f} {ya[1]:.9f} {ya[2]:.9f}"/>\n')
        xml.append(f'''  <body name="ego" pos="0 0 0">
    <joint name="ego_x" type="slide" axis="1 0 0"/>
    <joint name="ego_y" type="slide" axis="0 1 0"/>
    <joint name="ego_yaw" type="hinge" axis="0 0 1"/>
    <geom name="ego" type="box" size="{W.EGO_HALF_L} {W.EGO_HALF_W} {EGO_HALF_H}"
      pos="0 0 {0.03 + EGO_HALF_H}"
      group="3" rgba="0.2 0.2 0.9 1"/>
{''.join(cams)}  </body>
  <body name="topcam" pos="{w.size / 2} {w.size / 2} 40"><camera name="top" fovy="60"/></body>
</worldbody>
</mujoco>
''')
        self.model = mujoco.MjModel.from_xml_string(''.join(xml))
        try:
            os.remove(tex_path)
            os.rmdir(tmp)
        except OSError:
            pass
        self.data = mujoco.MjData(self.model)
        m = self.model
        gid = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g): g for g in range(m.ngeom)}
        cls = np.full(m.ngeom, C_STATIC, dtype=np.int64)
        for name, g in gid.items():
            if name == 'ground':
                cls[g] = C_GROUND
            elif name.startswith('obs') and \
                    w.obstacles[int(name[3:].split('_')[0])].kind == 'pedestrian':
                cls[g] = C_PED
            elif name.startswith('bld'):
                cls[g] = C_BUILDING
            elif name.startswith('ped'):
                cls[g] = C_PED
            elif name.startswith('car'):
                cls[g] = C_CAR
            elif name == 'ego':
                cls[g] = C_EGO
        self.geom_class = cls
        self._ego_geom = gid['ego']
        self._obstacle_geoms = np.array([g for g in range(m.ngeom)
                                         if cls[g] in (C_STATIC, C_PED, C_CAR)], dtype=np.int64)
        self._ped_mocap = [m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY,
                                                            f'ped{i}')]
                           for i in range(len(w.pedestrians))]
        self._car_mocap = [m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY,
                                                            f'car{i}')]
                           for i in range(len(w.cars))]

    def _precompute_rays(self) -> None:
        """Per camera: the flat-ground point (vehicle frame) of every pixel below the horizon."""
        h, w = self.height, self.width
        self._r0 = h // 4 + 1                     # first row strictly below the horizon
        rows = np.arange(self._r0, h)
        uu, rr = np.meshgrid(np.arange(w), rows)
        self._ground_pts = np.stack([self.cams[n].ground_points(uu, rr) for n in CAMERA_NAMES])

    # ------------------------------------------------------------------ episode
    def reset(self, episode: int | None = None) -> Observation:
        """Start the episode (same seed + episode index -> same episode)."""
        if episode is not None:
            self.episode = episode
        w = self.world
        key = [self.seed, 1 if self.scenario == 'complex' else 0, int(self.episode)]
        # separate streams, so rendering or not never changes routes, GPS error or metrics
        self.rng = np.random.default_rng(key + [7])
        self._gps_rng = np.random.default_rng(key + [8])
        self._img_rng = np.random.default_rng(key + [9])
        self._stereo_rng = np.random.default_rng(key + [10])
        if self.task == 'with_map':
            seq = W.plan_route(w, self.rng, 3)
        elif self.task == 'avoid':
            seq = self.course.nodes
        else:
            a, b = w.edges[int(self.rng.integers(len(w.edges)))]
            if w.degree(b) == 1:
                a, b = b, a
            seq = W.random_walk(w, self.rng, a, b, 40, avoid_dead_ends=False)
        self._set_route(seq)
        self.route_length0 = self.route.length
        self.time_limit = {'no_map': NO_MAP_LIMIT_S, 'avoid': AVOID_LIMIT_S}.get(
            self.task, max(60.0, self.route_length0 / 0.3 + 30.0))
        self.t = 0.0
        self.v = 0.0
        self.omega = 0.0
        # agents
        self._ped_u = np.array([(p.phase * p.speed / np.linalg.norm(p.b - p.a)) % 1.0
                                for p in w.pedestrians])
        self._ped_dir = np.array([1.0 if (int(p.phase * 10) % 2) else -1.0
                                  for p in w.pedestrians])
        self._ped_pause = np.zeros(len(w.pedestrians))
        self._car_s = np.array([c.s0 for c in w.cars], dtype=np.float64)
        self._car_v = np.zeros(len(w.cars))
        self._ped_xy = np.zeros((len(w.pedestrians), 2))
        self._ped_vel = np.zeros((len(w.pedestrians), 2))
        self._car_xy = np.zeros((len(w.cars), 2))
        self._car_yaw = np.zeros(len(w.cars))
        self.x, self.y = -1e3, -1e3          # agents first, with the robot out of the way
        self._passing_rng = np.random.default_rng(key + [12])
        self._place_passing_cars(self.route.index_at(1.0), initial=True)
        self._update_agents(0.0)
        # start pose
        if self.course is not None:
            idx = self.route.index_at(self.course.start_s)
        else:
            idx = self._clear_index(self.route.index_at(1.0), 0.7)
        self._prog = idx
        x, y = self.route.pts[idx]
        yaw = float(self.route.heading[idx])
        if self.perturb_start:
            lat = float(self.rng.uniform(-0.35, 0.35))
            x += -math.sin(yaw) * lat
            y += math.cos(yaw) * lat
            yaw += float(self.rng.uniform(-0.35, 0.35))
        self.x, self.y, self.yaw = float(x), float(y), float(yaw)
        # gps error (OU process)
        self._gps_err = self._gps_rng.normal(0, self.gps_noise_m, 2) if self.gps_noise_m > 0 \
            else np.zeros(2)
        self._noise_bank = None
        sig = w.appearance.noise_sigma if self.randomize else 0.0
        if sig > 0:
            self._noise_bank = self._img_rng.normal(0, sig, (4, self.height, self.width, 3)
                                                    ).astype(np.int16)
        # metrics
        self.m = dict(length=0.0, time=0.0, interventions=0, missed=0, collisions={},
                      dev_sum=0.0, head_sum=0.0, n=0, wrong_lane=0.0, min_clear=math.inf,
                      goal=False, passed=False,
                      wrong_by={c: 0.0 for c in DM.WRONG_LANE_CAUSES})
        self._static_footprints = [(W.obstacle_corners(ob), 0.0) for ob in w.obstacles]
        self._junction_xy = np.array([w.nodes[j] for j in w.junctions()]).reshape(-1, 2)
        # the trajectory's per-step lane state: lateral offset (m, + left of the lane
        # centre), wrong-lane cause code (DM.CAUSE_CODES), gap to a lane blocker (m) or None
        self.lane_state = (0.0, 0, None)
        self._avoid_log: list[tuple[float, float, float, bool]] = []
        self._offroad_t = 0.0
        self._stuck_t = 0.0
        self._in_contact = False
        self._junction = None
        self.done = False
        self._apply_pose()
        return self._observe([])

    def set_pose(self, x: float, y: float, yaw: float) -> Observation:
        """Teleport the robot (at rest) to a pose and observe; metrics are not touched."""
        self.x, self.y, self.yaw = float(x), float(y), float(yaw)
        self.v = self.omega = 0.0
        d = np.linalg.norm(self.route.pts - np.array([self.x, self.y]), axis=1)
        self._prog = int(np.argmin(d))
        self._junction = None
        s_here = float(self.route.s[self._prog])
        self._pass_ptr = next((i for i, ps in enumerate(self._passages) if ps[2] > s_here),
                              len(self._passages))
        self._apply_pose()
        return self._observe([])

    def _set_route(self, seq: list[int]) -> None:
        self.route = W.lane_path(self.world, seq)
        self._passages = []
        for k in range(1, len(seq) - 1):
            if self.world.degree(seq[k]) >= 3:
                idx = np.nonzero(self.route.edge_of == k)[0]
                s_at = float(self.route.s[idx[0]]) if len(idx) else self.route.length
                self._passages.append((seq[k], seq[k + 1], s_at))
        self._pass_ptr = 0

    def _clear_index(self, idx: int, clearance: float) -> int:
        """First route index >= idx whose point is on road and ``clearance`` from obstacles."""
        pts = self.route.pts
        for i in range(idx, len(pts), 4):
            if self._point_clearance(pts[i]) >= clearance:
                return i
        return idx

    def _point_clearance(self, p: np.ndarray) -> float:
        best = math.inf
        for ob in self.world.obstacles:
            best = min(best, math.hypot(ob.x - p[0], ob.y - p[1]) - max(ob.half))
        for q in getattr(self, '_ped_xy', np.zeros((0, 2))):
            best = min(best, math.hypot(q[0] - p[0], q[1] - p[1]) - 0.2)
        for q in getattr(self, '_car_xy', np.zeros((0, 2))):
            best = min(best, math.hypot(q[0] - p[0], q[1] - p[1]) - 0.5)
        return best - W.EGO_HALF_L

    # ------------------------------------------------------------------ agents
    def _update_agents(self, dt: float) -> None:
        w = self.world
        ego = np.array([self.x, self.y]) if hasattr(self, 'x') else np.array([-99.0, -99.0])
        for i, p in enumerate(w.pedestrians):
            span = float(np.linalg.norm(p.b - p.a))
            walk = (p.b - p.a) / span * self._ped_dir[i]
            pos = p.a + (p.b - p.a) * self._ped_u[i]
            moving = True
            if self._ped_pause[i] > 0:
                self._ped_pause[i] -= dt
                moving = False
            else:
                rel = ego - pos
                dist = float(np.linalg.norm(rel))
                if dist < 1.5 and float(rel @ walk) > 0.5 * dist:
                    moving = False           # yield to the robot in its way
            if moving and dt > 0:
                du = p.speed * dt / span * self._ped_dir[i]
                u = self._ped_u[i] + du
                if u >= 1.0 or u <= 0.0:
                    u = min(max(u, 0.0), 1.0)
                    self._ped_dir[i] *= -1
                    self._ped_pause[i] = p.pause
                self._ped_u[i] = u
            self._ped_xy[i] = p.a + (p.b - p.a) * self._ped_u[i]
            self._ped_vel[i] = walk * p.speed if moving else 0.0
            mid = self._ped_mocap[i]
            self.data.mocap_pos[mid] = [self._ped_xy[i][0], self._ped_xy[i][1], 0.0]
        for i, c in enumerate(w.cars):
            pts = self._car_pts[i]
            path = self._car_paths[i]
            k = path.index_at(self._car_s[i])
            pos = pts[k]
            hd = float(path.heading[k])
            fwd = np.array([math.cos(hd), math.sin(hd)])
            lef = np.array([-fwd[1], fwd[0]])
            blockers = [ego] + [self._car_xy[j] for j in range(i)]
            stop = False
            for q in blockers:
                rel = q - pos
                ax, lat = float(rel @ fwd), float(rel @ lef)
                if 0.0 < ax < c.half[0] + 1.6 and abs(lat) < 0.75:
                    stop = True
            if c.passing and self._car_s[i] >= self._car_stop.get(i, math.inf):
                stop = self._passing_waits(i, dt)
            v = 0.0 if stop else c.speed
            self._car_v[i] = v
            self._car_s[i] = min(self._car_s[i] + v * dt, path.length)
            k = path.index_at(self._car_s[i])
            self._car_xy[i] = pts[k]
            k2 = min(k + 6, len(pts) - 1)
            k1 = max(k2 - 12, 0)
            d = pts[k2] - pts[k1]
            self._car_yaw[i] = math.atan2(d[1], d[0]) if np.linalg.norm(d) > 1e-6 else hd
            mid = self._car_mocap[i]
            self.data.mocap_pos[mid] = [self._car_xy[i][0], self._car_xy[i][1], 0.0]
            cy, sy = math.cos(self._car_yaw[i] / 2), math.sin(self._car_yaw[i] / 2)
            self.data.mocap_quat[mid] = [cy, 0, 0, sy]

    def moving_obstacles(self) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """(position xy, velocity xy, radius) of every moving obstacle (cars as two discs)."""
        out = []
        for i in range(len(self.world.pedestrians)):
            out.append((self._ped_xy[i].copy(), self._ped_vel[i].copy(),
                        self.world.pedestrians[i].radius + 0.05))
        for i, c in enumerate(self.world.cars):
            fwd = np.array([math.cos(self._car_yaw[i]), math.sin(self._car_yaw[i])])
            vel = fwd * self._car_v[i]
            for sgn in (-1.0, 1.0):
                out.append((self._car_xy[i] + fwd * sgn * c.half[0] * 0.5, vel,
                            math.hypot(c.half[0] * 0.5, c.half[1])))
        return out

    # ------------------------------------------------------------------ stepping
    def _apply_pose(self) -> None:
        self.data.qpos[:3] = [self.x, self.y, self.yaw]
        mujoco.mj_fwdPosition(self.model, self.data)

    def step(self, v_cmd: float, omega_cmd: float, dt: float = 0.05,
             render: bool | None = None) -> Observation:
        """Advance ``dt`` seconds under the command (REP-103: v forward m/s, omega + = left).

        ``render=False`` skips the cameras (``images`` empty, ``bottom`` all H-1) for steps
        nobody looks at; None renders if the env was built with ``render=True``.
        """
        if self.done:
            return self._observe([], render)
        dt = float(dt)
        v_cmd = float(np.clip(v_cmd, V_MIN, V_MAX)) if np.isfinite(v_cmd) else 0.0
        w_cmd = float(np.clip(omega_cmd, -W_MAX, W_MAX)) if np.isfinite(omega_cmd) else 0.0
        n_sub = max(int(math.ceil(dt / 0.02)), 1)
        h = dt / n_sub
        dist = 0.0
        for _ in range(n_sub):
            self.v += float(np.clip(v_cmd - self.v, -A_MAX * h, A_MAX * h))
            self.omega += float(np.clip(w_cmd - self.omega, -ALPHA_MAX * h, ALPHA_MAX * h))
            if abs(self.omega) > 1e-6:
                r = self.v / self.omega
                ny = self.yaw + self.omega * h
                self.x += r * (math.sin(ny) - math.sin(self.yaw))
                self.y -= r * (math.cos(ny) - math.cos(self.yaw))
                self.yaw = ny
            else:
                self.x += self.v * h * math.cos(self.yaw)
                self.y += self.v * h * math.sin(self.yaw)
            dist += abs(self.v) * h
        self.yaw = (self.yaw + math.pi) % (2 * math.pi) - math.pi
        self.t += dt
        self._update_agents(dt)
        self._place_passing_cars(self._prog)
        self._apply_pose()
        self._gps_step(dt)
        events = self._account(dt, dist)
        return self._observe(events, render)

    def _gps_step(self, dt: float) -> None:
        if self.gps_noise_m <= 0:
            return
        tau = 5.0
        self._gps_err += (-self._gps_err * dt / tau
                          + self.gps_noise_m * math.sqrt(2 * dt / tau)
                          * self._gps_rng.normal(0, 1, 2))

    # ------------------------------------------------------------------ metrics
    def _project(self) -> int:
        p = np.array([self.x, self.y])
        lo = max(self._prog - 40, 0)
        hi = min(self._prog + 200, len(self.route.pts))
        d = np.linalg.norm(self.route.pts[lo:hi] - p, axis=1)
        self._prog = lo + int(np.argmin(d))
        return self._prog

    def _account(self, dt: float, dist: float) -> list[str]:
        m = self.m
        events: list[str] = []
        m['length'] += dist
        m['time'] += dt
        k = self._project()
        rp = self.route.pts[k]
        hd = float(self.route.heading[k])
        lat = -(self.x - rp[0]) * math.sin(hd) + (self.y - rp[1]) * math.cos(hd)
        m['dev_sum'] += abs(lat)
        m['head_sum'] += abs((self.yaw - hd + math.pi) % (2 * math.pi) - math.pi)
        m['n'] += 1
        wrong = bool(self.route.edge_of[k] >= 0 and lat > W.LANE_W / 2)
        gap = cause = None
        if wrong:
            m['wrong_lane'] += dt
            gap = DM.lane_blocked(self.route.pts, self.route.heading, self.route.s, k,
                                  self._lane_obstacles())
            cause = DM.wrong_lane_cause(True, gap is not None, DM.in_junction(
                np.array([self.x, self.y]), self._junction_xy, W.ROAD_HALF + 0.3))
            m['wrong_by'][cause] += dt
        self.lane_state = (float(lat), DM.CAUSE_CODES[cause], gap)
        m['min_clear'] = min(m['min_clear'], self.clearance())
        if self.task != 'avoid':
            self._track_junctions()
        # interventions
        reason = None
        contact_cls = self._contact_class()
        if self.course is not None:
            self._avoid_log.append((float(self.route.s[k]) + W.EGO_HALF_L, float(lat),
                                    DM.heading_error(self.yaw, hd), contact_cls is not None))
        if contact_cls is not None:
            if not self._in_contact:
                name = CLASS_NAMES.get(contact_cls, 'static')
                m['collisions'][name] = m['collisions'].get(name, 0) + 1
                reason = f'collision:{name}'
            self._in_contact = True
        else:
            self._in_contact = False
        on_road = bool(self.world.on_road(np.array([self.x, self.y])))
        self._offroad_t = 0.0 if on_road else self._offroad_t + dt
        if reason is None and self._offroad_t > OFFROAD_S:
            reason = 'off_road'
        self._stuck_t = self._stuck_t + dt if abs(self.v) < 0.05 else 0.0
        if reason is None and self._stuck_t > STUCK_S and self.task != 'avoid':
            reason = 'stuck'
        if reason is not None:
            m['interventions'] += 1
            events.append(f'intervention:{reason}')
            if self.task != 'with_map':
                self.done = True         # no_map and avoid end at the first intervention
            else:
                self._reset_to_lane(ahead=0.6 if reason != 'off_road' else 0.0)
        if self.task == 'with_map' and self.route.length - float(self.route.s[self._prog]) < 0.5:
            m['goal'] = True
            self.done = True
        if self.course is not None and not m['collisions'] and \
                float(self.route.s[self._prog]) >= self.course.pass_s:
            m['passed'] = True
            self.done = True
        if self.t >= self.time_limit - 1e-9:
            self.done = True
        if self.task == 'no_map' and self.route.length - float(self.route.s[self._prog]) < 20:
            self._extend_walk()
        return events

    def _extend_walk(self) -> None:
        seq = self.route.nodes
        more = W.random_walk(self.world, self.rng, seq[-2], seq[-1], 20, avoid_dead_ends=False)
        s_now = float(self.route.s[self._prog])
        p = self.route.pts[self._prog].copy()
        self._set_route(seq[:-1] + more[1:])
        d = np.linalg.norm(self.route.pts - p, axis=1)
        cand = np.nonzero(np.abs(self.route.s - s_now) < 1.0)[0]
        self._prog = int(cand[np.argmin(d[cand])]) if len(cand) else int(np.argmin(d))

    def _reset_to_lane(self, ahead: float) -> None:
        s0 = float(self.route.s[self._prog]) + ahead
        idx = self._clear_index(self.route.index_at(s0), 0.5)
        self._prog = idx
        self.x, self.y = (float(v) for v in self.route.pts[idx])
        self.yaw = float(self.route.heading[idx])
        self.v = self.omega = 0.0
        self._offroad_t = self._stuck_t = 0.0
        self._junction = None
        self._pass_ptr = next((i for i, ps in enumerate(self._passages)
                               if ps[2] > self.route.s[idx]), len(self._passages))
        self._apply_pose()
        self._in_contact = self._contact_class() is not None

    def _track_junctions(self) -> None:
        w = self.world
        p = np.array([self.x, self.y])
        cur = None
        for j in w.junctions():
            if np.all(np.abs(p - w.nodes[j]) <= W.ROAD_HALF + 0.3):
                cur = j
                break
        prev = self._junction
        self._junction = cur
        if prev is None or cur == prev:
            return
        # left junction `prev`: which exit?
        rel = p - w.nodes[prev]
        rel = rel / max(np.linalg.norm(rel), 1e-9)
        best, best_dot = None, 0.7
        for n in w.adj[prev]:
            dd = float(w.direction(prev, n) @ rel)
            if dd > best_dot:
                best, best_dot = n, dd
        if best is None:
            return
        if self._pass_ptr < len(self._passages) and self._passages[self._pass_ptr][0] == prev:
            expected = self._passages[self._pass_ptr][1]
            if best == expected:
                self._pass_ptr += 1
                return
        elif self.task == 'with_map':
            # not the junction the route expected next: on route elsewhere, nothing to judge
            seq = self.route.nodes
            on_route = any(seq[k] == prev and seq[k + 1] == best for k in range(len(seq) - 1))
            if on_route:
                return
        if self.task == 'with_map':
            self.m['missed'] += 1
            seq = self.route.nodes
            new = W.shortest_route(w, prev, best, seq[-2], seq[-1])
            if new is None:
                return
            done_len = float(self.route.s[self._prog])
            old_remaining = self.route.length - done_len
            self._set_route(new)
            self._prog = 0
            self._project()
            self.route_length0 += max(self.route.length - float(self.route.s[self._prog])
                                      - old_remaining, 0.0)
        else:
            more = W.random_walk(w, self.rng, prev, best, 30, avoid_dead_ends=False)
            self._set_route(more)
            self._prog = 0
            self._project()

    def _contact_class(self) -> int | None:
        d = self.data
        best = None
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if self._ego_geom not in (g1, g2):
                continue
            other = g2 if g1 == self._ego_geom else g1
            cls = int(self.geom_class[other])
            if cls in CLASS_NAMES and c.dist < 0:
                best = cls
        return best

    def clearance(self, distmax: float = 3.0) -> float:
        """Minimum distance (m) between the ego footprint and any obstacle, capped at distmax."""
        ego = np.array([self.x, self.y])
        best = distmax
        xpos = self.data.geom_xpos
        for g in self._obstacle_geoms:
            if np.linalg.norm(xpos[g][:2] - ego) > distmax + 1.0:
                continue
            dd = mujoco.mj_geomDistance(self.model, self.data, self._ego_geom, int(g),
                                        distmax, None)
            best = min(best, dd)
        return float(best)

    def metrics(self) -> dict:
        """Episode metrics so far, with the project's keys (plus a few extras)."""
        m = self.m
        n = max(m['n'], 1)
        ncol = sum(m['collisions'].values())
        km = m['length'] / 1000.0
        if self.task == 'with_map':
            done_len = float(self.route.s[self._prog])
            remaining = 0.0 if m['goal'] else max(self.route.length - done_len, 0.0)
            completion = float(np.clip(1.0 - remaining / max(self.route_length0, 1e-9), 0, 1))
        else:
            completion = None
        out = {
            'driving_length_m': round(m['length'], 3),
            'driving_time_s': round(m['time'], 3),
            'interventions': int(m['interventions']),
            'missed_intersections': int(m['missed']),
            'route_completion': None if completion is None else round(completion, 4),
            'collisions_per_km': round(ncol / km, 3) if km > 1e-6 else 0.0,
            'centerline_deviation_m': round(float(m['dev_sum']) / n, 4),
            'heading_deviation_deg': round(math.degrees(float(m['head_sum']) / n), 3),
            'wrong_lane_s': round(m['wrong_lane'], 3),
            **DM.rounded_split(m['wrong_by']),
            'min_clearance_m': round(m['min_clear'], 4) if math.isfinite(m['min_clear'])
            else None,
            'collisions': dict(m['collisions']),
            'goal_reached': bool(m['goal']),
            'seed': self.seed, 'scenario': self.scenario, 'task': self.task,
            'distractors': self.distractors,
            # a look other than the default one (sim.domain) is named; the rig is
            # sim_vehicle's to name (it knows the file)
            **({'domain': self.world.domain} if self.world.domain != 'default' else {}),
        }
        if self.course is not None:
            avoided = bool(m['passed'] and ncol == 0)
            out.update(avoided=avoided, obstacle_kind=self.course.obstacle.kind,
                       obstacle_distance_m=round(self.course.distance, 4))
            why = self.avoid_failure(avoided)
            out.update(avoid_failure=why['cause'], avoid_swerve_gap_m=why['swerve_gap_m'],
                       avoid_swerve_side=why['swerve_side'])
        return out

    def _lane_obstacles(self) -> list[tuple[np.ndarray, float]]:
        """Every obstacle now, for DM.lane_blocked: static footprints' corners, pedestrians
        as discs, cars' footprint corners."""
        out = list(self._static_footprints)
        for i, p in enumerate(self.world.pedestrians):
            out.append((self._ped_xy[i], p.radius))
        for i, c in enumerate(self.world.cars):
            ob = W.Obstacle('car', float(self._car_xy[i][0]), float(self._car_xy[i][1]),
                            float(self._car_yaw[i]), c.half, c.height, c.rgba)
            out.append((W.obstacle_corners(ob), 0.0))
        return out

    def avoid_failure(self, avoided: bool) -> dict:
        """The avoid task's failure cause from this episode's per-step log (DM.avoid_failure)."""
        log = self._avoid_log or [(float(self.route.s[self._prog]) + W.EGO_HALF_L, 0.0, 0.0,
                                   False)]
        s_front, lat, yaw_rel, hit = (np.array(v) for v in zip(*log))
        c = self.course
        k = self.route.index_at(c.near_s)
        left = np.array([-math.sin(self.route.heading[k]), math.cos(self.route.heading[k])])
        lats = (W.obstacle_corners(c.obstacle) - self.route.pts[k]) @ left
        room_l, room_r = DM.room_beside(float(lats.min()), float(lats.max()),
                                        W.LANE_W / 2 + W.ROAD_HALF, W.LANE_W / 2 - W.ROAD_HALF)
        return DM.avoid_failure(s_front, lat, yaw_rel, hit, c.near_s, room_l, room_r, avoided)

    # ------------------------------------------------------------------ observation
    def _observe(self, events: list[str], render: bool | None = None) -> Observation:
        images = {}
        bottom = np.full((3, self.width), self.height - 1, np.int16)
        lane_u = cols = seen = None
        if self.do_render and render is not False:
            images, seg = self._render()
            bottom, cols, seen = self.free_space(seg)
            lane_u = self.lane_labels(seg[1])
        return Observation(images=images, bottom=bottom, intersection=self.intersection_labels(),
                           steering=self.steering_label(), command=self.command_label(),
                           route_map=self.route_map(), pose=np.array([self.x, self.y, self.yaw]),
                           twist=np.array([self.v, self.omega]), time=self.t, done=self.done,
                           events=events, turn_ahead=self.turn_ahead_label(), lane_u=lane_u,
                           obstacle_cols=cols, obstacle_seen=seen)

    def _render(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        rgb, ids = self.renderer.render(self.data)
        images = {}
        app = self.world.appearance
        own_camera = app.blur_px > 0 or app.tint != (1.0, 1.0, 1.0)
        for k, name in enumerate(self.camera_names):
            img = rgb[:, k * self.width:(k + 1) * self.width]
            if own_camera:
                # a domain's camera (sim.domain): blur, colour cast and gain, noise; the
                # stereo pair draws from its own stream, as below
                g = self._img_rng if name in CAMERA_NAMES else self._stereo_rng
                noise = None if self._noise_bank is None else \
                    self._noise_bank[int(g.integers(4))]
                img = camera_effects(img, app.blur_px, tuple(t * app.gain for t in app.tint),
                                     noise)
            elif self.randomize and (app.gain != 1.0 or self._noise_bank is not None):
                f = img.astype(np.int16)
                if app.gain != 1.0:
                    f = (f * app.gain).astype(np.int16)
                if self._noise_bank is not None:
                    # the stereo pair draws from its own stream: stereo on or off, the three
                    # cameras' images stay the same
                    g = self._img_rng if name in CAMERA_NAMES else self._stereo_rng
                    f += self._noise_bank[int(g.integers(4))]
                img = np.clip(f, 0, 255).astype(np.uint8)
            else:
                img = np.ascontiguousarray(img)
            if self.world.reflection is not None:
                img = self._reflect(img, self.cams[name])
            images[name] = img
        seg = np.where(ids >= 0, self.geom_class[np.maximum(ids, 0)], C_SKY)
        return images, seg

    def bottom_labels(self, seg: np.ndarray) -> np.ndarray:
        """Exact bottom pixels (3, W) from segmentation classes (3, H, W), the road mask and
        the obstacles' footprints: ground seen under an obstacle (a barricade's bars on two
        legs, a car's body) is not traversable, though it is ground in the image."""
        return self.free_space(seg)[0]

    def free_space(self, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``bottom_labels`` (3, W) int16, plus per column (3, W) uint8: 1 where an obstacle
        (static, pedestrian, car: its pixels or its ground footprint) is what ends the free
        space at that bottom pixel, rather than the road edge; and 1 where any obstacle pixel
        is seen below the horizon row (also behind the road edge). Both score an obstacle
        cue against exactly what ``bottom`` says."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        g = self._ground_pts
        wx = self.x + g[..., 0] * c - g[..., 1] * s
        wy = self.y + g[..., 0] * s + g[..., 1] * c
        road = self.world.on_road(np.stack([wx, wy], axis=-1))
        below = seg[:, self._r0:, :]
        fp = self.footprints(wx, wy)
        trav = road & (below == C_GROUND) & ~fp
        obstacle = np.isin(below, (C_STATIC, C_PED, C_CAR))
        rev = trav[:, ::-1, :]                       # index 0 = bottom row
        first_bad = np.argmax(~rev, axis=1)
        all_ok = rev.all(axis=1)
        rows = (self.height - 1 - first_bad).astype(np.int16)
        rows[all_ok] = self.height // 4
        idx = (self.height - 1 - self._r0 - first_bad)[:, None, :]
        at = np.take_along_axis(obstacle | fp, idx, axis=1)[:, 0, :] & ~all_ok
        return (np.clip(rows, self.height // 4, self.height - 1).astype(np.int16),
                at.astype(np.uint8), obstacle.any(axis=1).astype(np.uint8))

    # ------------------------------------------------------------------ distractors, lanes
    @property
    def lane_rows(self) -> tuple[int, ...]:
        """The center camera rows ``lane_labels`` gives the lane marking's column in: every
        row strictly below the horizon (H/4 + 1 .. H - 1)."""
        return tuple(range(self._r0, self.height))

    def _lane_line(self) -> tuple[np.ndarray, np.ndarray]:
        """The route's road centre line (its lane centre shifted LANE_W / 2 left: the line
        the centre marking is painted on, the corner arcs included) and where a marking is
        painted along it (not inside a junction box, nor through a turn or U-turn there)."""
        if getattr(self, '_lane_route', None) is not self.route:
            path, w = self.route, self.world
            left = np.stack([-np.sin(path.heading), np.cos(path.heading)], axis=1)
            pts = path.pts + left * (W.LANE_W / 2)
            ok = np.ones(len(pts), bool)
            for k in np.unique(path.node_of[path.node_of >= 0]):
                if w.kind(path.nodes[int(k)]) != 'corner':
                    ok[path.node_of == k] = False
            for j in w.junctions():
                ok &= ~np.all(np.abs(pts - w.nodes[j]) <= W.JUNCTION_TRIM + 0.3, axis=1)
            self._lane_pts, self._lane_ok, self._lane_route = pts, ok, path
        return self._lane_pts, self._lane_ok

    def lane_labels(self, seg_center: np.ndarray, ahead_m: float = 25.0) -> np.ndarray:
        """(R,) float32: the column (sub-pixel, u = 0 the centre of the leftmost column) where
        the ego road's centre-line marking crosses each center camera row of ``lane_rows``,
        following the route (the nearest crossing along it inside the image); NaN where it is
        out of the image, not painted (a junction box) or hidden (``seg_center`` (H, W): the
        pixel is not ground). Between dashes the line's position is still the label."""
        pts, ok = self._lane_line()
        k0 = max(self._prog - 20, 0)
        k1 = self.route.index_at(float(self.route.s[self._prog]) + ahead_m) + 1
        loc = self._local(pts[k0:k1])
        ok = ok[k0:k1]
        cam = self.cams['center']
        yaw = math.radians(cam.yaw_deg)
        rel = loc - np.array(cam.offset_xy)
        along = rel[:, 0] * math.cos(yaw) + rel[:, 1] * math.sin(yaw)
        right = rel[:, 0] * math.sin(yaw) - rel[:, 1] * math.cos(yaw)
        h, cp, sp = cam.mount_height_m, math.cos(cam.pitch_rad), math.sin(cam.pitch_rad)
        den = h * sp + along * cp                    # > 0: in front of the image plane
        front = den > 1e-3
        with np.errstate(divide='ignore', invalid='ignore'):
            yr = (h * cp - along * sp) / den
            t = h / (yr * cp + sp)
            u = cam.cx + cam.fx * right / t
            v = cam.cy + cam.fy * yr
        rows = np.asarray(self.lane_rows, np.float64)[:, None]
        seg_ok = (ok[:-1] & ok[1:] & front[:-1] & front[1:])[None, :]
        v0, v1, u0, u1 = v[None, :-1], v[None, 1:], u[None, :-1], u[None, 1:]
        with np.errstate(divide='ignore', invalid='ignore'):
            f = (rows - v0) / (v1 - v0)
            uc = u0 + f * (u1 - u0)
        hit = seg_ok & (f >= 0) & (f <= 1) & (v1 != v0) & (uc >= 0) & (uc <= self.width - 1)
        first = np.argmax(hit, axis=1)
        out = np.where(hit.any(axis=1), uc[np.arange(len(rows)), first], np.nan)
        col = np.clip(np.round(np.nan_to_num(out)).astype(np.int64), 0, self.width - 1)
        hidden = seg_center[np.asarray(self.lane_rows), col] != C_GROUND
        out[hidden] = np.nan
        return out.astype(np.float32)

    def _reflect(self, img: np.ndarray, cam: PinholeCamera) -> np.ndarray:
        """``img`` with the world's reflection band (world.Reflection) added over its lower
        rows: centred where the sun's bearing relative to the camera falls (it sweeps across
        as the vehicle turns), fading in and out over the episode."""
        ref = self.world.reflection
        a = float(np.clip(0.5 + math.sin(2 * math.pi * self.t / ref.period_s + ref.phase),
                          0.0, 1.0))
        if a <= 0.0:
            return img
        h, w = img.shape[:2]
        rel = (ref.sun_azimuth - self.yaw - math.radians(cam.yaw_deg) + math.pi) % \
            (2 * math.pi) - math.pi
        uc = cam.cx - 0.6 * w * math.sin(rel)
        top = h * (1.0 - ref.rows)
        vert = np.clip((np.arange(h) - top) / max(h - top, 1.0), 0.0, 1.0) ** 0.7
        horiz = np.exp(-0.5 * ((np.arange(w) - uc) / (ref.width_px * w / 160.0)) ** 2)
        add = (ref.gain * a) * vert[:, None] * horiz[None, :]
        return np.clip(img + add[..., None], 0, 255).astype(np.uint8)

    def _place_passing_cars(self, prog: int, initial: bool = False) -> None:
        """Put distract_world's passing cars on the opposite lane of the route, coming toward
        the ego: at the start 5-10 m and 13-18 m ahead; later, a car that is behind the ego,
        far away or at the end of its path goes back 14-22 m ahead (small there, so it seems
        to come round the next bend rather than appear)."""
        s_ego = float(self.route.s[prog])
        for i, car in enumerate(self.world.cars):
            if not car.passing:
                continue
            if initial:
                self._park(i)
                ahead = 5.0 + 8.0 * sum(c.passing for c in self.world.cars[:i]) + \
                    float(self._passing_rng.uniform(0, 5))
            else:
                fwd = np.array([math.cos(self.yaw), math.sin(self.yaw)])
                rel = self._car_xy[i] - np.array([self.x, self.y])
                done = self._car_s[i] >= self._car_paths[i].length - 0.1
                if not (done or float(rel @ fwd) < -6.0 or float(np.hypot(*rel)) > 30.0):
                    continue
                ahead = float(self._passing_rng.uniform(14, 22))
            if not self._passing_path(i, prog, s_ego + ahead):
                self._park(i)            # behind the ego or far: no one sees it go

    def _passing_waits(self, i: int, dt: float) -> bool:
        """Passing car ``i`` at its stop before an obstacle in its lane: it waits there
        PASSING_WAIT_S (the ego, coming the other way, passes it meanwhile), then swerves
        round the obstacle like any car (so it never holds up an ego behind it for good)."""
        self._car_wait[i] = self._car_wait.get(i, 0.0) + dt
        if self._car_wait[i] < PASSING_WAIT_S:
            return True
        self._car_pts[i] = self._car_swerve.pop(i)
        self._car_stop.pop(i)
        return False

    def _park(self, i: int) -> None:
        """Car ``i`` off the world (and out of every label) until it is put on a route."""
        far = np.array([[-100.0, -100.0], [-100.0, -99.0]])
        self._car_paths[i] = W.LanePath(
            nodes=[], pts=far, heading=np.full(2, math.pi / 2), s=np.array([0.0, 1.0]),
            curvature=np.zeros(2), edge_of=np.zeros(2, np.int64), node_of=np.full(2, -1))
        self._car_pts[i], self._car_s[i] = far, 1.0
        self._car_stop.pop(i, None)
        self._car_swerve.pop(i, None)

    def _passing_path(self, i: int, prog: int, s_target: float) -> bool:
        """Car ``i`` drives the route backwards (its opposite lane) from the first route node
        past ``s_target`` to the node before the edge of the ego (at route index ``prog``),
        behind it, where it is put ahead again; it starts abreast of ``s_target``. False
        where there is no such place now."""
        path, w = self.route, self.world
        if s_target > path.length - 1.0:
            return False
        # a route that turns back (a U-turn at a dead end) before the target would put the
        # car's lane, there, next to or on the ego's own: wait for a straighter stretch
        k0, k1 = prog, path.index_at(s_target + 3.0)
        back = np.cos(path.heading[k0:k1 + 1] - path.heading[k0]) < -0.5
        gap = float(np.linalg.norm(path.pts[k1] - path.pts[k0]))
        if back.any() or gap < 0.6 * (float(path.s[k1] - path.s[k0])):
            return False
        # from the first node past the target back to the node before the ego's edge (a
        # no_map walk passes nodes more than once: by the path's own edge bookkeeping)
        seq = path.nodes
        here = int(max(path.edge_of[prog], path.node_of[prog] - 1))
        k = next((j for j in range(here + 1, len(seq) - 1)
                  if (ii := np.nonzero(path.edge_of == j)[0]).size
                  and float(path.s[ii[0]]) > s_target + 3.0), len(seq) - 1)
        cp = W.lane_path(w, seq[max(here - 1, 0):k + 1][::-1])
        j = path.index_at(s_target)
        # abreast of the target on the opposite lane (a path that U-turns at a dead end comes
        # back along the ego's lane: not there)
        d = np.linalg.norm(cp.pts - path.pts[j], axis=1)
        d[np.cos(cp.heading - path.heading[j]) > -0.5] = np.inf
        start = int(np.argmin(d))
        # it never swerves round an obstacle into the ego's lane: it waits 0.5 m before the
        # swerve would begin, and is put ahead again once the ego has passed it
        off = W.avoidance_offsets(cp, w.obstacles, 0.25, 0.1)
        if not np.isfinite(d[start]) or off[start] > 0.02:
            return False                            # no such place, or beside an obstacle
        swerve = np.nonzero(off[start:] > 0.02)[0]
        self._car_paths[i], self._car_pts[i] = cp, cp.pts
        self._car_s[i] = float(cp.s[start])
        self._car_stop[i] = float(cp.s[start + swerve[0]]) - 0.5 if len(swerve) else math.inf
        self._car_swerve[i] = W.offset_points(cp, off)
        self._car_wait[i] = 0.0
        return True

    def footprints(self, wx: np.ndarray, wy: np.ndarray, reach: float = 15.0) -> np.ndarray:
        """Boolean, same shape as ``wx``: is each world point (wx, wy) inside the footprint of
        an obstacle within ``reach`` m (static obstacles and cars: their rotated rectangles;
        pedestrians, walking or standing: their discs)."""
        out = np.zeros(np.shape(wx), dtype=bool)
        ego = np.array([self.x, self.y])
        obs = self.world.obstacles
        rects = [(ob.x, ob.y, ob.yaw, ob.half) for ob in obs if ob.kind != 'pedestrian']
        discs = [((ob.x, ob.y), ob.half[0]) for ob in obs if ob.kind == 'pedestrian']
        discs += [(q, p.radius) for q, p in zip(self._ped_xy, self.world.pedestrians)]
        rects += [(*self._car_xy[i], self._car_yaw[i], c.half)
                  for i, c in enumerate(self.world.cars)]
        for x0, y0, yaw, (hx, hy) in rects:
            if math.hypot(x0 - ego[0], y0 - ego[1]) > reach + math.hypot(hx, hy):
                continue
            c, s = math.cos(yaw), math.sin(yaw)
            dx, dy = wx - x0, wy - y0
            out |= (np.abs(dx * c + dy * s) <= hx) & (np.abs(-dx * s + dy * c) <= hy)
        for (qx, qy), rad in discs:
            if math.hypot(qx - ego[0], qy - ego[1]) <= reach + rad:
                out |= (wx - qx) ** 2 + (wy - qy) ** 2 <= rad ** 2
        return out

    def _local(self, p: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = np.asarray(p) - np.array([self.x, self.y])
        return np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], -1)

    def intersection_labels(self) -> np.ndarray:
        """(3,) uint8: a junction branch on that camera's side inside its footprint."""
        w = self.world
        out = np.zeros(3, np.uint8)
        p = np.array([self.x, self.y])
        e, _, _ = w.edge_query(p)
        near = set(w.edges[e])
        for j in w.junctions():
            if np.all(np.abs(p - w.nodes[j]) <= W.ROAD_HALF + 0.3):
                near.add(j)
        mid = self.cams['center']
        for j in near:
            if w.degree(j) < 3:
                continue
            jl = self._local(w.nodes[j])
            if _in_footprint(jl, mid.yaw_deg, mid.hfov_deg / 2.0):
                out[1] = 1
            for n in w.adj[j]:
                bd = w.direction(j, n)
                rel = math.atan2(bd[1], bd[0]) - self.yaw
                srel = math.sin(rel)
                if abs(srel) < 0.7:
                    continue
                k = 0 if srel > 0 else 2
                perp = np.array([-bd[1], bd[0]])
                pts = [w.nodes[j] + bd * (W.ROAD_HALF + dd) + perp * t
                       for dd in (0.0, 1.0) for t in (-0.8, -0.4, 0.0, 0.4, 0.8)]
                loc = self._local(np.array(pts))
                side = self.cams['left' if k == 0 else 'right']
                if any(_in_footprint(q, side.yaw_deg, side.hfov_deg / 2.0) for q in loc):
                    out[k] = 1
        return out

    def steering_label(self) -> float:
        """Pure pursuit on the route's lane centre, shifted around static obstacles as the
        expert drives it (a careful driver keeps the lane but passes a parked car): yaw rate at
        1 m/s / STEER_YAW_RATE."""
        k = self._prog
        path = self.route
        s_t = float(path.s[k]) + STEER_LOOKAHEAD
        j = path.index_at(s_t)
        tgt = self._local(self._label_path()[j])
        ld = max(float(np.hypot(*tgt)), 0.3)
        alpha = math.atan2(tgt[1], tgt[0])
        kappa = 2.0 * math.sin(alpha) / ld
        return float(np.clip(kappa * 1.0 / STEER_YAW_RATE, -1.0, 1.0))

    def _label_path(self) -> np.ndarray:
        """The route's lane centre with the expert's static-obstacle offsets (cached)."""
        if getattr(self, '_label_route', None) is not self.route:
            off = W.avoidance_offsets(self.route, self.world.obstacles, W.EGO_HALF_W,
                                      LABEL_AVOID_MARGIN)
            self._label_pts = W.offset_points(self.route, off)
            self._label_route = self.route
        return self._label_pts

    def _turn_within(self, distance: float) -> int:
        """The route's turn (COMMANDS index) at its next node at most ``distance`` m ahead
        along the route, before that node's centre; go_forward (1) if none."""
        path = self.route
        k = self._prog
        hi = path.index_at(float(path.s[k]) + distance)
        idx = np.nonzero(path.node_of[k:hi + 1] >= 0)[0]
        if len(idx) == 0:
            return 1
        t = int(path.node_of[k + idx[0]])
        seq = path.nodes
        if t <= 0 or t >= len(seq) - 1:
            return 1
        return W.turn_of(self.world, seq[t - 1], seq[t], seq[t + 1])

    def command_label(self) -> int:
        """The route's turn at its next node within COMMAND_DISTANCE (else go_forward)."""
        return self._turn_within(COMMAND_DISTANCE)

    def turn_ahead_label(self) -> int:
        """1 while the route turns at a node at most TURN_AHEAD_M ahead (before its centre).
        There the steering label depends on the route, which the center image cannot show:
        approaching or entering a junction, the view is the same whether the route turns into
        the side road or passes it, and a vehicle rotated inside the box is mid-turn on one
        route and drifting on another. Stage 2 leaves these frames out of the lane-keeping
        steering loss; turns are the navigation branch's job (docs/method.md). Past the
        centre, the label (into the new road) is lane keeping again."""
        return int(self._turn_within(TURN_AHEAD_M) != 1)

    def gps_pose(self) -> np.ndarray:
        """The noisy GPS position (x, y) and heading the route map is drawn around."""
        return np.array([self.x + self._gps_err[0], self.y + self._gps_err[1], self.yaw])

    def route_map(self) -> np.ndarray:
        """(50, 50) uint8 heading-up binary crop of the route ahead around the GPS position."""
        path = self.route
        k = self._prog
        lo, hi = window(path.s, k)
        return draw_route_map(path.pts[lo:hi + 1:4], self.gps_pose())

    # ------------------------------------------------------------------ extras
    def camera_info(self, name: str) -> dict:
        """Pinhole intrinsics of camera ``name`` (for sensor_msgs/CameraInfo); the stereo pair
        follows the ROS stereo convention: the right camera's P has Tx = -fx * baseline."""
        cam = self.cams[name]
        k = [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]
        tx = -cam.fx * STEREO_BASELINE_M if name == 'stereo_right' else 0.0
        return {'width': cam.width, 'height': cam.height, 'fx': cam.fx, 'fy': cam.fy,
                'cx': cam.cx, 'cy': cam.cy, 'k': k, 'd': [0.0] * 5,
                'p': [cam.fx, 0.0, cam.cx, tx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
                'distortion_model': 'plumb_bob', 'yaw_deg': cam.yaw_deg,
                'pitch_rad': cam.pitch_rad, 'mount_height_m': cam.mount_height_m,
                'offset_xy': list(cam.offset_xy)}

    def top_down(self, px_per_m: float = 12.0) -> np.ndarray:
        """RGB top-down map (north up): roads, buildings, obstacles, route, vehicle."""
        w = self.world
        n = int(round(w.size * px_per_m))
        img = cv2.resize(w.texture, (n, n), interpolation=cv2.INTER_AREA).copy()

        def px(p):
            return (int(round(p[0] * px_per_m)), int(round(p[1] * px_per_m)))

        for b in w.buildings:
            cv2.rectangle(img, px((b.x - b.hx, b.y - b.hy)), px((b.x + b.hx, b.y + b.hy)),
                          tuple(int(255 * v) for v in b.rgba[:3]), -1)
        for ob in w.obstacles:
            poly = np.round(W.obstacle_corners(ob) * px_per_m).astype(np.int32)
            cv2.fillPoly(img, [poly], (255, 60, 0))
        route = np.round(self.route.pts * px_per_m).astype(np.int32)
        cv2.polylines(img, [route], False, (0, 220, 255), max(1, int(px_per_m / 8)))
        end = self.route.pts[-1]
        cv2.circle(img, px(end), int(px_per_m * 0.6), (255, 0, 255), -1)
        for q in self._ped_xy:
            cv2.circle(img, px(q), max(int(px_per_m * 0.25), 2), (255, 255, 0), -1)
        for i, c in enumerate(w.cars):
            cy, sy = math.cos(self._car_yaw[i]), math.sin(self._car_yaw[i])
            loc = np.array([[c.half[0], c.half[1]], [c.half[0], -c.half[1]],
                            [-c.half[0], -c.half[1]], [-c.half[0], c.half[1]]])
            poly = loc @ np.array([[cy, -sy], [sy, cy]]).T + self._car_xy[i]
            cv2.fillPoly(img, [np.round(poly * px_per_m).astype(np.int32)], (200, 0, 200))
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        tri = np.array([[0.45, 0], [-0.3, 0.28], [-0.3, -0.28]])
        poly = tri @ np.array([[cy, -sy], [sy, cy]]).T + np.array([self.x, self.y])
        cv2.fillPoly(img, [np.round(poly * px_per_m).astype(np.int32)], (30, 30, 255))
        return np.ascontiguousarray(img[::-1])

    def close(self) -> None:
        """Free the renderer (its EGL context)."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _RigRenderer:
    """The rig's cameras rendered side by side into one offscreen buffer, read back once.

    RGB for every camera in ``names`` (N x W wide), segmentation for the first ``n_seg`` only
    (the labelled rig), so two ``mjr_readPixels`` per step however many cameras. Built on the
    GL and MjrContext of a ``mujoco.Renderer`` (N*W x H), so it owns the thread's EGL context.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int,
                 names: tuple[str, ...] = CAMERA_NAMES, n_seg: int = len(CAMERA_NAMES)):
        self.model = model
        self.w, self.h = width, height
        self.n, self.n_seg = len(names), n_seg
        self._base = mujoco.Renderer(model, height, self.n * width, max_geom=model.ngeom + 50)
        self._ctx = self._base._mjr_context
        self._gl = self._base._gl_context
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._scenes = [mujoco.MjvScene(model, maxgeom=model.ngeom + 50) for _ in names]
        self._cams = []
        for name in names:
            c = mujoco.MjvCamera()
            c.type = mujoco.mjtCamera.mjCAMERA_FIXED
            c.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            self._cams.append(c)
        self._rects = [mujoco.MjrRect(k * width, 0, width, height) for k in range(self.n)]
        self._full = mujoco.MjrRect(0, 0, self.n * width, height)
        self._seg_rect = mujoco.MjrRect(0, 0, n_seg * width, height)
        self._rgb = np.empty((height, self.n * width, 3), np.uint8)
        self._segbuf = np.empty((height, n_seg * width, 3), np.uint8)

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """(RGB (H, N*W, 3) uint8, geom ids (n_seg, H, W) int64, -1 = background)."""
        if self._gl:
            self._gl.make_current()
        cat = mujoco.mjtCatBit.mjCAT_ALL
        for sc, cam in zip(self._scenes, self._cams):
            mujoco.mjv_updateScene(self.model, data, self._opt, self._pert, cam, cat, sc)
        for sc, rect in zip(self._scenes, self._rects):
            mujoco.mjr_render(rect, sc, self._ctx)
        mujoco.mjr_readPixels(self._rgb, None, self._full, self._ctx)
        seg_flag = mujoco.mjtRndFlag.mjRND_SEGMENT
        id_flag = mujoco.mjtRndFlag.mjRND_IDCOLOR
        seg_scenes = self._scenes[:self.n_seg]
        for sc, rect in zip(seg_scenes, self._rects):
            sc.flags[seg_flag] = True
            sc.flags[id_flag] = True
            mujoco.mjr_render(rect, sc, self._ctx)
            sc.flags[seg_flag] = False
            sc.flags[id_flag] = False
        mujoco.mjr_readPixels(self._segbuf, None, self._seg_rect, self._ctx)
        rgb = self._rgb[::-1]
        raw = self._segbuf[::-1].astype(np.int64)
        segimg = raw[..., 0] + raw[..., 1] * 256 + raw[..., 2] * 65536
        ids = np.empty((self.n_seg, self.h, self.w), np.int64)
        for k, sc in enumerate(seg_scenes):
            lut = np.full(sc.ngeom + 2, -1, np.int64)
            for g in sc.geoms[:sc.ngeom]:
                if g.segid != -1 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                    lut[g.segid + 1] = g.objid
            part = segimg[:, k * self.w:(k + 1) * self.w]
            ids[k] = lut[np.minimum(part, sc.ngeom + 1)]
        return rgb, ids

    def close(self) -> None:
        self._base.close()


def _in_footprint(q: np.ndarray, yaw_deg: float, half_fov_deg: float) -> bool:
    """Is vehicle-frame point ``q`` inside a camera's ground footprint (bearing, range)?"""
    rng_ = float(np.hypot(q[0], q[1]))
    if rng_ < 0.6 or rng_ > FOOTPRINT_RANGE:
        return False
    bearing = math.degrees(math.atan2(q[1], q[0])) - yaw_deg
    bearing = (bearing + 180.0) % 360.0 - 180.0
    return abs(bearing) <= half_fov_deg
