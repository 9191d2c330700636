"""Every node's parameters, one table per node, ROS-free.

A table is a tuple of :class:`Param` (name, default, description, range ``lo``/``hi``/
``step``, ``choices`` for strings, ``dynamic``). It is the one source of truth for:

1. the node's declarations (``multicam_drive.drive_nodes.common.declare_params(node,
   TABLE)``: a ParameterDescriptor per entry with its range, read_only unless dynamic);
2. run-time changes (the same call registers the set-parameters callback that checks a new
   value with :meth:`Param.check` and refuses read-only ones with a reason; the node's
   ``on_change`` applies accepted values to its core objects);
3. the params-file validator (``multicam_drive.graph.params``), which imports this module
   without rclpy.

``dynamic=True`` only where the node applies a new value at once and safely; everything
else is read-only (set it at start-up with ``-p`` or a params file). A new node adds its
table here and to :data:`TABLES` under its console-script name.

Defaults of the algorithm constants are the core dataclasses' (IndicatorParams,
ControllerParams, ShaperParams), so the nodes and the offline tools run the same numbers.
"""
from __future__ import annotations

from dataclasses import dataclass

from multicam_drive.core.controller import ControllerParams, ShaperParams
from multicam_drive.core.e2e import POLICIES
from multicam_drive.core.fusion import FusionConfig
from multicam_drive.core.indicators import IndicatorParams
from multicam_drive.core.scan import DEFAULT_RANGE_MAX_M

Value = bool | int | float | str


@dataclass(frozen=True)
class Param:
    """One parameter: its default (which fixes its type), what it means, and what values it
    takes: ``lo`` <= value <= ``hi`` (numbers; integers also on ``step`` from ``lo``) or one
    of ``choices`` (strings). ``dynamic``: may change while the node runs."""

    name: str
    default: Value
    description: str
    lo: float | None = None
    hi: float | None = None
    step: float = 0.0
    choices: tuple[str, ...] = ()
    dynamic: bool = False

    @property
    def read_only(self) -> bool:
        return not self.dynamic

    def __post_init__(self):
        err = self.check(self.default)
        if err:
            raise ValueError(f'{self.name}: default {err}')

    def check(self, value) -> str | None:
        """None if ``value`` is allowed, else what is allowed (one line)."""
        d = self.default
        if isinstance(d, bool):
            return None if isinstance(value, bool) else f'must be true or false, got {value!r}'
        if isinstance(d, str):
            if not isinstance(value, str):
                return f'must be a string, got {value!r}'
            if self.choices and value not in self.choices:
                return f'must be one of {", ".join(self.choices)}, got {value!r}'
            return None
        if isinstance(d, int):
            if isinstance(value, bool) or not isinstance(value, int):
                return f'must be an integer, got {value!r}'
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            return f'must be a number, got {value!r}'
        if self.lo is not None and self.hi is not None and not self.lo <= value <= self.hi:
            return f'{value!r} is outside the allowed range [{self.lo:g}, {self.hi:g}]'
        if isinstance(d, int) and self.step and self.lo is not None \
                and (value - self.lo) % self.step:
            return f'{value!r} is not lo + a multiple of {self.step:g} (lo = {self.lo:g})'
        return None


Table = tuple[Param, ...]


def table(*params: Param) -> Table:
    names = [p.name for p in params]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f'parameters declared twice: {sorted(dup)}')
    return params


def by_name(tab: Table) -> dict[str, Param]:
    return {p.name: p for p in tab}


