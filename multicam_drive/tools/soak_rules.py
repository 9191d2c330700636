"""The rules of ``multicam-drive soak`` (:mod:`multicam_drive.tools.soak`), ROS-free: what is
killed and counted, rates and recovery times from the observed samples, stall detection,
RSS growth, the fault schedule and the reports (unit-tested in test/test_soak.py);
:mod:`multicam_drive.tools.soak_graph` runs the graph."""
from __future__ import annotations

import random
import statistics
from dataclasses import asdict, dataclass, field

# trial target -> (graph variant, process label, output topic the harness reads to see the
# restarted node deliver). Its input counter (COUNTERS): camera_ingest's frames from the
# camera driver, perception's frames from camera_ingest (all three cameras for role all),
# route_command's commands (one per route map), fusion's fused frames (one per
# center-camera result), the controller's commands (one per indicators message while it
# drives)
TARGETS: dict[str, tuple[str, str, str]] = {
    'camera_ingest': ('all', 'center/camera_ingest', '/center/image'),
    'perception': ('all', 'perception', '/center/bottom_pixels'),
    'perception_center': ('per-camera', 'center/perception', '/center/bottom_pixels'),
    'route_command': ('all', 'route_command', '/command'),
    'indicator_fusion': ('all', 'indicator_fusion', '/indicators'),
    'drive_controller': ('all', 'drive_controller', '/cmd_vel'),
}
#: what the soak kills (the robot graph's processes; the simulator stands for the robot)
SOAK_KILLS = ('left/camera_ingest', 'center/camera_ingest', 'right/camera_ingest',
              'perception', 'route_command', 'indicator_fusion', 'drive_controller')
#: camera dropouts: a camera_ingest stopped (SIGSTOP) for a while
SOAK_DROPOUTS = ('left/camera_ingest', 'center/camera_ingest', 'right/camera_ingest')
def received(name: str) -> tuple[str, str]:
    """The delivered measure, one definition for every node: what reached the node's input
    reader, ``<name>_arrived`` + ``<name>_skipped`` of its /diagnostics (counted before the
    node does anything with a sample: drive_nodes.transport.ReceiveCount, which the camera
    readers' CameraSubscription extends). A depth-1 or busy
    reader overwrites some samples by design (skipped): the transport delivered those
    too, so a restarted node that falls behind for a while under CPU load is not counted
    as starved; what it processed is a separate figure (:data:`PROCESSED`)."""
    return f'{name}_arrived', f'{name}_skipped'


CAMERA_IN = received('frames')
#: the delivered counter of each soak process (:func:`received`): the camera frames of
#: camera_ingest and perception, route_command's route maps, fusion's center-camera
#: results, the controller's indicators
COUNTERS: dict[str, tuple[str, ...]] = {
    'left/camera_ingest': CAMERA_IN, 'center/camera_ingest': CAMERA_IN,
    'right/camera_ingest': CAMERA_IN, 'perception': CAMERA_IN,
    'center/perception': CAMERA_IN, 'route_command': received('maps'),
    'indicator_fusion': received('center_rows'), 'drive_controller': received('indicators')}
#: what each process took from its reader and handled (``<input>_arrived``: the callback
#: ran): the processing figure reported beside the delivered one; a node that lags under
#: load takes less than it receives, the rest is overwritten (skipped). Output counts are
#: not this figure: the controller also sends zeros on its own timer
PROCESSED: dict[str, tuple[str, ...]] = {p: keys[:1] for p, keys in COUNTERS.items()}
#: what DDS reported lost to each process's input reader (message-lost events): the
#: restarted node's count says whether a delivered rate under 1 lost samples or only
#: measured them in flight at a window's edge
LOST: dict[str, str] = {p: ('lost_in_transport' if keys == CAMERA_IN
                            else keys[0].replace('_arrived', '_lost'))
                        for p, keys in COUNTERS.items()}
