"""Replay testing: record the camera topics of a live simulator run, replay the bag through
fresh nodes, and compare the cmd_vel streams frame by frame.

Live run: sim_vehicle (lockstep, simple scenario, 6 s of sim time) -> perception (role all)
-> indicator_fusion -> drive_controller -> cmd_vel -> sim_vehicle, all on sim time, while
``multicam-drive bag record`` records ``/left|center|right/image_raw``, ``/clock`` and
``/odom``. Replay: ``multicam-drive bag play`` of that bag (the recorded ``/clock`` drives the
nodes' sim time) into a fresh perception + fusion + controller; no simulator. The bag is
played on its sim-time schedule (:func:`on_sim_time`, what ``ros2 bag record
--use-sim-time`` records) at REPLAY_RATE, 7 frames a second of wall time: the recorder
stamps arrival on the wall clock, and a loaded machine delivers a lock-stepped run's frames
to it in bursts (120 frames within 1.0 s of a 3.8 s run), which a replay at any rate plays
as bursts; perception keeps only the newest frame of each camera, so a burst loses frames.
Fusion matches stamps exactly (``stamp_tolerance:=0``: the default 0.05 s equals the frame
period, so a center frame can be fused with the previous side frame while the side's own
frame is still in flight).

The perception model is a small hand-built ONNX graph (:func:`build_free_space_model`), not
the seeded random network of ``helpers.models_fixture`` (whose outputs are the same for every sim
image, so every command would be the same) and not trained weights (the test must not
depend on them): per column, the bottom pixel is the top of the unbroken run of grey
(low-saturation, i.e. ground) pixels above the image's bottom edge; steering is
tanh(gain * (free space in the left half - right half)); P(intersection) grows with the mean
free space. Its outputs follow the images, so the commands vary as the robot drives.

Matching: a probe logs ``indicators`` (header stamp = the source frame's stamp) and
``cmd_vel`` in arrival order, and keeps each frame's indicators and center steering by stamp.
The controller answers each indicators message at once with Algorithm 1 on it and the newest
center steering it has; arrival order across topics is not reliable (the probe may see an
answer before its indicators), so :func:`helpers.replay.attribute` gives each command
to the nearby frame whose Algorithm 1 command (with a steering frame within 3 frames, the
frame's own first) it equals. Start-up and watchdog zeros, and a rate-limited command right
after one, explain no frame and answer none.

What must hold (the assertions): >= 100 of the 120 live steps answered; >= 90 % of the live
answers matched by frame stamp in the replay; for every matched frame the same center
steering and, unless fusion fused another odometry sample, all the same indicators; every
matched frame with the same inputs (same odometry sample, same steering frame used by the
controller; >= 50 % of them) has the same command within TOL; the compared angular.z varies
(std > 0.02 rad/s, range > 0.1 rad/s) and the robot drives (linear.x > 0.3 m/s); the live
stream one frame off is rejected (negative control).

Two inputs are timing, not data, and the frames where they differ are counted and left
out: (1) the controller's center steering is the newest it received, which is the previous
frame's when it handles a frame's indicators before that frame's steering (a few frames per
run); (2) fusion fuses the newest odometry, and the simulator publishes odom after the
images, so in the replay (perception is fast) fusion may fuse frame k before odom k arrives
(about 10-20 frames per run, mostly while the robot accelerates). Frames after one that
only one run fused are left out as well, until the two runs' indicators agree again: fusion
carries state from frame to frame (the rise cap on min(Wc), the held avoid side).

Tolerance: TOL = 1e-9 (m/s, rad/s, and indicator units). Same inputs -> the same numbers up
to float64 round-off: the replay gives perception the recorded image bytes, ONNX Runtime runs
one thread on the same machine, fusion and Algorithm 1 are float64 arithmetic on the same
values, and Twist carries float64 exactly. The controller's rate limits are set far above
anything one 0.05 s step needs (max_accel 20 m/s^2 -> 1 m/s per step >= v_max;
max_yaw_accel 100 rad/s^2 -> 5 rad/s per step), so a command equals Algorithm 1's target and
does not depend on the time between commands; the limiter still computes it as
``previous + (target - previous)``, which differs from the target by round-off that depends
on the previous command (observed: 0 m/s and <= 7e-18 rad/s). Any real input difference
moves the command by far more than TOL (one frame's change in angular.z is typically 1e-3 to
1e-1 rad/s; the negative control asserts > 1e-4).
"""
from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import matched, spin_until