def help_text(doc: str, tab: Table) -> str:
    """A node's ``--help``: its docstring, then every parameter of its table (default, the
    values it takes, 'live' when it may change while running, what it means), so the help
    can never list other parameters than the node declares."""
    def allowed(p: Param) -> str:
        if p.choices:
            return ' | '.join(p.choices)
        if p.lo is not None and p.hi is not None:
            step = f' step {p.step:g}' if p.step else ''
            return f'[{p.lo:g}, {p.hi:g}]{step}'
        return ''

    rows = [(p.name, repr(p.default), allowed(p), 'live' if p.dynamic else '', p.description)
            for p in tab]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ['  ' + '  '.join(c.ljust(w) for c, w in zip(r[:4], widths)) + '  ' + r[4]
             for r in rows]
    return (doc.rstrip() + '\n\nParameters (name, default, allowed, live = may change '
            'while running):\n' + '\n'.join(line.rstrip() for line in lines) + '\n')


_IND, _CTRL, _SHAPE = IndicatorParams(), ControllerParams(), ShaperParams()
_FUS = FusionConfig()
THREADS = Param('threads', 1, 'inference intra-op threads', 1, 64)
# multicam_drive.models.runtime.RUNTIME_CHOICES (test_runtimes checks they agree); auto =
# the fastest installed on this CPU, named in the node's start-up line
RUNTIME = Param('runtime', 'auto', 'inference runtime of the ONNX file: auto | onnxruntime | '
                'openvino | openvino-bf16', choices=('auto', 'onnxruntime', 'openvino',
                                                     'openvino-bf16'))

CAMERA_INGEST = table(
    Param('source', 'topic', "'topic', a V4L2 device (/dev/videoN), a video file or an "
          'image folder'),
    Param('transport', 'raw', "topic source: 'raw' (image_raw) or 'compressed' "
          '(image_raw/compressed)', choices=('raw', 'compressed')),
    Param('width', 160, 'output width (px)', 8, 4096),
    Param('height', 128, 'output height (px)', 8, 4096),
    Param('crop', False, 'centre-crop to the output aspect before resizing'),
    Param('rate_hz', 30.0, 'local sources: playback rate (Hz) of folders and video files '
          '(0 = the file rate)', 0.0, 1000.0),
    Param('loop', False, 'local sources: restart at the end'),
    Param('frame_id', 'camera', 'local sources: frame_id of the published images',
          dynamic=True),
)

# the rig (multicam_drive.core.rig via drive_nodes.rig_source): perception's scans and
# fusion's bearings follow it
RIG = (
    Param('rig_file', '', "rig YAML (docs/rig.md): the cameras' frames, extrinsics and "
          'intrinsics; empty = tf (when tf2_ros is importable) or the simulated rig'),
    Param('use_tf', True, "read each camera's extrinsics from tf (base frame -> optical "
          'frame) when tf2_ros is importable'),
)

PERCEPTION = table(
    Param('role', 'center', 'left | center | right | all (one process, batched inference '
          'of the three cameras)', choices=('left', 'center', 'right', 'all')),
    Param('model', '', 'perception ONNX file (empty = the shipped '
          'models/weights/perception.onnx)'),
    THREADS,
    RUNTIME,
    Param('stamp_tolerance', 0.0, 'role all: max stamp difference (s) of a matched triple '
          '(0 = exact)', 0.0, 1.0),
    Param('scan_frame', 'base_link', 'frame_id of the scans (the vehicle frame the angles '
          'refer to; the rig is looked up in it, so it is fixed at start-up)'),
    Param('range_max', DEFAULT_RANGE_MAX_M, 'scan range_max (m); farther ground points = '
          'no return', 0.1, 1000.0, dynamic=True),
    Param('debug', False, 'publish debug_image overlays'),
    Param('attention_model', '', 'an alvinn / alvinn_attention ONNX file: the center '
          "camera's steering head sees the image filtered by that net's expectation "
          '(multicam_drive.core.alvinn.ImageAttention), and surprise is published; '
          "empty = off"),
    *RIG,
)

ROUTE_COMMAND = table(
    Param('model', '', 'MapNet ONNX file (empty = the shipped models/weights/mapnet.onnx)'),
    THREADS,
    RUNTIME,
    Param('threshold', 0.0, 'route pixels are > threshold', 0.0, 65535.0, dynamic=True),
)