#: what each process's counter is compared with over the same seconds: the old processes
#: that send it its input, counted on their side (the simulator's cameras by another
#: camera_ingest, which reads the same writer; its route map comes with every step;
#: perception's inferences, each of which publishes one center result; fusion's fused
#: frames, each published as one indicators message)
INGEST = {c: f'{c}/camera_ingest' for c in ('left', 'center', 'right')}
REFERENCES: dict[str, list[tuple[str, tuple[str, ...]]]] = {
    'left/camera_ingest': [(INGEST['center'], CAMERA_IN)],
    'center/camera_ingest': [(INGEST['left'], CAMERA_IN)],
    'right/camera_ingest': [(INGEST['center'], CAMERA_IN)],
    'perception': [(p, ('frames_out',)) for p in INGEST.values()],
    'center/perception': [(INGEST['center'], ('frames_out',))],
    'route_command': [(INGEST['left'], CAMERA_IN)],
    'indicator_fusion': [('perception', ('frames',))],
    'drive_controller': [('indicator_fusion', ('frames_fused',))],
}
#: a trial passes when the graph drives again within this long after the kill ...
RECOVERY_LIMIT_S = 30.0
#: ... and the restarted node receives at least this share of its rate before the kill
MIN_DELIVERED = 0.9
#: outside a fault's recovery, no nonzero cmd_vel for this long is a stall
STALL_GAP_S = 5.0


def diag_name(process: str) -> str:
    """The /diagnostics status name of a robot-graph process: its fully qualified node name
    (process labels are ``<namespace>/<node>``)."""
    return '/' + process


# ------------------------------------------------------------------ statistics

def counter_rate(samples: list[tuple[float, float]], t0: float, t1: float,
                 min_span: float = 2.0) -> float | None:
    """Rate (per s) of a monotonic counter from its (time, value) samples in [t0, t1]; None
    with fewer than two samples spanning ``min_span`` s. A counter that went down (a new
    process) is measured from its restart on."""
    pts = sorted((t, v) for t, v in samples if t0 <= t <= t1)
    for i in range(len(pts) - 1, 0, -1):
        if pts[i][1] < pts[i - 1][1]:
            pts = pts[i:]
            break
    if len(pts) < 2 or pts[-1][0] - pts[0][0] < min_span:
        return None
    return (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0])


def counter_at(samples: list[tuple[float, float]], t: float) -> float | None:
    """A counter's value at ``t``, linear between the (time, value) samples around it
    (None outside them). The processes publish /diagnostics at 1 Hz each at their own
    phase: comparing two counters over the same seconds needs one read at the other's
    sample times."""
    pts = sorted(samples)
    for (ta, va), (tb, vb) in zip(pts, pts[1:]):
        if ta <= t <= tb:
            return va if tb == ta else va + (vb - va) * (t - ta) / (tb - ta)
    return None


def rate_between(samples: list[tuple[float, float]], t0: float, t1: float) -> float | None:
    """Rate (per s) of a counter between ``t0`` and ``t1``, read with :func:`counter_at`."""
    a, b = counter_at(samples, t0), counter_at(samples, t1)
    return None if a is None or b is None or t1 <= t0 else (b - a) / (t1 - t0)


def median_max(values: list[float]) -> tuple[float | None, float | None]:
    """(median, max) rounded to ms; (None, None) when empty."""
    if not values:
        return None, None
    return round(statistics.median(values), 3), round(max(values), 3)


def first_after(times: list[float], t: float) -> float | None:
    """The first of ``times`` (sorted or not) at or after ``t``."""
    later = [x for x in times if x >= t]
    return min(later) if later else None


def recovery_time(t_kill: float, outputs: list[float], driving: list[float],
                  need_output: bool = True) -> float | None:
    """Seconds from ``t_kill`` until the restarted node's first output (``outputs``: times
    its output was sent) and a nonzero cmd_vel sent at or after it (``driving``); None when
    that has not happened. ``need_output=False`` (a camera dropout: nothing restarts) takes
    the first nonzero cmd_vel after the fault alone."""
    t_out = first_after(outputs, t_kill) if need_output else t_kill
    if t_out is None:
        return None
    t_drive = first_after(driving, t_out)
    return None if t_drive is None else t_drive - t_kill


def stalls(driving: list[float], t_start: float, t_end: float,
           faults: list[tuple[float, float]], gap_s: float = STALL_GAP_S
           ) -> list[tuple[float, float]]:
    """Intervals of more than ``gap_s`` in [t_start, t_end] without a nonzero cmd_vel
    (``driving``: send times) that no fault explains: ``faults`` are (fault time, recovered
    time) windows during which not driving is expected; a gap counts only for the part of
    it outside every fault window."""
    pts = sorted(t for t in driving if t_start <= t <= t_end)
    edges = [t_start, *pts, t_end]
    out = []
    for a, b in zip(edges, edges[1:]):
        if b - a <= gap_s:
            continue
        # the gap less the fault windows inside it
        free, cursor = 0.0, a
        for fa, fb in sorted(faults):
            if fb <= cursor or fa >= b:
                continue
            free += max(0.0, fa - cursor)
            cursor = max(cursor, min(b, fb))
        free += max(0.0, b - cursor)
        if free > gap_s:
            out.append((round(a, 3), round(b, 3)))
    return out