from helpers.replay import (
    CMD,
    IND,
    Answer,
    after_a_gap,
    attribute,
    compare,
    expected_command,
    shifted,
)
from multicam_drive.bags.rosbag2 import bag_info
from multicam_drive.core.controller import ControllerParams, ShaperParams
from multicam_drive.core.indicators import Indicators

TOL = 1e-9
SIM_DURATION_S = 6.0            # 120 lockstep steps of 0.05 s
REPLAY_RATE = 0.35             # of sim time: 7 of the 20 Hz frames a second
RECORDED = ('/left/image_raw', '/center/image_raw', '/right/image_raw', '/clock', '/odom')
SIM_TIME = ('-p', 'use_sim_time:=true')
# rate limits far above one step's change: commands equal Algorithm 1's target
CONTROLLER_ARGS = ('--ros-args', *SIM_TIME, '-p', 'start_enabled:=true',
                   '-p', 'max_accel:=20.0', '-p', 'max_decel:=50.0',
                   '-p', 'max_yaw_accel:=100.0')
FUSION_ARGS = ('--ros-args', *SIM_TIME, '-p', 'stamp_tolerance:=0.0', '-p', 'sync_wait:=0.5')
CONTROLLER_PARAMS = ControllerParams()                 # the nodes' defaults (sigma, m_eps)
SHAPER = ShaperParams(max_accel=20.0, max_decel=50.0, max_yaw_accel=100.0)
STEER_WINDOW_NS = 150_000_000                           # +- 3 frames