# Algorithm 1's constants: it runs once a frame, in fusion (whose published decision the
# controller acts on), so they are fusion's parameters only.
_DECISION = (
    Param('sigma', _CTRL.sigma, 'Algorithm 1: Lc below this = obstacle avoidance', 0.0, 1.0,
          dynamic=True),
    Param('m_eps', _CTRL.m_eps, 'Algorithm 1: navigation threshold on M_l/M_r', 0.0, 1.0,
          dynamic=True),
    Param('avoid_hold', _CTRL.avoid_hold, 'Algorithm 1: the avoid branch keeps its side '
          'unless the other mean(W2) is larger by more than this', 0.0, 1.0, dynamic=True),
    Param('nav_bearing', _CTRL.nav_bearing, 'Algorithm 1: a turn (navigate branch) begins '
          "once the turn side's best window lies this many degrees off the heading, then "
          'goes on while M_i > m_eps (0 = wherever M_i > m_eps)', 0.0, 90.0, dynamic=True),
    Param('nav_follow_net', _CTRL.nav_follow_net, 'Algorithm 1: a turn steers at least this '
          "fraction of the network's steering when that points to the turn side (0 = the "
          'paper: theta_t alone)', 0.0, 1.0, dynamic=True),
    Param('nav_slow', _CTRL.nav_slow, 'Algorithm 1: a turn drives at Lc * (1 - nav_slow * '
          '|steering|) (0 = the paper: Lc)', 0.0, 1.0, dynamic=True),
    Param('nav_turn_hold', _CTRL.nav_turn_hold, 'Algorithm 1: a turn navigated within this '
          'many seconds may resume without the nav_bearing test, and an avoid branch entered '
          "from it keeps the turn's side (0 = only the frame just before)", 0.0, 5.0,
          dynamic=True),
    Param('avoid_after', _CTRL.avoid_after, 'Algorithm 1: the avoid branch begins once Lc '
          'has stayed under sigma this many seconds, and goes on while one of the last '
          'avoid_after seconds avoided (0 = the first frame under sigma)', 0.0, 5.0,
          dynamic=True),
)

# Every fusion constant applies live through FusionPipeline.configure (the free-space memory
# starts afresh when min_wc_rise or min_wc_window change); image_height must equal the
# camera height, so it is fixed at start-up.
INDICATOR_FUSION = table(
    Param('image_height', _FUS.image_height, 'height H of the model input the bottom-pixel '
          'rows refer to', 8, 4096),
    Param('alpha', _IND.alpha, 'sigmoid gain of the safety indicators', 0.1, 200.0,
          dynamic=True),
    Param('beta', _IND.beta, 'longitudinal free-space threshold', 0.0, 1.0, dynamic=True),
    Param('gamma', _IND.gamma, 'lateral free-space threshold', 0.0, 1.0, dynamic=True),
    Param('center_window', _IND.center_window, "fraction of the center camera's columns "
          '(centred) in Wc, the window Lc takes its min over', 0.05, 1.0, dynamic=True),
    Param('min_wc_rise', _IND.min_wc_rise, 'the most min(Wc), the free space Lc reads, may '
          'rise per second of frame stamps: one frame that misses a seen obstacle does not '
          'lift Lc (0 = per-frame)', 0.0, 100.0, dynamic=True),
    Param('min_wc_window', _IND.min_wc_window, 'frames (odd) whose median min(Wc) the rise '
          'cap starts from (1 = the last frame; 3: a drop in one frame of three is not '
          'held)', 1, 15, step=2, dynamic=True),
    Param('column_spike', _IND.column_spike, 'a bottom-quarter row in one column more than '
          'this many rows below both neighbours is read as its nearer neighbour (no '
          'obstacle is one column wide at the bumper; 0 = off)', 0, 4096, dynamic=True),
    Param('reference_rig', _IND.reference_rig, "read a rig's bottom-pixel rows as the "
          "simulated rig's rows of the same ground distance, so beta, gamma and sigma mean "
          "the same distances on every rig, and take Lc over the center camera's columns "
          "inside the simulated camera's bearings (false = the rig's own rows and columns)",
          dynamic=True),
    *_DECISION,
    Param('stamp_tolerance', _FUS.stamp_tolerance, 'max stamp difference (s) between '
          'matched camera results', 0.0, 1.0, dynamic=True),
    Param('side_timeout', _FUS.side_timeout, 'a side camera silent this long (s) -> '
          'center-only rule', 0.05, 10.0, dynamic=True),
    Param('sync_wait', _FUS.sync_wait, 'how long (s) a center frame waits for matching side '
          'frames', 0.0, 1.0, dynamic=True),
    Param('command_timeout', _FUS.command_timeout, 'route command older than this (s) -> '
          'go_forward', 0.1, 60.0, dynamic=True),
    Param('odom_timeout', _FUS.odom_timeout, 'odometry older than this (s) -> assumed_speed',
          0.05, 10.0, dynamic=True),
    Param('assumed_speed', _FUS.assumed_speed, 'forward speed (m/s) used without fresh '
          'odometry (high = cautious)', 0.0, 10.0, dynamic=True),
    *RIG,
)

