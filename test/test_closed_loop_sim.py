"""A short closed loop in the simulator over DDS: sim_vehicle (lock-stepped) -> the exact
labels in the perception topics' layouts (an oracle standing in for the networks) ->
indicator_fusion -> drive_controller -> cmd_vel -> sim_vehicle. Proves the graph drives:
the robot keeps its lane for 20 s of simulated time without an intervention."""
from __future__ import annotations

import json

import pytest
from conftest import NodeProcess

from multicam_drive import graph

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]

GT = ['-r', 'center/bottom_pixels:=center/gt/bottom_pixels',
      '-r', 'left/bottom_pixels:=left/gt/bottom_pixels',
      '-r', 'right/bottom_pixels:=right/gt/bottom_pixels',
      '-r', 'center/steering:=center/gt/steering',
      '-r', 'left/intersection:=left/gt/intersection',
      '-r', 'right/intersection:=right/gt/intersection', '-r', 'command:=gt/command']


def test_oracle_closed_loop_keeps_lane(tmp_path):
    metrics = tmp_path / 'metrics.jsonl'
    fusion = NodeProcess('indicator_fusion', ['--ros-args', '-p', 'use_sim_time:=true', *GT],
                         tmp_path / 'fusion.log')
    ctrl = NodeProcess('drive_controller', ['--ros-args', '-p', 'use_sim_time:=true',
                                            '-p', 'start_enabled:=true'],
                       tmp_path / 'controller.log')
    # held until fusion and the controller are matched, as the demo and evaluate graphs start
    # (graph.wait_params): on a loaded machine late discovery otherwise costs the loop its
    # first metres (14.5 m driven instead of 15.8-16.1), below the bound
    wait = graph.wait_params(graph.sim_watch('ours', True, 'with_map', recorder=False), 2)
    sim = NodeProcess('sim_vehicle', ['--ros-args', '-p', 'scenario:=simple', '-p', 'seed:=0',
                                      '-p', 'duration:=20.0',
                                      *(a for k, v in wait.items() for a in ('-p', f'{k}:={v}')),
                                      '-p', f'metrics_path:={metrics}'], tmp_path / 'sim.log')
    try:
        sim.proc.wait(180)
    finally:
        for p in (sim, fusion, ctrl):
            p.stop()
    assert sim.proc.returncode == 0, sim.output()
    m = json.loads(metrics.read_text().splitlines()[-1])
    assert m['driving_time_s'] == pytest.approx(20.0, abs=0.06)
    assert m['interventions'] == 0, m
    assert m['driving_length_m'] > 15.0, m          # v_max 1 m/s, less while slowing
    assert m['centerline_deviation_m'] < 0.2, m


def test_sim_holds_its_first_frame_until_subscribers_match(ros_node, start_node):
    """wait_subscribers:=1 -> nothing is published (and nothing steps, even on the watchdog)
    until every camera, odom and clock publisher is matched; then the first frame (t = 0)
    arrives, not a later one."""
    from conftest import spin_until
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image

    from multicam_drive.drive_nodes.qos import QUEUED_QOS, SENSOR_QOS

    sim = start_node('sim_vehicle', '--ros-args', '-p', 'scenario:=simple', '-p', 'seed:=0',
                     '-p', 'lockstep_timeout:=0.05', '-p', 'wait_subscribers:=1')
    assert spin_until(ros_node, lambda: ros_node.count_publishers('/center/image_raw') > 0,
                      60), sim.output()
    spin_until(ros_node, lambda: False, 1.0)   # 20 watchdog periods: a free sim would step
    assert sim.alive() and 'waiting for subscribers (have/want)' in sim.output(), sim.output()
    assert '/center/image_raw=0/1' in sim.output(), sim.output()
    subs = [ros_node.create_subscription(Image, f'/{c}/image_raw', lambda m: None, SENSOR_QOS)
            for c in ('left', 'right')]
    subs += [ros_node.create_subscription(Odometry, '/odom', lambda m: None, 10),
             ros_node.create_subscription(Clock, '/clock', lambda m: None, QUEUED_QOS)]
    spin_until(ros_node, lambda: False, 1.0)   # the center camera is still unmatched
    stamps = []
    ros_node.create_subscription(Image, '/center/image_raw',
                                 lambda m: stamps.append(_stamp(m)), SENSOR_QOS)
    assert spin_until(ros_node, lambda: len(stamps) >= 3, 60), sim.output()
    assert stamps[0] == 0, stamps                  # the held frame, not the 20th step
    assert stamps[1] == 50_000_000, stamps         # then one dt per zero-command step