#: the simulator's step rate in the soak (soak_graph.robot_specs: real time at 20 Hz)
SIM_RATE_HZ = 20.0
#: a stall with a graph process waiting for a CPU this share of the time or more (its main
#: thread's run-queue wait, /proc/<pid>/schedstat), or the simulator stepping at under
#: this share of its rate, is CPU starvation: the processes were runnable, not stuck
STARVED_WAIT_SHARE = 0.3
STARVED_SIM_SHARE = 0.5
#: what a stall's cause can be; only 'unexplained' is a defect to find in the graph
STALL_CAUSES = ('stop_decision', 'intervention', 'episode_end', 'cpu_starved', 'unexplained')


def stall_context(a: float, b: float, *, cmds: list[tuple[float, bool]],
                  controller: list[tuple[float, dict]], sim_steps: list[float],
                  waits: dict[str, list[tuple[float, float]]],
                  load: list[tuple[float, float]], events: list[tuple[float, str]],
                  episode_ends: list[float]) -> dict:
    """What happened in the stall [a, b] (wall times): the cmd_vel sent in it (all zero, or
    none), the controller's states and branches in its /diagnostics, the simulator's step
    rate, each graph process's share of the time spent waiting for a CPU (``waits``:
    cumulative run-queue seconds), the load average around it and the simulator's
    events and episode ends in it (an intervention ends a stop that lasted the
    simulator's stuck time, so one just after ``b`` counts)."""
    span = max(b - a, 1e-9)
    states = [v for t, v in controller if a <= t <= b]
    share = {}
    for name, pts in waits.items():
        r = counter_rate(pts, a, b, min_span=min(1.0, span / 2))
        if r is not None:
            share[name] = round(r, 3)
    worst = max(share, key=share.get) if share else None
    near = [v for t, v in load if a - 10.0 <= t <= b + 10.0]
    return {
        'start': round(a, 3), 'end': round(b, 3), 'seconds': round(b - a, 3),
        'cmd_vel_zero_sent': sum(1 for t, nz in cmds if a < t < b and not nz),
        'controller_states': sorted({str(v.get('state')) for v in states}),
        'controller_branches': sorted({str(v.get('branch')) for v in states
                                       if 'branch' in v}),
        'sim_rate_hz': round(sum(1 for t in sim_steps if a <= t <= b) / span, 2),
        'cpu_wait_share': share, 'most_waiting': worst,
        'load_avg_1min': max(near) if near else None,
        'events': [e for t, e in events if a <= t <= b + 1.0],
        'episode_ends': sum(1 for t in episode_ends if a <= t <= b),
    }


def classify_stall(ctx: dict) -> str:
    """The cause of a stall from its :func:`stall_context` (one of :data:`STALL_CAUSES`):
    the controller drove and its decision was to stop (zero commands while 'driving', or
    the simulator's 'stuck' intervention ending the stop), another intervention or an
    episode end in the world, CPU starvation (a graph process waiting for a CPU
    :data:`STARVED_WAIT_SHARE` of the time, or the simulator under
    :data:`STARVED_SIM_SHARE` of its rate), else unexplained."""
    driving = ctx['controller_states'] == ['driving']
    if driving and (ctx['cmd_vel_zero_sent'] > 0 or 'intervention:stuck' in ctx['events']):
        return 'stop_decision'
    if any(str(e).startswith('intervention') for e in ctx['events']):
        return 'intervention'
    if ctx['episode_ends']:
        return 'episode_end'
    waits = ctx['cpu_wait_share'].values()
    if (waits and max(waits) >= STARVED_WAIT_SHARE) or \
            ctx['sim_rate_hz'] < STARVED_SIM_SHARE * SIM_RATE_HZ:
        return 'cpu_starved'
    return 'unexplained'