# cmd_vel under a supervisor (drive_controller and e2e_policy): output limits and safety.
SUPERVISED_DRIVER = table(
    Param('v_max', _SHAPE.v_max, 'top forward speed (m/s) at Lc = 1', 0.0, 5.0,
          dynamic=True),
    Param('max_yaw_rate', _SHAPE.max_yaw_rate, 'yaw rate (rad/s) at steering 1', 0.0, 10.0,
          dynamic=True),
    Param('max_accel', _SHAPE.max_accel, 'speed-up limit (m/s^2)', 0.01, 20.0,
          dynamic=True),
    Param('max_decel', _SHAPE.max_decel, 'slow-down limit (m/s^2)', 0.01, 50.0,
          dynamic=True),
    Param('max_yaw_accel', _SHAPE.max_yaw_accel, 'yaw-rate change limit (rad/s^2)',
          0.01, 100.0, dynamic=True),
    Param('timeout', 0.5, 'inputs older than this (s) -> zero velocity', 0.01, 10.0),
    Param('rate_hz', 20.0, 'watchdog rate (Hz) for zero commands', 1.0, 500.0),
    Param('stamped', False, 'publish TwistStamped instead of Twist'),
    Param('frame_id', 'base_link', 'frame_id of TwistStamped', dynamic=True),
    Param('start_enabled', False, 'drive without waiting for enable'),
    Param('zero_while_disabled', False, 'keep sending zero twists at rate_hz while disabled '
          'or e-stopped (false: one zero, then cmd_vel is left to other drivers)',
          dynamic=True),
    Param('max_stamp_age', 0.0, 'inputs whose frame stamp is older than this (s) on the node '
          'clock -> zero velocity, however late they arrived; 0 = off (stamps on another '
          'clock)', 0.0, 10.0, dynamic=True),
)

DRIVE_CONTROLLER = table(*SUPERVISED_DRIVER)

E2E_POLICY = table(
    *SUPERVISED_DRIVER,
    Param('policy', 'pilotnet', ' | '.join(POLICIES), choices=POLICIES),
    Param('model', '', 'policy ONNX file (empty = the shipped '
          'models/weights/e2e_<policy>.onnx)'),
    THREADS,
    RUNTIME,
    Param('stamp_tolerance', 0.0, 'max stamp difference (s) of the cameras of one frame '
          '(0 = exact)', 0.0, 1.0),
    Param('command_timeout', 2.0, 'route command older than this (s) -> go_forward',
          0.1, 60.0, dynamic=True),
    Param('dt', 0.05, "the law's step (s) for the first frame (then the stamp difference)",
          0.001, 1.0),
)