def test_wait_topics_narrows_the_hold_to_the_topics_a_graph_reads(ros_node, start_node):
    """A center-camera graph: wait_topics center/image_raw,/clock releases the first frame
    with the side cameras and odom unsubscribed; an unknown topic is one error line, exit 2."""
    from conftest import spin_until
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image

    from multicam_drive.drive_nodes.qos import QUEUED_QOS, SENSOR_QOS

    _refused(start_node, 'center/image_raw,no/such/topic', "publishes no ['/no/such/topic']")
    sim = _held_sim(start_node, 'center/image_raw,/clock')
    stamps = []
    ros_node.create_subscription(Clock, '/clock', lambda m: None, QUEUED_QOS)
    ros_node.create_subscription(Image, '/center/image_raw',
                                 lambda m: stamps.append(_stamp(m)), SENSOR_QOS)
    assert spin_until(ros_node, lambda: len(stamps) >= 2, 60), sim.output()
    assert stamps[:2] == [0, 50_000_000], stamps


def test_wait_topics_counts_hold_until_each_topic_has_its_readers(ros_node, start_node):
    """wait_topics center/image_raw=2,/clock: one reader of the center camera (a recorder
    that started first) does not release the first frame; the second does, and it is the
    frame at t = 0. A count that is not a number is one error line, exit 2."""
    from conftest import spin_until
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image

    from multicam_drive.drive_nodes.qos import QUEUED_QOS, SENSOR_QOS

    _refused(start_node, 'center/image_raw=two',
             "'center/image_raw=two' is not TOPIC or TOPIC=N")
    sim = _held_sim(start_node, 'center/image_raw=2,/clock')
    first, second = [], []
    ros_node.create_subscription(Clock, '/clock', lambda m: None, QUEUED_QOS)
    ros_node.create_subscription(Image, '/center/image_raw',
                                 lambda m: first.append(_stamp(m)), SENSOR_QOS)
    assert spin_until(ros_node, lambda: '/center/image_raw=1/2' in sim.output(), 60), \
        sim.output()
    spin_until(ros_node, lambda: False, 1.0)    # 20 watchdog periods: a free sim would step
    assert first == [], first
    ros_node.create_subscription(Image, '/center/image_raw',
                                 lambda m: second.append(_stamp(m)), SENSOR_QOS)
    assert spin_until(ros_node, lambda: len(first) >= 2 and len(second) >= 2, 60), \
        sim.output()
    assert first[:2] == [0, 50_000_000] and second[:2] == [0, 50_000_000], (first, second)


def _stamp(m) -> int:
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def _refused(start_node, wait_topics: str, message: str) -> None:
    """sim_vehicle with this wait_topics exits 2 with ``message`` and no traceback."""
    bad = start_node('sim_vehicle', '--ros-args', '-p', 'wait_subscribers:=1',
                     '-p', f'wait_topics:={wait_topics}')
    assert bad.proc.wait(60) == 2, bad.output()
    assert message in bad.output(), bad.output()
    assert 'Traceback' not in bad.output(), bad.output()


def _held_sim(start_node, wait_topics: str):
    """A fast lock-stepped sim_vehicle (20 watchdog steps a second) held on wait_topics."""
    return start_node('sim_vehicle', '--ros-args', '-p', 'scenario:=simple', '-p', 'seed:=0',
                      '-p', 'lockstep_timeout:=0.05', '-p', 'wait_subscribers:=1',
                      '-p', f'wait_topics:={wait_topics}')