def rss_growth(samples: dict[str, list[tuple[float, float]]], window_s: float = 300.0,
               warmup_s: float = 60.0) -> dict[str, float]:
    """Per process: median RSS (MB) of its last ``window_s`` minus that of its first
    ``window_s`` after ``warmup_s`` (restarted processes included: a leak in the survivors
    or in every incarnation shows; a run shorter than two windows uses its halves)."""
    out = {}
    for name, pts in samples.items():
        pts = sorted(pts)
        if len(pts) < 4:
            continue
        t0, t1 = pts[0][0] + min(warmup_s, (pts[-1][0] - pts[0][0]) / 4), pts[-1][0]
        w = min(window_s, (t1 - t0) / 2)
        first = [v for t, v in pts if t0 <= t <= t0 + w]
        last = [v for t, v in pts if t1 - w <= t <= t1]
        if first and last:
            out[name] = round(statistics.median(last) - statistics.median(first), 1)
    return out


def rss_longest_run(by_run: dict[str, list[tuple[float, float]]]) -> dict[str, dict]:
    """Per process: its longest-lived incarnation (``by_run`` keys "<process>#<n>"), how
    long it ran (minutes) and its :func:`rss_growth`: growth inside one process, which a
    leak shows and a restart's smaller start does not."""
    best: dict[str, tuple[float, str]] = {}
    for key, pts in by_run.items():
        name = key.rsplit('#', 1)[0]
        life = (max(t for t, _ in pts) - min(t for t, _ in pts)) if pts else 0.0
        if name not in best or life > best[name][0]:
            best[name] = (life, key)
    out = {}
    for name, (life, key) in best.items():
        g = rss_growth({key: by_run[key]})
        if key in g:
            out[name] = {'run': key, 'minutes': round(life / 60.0, 1), 'growth_mb': g[key]}
    return out


# ------------------------------------------------------------------ schedules

@dataclass
class Fault:
    """One scheduled fault: ``kind`` 'kill' (SIGKILL, restart after ``hold_s``) or
    'dropout' (SIGSTOP for ``hold_s``, then SIGCONT), ``at_s`` from the start."""

    at_s: float
    kind: str
    process: str
    hold_s: float


def soak_schedule(minutes: float, seed: int = 0, every_s: tuple[float, float] = (20.0, 35.0),
                  dropout_share: float = 0.25, start_s: float = 20.0) -> list[Fault]:
    """The soak's faults: one every ``every_s`` (uniform), a quarter of them camera dropouts
    (0.5-3 s), the rest kills of a random robot-graph process restarted after 0-2 s."""
    rng = random.Random(seed)
    out, t, end = [], start_s, minutes * 60.0
    while t < end - every_s[0]:
        if rng.random() < dropout_share:
            out.append(Fault(round(t, 2), 'dropout', rng.choice(SOAK_DROPOUTS),
                             round(rng.uniform(0.5, 3.0), 2)))
        else:
            out.append(Fault(round(t, 2), 'kill', rng.choice(SOAK_KILLS),
                             round(rng.uniform(0.0, 2.0), 2)))
        t += rng.uniform(*every_s)
    return out


# ------------------------------------------------------------------ reports

@dataclass
class Outcome:
    """What one fault did: recovery (s from the fault, None = never), the restarted node's
    delivered rate (after / before; None for a dropout or when not measurable)."""

    kind: str
    process: str
    at_s: float
    hold_s: float = 0.0
    recovery_s: float | None = None
    from_restart_s: float | None = None
    rate_before: float | None = None
    rate_after: float | None = None
    rate_sent: float | None = None
    sent_before: float | None = None
    processed_after: float | None = None
    lost_after: int | None = None

    enables_sent: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def delivered(self) -> float | None:
        """What reached the restarted node (:func:`received`, per s) over what its old
        senders sent over the same seconds (``rate_sent``; without it, over the killed
        node's own rate before the kill): 1.0 = the old processes deliver to the new one
        all they send."""
        ref = self.rate_sent or self.rate_before
        if not ref or self.rate_after is None:
            return None
        return round(self.rate_after / ref, 3)

    @property
    def delivered_before(self) -> float | None:
        """The same ratio for the killed node before the kill (the baseline)."""
        if not self.sent_before or self.rate_before is None:
            return None
        return round(self.rate_before / self.sent_before, 3)

    @property
    def processed(self) -> float | None:
        """What the restarted node processed (:data:`PROCESSED`) over what was sent: the
        processing lag, not a transport figure (not part of :meth:`ok`)."""
        if not self.rate_sent or self.processed_after is None:
            return None
        return round(self.processed_after / self.rate_sent, 3)

    def ok(self, limit_s: float = RECOVERY_LIMIT_S, min_delivered: float = MIN_DELIVERED
           ) -> bool:
        if self.recovery_s is None or self.recovery_s > limit_s:
            return False
        return self.kind != 'kill' or (self.delivered is not None
                                        and self.delivered >= min_delivered)

    def as_dict(self) -> dict:
        d = asdict(self)
        d['delivered'] = self.delivered
        d['delivered_before'] = self.delivered_before
        d['processed'] = self.processed
        d['ok'] = self.ok()
        return d