def build_free_space_model(path: Path, height: int = 128, width: int = 160,
                           sat_thresh: float = 12.0, steer_gain: float = 8.0) -> Path:
    """Write a perception ONNX model (the runtime's contract: ``images`` uint8 (N, H, W, 3)
    -> ``bottom_rows``, ``bottom_confidence`` (N, W), ``steering``, ``p_intersection`` (N,))
    that finds grey ground from the bottom edge up; see the module docstring."""
    import onnx
    from onnx import TensorProto as T
    from onnx import helper as h

    def const(name, value, dtype=T.FLOAT):
        arr = np.asarray(value)
        return h.make_node('Constant', [], [name], value=h.make_tensor(
            f'{name}_value', dtype, arr.shape, arr.ravel().tolist()))

    nodes = [
        const('axis_c', [3], T.INT64), const('axis_1', [1], T.INT64),
        const('axis_row', 1, T.INT64), const('zero', 0.0), const('one', 1.0),
        h.make_node('Cast', ['images'], ['x'], to=T.FLOAT),
        h.make_node('ReduceMax', ['x', 'axis_c'], ['cmax'], keepdims=0),
        h.make_node('ReduceMin', ['x', 'axis_c'], ['cmin'], keepdims=0),
        h.make_node('Sub', ['cmax', 'cmin'], ['saturation']),              # (N, H, W)
        const('sat_thresh', sat_thresh),
        h.make_node('Greater', ['saturation', 'sat_thresh'], ['not_ground_b']),
        h.make_node('Cast', ['not_ground_b'], ['not_ground'], to=T.FLOAT),
        # rows below (and at) r with no non-ground pixel = unbroken ground run from the bottom
        h.make_node('CumSum', ['not_ground', 'axis_row'], ['blocked'], reverse=1),
        h.make_node('Equal', ['blocked', 'zero'], ['run_b']),
        h.make_node('Cast', ['run_b'], ['run_px'], to=T.FLOAT),
        h.make_node('ReduceSum', ['run_px', 'axis_1'], ['run'], keepdims=0),  # (N, W)
        const('H', float(height)), const('lo', float(height // 4)),
        const('hi', float(height - 1)),
        h.make_node('Sub', ['H', 'run'], ['top_of_run']),
        h.make_node('Clip', ['top_of_run', 'lo', 'hi'], ['bottom_rows']),
        h.make_node('Mul', ['bottom_rows', 'zero'], ['zeros']),
        h.make_node('Add', ['zeros', 'one'], ['bottom_confidence']),
        const('c0', [0], T.INT64), const('cmid', [width // 2], T.INT64),
        const('cend', [width], T.INT64),
        h.make_node('Slice', ['run', 'c0', 'cmid', 'axis_1'], ['run_left']),
        h.make_node('Slice', ['run', 'cmid', 'cend', 'axis_1'], ['run_right']),
        h.make_node('ReduceMean', ['run_left', 'axis_1'], ['free_left'], keepdims=0),
        h.make_node('ReduceMean', ['run_right', 'axis_1'], ['free_right'], keepdims=0),
        h.make_node('Sub', ['free_left', 'free_right'], ['free_diff']),
        const('steer_gain', steer_gain / height),
        h.make_node('Mul', ['free_diff', 'steer_gain'], ['steer_pre']),
        h.make_node('Tanh', ['steer_pre'], ['steering']),
        h.make_node('ReduceMean', ['run', 'axis_1'], ['free_mean'], keepdims=0),
        const('int_gain', 12.0 / height), const('int_bias', -12.0 * 0.45),
        h.make_node('Mul', ['free_mean', 'int_gain'], ['int_a']),
        h.make_node('Add', ['int_a', 'int_bias'], ['int_b']),
        h.make_node('Sigmoid', ['int_b'], ['p_intersection']),
    ]
    graph = h.make_graph(
        nodes, 'free_space_test_perception',
        [h.make_tensor_value_info('images', T.UINT8, ['N', height, width, 3])],
        [h.make_tensor_value_info('bottom_rows', T.FLOAT, ['N', width]),
         h.make_tensor_value_info('bottom_confidence', T.FLOAT, ['N', width]),
         h.make_tensor_value_info('steering', T.FLOAT, ['N']),
         h.make_tensor_value_info('p_intersection', T.FLOAT, ['N'])])
    model = h.make_model(graph, opset_imports=[h.make_opsetid('', 18)])
    model.ir_version = 8
    model.metadata_props.add(key='kind', value='perception')
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


# --------------------------------------------------------------------------- pure parts


def _ind(lc: float, l_l: float = 1.0, l_r: float = 1.0) -> Indicators:
    """Indicators that take the keep branch: v = Lc * v_max, w = s_p * L_side * yaw rate."""
    return Indicators(Lc=lc, L_l=l_l, L_r=l_r, G_l=0.0, G_r=0.0, Mc=1.0, M_l=0.0, M_r=0.0,
                      mean_Wc=0.5, min_Wc=0.5, mean_W2_l=0.5, mean_W2_r=0.5, mean_W3_l=0.5,
                      mean_W3_r=0.5,
                      min_W1_l=0.5, min_W1_r=0.5, theta_l=1.0, theta_r=-1.0, speed=1.0,
                      center_only=False)


def test_attribute_finds_each_frames_answer_by_value():
    shaper = ShaperParams(v_max=1.0, max_yaw_rate=1.5)
    ms = 1_000_000
    inds = {100 * ms: _ind(0.9), 150 * ms: _ind(0.8, l_l=0.5), 200 * ms: _ind(0.7),
            250 * ms: _ind(0.6), 300 * ms: _ind(0.5)}
    steer = {100 * ms: 0.2, 150 * ms: 0.4, 200 * ms: -0.2, 250 * ms: 0.1, 300 * ms: 0.3}
    exp = {k: expected_command(inds[k], steer[k], CONTROLLER_PARAMS, shaper) for k in inds}
    assert exp[150 * ms] == pytest.approx((0.8, 0.4 * 0.5 * 1.5))
    stale_200 = expected_command(inds[200 * ms], steer[150 * ms], CONTROLLER_PARAMS, shaper)
    events = [(CMD, 0.0, 0.0),                                   # start-up zero: no frame
              (IND, 100 * ms), (CMD, *exp[100 * ms]),
              (CMD, *exp[150 * ms]), (IND, 150 * ms),            # answer before its frame
              (IND, 200 * ms), (CMD, *stale_200),                # made with frame 150's s_p
              (CMD, 0.0, 0.0),                                   # watchdog zero
              (IND, 250 * ms), (CMD, 0.3, 0.0),                  # rate-limited: explains none
              (IND, 300 * ms), (CMD, *exp[300 * ms])]
    got = attribute(events, inds, steer, CONTROLLER_PARAMS, shaper, 1e-9)
    assert got == {100 * ms: Answer(*exp[100 * ms], 100 * ms),
                   150 * ms: Answer(*exp[150 * ms], 150 * ms),
                   200 * ms: Answer(*stale_200, 150 * ms),
                   300 * ms: Answer(*exp[300 * ms], 300 * ms)}
    with pytest.raises(ValueError, match='unknown event kind'):
        attribute([('twist', 1.0, 2.0)], inds, steer, CONTROLLER_PARAMS, shaper, 1e-9)


def test_compare_matches_by_stamp_and_applies_the_tolerance():
    live = {1: (0.5, 0.1), 2: (0.5, 0.2), 3: (0.5, 0.3), 4: (0.5, 0.4)}
    replay = {2: (0.5, 0.2 + 5e-10), 3: (0.5, 0.3 + 2e-9), 4: (0.5, 0.4), 9: (0.0, 0.0)}
    c = compare(live, replay, 1e-9)
    assert (c.live_frames, c.replay_frames, c.matched) == (4, 4, 3)
    assert c.match_fraction == pytest.approx(0.75)
    assert c.max_abs_diff_v == 0.0 and c.max_abs_diff_w == pytest.approx(2e-9, rel=1e-3)
    assert [m[0] for m in c.mismatches] == [3] and not c.ok
    c2 = compare(live, replay, 1e-9, exclude={3})
    assert c2.ok and c2.matched == 2 and c2.match_fraction == pytest.approx(0.5)
    assert compare(live, shifted(live), 1e-9).mismatches  # one frame off: rejected
    assert shifted(live) == {2: (0.5, 0.1), 3: (0.5, 0.2), 4: (0.5, 0.3)}
    with pytest.raises(ValueError):
        compare(live, replay, -1.0)


def test_after_a_gap_marks_frames_until_the_runs_agree_again():
    ms = 1_000_000
    live = {k * 50 * ms: _ind(0.5 + 0.01 * k) for k in range(8)}
    replay = {k: v for k, v in live.items() if k != 2 * 50 * ms}    # frame 2 lost
    replay[3 * 50 * ms] = _ind(0.9)                                # then two frames differ
    replay[4 * 50 * ms] = _ind(0.8)
    replay[7 * 50 * ms] = _ind(0.1)                                # no gap before: a bug
    assert after_a_gap(live, replay, 1e-9) == {3 * 50 * ms, 4 * 50 * ms}
    assert after_a_gap(live, live, 1e-9) == set()


def test_free_space_model_follows_the_image(tmp_path):
    from multicam_drive.models.runtime import PerceptionRuntime

    rt = PerceptionRuntime(build_free_space_model(tmp_path / 'fs.onnx'))
    img = np.zeros((2, 128, 160, 3), np.uint8)
    img[:] = (200, 40, 40)                      # saturated: no ground anywhere
    img[0, 64:, :] = 90                         # image 0: grey ground up to row 64
    img[1, 96:, :] = 90                         # image 1: ground up to row 96 ...
    img[1, 40:, :40] = 90                       # ... and up to row 40 on the far left
    out = rt.infer(img)
    assert np.all(out.bottom_rows[0] == 64)
    assert np.all(out.bottom_rows[1, :40] == 40) and np.all(out.bottom_rows[1, 40:] == 96)
    assert out.steering[0] == pytest.approx(0.0, abs=1e-6)
    assert out.steering[1] > 0.3                 # more free space on the left: turn left
    assert out.p_intersection[0] > out.p_intersection[1]
    blank = rt.infer(np.full((1, 128, 160, 3), (200, 40, 40), np.uint8))
    assert np.all(blank.bottom_rows == 127)      # clipped at H - 1


# --------------------------------------------------------------------------- over DDS


class Probe:
    """indicators and cmd_vel in arrival order (indicators subscribed first, so a frame's
    indicators and its answer that arrive in one spin are handled in that order), plus each
    frame's indicators values and center steering by stamp."""

    def __init__(self, node):
        from geometry_msgs.msg import Twist
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.node = node
        self.reset()
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.subs = [node.create_subscription(JointState, '/indicators', self._on_ind, qos),
                     node.create_subscription(Twist, '/cmd_vel', self._on_cmd, qos),
                     node.create_subscription(JointState, '/center/steering', self._on_steer,
                                              qos)]

    def reset(self) -> None:
        self.events: list[tuple] = []
        self.indicators: dict[int, object] = {}
        self.holds: dict[int, str | None] = {}
        self.steering: dict[int, float] = {}

    def _on_ind(self, msg) -> None:
        from multicam_drive.core.controller import hold_of
        from multicam_drive.msg_bridges.results import msg_to_indicators

        stamp, ind, dec = msg_to_indicators(msg)
        self.events.append((IND, stamp.ns))
        self.indicators.setdefault(stamp.ns, ind)
        self.holds.setdefault(stamp.ns, hold_of(dec))

    def _on_cmd(self, msg) -> None:
        self.events.append((CMD, msg.linear.x, msg.angular.z))

    def _on_steer(self, msg) -> None:
        from multicam_drive.msg_bridges.results import msg_to_steering

        stamp, s = msg_to_steering(msg)
        self.steering.setdefault(stamp.ns, s)

    def matched(self) -> bool:
        return matched(*self.subs)

    def snapshot(self) -> tuple[list, dict, dict, dict]:
        return list(self.events), dict(self.indicators), dict(self.steering), dict(self.holds)


def _start_pipeline(start_node, model: Path) -> list:
    perception = start_node('perception', '--ros-args', *SIM_TIME, '-p', 'role:=all',
                            '-p', f'model:={model}', '-p', 'threads:=1',
                            *[a for c in ('left', 'center', 'right')
                              for a in ('-r', f'{c}/image:={c}/image_raw')])
    fusion = start_node('indicator_fusion', *FUSION_ARGS)
    controller = start_node('drive_controller', *CONTROLLER_ARGS)
    return [perception, fusion, controller]


def _wait_ready(node, probe: Probe, procs: list, timeout: float = 60.0) -> None:
    """Every node up (model loaded: perception subscribes only after), each one reading
    /clock (they run on sim time: a node whose /clock reader is not there yet when the bag
    starts answers nothing until it is), and the probe matched."""
    def ready() -> bool:
        return (node.count_subscribers('/clock') >= len(procs)
                and node.count_subscribers('/center/image_raw') >= 1
                and node.count_subscribers('/center/bottom_pixels') >= 1
                and node.count_subscribers('/indicators') >= 2     # controller + probe
                and probe.matched())

    ok = spin_until(node, ready, timeout)
    assert ok, '\n'.join(p.output()[-2000:] for p in procs)
    for p in procs:
        assert p.alive(), p.output()[-2000:]


def on_sim_time(bag: Path, out: Path) -> Path:
    """A copy of ``bag`` whose messages are timed by the sim time they carry (an image's or
    odometry's header stamp, a /clock value) instead of their arrival at the recorder; the
    bytes and the offered QoS are the recorded ones."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image

    from multicam_drive.bags.rosbag2 import iter_messages, open_reader, write_bag

    classes = {'sensor_msgs/msg/Image': Image, 'nav_msgs/msg/Odometry': Odometry,
               'rosgraph_msgs/msg/Clock': Clock}
    reader = open_reader(bag)
    try:
        conns = list(reader.connections)
        types = {c.topic: c.msgtype for c in conns}
        qos = {c.topic: c.ext.offered_qos_profiles for c in conns}
        msgs = []
        for topic, _, data in iter_messages(reader, conns):
            m = deserialize_message(data, classes[types[topic]])
            t = m.clock if types[topic] == 'rosgraph_msgs/msg/Clock' else m.header.stamp
            msgs.append((topic, types[topic], t.sec * 1_000_000_000 + t.nanosec, data))
    finally:
        reader.close()
    msgs.sort(key=lambda m: m[2])       # stable: the recorded order within one sim time
    write_bag(out, msgs, 'mcap', qos=qos)
    return out


def _settle(node, probe: Probe, quiet: float = 0.5, timeout: float = 5.0) -> None:
    """Spin until nothing has reached the probe for ``quiet`` s (``timeout`` at most). Once
    the simulator or the player has ended, nothing new is sent (on a clock that stands
    still an enabled controller with fresh input stays silent), so this waits for what is
    still on its way, as long as that takes on a loaded machine."""
    seen = [len(probe.events), len(probe.steering), time.monotonic()]

    def quiet_now() -> bool:
        now = (len(probe.events), len(probe.steering))
        if now != tuple(seen[:2]):
            seen[:] = [*now, time.monotonic()]
        return time.monotonic() - seen[2] >= quiet

    spin_until(node, quiet_now, timeout)


def _stop(procs: list) -> None:
    for p in procs:
        p.stop(signal.SIGINT)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_replayed_bag_gives_the_live_commands(tmp_path, ros_node, start_node):
    from geometry_msgs.msg import Twist

    model = build_free_space_model(tmp_path / 'free_space.onnx')
    bag = tmp_path / 'live_bag'
    probe = Probe(ros_node)

    # ---- live run: the simulator in the loop, the camera topics recorded
    live_nodes = _start_pipeline(start_node, model)
    _wait_ready(ros_node, probe, live_nodes)
    recorder = start_node('multicam-drive', 'bag', 'record', '--out', str(bag), *RECORDED)
    # the simulator holds its first frame until perception and the recorder are matched on
    # every camera (wait_subscribers), then waits for a cmd_vel (lockstep); the probe also
    # sends one zero once the recorder subscribes to every recorded topic
    sim = start_node('sim_vehicle', '--ros-args', '-p', 'seed:=0', '-p', 'scenario:=simple',
                     '-p', f'duration:={SIM_DURATION_S}', '-p', 'mode:=lockstep',
                     '-p', 'exit_on_done:=true', '-p', 'lockstep_timeout:=5.0',
                     '-p', 'wait_subscribers:=2')
    kick = ros_node.create_publisher(Twist, '/cmd_vel', 1)
    subscribers = {'/left/image_raw': 2, '/center/image_raw': 2, '/right/image_raw': 2,
                   '/clock': 4, '/odom': 2}      # /clock: the 3 nodes on sim time + recorder
    assert spin_until(ros_node, lambda: kick.get_subscription_count() > 0 and all(
        ros_node.count_subscribers(t) >= n for t, n in subscribers.items()), 60), (
        {t: ros_node.count_subscribers(t) for t in subscribers}, recorder.output()[-2000:])
    spin_until(ros_node, lambda: False, 0.5)            # the recorder's side of discovery
    t0 = time.monotonic()
    kick.publish(Twist())
    assert spin_until(ros_node, lambda: not sim.alive(), 150), sim.output()[-3000:]
    live_wall = time.monotonic() - t0
    assert sim.proc.returncode == 0, sim.output()[-3000:]
    _settle(ros_node, probe)                            # what is in flight, into the probe
    assert recorder.stop(signal.SIGINT, timeout=20) == 0, recorder.output()[-3000:]
    _stop(live_nodes)
    live_events, live_ind, live_steer, live_holds = probe.snapshot()

    info = bag_info(bag)
    counts = {t.name: t.count for t in info.topics}
    assert set(counts) == set(RECORDED), counts
    # 120 observations (t = 0 .. 5.95 s; the step that reaches 6 s ends the episode), none
    # published before the recorder matched; allow two lost to a pathological machine
    for cam in RECORDED[:3]:
        assert 118 <= counts[cam] <= 120, counts

    # ---- replay: the bag into fresh nodes (no simulator), sim time from the recorded /clock
    probe.reset()
    replay_nodes = _start_pipeline(start_node, model)
    _wait_ready(ros_node, probe, replay_nodes)
    t1 = time.monotonic()
    # every node on sim time must read the bag's /clock from its first message: a
    # controller whose clock stands still answers zeros, and one matched /clock reader
    # says nothing of the others
    paced = on_sim_time(bag, tmp_path / 'sim_time_bag')
    player = start_node('multicam-drive', 'bag', 'play', str(paced), '--rate', str(REPLAY_RATE),
                        '--wait', '30', '--delay', '1.0',
                        '--subscribers', f'/clock={len(replay_nodes)}')
    assert spin_until(ros_node, lambda: not player.alive(), 150), player.output()[-3000:]
    replay_wall = time.monotonic() - t1
    assert player.proc.returncode == 0, player.output()[-3000:]
    assert f'played {info.message_count} messages' in player.output(), player.output()
    _settle(ros_node, probe)                            # the last frames through the nodes
    _stop(replay_nodes)
    replay_events, rep_ind, rep_steer, rep_holds = probe.snapshot()

    # ---- compare frame by frame
    runs = {name: attribute(ev, inds, steers, CONTROLLER_PARAMS, SHAPER, TOL, holds=holds)
            for name, (ev, inds, steers, holds) in (
                ('live', (live_events, live_ind, live_steer, live_holds)),
                ('replay', (replay_events, rep_ind, rep_steer, rep_holds)))}
    live, replay = runs['live'], runs['replay']
    frames = sorted(set(live) & set(replay))
    report = {'live_indicators': len(live_ind), 'live_answers': len(live),
              'replay_answers': len(replay), 'matched': len(frames),
              'live_wall_s': round(live_wall, 1), 'replay_wall_s': round(replay_wall, 1),
              'unanswered_live_s': sorted(k / 1e9 for k in set(live_ind) - set(live)),
              'missing_in_replay_s': sorted(k / 1e9 for k in set(live) - set(replay))}
    print(report)                                # shown with a failure below
    assert len(live) >= 100, report            # nearly every one of the 120 steps answered
    assert len(frames) >= 0.9 * len(live), report
    # perception: the same frames give the same steering; fusion: the same indicators, unless
    # it fused another odometry sample (the one stamped with the frame had not come yet), or
    # other side-camera results (under load a side frame can miss its center frame: after
    # sync_wait fusion takes the nearest), or the frame follows one that only one run fused
    # (fusion's frame-to-frame state, helpers.replay.after_a_gap); else the center camera's
    # own values never differ
    odom_differs, side_differs = set(), set()
    history_differs = after_a_gap(live_ind, rep_ind, TOL) & set(frames)
    for k in frames:
        assert abs(live_steer[k] - rep_steer[k]) <= TOL, (k, live_steer[k], rep_steer[k])
        a, b = live_ind[k].as_dict(), rep_ind[k].as_dict()
        differ = {f: (a[f], b[f]) for f in a if abs(a[f] - b[f]) > TOL}
        if 'speed' in differ:
            odom_differs.add(k)
            continue
        if k in history_differs:
            continue
        assert not [f for f in differ if not f.endswith(('_l', '_r', 'center_only'))], (
            k, differ)
        if differ:
            side_differs.add(k)
    report['odom_differs'] = len(odom_differs)
    report['side_differs'] = len(side_differs)
    # the avoid side a frame's decision holds comes from the frames before it too
    hold_differs = {k for k in frames if live_holds.get(k) != rep_holds.get(k)}
    report['history_differs'] = len(history_differs | hold_differs)
    steering_differs = {k for k in frames if live[k].steering_stamp != replay[k].steering_stamp}
    report['steering_frame_differs'] = len(steering_differs)
    for name, run in runs.items():
        report[f'{name}_own_frame_steering'] = sum(a.steering_stamp == k
                                                   for k, a in run.items())
    # same inputs: the same indicators (same odometry and side results, same history) and
    # the same center-steering frame
    same = [k for k in frames if k not in odom_differs | side_differs | steering_differs
            | history_differs | hold_differs]
    report['same_inputs'] = len(same)
    c = compare({k: (a.v, a.w) for k, a in live.items()},
                {k: (a.v, a.w) for k, a in replay.items()}, TOL,
                exclude=set(frames) - set(same))
    report.update(max_abs_diff_v=c.max_abs_diff_v, max_abs_diff_w=c.max_abs_diff_w,
                  mismatches=len(c.mismatches))
    print(report)
    assert c.matched == len(same) >= 0.5 * len(frames), report
    assert c.ok, (report, c.mismatches[:5])             # same inputs -> same commands
    # the compared stream is not trivially constant: the robot steers from the images
    w = np.array([live[k].w for k in same])
    v = np.array([live[k].v for k in same])
    assert w.std() > 0.02 and np.ptp(w) > 0.1, (w.std(), np.ptp(w))
    assert len(np.unique(np.round(w, 9))) > 0.5 * len(w)
    assert v.max() > 0.3                                 # it drives
    # negative control: the same commands one frame off are rejected by far more than TOL
    stream = {k: (a.v, a.w) for k, a in live.items()}
    off = compare(stream, shifted(stream), TOL)
    assert len(off.mismatches) > 0.5 * off.matched and off.max_abs_diff_w > 1e-4