# multicam_drive.sim's choices, written out: importing the simulator loads MuJoCo, which the
# params-file validator must not need (test_graph checks they are the simulator's).
SIM_SCENARIOS = ('simple', 'complex')
SIM_TASKS = ('no_map', 'with_map', 'avoid')
SIM_OBSTACLE_KINDS = ('box', 'cone', 'barricade', 'parked_car', 'pedestrian')
# multicam_drive.sim.domain.DOMAIN_NAMES (that module imports the simulator; a test keeps
# the two equal)
SIM_DOMAINS = ('default', 'shifted')
SIM_OBSTACLE_DISTANCE = (1.0, 2.0)

SIM_VEHICLE = table(
    Param('seed', 0, 'world seed', 0, 2**31 - 1),
    Param('scenario', 'complex', ' | '.join(SIM_SCENARIOS), choices=SIM_SCENARIOS),
    Param('task', 'with_map', ' | '.join(SIM_TASKS), choices=SIM_TASKS),
    Param('width', 160, 'camera width (px)', 16, 1920),
    Param('height', 128, 'camera height (px)', 16, 1080),
    Param('randomize', True, 'domain randomisation'),
    Param('gps_noise_m', 1.0, 'route-map GPS noise (m)', 0.0, 20.0),
    Param('dt', 0.05, 'simulation step (s)', 0.005, 0.5),
    Param('mode', 'lockstep', 'lockstep | realtime', choices=('lockstep', 'realtime')),
    Param('rate_hz', 20.0, 'realtime step rate (Hz)', 1.0, 200.0),
    Param('lockstep_timeout', 0.5, 'wall seconds without cmd_vel before a zero-command '
          'step', 0.01, 10.0, dynamic=True),
    Param('cmd_timeout', 0.5, 'realtime: commands older than this (s) count as zero',
          0.01, 10.0, dynamic=True),
    Param('duration', 0.0, "episode limit in sim seconds (0 = the task's own)", 0.0, 3600.0),
    Param('episodes', 1, 'episodes to run', 1, 10000),
    Param('exit_on_done', True, 'exit after the last episode'),
    Param('metrics_path', '', "write each episode's metrics JSON here (appended, one line "
          'each)'),
    Param('stamped', False, 'cmd_vel is TwistStamped'),
    Param('wait_subscribers', 0, 'hold the first observation until every camera, odom and '
          'clock publisher has this many matched subscriptions', 0, 100),
    Param('wait_topics', '', 'comma-separated topics wait_subscribers watches, each '
          'optionally TOPIC=N for its own count (empty: every camera image, odom and clock)'),
    Param('publish_clock', True, 'publish /clock'),
    Param('publish_top_down', False, 'publish top_down'),
    Param('trajectory_path', '', "append each episode's trajectory (t, x, y, yaw) here, one "
          'JSON line each'),
    Param('stereo', False, 'render and publish the forward stereo pair '
          '(stereo/left|right/image_raw)'),
    Param('obstacle_kind', 'box', 'task avoid: ' + ' | '.join(SIM_OBSTACLE_KINDS),
          choices=SIM_OBSTACLE_KINDS),
    Param('obstacle_distance', 1.5, "task avoid: free gap from the robot's front to the "
          'obstacle (m)', *SIM_OBSTACLE_DISTANCE),
    Param('rig_file', '', 'rig YAML (docs/rig.md) the three cameras render, label and publish '
          'camera_info with, images stamped with its frame_ids (ideal pinholes only: hfov_deg, '
          'or a centred square-pixel camera_matrix); empty = the simulated rig'),
    Param('distractors', False, 'draw the lane-keeping distractors (extra lane-like lines, '
          'bright road edges, shadows, patches, passing cars, a reflection on the vehicle: '
          'multicam_drive.sim.world.distract_world)'),
    Param('domain', 'default', "the world's look (multicam_drive.sim.domain): default, or "
          'shifted (other road textures, a solid centre line, other light, camera blur and '
          'noise)', choices=SIM_DOMAINS),
    Param('expert_drive', False, "publish the privileged expert's command on cmd_vel each "
          "step (a person's joystick in a recorded drive: multicam-drive demo --driver "
          'expert); the simulator steps on it as on any cmd_vel'),
)