def trials_report(node: str, outcomes: list[Outcome], transport: str) -> dict:
    """The per-node table row: trials ok, recovery median / max, delivered rate."""
    rec = [o.recovery_s for o in outcomes if o.recovery_s is not None]
    fr = [o.from_restart_s for o in outcomes if o.from_restart_s is not None]
    dl = [o.delivered for o in outcomes if o.delivered is not None]
    pr = [o.processed for o in outcomes if o.processed is not None]
    med, mx = median_max(rec)
    return {'node': node, 'process': TARGETS[node][1], 'transport': transport,
            'trials': len(outcomes), 'ok': sum(o.ok() for o in outcomes),
            'recovery_s_median': med, 'recovery_s_max': mx,
            'from_restart_s_median': median_max(fr)[0],
            'delivered_median': median_max(dl)[0],
            'delivered_min': round(min(dl), 3) if dl else None,
            'delivered_measure': '+'.join(COUNTERS[TARGETS[node][1]]),
            'processed_median': median_max(pr)[0],
            'processed_min': round(min(pr), 3) if pr else None,
            'lost_after_max': max((o.lost_after for o in outcomes
                                   if o.lost_after is not None), default=None),
            'trials_detail': [o.as_dict() for o in outcomes]}


def soak_report(minutes: float, outcomes: list[Outcome], stall_list: list, interventions: int,
                rss: dict[str, float], rss_samples: dict, transport: str, extra: dict) -> dict:
    kills = [o for o in outcomes if o.kind == 'kill']
    rec = [o.recovery_s for o in outcomes if o.recovery_s is not None]
    med, mx = median_max(rec)
    dl = [o.delivered for o in kills if o.delivered is not None]
    return {'minutes': minutes, 'transport': transport, 'kills': len(kills),
            'dropouts': sum(o.kind == 'dropout' for o in outcomes),
            'recovered': sum(o.recovery_s is not None for o in outcomes),
            'faults_ok': sum(o.ok() for o in outcomes),
            'stalls': len(stall_list), 'stall_intervals': stall_list,
            'stall_causes': [c.get('cause') for c in extra.get('stall_detail', [])],
            'stalls_unexplained': sum(c.get('cause') == 'unexplained'
                                      for c in extra.get('stall_detail', [])),
            'interventions': interventions,
            'recovery_s_median': med, 'recovery_s_max': mx,
            'recovery_s_all': [o.recovery_s for o in outcomes],
            'delivered_min': round(min(dl), 3) if dl else None,
            'delivered_median': median_max(dl)[0],
            'rss_growth_mb': rss, 'rss_last_mb': {n: pts[-1][1] for n, pts in
                                                  rss_samples.items() if pts},
            **extra, 'faults': [o.as_dict() for o in outcomes]}


def format_trials(r: dict) -> str:
    return (f"{r['node']}: {r['ok']} of {r['trials']} ok, recovery median "
            f"{r['recovery_s_median']} s, max {r['recovery_s_max']} s (from the restart "
            f"{r['from_restart_s_median']} s), delivered median {r['delivered_median']}, "
            f"min {r['delivered_min']} ({r['transport']})")


def format_soak(r: dict) -> str:
    growth = ', '.join(f'{k} {v:+.1f}' for k, v in r['rss_growth_mb'].items())
    return (f"soak {r['minutes']} min ({r['transport']}): {r['kills']} kills, "
            f"{r['dropouts']} dropouts, {r['recovered']} recovered, {r['stalls']} stalls "
            f"({', '.join(r['stall_causes']) or 'none'}), "
            f"{r['interventions']} interventions; recovery median {r['recovery_s_median']} s, "
            f"max {r['recovery_s_max']} s; delivered min {r['delivered_min']}; RSS growth MB: "
            f'{growth}')


