"""The running graph of ``multicam-drive soak`` (:mod:`multicam_drive.tools.soak` has the
rules, statistics and report): the robot graph fed by the simulator in real time, started,
killed and restarted through :class:`multicam_drive.graph.ProcessGroup`, and watched by one
rclpy node created before any process starts."""
from __future__ import annotations

import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

from multicam_drive import graph
from multicam_drive.graph.specs import CAMERAS, NodeSpec, RobotConfig
from multicam_drive.share import node_scripts_dir
from multicam_drive.tools import soak_rules as soak

NS = 1_000_000_000
#: the harness's view of each process's output (what its readers get), by process label
OUTPUTS = {**{f'{c}/camera_ingest': f'/{c}/image' for c in CAMERAS},
           'perception': '/center/bottom_pixels',
           **{f'{c}/perception': f'/{c}/bottom_pixels' for c in CAMERAS},
           'route_command': '/command', 'indicator_fusion': '/indicators',
           'drive_controller': '/cmd_vel'}
OUTPUT_TYPES = {'image': 'Image', 'bottom_pixels': 'Image', 'command': 'JointState',
                'indicators': 'JointState', 'cmd_vel': 'Twist'}
ENABLE_RETRY_S = 2.0
# steady state measured before a kill and after a recovery: the senders' counters are read
# between their 1 Hz /diagnostics samples, and over 5 s a rate made bursty by CPU load (the
# simulator slowed) comes out up to 30 % off with no sample lost
SETTLE_S = 10.0
RSS_PERIOD_S = 10.0
SCHED_PERIOD_S = 1.0     # run-queue waits and load average, for the stall causes


def robot_specs(work_dir: Path, variant: str, seed: int) -> list[NodeSpec]:
    """The robot graph (the shipped config/robot.yaml, remapped to the simulator's topics)
    and the simulator, in real time at 20 Hz. ``variant`` 'all': one perception (role all),
    as ``up`` starts it; 'per-camera': one perception per camera (role left|center|right)."""
    path = graph.config_path('robot.yaml')
    params = graph.load_params_file(path, graph.ROBOT_NODES).ros_params
    remaps = {f'{c}/camera_ingest': {'image_raw': f'/{c}/image_raw',
                                     'camera_info_raw': f'/{c}/camera_info'} for c in CAMERAS}
    remaps.update({'route_command': {'route_map': '/route_map'},
                   'indicator_fusion': {'odom': '/odom'},
                   'drive_controller': {'cmd_vel': '/cmd_vel', 'enable': '/enable',
                                        'estop': '/estop'}})
    cfg = RobotConfig(str(path), params, remaps)
    ros_file = graph.write_ros_params(cfg, work_dir)
    specs = []
    for s in graph.robot_graph(cfg, ros_file):
        if s.script != 'perception':
            specs.append(s)
            continue
        s.params['threads'] = 1          # the two shared cores of a small robot computer
        if variant == 'all':
            specs.append(s)
        else:
            specs += [NodeSpec(f'{c}/perception', 'perception', c, {'role': c, 'threads': 1},
                               [], [str(ros_file)]) for c in CAMERAS]
    specs.append(NodeSpec('sim_vehicle', 'sim_vehicle', '', {
        'seed': int(seed), 'scenario': 'complex', 'task': 'with_map', 'mode': 'realtime',
        'rate_hz': 20.0, 'episodes': 10000, 'exit_on_done': False, 'publish_clock': False}))
    return specs


def transport_env(transport: str) -> dict:
    """The ROS environment of the graph and of the harness: ``shipped`` leaves the package's
    profile selection to each node (drive_nodes.transport); ``fastdds-default`` sets the
    profile variable empty, which every node reads as "Fast DDS's defaults"."""
    env = graph.ros_env()
    if transport == 'fastdds-default':
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = ''
    elif transport.endswith('.xml'):
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(Path(transport).resolve())
    return env