DEMO_RECORDER = table(
    Param('out_dir', '.', 'where recording.json / frames.npz go'),
    Param('frame_stride', 2, 'keep every n-th camera triple', 1, 1000),
    Param('keep_images', True, 'keep JPEG frames for the video'),
    Param('image_height', 128, 'bottom-pixel image height', 8, 4096),
    Param('jpeg_quality', 85, 'JPEG quality of kept frames', 10, 100),
)

LIVE_VIEW = table(
    Param('host', '127.0.0.1', 'WebSocket address to bind (another than loopback lets '
          'other machines watch: a warning is logged)'),
    Param('port', 8765, 'WebSocket port (0: any free port, logged)', 0, 65535),
    Param('image_height', 128, 'height H of the model input the bottom-pixel rows refer to',
          8, 4096),
    Param('max_rate_hz', 15.0, 'messages per channel and wall second (the newest one; '
          'every /diagnostics and event message); others are dropped in between (0: read '
          'every 10 ms)', 0.0, 1000.0, dynamic=True),
    Param('scan_from_rows', False, 'draw the scans from the bottom pixels (a graph without '
          'perception: the oracle simulator) instead of reading <cam>/scan'),
    Param('range_max', DEFAULT_RANGE_MAX_M, 'scan_from_rows: farthest range (m)', 0.1,
          1000.0),
    Param('scan_frame', 'base_link', 'scan_from_rows: frame of the scans'),
    Param('stamped', False, 'cmd_vel is geometry_msgs/TwistStamped'),
    Param('mcap', '', 'also write every channel to this MCAP file (must not exist)'),
)

ROUTE_MAP_FROM_PATH = table(
    Param('rate_hz', 20.0, 'most route maps a second (by odom stamps)', 0.1, 1000.0),
    Param('odom_timeout', 0.5, 'odom older than this (s) gives no route map', 0.01, 60.0),
    Param('plan_timeout', 0.0, 'a plan received longer ago than this (s) is stale (0: it '
          'holds until the next)', 0.0, 3600.0),
    Param('use_tf', True, 'look up the plan frame -> odom frame transform in tf at each '
          'update (when tf2_ros is importable and no fixed transform is given)'),
    Param('transform_from', '', 'frame of a plan not in the odom frame (a fixed transform, '
          'without tf; it wins over tf)'),
    Param('transform_to', '', 'the odom frame it is moved into'),
    *(Param(f'transform_{k}', 0.0, f'{k} of the pose of transform_from in transform_to '
            f'({u})', -1e7, 1e7) for k, u in (('x', 'm'), ('y', 'm'), ('yaw', 'rad'))),
)

RIG_TF = table(
    Param('rig_file', '', 'rig YAML (docs/rig.md); empty = the shipped config/rig_sim.yaml'),
    Param('width', 160, 'model input width (px)', 8, 4096),
    Param('height', 128, 'model input height (px)', 8, 4096),
)

# console-script name -> its table
TABLES: dict[str, Table] = {
    'camera_ingest': CAMERA_INGEST,
    'route_map_from_path': ROUTE_MAP_FROM_PATH,
    'rig_tf': RIG_TF,
    'perception': PERCEPTION,
    'route_command': ROUTE_COMMAND,
    'indicator_fusion': INDICATOR_FUSION,
    'drive_controller': DRIVE_CONTROLLER,
    'e2e_policy': E2E_POLICY,
    'sim_vehicle': SIM_VEHICLE,
    'demo_recorder': DEMO_RECORDER,
    'live_view': LIVE_VIEW,
}