def _fmt(v, none: str = '-') -> str:
    return none if v is None else str(v)


def _longest_text(longest: dict) -> str:
    """The largest growth inside one incarnation (:func:`rss_longest_run`), for the Read."""
    graph = {k: v for k, v in longest.items() if k != 'sim_vehicle'}
    if not graph:
        return ''
    name = max(graph, key=lambda k: graph[k]['growth_mb'])
    g = graph[name]
    return (f" Inside one incarnation the largest growth was {g['growth_mb']:+.1f} MB "
            f"({g['run']}, {g['minutes']} minutes).")


def soak_read(r: dict) -> list[str]:
    """The "Read" bullets of the soak's page, from the report's own figures (so the prose
    always describes the run it stands beside)."""
    n = len(r['faults'])
    out = [f"The graph drove again after {r['recovered']} of {n} faults (recovery median "
           f"{r['recovery_s_median']} s, max {r['recovery_s_max']} s); {r['faults_ok']} of "
           f"{n} passed (drove again within {RECOVERY_LIMIT_S:.0f} s and, after a kill, "
           f"delivered >= {MIN_DELIVERED})."]
    if r['stalls']:
        causes = ', '.join(f'{c}: {r["stall_causes"].count(c)}' for c in STALL_CAUSES
                           if c in r['stall_causes'])
        out.append(f"{r['stalls']} stall(s) by the {STALL_GAP_S:.0f} s rule ({causes}); "
                   f"{r['stalls_unexplained']} unexplained. Each is in the stall table "
                   "with what the controller, the simulator and the CPU did in it.")
    else:
        out.append(f'0 stalls: no gap of more than {STALL_GAP_S:.0f} s without a nonzero '
                   "cmd_vel outside a fault's recovery.")
    kills = [f for f in r['faults'] if f['kind'] == 'kill']
    low = [f for f in kills if f.get('delivered') is not None
           and f['delivered'] < MIN_DELIVERED]
    out.append(f"Delivered to the restarted node (what reached its input reader over what "
               f"its old senders sent): median {r['delivered_median']}, min "
               f"{r['delivered_min']}; {len(low)} of {len(kills)} kills under "
               f"{MIN_DELIVERED}" + (': ' + ', '.join(
                   f"{f['process']} at {f['at_s']} s ({f['delivered']})" for f in low)
                   if low else '') + '.')
    graph = {k: v for k, v in r['rss_growth_mb'].items() if k != 'sim_vehicle'}
    if graph:
        out.append(f"RSS: the robot-graph processes grew {min(graph.values()):+.1f} to "
                   f"{max(graph.values()):+.1f} MB (median of the last 5 minutes minus the "
                   "first 5, restarted incarnations included), the simulator "
                   f"{r['rss_growth_mb'].get('sim_vehicle', 0.0):+.1f} MB."
                   + _longest_text(r.get('rss_longest_run', {})))
    if r.get('load_avg_1min_median') is not None:
        out.append(f"The machine: load average median {r['load_avg_1min_median']} (max "
                   f"{r['load_avg_1min_max']}) on its 2 cores, other work beside the soak; "
                   f"the graph ran at nice {r.get('nice')}; the simulator stepped at "
                   f"{r.get('sim_rate_hz')} Hz of its {SIM_RATE_HZ:.0f}.")
    return out