class Harness:
    """The graph's processes and the one observer node (created before them)."""

    def __init__(self, variant: str, transport: str, seed: int, work_dir: str | None):
        self.work = Path(work_dir or tempfile.mkdtemp(prefix='multicam_drive_soak_'))
        self.work.mkdir(parents=True, exist_ok=True)
        self.env = transport_env(transport)
        self.transport = transport
        # the harness's own participant: the same domain, and the transport a node that
        # publishes no frames gets (what the controller's enable publisher and fusion's
        # readers would have)
        for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                  'FASTRTPS_DEFAULT_PROFILES_FILE'):
            if k in self.env:
                os.environ[k] = self.env[k]
        from multicam_drive.drive_nodes.transport import apply_profile
        apply_profile(os.environ, large_frames=False)
        self._enable_after, self._enables_sent, self._last_enable = float('inf'), 0, 0.0
        self._init_ros()
        self.specs = {s.name: s for s in robot_specs(self.work, variant, seed)}
        self.group = graph.ProcessGroup(self.work, self.env, node_scripts_dir())
        self.incarnation = {n: 0 for n in self.specs}
        self.started_at: dict[str, float] = {}
        self.killed: set[str] = set()
        # each process's own memory (soak_rules.memory_mb: RSS less the shared-memory pages
        # it maps, which the "RSS flat" rule leaves out)
        self.rss: dict[str, list[tuple[float, float]]] = {n: [] for n in self.specs}
        # the same samples per incarnation ("<process>#<n>"): a leak inside one process
        # shows apart from a restarted process's smaller start
        self.rss_by_run: dict[str, list[tuple[float, float]]] = {}
        # per incarnation: (t, VmRSS, RssShmem, size of the /dev/shm files mapped)
        self.shm_by_run: dict[str, list[tuple[float, float, float, float]]] = {}
        self._last_rss = 0.0
        for spec in self.specs.values():
            self._start(spec.name)

    # ------------------------------------------------------------ the observer node
    def _init_ros(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import Image, JointState
        from std_msgs.msg import Bool, String

        from multicam_drive.drive_nodes.qos import (
            COMMAND_QOS,
            DIAGNOSTICS_QOS,
            LATCHED_QOS,
            QUEUED_QOS,
            VIEW_QOS,
        )

        rclpy.init()
        self.node = rclpy.create_node(f'soak_observer_{os.getpid()}')
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.driving: list[float] = []           # send times of nonzero cmd_vel
        self.cmds = 0
        self.diags: dict[str, list[tuple[float, dict]]] = {}
        self.outputs: dict[str, list[float]] = {t: [] for t in set(OUTPUTS.values())}
        self.interventions = 0
        # what a stall's cause is read from (soak_rules.stall_context)
        self.cmd_log: list[tuple[float, bool]] = []
        self.sim_steps: list[float] = []
        self.events_log: list[tuple[float, str]] = []
        self.episode_ends: list[float] = []
        self.waits: dict[str, list[tuple[float, float]]] = {}
        self.load: list[tuple[float, float]] = []
        self._last_sched = 0.0
        types = {'Image': Image, 'JointState': JointState, 'Twist': Twist}
        n = self.node
        n.create_subscription(Twist, '/cmd_vel', self._on_cmd, COMMAND_QOS)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DIAGNOSTICS_QOS)
        n.create_subscription(String, '/events', self._on_events, QUEUED_QOS)
        # one odometry message per simulator step: its step rate
        n.create_subscription(Odometry, '/odom',
                              lambda _m, info: self.sim_steps.append(self._sent(info)),
                              QUEUED_QOS, raw=True)
        n.create_subscription(String, '/episode_metrics',
                              lambda _m, info: self.episode_ends.append(self._sent(info)),
                              LATCHED_QOS)
        for topic in self.outputs:
            if topic == '/cmd_vel':
                continue
            n.create_subscription(types[OUTPUT_TYPES[topic.rsplit('/', 1)[1]]], topic,
                                  self._output_cb(topic), VIEW_QOS, raw=True)
        self.enable_pub = n.create_publisher(Bool, '/enable', COMMAND_QOS)
        self._bool = Bool

    @staticmethod
    def _sent(info) -> float:
        return info['source_timestamp'] / NS

    def _on_cmd(self, msg, info) -> None:
        t = self._sent(info)
        self.cmds += 1
        self.outputs['/cmd_vel'].append(t)
        nonzero = msg.linear.x != 0.0 or msg.angular.z != 0.0
        self.cmd_log.append((t, nonzero))
        if nonzero:
            self.driving.append(t)

    def _on_diag(self, msg, info) -> None:
        t = self._sent(info)
        for s in msg.status:
            self.diags.setdefault(s.name, []).append((t, {kv.key: kv.value for kv in s.values}))

    def _on_events(self, msg, info) -> None:
        import json
        try:
            events = json.loads(msg.data).get('events', [])
        except ValueError:
            return
        self.events_log += [(self._sent(info), str(e)) for e in events]
        self.interventions += sum(str(e).startswith('intervention') for e in events)

    def _output_cb(self, topic: str):
        def cb(_msg, info) -> None:
            self.outputs[topic].append(self._sent(info))
        return cb

    # ------------------------------------------------------------ processes
    def _start(self, name: str) -> None:
        log = self.group.log_path(name)
        if log.exists():        # keep the killed incarnation's log
            log.rename(log.with_suffix(f'.{self.incarnation[name]}.log'))
        self.incarnation[name] += 1
        self.group.start(self.specs[name])
        self.started_at[name] = time.time()
        if name == 'drive_controller':
            self._enable_after = self.started_at[name]
            self._enables_sent = 0
            self._last_enable = 0.0

    def kill(self, name: str) -> float:
        proc = self.group.procs[name]
        t = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        return t

    def restart(self, name: str) -> float:
        self._start(name)
        return self.started_at[name]

    def dead(self) -> list[str]:
        return [n for n, p in self.group.procs.items() if p.poll() is not None]

    # ------------------------------------------------------------ spinning
    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)
            self._tick()

    def spin_until(self, pred, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            self.ex.spin_once(timeout_sec=0.01)
            self._tick()
        return pred()

    def _tick(self) -> None:
        now = time.time()
        self._enable_if_disabled(now)
        if now - self._last_sched >= SCHED_PERIOD_S:
            self._last_sched = now
            self.load.append((now, os.getloadavg()[0]))
            for name, proc in self.group.procs.items():
                if proc.poll() is None and (w := run_queue_wait_s(proc.pid)) is not None:
                    self.waits.setdefault(name, []).append((now, w))
        if now - self._last_rss >= RSS_PERIOD_S:
            self._last_rss = now
            for name, proc in self.group.procs.items():
                if proc.poll() is None and (m := memory_sample(proc.pid)) is not None:
                    run = f'{name}#{self.incarnation[name]}'
                    self.rss[name].append((now, m['own']))
                    self.rss_by_run.setdefault(run, []).append((now, m['own']))
                    self.shm_by_run.setdefault(run, []).append(
                        (now, m['rss'], m['shmem'], m['shm_mapped']))

    def _enable_if_disabled(self, now: float) -> None:
        """As a user would: ``enable`` once the (re)started controller reports itself
        disabled, again every ENABLE_RETRY_S while it still does."""
        last = self.last_diag('drive_controller', self._enable_after)
        if last is None or last.get('enabled') != '0':
            return
        if now - self._last_enable < ENABLE_RETRY_S:
            return
        self.enable_pub.publish(self._bool(data=True))
        self._last_enable = now
        self._enables_sent += 1

    def last_diag(self, process: str, since: float) -> dict | None:
        pts = self.diags.get(soak.diag_name(process), [])
        return pts[-1][1] if pts and pts[-1][0] >= since else None

    def counter(self, process: str, since: float, keys: tuple[str, ...] | None = None
                ) -> list[tuple[float, float]]:
        """(sent, sum of ``keys``) of ``process``'s /diagnostics since ``since``."""
        keys = keys or soak.COUNTERS[process]
        out = []
        for t, values in self.diags.get(soak.diag_name(process), []):
            if t >= since and all(k in values for k in keys):
                try:
                    out.append((t, sum(float(values[k]) for k in keys)))
                except ValueError:
                    pass
        return out

    def driving_now(self, within: float = 1.0) -> bool:
        return bool(self.driving) and time.time() - self.driving[-1] <= within

    def wait_driving(self, timeout: float) -> bool:
        return self.spin_until(self.driving_now, timeout)

    def close(self) -> None:
        import rclpy
        self.ex.remove_node(self.node)
        self.node.destroy_node()
        rclpy.try_shutdown()
        self.group.stop(timeout=10.0)

    # ------------------------------------------------------------ one fault
    def fault(self, f: soak.Fault) -> soak.Outcome:
        """Apply one fault and wait for the graph to drive again (or the limit)."""
        name, out = f.process, soak.Outcome(f.kind, f.process, round(time.time(), 3), f.hold_s)
        topic = OUTPUTS[name]
        since = self.started_at[name]
        t_fault = time.time()
        if f.kind == 'kill':
            mine = [(t, v) for t, v in self.counter(name, since)
                    if t >= t_fault - SETTLE_S - 0.5]
            out.rate_before = _round(soak.counter_rate(mine, t_fault - SETTLE_S - 0.5,
                                                       t_fault))
            if len(mine) >= 2:
                # the baseline over the seconds both sides sampled (as after the restart)
                refs = [self.counter(p, mine[0][0] - 2.0, key)
                        for p, key in soak.REFERENCES[name]]
                lo = max([mine[0][0], *(r[0][0] for r in refs if r)])
                hi = min([mine[-1][0], *(r[-1][0] for r in refs if r)])
                sent = [soak.rate_between(r, lo, hi) for r in refs]
                if hi - lo >= 2.0 and sent and None not in sent:
                    out.sent_before = _round(sum(sent))
                    out.rate_before = _round(soak.rate_between(mine, lo, hi))
            t_fault = self.kill(name)
            self.spin(f.hold_s)
            t_restart = self.restart(name)
            t_back = t_restart
        else:
            pid = self.group.procs[name].pid
            os.kill(pid, signal.SIGSTOP)
            self.spin(f.hold_s)
            os.kill(pid, signal.SIGCONT)
            t_restart, t_back = None, time.time()

        def recovered() -> bool:
            return soak.recovery_time(t_back, self.outputs[topic], self.driving) is not None

        self.spin_until(recovered, soak.RECOVERY_LIMIT_S + 5.0)
        rec = soak.recovery_time(t_back, self.outputs[topic], self.driving)
        if rec is not None:
            t_rec = t_back + rec
            out.recovery_s = round(t_rec - t_fault, 3)
            if t_restart is not None:
                out.from_restart_s = round(t_rec - t_restart, 3)
        if f.kind == 'kill':
            out.enables_sent = self._enables_sent if name == 'drive_controller' else 0
            t0 = t_back + (rec or 0.0) + 0.5
            self.spin(SETTLE_S + 1.0)
            t1 = time.time()
            refs = [self.counter(p, t0 - 2.0, key) for p, key in soak.REFERENCES[name]]
            # the restarted node's samples inside every sender's samples: what the old
            # senders sent is read over exactly those seconds
            lo = max([t0, *(r[0][0] for r in refs if r)])
            hi = min([t1, *(r[-1][0] for r in refs if r)])
            mine = [(t, v) for t, v in self.counter(name, t_restart) if lo <= t <= hi]
            out.rate_after = _round(soak.counter_rate(mine, lo, hi))
            done = [(t, v) for t, v in self.counter(name, t_restart, soak.PROCESSED[name])
                    if lo <= t <= hi]
            out.processed_after = _round(soak.counter_rate(done, lo, hi))
            sent = [soak.rate_between(r, mine[0][0], mine[-1][0]) if len(mine) >= 2
                    else None for r in refs]
            if sent and None not in sent:
                out.rate_sent = _round(sum(sent))
            lost = self.counter(name, t_restart, (soak.LOST[name],))
            out.lost_after = int(lost[-1][1]) if lost else None
        return out


def stall_details(h, stall_list: list[tuple[float, float]], t_start: float) -> list[dict]:
    """Each stall's :func:`~soak_rules.stall_context` from what the harness ``h``
    recorded, with its cause and its times from the start of the run."""
    out = []
    for a, b in stall_list:
        ctx = soak.stall_context(
            a, b, cmds=h.cmd_log, controller=h.diags.get(soak.diag_name('drive_controller'),
                                                         []),
            sim_steps=h.sim_steps, waits=h.waits, load=h.load, events=h.events_log,
            episode_ends=h.episode_ends)
        ctx['cause'] = soak.classify_stall(ctx)
        ctx['start_s'], ctx['end_s'] = round(a - t_start, 1), round(b - t_start, 1)
        out.append(ctx)
    return out


def memory_sample(pid: int) -> dict[str, float] | None:
    """A live process's memory now (:func:`~multicam_drive.tools.soak_rules.memory_mb`, from
    /proc/<pid>/status and /proc/<pid>/maps); None once it has ended."""
    try:
        status = Path(f'/proc/{pid}/status').read_text()
        maps = Path(f'/proc/{pid}/maps').read_text()
    except OSError:
        return None
    return soak.memory_mb(status, maps)


def run_queue_wait_s(pid: int) -> float | None:
    """Seconds the process's main thread (its executor: every callback) has spent
    runnable but waiting for a CPU (/proc/<pid>/schedstat, second field, ns)."""
    try:
        return int(Path(f'/proc/{pid}/schedstat').read_text().split()[1]) / NS
    except (OSError, IndexError, ValueError):
        return None


def _round(v: float | None) -> float | None:
    return None if v is None else round(v, 2)


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_trials(node: str, trials: int, seed: int, transport: str,
               work_dir: str | None) -> dict:
    variant, process, _ = soak.TARGETS[node]
    h = Harness(variant, transport, seed, work_dir)
    outcomes = []
    try:
        if not h.wait_driving(120.0):
            raise SystemExit(f'soak: the graph did not drive within 120 s (logs in {h.work})')
        h.spin(SETTLE_S + 1.0)
        for i in range(trials):
            o = h.fault(soak.Fault(0.0, 'kill', process, 0.0))
            _progress(f'{node} trial {i + 1}/{trials}: recovery {o.recovery_s} s, delivered '
                      f'{o.delivered} ({o.rate_after} per s of {o.rate_sent} sent; '
                      f'{o.rate_before} before the kill), processed {o.processed}')
            outcomes.append(o)
            if dead := [n for n in h.dead() if n != process]:
                o.notes.append(f'exited: {dead}')
            h.wait_driving(30.0)
    finally:
        h.close()
    report = soak.trials_report(node, outcomes, transport)
    report['logs'] = str(h.work)
    return report


def run_soak(minutes: float, seed: int, transport: str, work_dir: str | None) -> dict:
    h = Harness('all', transport, seed, work_dir)
    schedule = soak.soak_schedule(minutes, seed)
    outcomes, windows = [], []
    try:
        if not h.wait_driving(120.0):
            raise SystemExit(f'soak: the graph did not drive within 120 s (logs in {h.work})')
        t_start = time.time()
        for f in schedule:
            wait = t_start + f.at_s - time.time()
            if wait > 0:
                h.spin(wait)
            t_f = time.time()
            o = h.fault(f)
            o.at_s = round(t_f - t_start, 1)
            windows.append((t_f, t_f + (o.recovery_s or soak.RECOVERY_LIMIT_S) + 0.5))
            if unexpected := h.dead():
                o.notes.append(f'exited: {unexpected}')
                for n in unexpected:
                    h.restart(n)
            outcomes.append(o)
            _progress(f'{o.at_s:7.1f} s {f.kind} {f.process} (hold {f.hold_s} s): recovery '
                      f'{o.recovery_s} s, delivered {o.delivered}')
        rest = t_start + minutes * 60.0 - time.time()
        if rest > 0:
            h.spin(rest)
        t_end = time.time()
    finally:
        h.close()
    stall_list = soak.stalls(h.driving, t_start, t_end, windows)
    detail = stall_details(h, stall_list, t_start)
    growth = soak.rss_growth(h.rss)
    run_s = max(t_end - t_start, 1e-9)
    loads = [v for _, v in h.load]
    return soak.soak_report(minutes, outcomes, stall_list, h.interventions, growth, h.rss,
                            transport, {
                                'cmd_vel_received': h.cmds, 'logs': str(h.work), 'seed': seed,
                                'stall_detail': detail,
                                'rss_longest_run': soak.rss_longest_run(h.rss_by_run),
                                **soak.memory_report(h.rss_by_run, growth, h.shm_by_run),
                                'rss_mb_samples': {k: [(round(t - t_start, 1), v)
                                                       for t, v in pts]
                                                   for k, pts in h.rss_by_run.items()},
                                'shm_mb_samples': {k: [(round(t - t_start, 1), *v)
                                                       for t, *v in pts]
                                                   for k, pts in h.shm_by_run.items()},
                                'sim_rate_hz': round(sum(t_start <= t <= t_end
                                                         for t in h.sim_steps) / run_s, 2),
                                'load_avg_1min_median': (round(statistics.median(loads), 2)
                                                         if loads else None),
                                'load_avg_1min_max': round(max(loads), 2) if loads else None,
                                'nice': os.nice(0)})