def soak_markdown(r: dict, command: str) -> str:
    """docs/soak/report.md: the figures, the Read, the stalls, RSS and every fault."""
    rows = [('minutes', r['minutes']), ('kills (SIGKILL + restart)', r['kills']),
            ('camera dropouts', r['dropouts']),
            ('faults after which the graph drove again', f"{r['recovered']} of "
             f"{len(r['faults'])}"),
            (f'faults passed (drove again within {RECOVERY_LIMIT_S:.0f} s; after a kill, '
             f'delivered >= {MIN_DELIVERED})', f"{r['faults_ok']} of {len(r['faults'])}"),
            (f'stalls (> {STALL_GAP_S:.0f} s without a nonzero cmd_vel outside a '
             "fault's recovery)", r['stalls']),
            ('stalls unexplained', r['stalls_unexplained']),
            ('interventions (the simulator put the robot back on its lane)',
             r['interventions']),
            ('recovery median / max (s, fault -> driving again)',
             f"{r['recovery_s_median']} / {r['recovery_s_max']}"),
            ('delivered to the restarted node, median (min)',
             f"{r['delivered_median']} ({r['delivered_min']})"),
            ('cmd_vel messages received', r['cmd_vel_received']),
            ('simulator step rate (Hz, of 20)', _fmt(r.get('sim_rate_hz'))),
            ('load average, median (max)', f"{_fmt(r.get('load_avg_1min_median'))} "
             f"({_fmt(r.get('load_avg_1min_max'))})"),
            ('nice of the graph', _fmt(r.get('nice')))]
    lines = ['# Soak: kills, restarts and camera dropouts', '', '```bash', command, '```', '',
             'The robot graph (`config/robot.yaml`: camera_ingest x3, perception role all, '
             'route_command, indicator_fusion, drive_controller) on the simulator in real '
             'time (20 Hz cameras, the shipped weights, the complex world, episodes back to '
             'back), on the 2 shared CPU cores of this machine while other work ran. A fault '
             'every 20-35 s (seeded): a camera dropout (a camera_ingest stopped with SIGSTOP '
             'for 0.5-3 s, then SIGCONT) or a SIGKILL of a random robot-graph node, restarted '
             'after 0-2 s; the controller, restarted, is enabled again as a user would once '
             'its /diagnostics say disabled. Observed only through processes that were '
             'running before the first fault (docs/faults.md says how).'
             + (f" The graph ran at a raised priority (nice {r['nice']}), as a robot runs "
                'its driving processes above background work.' if r.get('nice') else ''),
             '', '| | |', '|---|---|',
             *(f'| {k} | {v} |' for k, v in rows), '', '**Read.**', '',
             *(f'* {b}' for b in soak_read(r)), '']
    if r.get('stall_detail'):
        lines += ['Stalls (s from the start; what the controller reported in them, the zero '
                  'commands it sent, the simulator\'s step rate, the process that waited '
                  'longest for a CPU and its share of the time, the load average, the '
                  "simulator's events):", '',
                  '| start | s | cause | controller | branches | zeros sent | sim Hz | '
                  'waiting most | load | events |', '|---|---|---|---|---|---|---|---|---|---|']
        for c in r['stall_detail']:
            w = c['most_waiting']
            waiting = f"{w} {c['cpu_wait_share'][w]}" if w else '-'
            lines.append(
                f"| {c['start_s']} | {c['seconds']} | {c['cause']} | "
                f"{', '.join(c['controller_states']) or '-'} | "
                f"{', '.join(c['controller_branches']) or '-'} | {c['cmd_vel_zero_sent']} | "
                f"{c['sim_rate_hz']} | {waiting} | "
                f"{_fmt(c['load_avg_1min'])} | {', '.join(c['events']) or '-'} |")
        lines.append('')
    lines += ['RSS per process (MB): last sample, and growth = median of the last 5 minutes '
              'minus median of the first 5 minutes after a 1-minute warm-up (restarted '
              'processes included):', '', '| process | RSS at the end | growth |',
              '|---|---|---|']
    longest = r.get('rss_longest_run', {})
    if longest:
        lines[-2:] = ['| process | RSS at the end | growth | its longest-lived incarnation: '
                      'minutes, growth |', '|---|---|---|---|']
        lines += [f"| {k} | {_fmt(r['rss_last_mb'].get(k))} | {v:+.1f} | "
                  + (f"{longest[k]['minutes']}, {longest[k]['growth_mb']:+.1f} |"
                     if k in longest else '- |') for k, v in r['rss_growth_mb'].items()]
    else:
        lines += [f"| {k} | {_fmt(r['rss_last_mb'].get(k))} | {v:+.1f} |"
                  for k, v in r['rss_growth_mb'].items()]
    lines += ['', 'Every fault (time from the start, what, recovery in s, delivered = what '
              "reached the restarted node's reader over what its senders sent, processed = "
              'what it processed over the same):', '',
              '| t (s) | fault | process | hold (s) | recovery (s) | delivered | processed |',
              '|---|---|---|---|---|---|---|']
    lines += [f"| {f['at_s']} | {f['kind']} | {f['process']} | {f['hold_s']} | "
              f"{_fmt(f['recovery_s'])} | {_fmt(f.get('delivered'))} | "
              f"{_fmt(f.get('processed'))} |" for f in r['faults']]
    return '\n'.join(lines) + '\n'
