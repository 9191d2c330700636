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


# ------------------------------------------------------------------ memory

#: "RSS flat" (docs/faults.md, "Memory over a soak"), judged on a process's own memory
#: (:func:`memory_mb`: RSS less the shared-memory pages it maps): every incarnation that
#: lived RSS_MIN_LIFE_S after an RSS_WARMUP_S warm-up has a least-squares slope of at most
#: RSS_SLOPE_MAX_MB_PER_MIN, and the process (restarted incarnations included) grew at
#: most RSS_GROWTH_MAX_MB over the soak (:func:`rss_growth`). The processes that map no
#: shared memory (perception, route_command, fusion, the controller: RSS is their own
#: memory) had slopes of 0.01-0.072 MB/min and grew +0.0 to +0.2 MB in each incarnation
#: that lived 4.5 minutes after its warm-up, over a 30-minute soak under a load average of
#: 19; the bounds are 3.5 and 15 times that, and a process that grows 17.8 MB in 19.5
#: minutes (0.9 MB/min) fails both
RSS_WARMUP_S = 60.0
RSS_MIN_LIFE_S = 300.0
RSS_SLOPE_MAX_MB_PER_MIN = 0.25
RSS_GROWTH_MAX_MB = 3.0
MIB = 1024.0


def memory_mb(status: str, maps: str = '') -> dict[str, float] | None:
    """One memory sample of a process (MiB) from the text of its /proc/<pid>/status and
    /proc/<pid>/maps: ``rss`` (VmRSS), ``shmem`` (RssShmem: the resident pages of the
    shared-memory files it maps), ``own`` = rss - shmem (its anonymous memory and mapped
    files) and ``shm_mapped`` (the size of the /dev/shm files it maps). A Fast DDS reader
    maps its writer's whole segment (the simulator's is 32 MB) and RSS counts each page of
    it once the reader has read a sample there: as the writer's allocator moves through
    the segment, a camera_ingest's RSS climbs towards the segment's size with no memory
    added to the machine (the pages are the writer's, resident in it from its start), so
    "flat" is judged on ``own``, and ``shm_mapped`` shows whether segments pile up. None
    when ``status`` has no VmRSS (the process ended)."""
    kb = {}
    for line in status.splitlines():
        key, _, rest = line.partition(':')
        if key in ('VmRSS', 'RssShmem'):
            try:
                kb[key] = int(rest.split()[0])
            except (IndexError, ValueError):
                return None
    if 'VmRSS' not in kb:
        return None
    mapped = 0
    for line in maps.splitlines():
        fields = line.split()
        if len(fields) >= 6 and fields[5].startswith('/dev/shm/'):
            lo, _, hi = fields[0].partition('-')
            mapped += int(hi, 16) - int(lo, 16)
    rss, shmem = kb['VmRSS'] / MIB, kb.get('RssShmem', 0) / MIB
    return {'rss': round(rss, 1), 'shmem': round(shmem, 1), 'own': round(rss - shmem, 1),
            'shm_mapped': round(mapped / MIB / MIB, 1)}


def rss_slope(pts: list[tuple[float, float]], warmup_s: float = RSS_WARMUP_S
              ) -> tuple[float, float] | None:
    """(least-squares slope in MB per minute, minutes covered) of one incarnation's samples
    (t in s, MB) after its first ``warmup_s``; None with fewer than 3 samples left."""
    pts = sorted(pts)
    if not pts:
        return None
    pts = [(t, v) for t, v in pts if t >= pts[0][0] + warmup_s]
    if len(pts) < 3:
        return None
    n = len(pts)
    mt = sum(t for t, _ in pts) / n
    mv = sum(v for _, v in pts) / n
    var = sum((t - mt) ** 2 for t, _ in pts)
    if var <= 0.0:
        return None
    slope = sum((t - mt) * (v - mv) for t, v in pts) / var * 60.0
    return slope, (pts[-1][0] - pts[0][0]) / 60.0


def rss_flat(by_run: dict[str, list[tuple[float, float]]], growth: dict[str, float],
             mapped_growth: dict[str, float] | None = None,
             min_life_s: float = RSS_MIN_LIFE_S,
             slope_max: float = RSS_SLOPE_MAX_MB_PER_MIN,
             growth_max: float = RSS_GROWTH_MAX_MB) -> dict[str, dict]:
    """The RSS-flat rule per process (see RSS_SLOPE_MAX_MB_PER_MIN): ``by_run`` the own-memory
    samples per incarnation ("<process>#<n>": (t, MB)), ``growth`` each process's
    :func:`rss_growth` of them, ``mapped_growth`` the same of the shared memory it maps
    (segments of dead peers left mapped would pile up there; held to the same bound).
    Per process: ``slope_mb_per_min`` the steepest slope among its incarnations that lived
    ``min_life_s`` after the warm-up, ``run`` which one and ``minutes`` the span fitted
    (None: none lived that long, so the growths decide), ``growth_mb``,
    ``shm_mapped_growth_mb`` and ``flat``."""
    mapped_growth = mapped_growth or {}
    slopes: dict[str, tuple[float, str, float]] = {}   # slope, incarnation, minutes
    for key, pts in by_run.items():
        name = key.rsplit('#', 1)[0]
        fit = rss_slope(pts)
        if fit is None or fit[1] * 60.0 < min_life_s:
            continue
        if name not in slopes or fit[0] > slopes[name][0]:
            slopes[name] = (fit[0], key, fit[1])
    out = {}
    for name in sorted({k.rsplit('#', 1)[0] for k in by_run} | set(growth)):
        slope, run, minutes = slopes.get(name, (None, None, None))
        g, mg = growth.get(name), mapped_growth.get(name)
        out[name] = {'slope_mb_per_min': None if slope is None else round(slope, 3),
                     'run': run, 'minutes': None if minutes is None else round(minutes, 1),
                     'growth_mb': g, 'shm_mapped_growth_mb': mg,
                     'flat': (slope is None or slope <= slope_max)
                     and (g is None or g <= growth_max) and (mg is None or mg <= growth_max)}
    return out


def memory_report(by_run: dict[str, list[tuple[float, float]]], growth: dict[str, float],
                  shm_by_run: dict[str, list[tuple]]) -> dict:
    """The soak report's memory keys: ``rss_flat`` (:func:`rss_flat` holds for every
    robot-graph process; the simulator, which stands for the robot and its world, is
    judged in ``rss_flat_by_process`` but not in it), ``rss_flat_by_process``,
    ``rss_slope_mb_per_min`` and ``rss_shm_mb``: per process its last VmRSS, the shared
    pages in it (last, max) and the size of the shared memory it maps (max); ``shm_by_run``
    holds (t, VmRSS, RssShmem, mapped) per incarnation."""
    by_process: dict[str, list[tuple]] = {}
    for key, pts in shm_by_run.items():
        by_process.setdefault(key.rsplit('#', 1)[0], []).extend(pts)
    mapped = rss_growth({n: [(p[0], p[3]) for p in pts] for n, pts in by_process.items()})
    flat = rss_flat(by_run, growth, mapped)
    shm = {}
    for name, pts in by_process.items():
        pts = sorted(pts)
        shm[name] = {'rss_last': pts[-1][1], 'shmem_last': pts[-1][2],
                     'shmem_max': max(p[2] for p in pts),
                     'mapped_max': max(p[3] for p in pts)}
    robot = [flat[n]['flat'] for n in SOAK_KILLS if n in flat]
    return {'rss_flat': bool(robot) and all(robot), 'rss_flat_by_process': flat,
            'rss_slope_mb_per_min': {n: f['slope_mb_per_min'] for n, f in flat.items()},
            'rss_shm_mb': shm}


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
            f'{growth}' + (f"; RSS flat: {'yes' if r['rss_flat'] else 'no'}"
                           if 'rss_flat' in r else ''))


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


def _memory_read(r: dict, graph: dict[str, float]) -> str:
    """The Read's memory bullet: the RSS-flat verdict (:func:`memory_report`) and why."""
    flat = r['rss_flat_by_process']
    fitted = {k: f for k, f in flat.items() if k != 'sim_vehicle'
              and f['slope_mb_per_min'] is not None}
    steep = max(fitted, key=lambda k: fitted[k]['slope_mb_per_min']) if fitted else None
    shm = {k: v for k, v in r.get('rss_shm_mb', {}).items() if k != 'sim_vehicle'}
    most = max(shm, key=lambda k: shm[k]['shmem_max']) if shm else None
    sim = flat.get('sim_vehicle')
    text = (f"RSS flat: {'yes' if r['rss_flat'] else 'no'}, by the rule (own memory = RSS "
            f"less the shared-memory pages it maps; every incarnation alive "
            f"{RSS_MIN_LIFE_S / 60:.0f} minutes after a {RSS_WARMUP_S / 60:.0f}-minute "
            f"warm-up at most {RSS_SLOPE_MAX_MB_PER_MIN} MB/min, each process and the "
            f"shared memory it maps grown at most {RSS_GROWTH_MAX_MB:.0f} MB over the soak): "
            f"the robot-graph processes' own memory grew {min(graph.values()):+.1f} to "
            f"{max(graph.values()):+.1f} MB")
    if steep is not None:
        f = fitted[steep]
        text += (f", the steepest slope {f['slope_mb_per_min']} MB/min ({f['run']}, "
                 f"{f['minutes']} minutes)")
    not_flat = [k for k, f in flat.items() if k != 'sim_vehicle' and not f['flat']]
    if not_flat:
        text += f"; not flat: {', '.join(not_flat)}"
    if sim is not None:
        text += (f". The simulator (not a robot process, not judged): {sim['growth_mb']:+.1f}"
                 f" MB, {sim['slope_mb_per_min']} MB/min, "
                 f"{'flat' if sim['flat'] else 'not flat'} by the same rule")
    if most is not None and shm[most]['shmem_max'] > 0:
        text += (f". Shared pages counted in RSS: up to {shm[most]['shmem_max']} MB "
                 f"({most}, of {shm[most]['mapped_max']} MB of shared memory it maps: the "
                 "simulator's frame segment, resident in the simulator from its start)")
    return text + '.'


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
    if graph and 'rss_flat' in r:
        out.append(_memory_read(r, graph))
    elif graph:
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


def _rss_table(r: dict) -> list[str]:
    """The page's RSS table of a report without the memory keys (VmRSS only)."""
    lines = ['RSS per process (MB): last sample, and growth = median of the last 5 minutes '
             'minus median of the first 5 minutes after a 1-minute warm-up (restarted '
             'processes included):', '']
    longest = r.get('rss_longest_run', {})
    if not longest:
        return lines + ['| process | RSS at the end | growth |', '|---|---|---|'] + [
            f"| {k} | {_fmt(r['rss_last_mb'].get(k))} | {v:+.1f} |"
            for k, v in r['rss_growth_mb'].items()]
    return lines + ['| process | RSS at the end | growth | its longest-lived incarnation: '
                    'minutes, growth |', '|---|---|---|---|'] + [
        f"| {k} | {_fmt(r['rss_last_mb'].get(k))} | {v:+.1f} | "
        + (f"{longest[k]['minutes']}, {longest[k]['growth_mb']:+.1f} |"
           if k in longest else '- |') for k, v in r['rss_growth_mb'].items()]


def _memory_table(r: dict) -> list[str]:
    """The page's memory table (:func:`memory_report`)."""
    flat, shm = r['rss_flat_by_process'], r.get('rss_shm_mb', {})
    lines = [f"Memory per process (MB). RSS = VmRSS; shared = the shared-memory pages in "
             "it (Fast DDS segments, the simulator's frame segment for the camera_ingests); "
             "own = RSS less shared; growth = median of the last 5 minutes minus the first "
             f"5 after a {RSS_WARMUP_S / 60:.0f}-minute warm-up (restarted incarnations "
             "included); slope = the steepest least-squares slope of own memory among the "
             f"incarnations alive {RSS_MIN_LIFE_S / 60:.0f} minutes after their warm-up "
             f"(bound {RSS_SLOPE_MAX_MB_PER_MIN} MB/min; growth bound "
             f"{RSS_GROWTH_MAX_MB:.0f} MB, also for the shared memory mapped):", '',
             '| process | RSS at the end | shared in it: end (max) | shared memory mapped '
             '(max) | own at the end | own growth | slope MB/min (incarnation, minutes) | '
             'flat |', '|---|---|---|---|---|---|---|---|']
    for k, g in r['rss_growth_mb'].items():
        f, m = flat.get(k, {}), shm.get(k, {})
        slope = (f"{f['slope_mb_per_min']} ({f['run']}, {f['minutes']})"
                 if f.get('slope_mb_per_min') is not None else '- (none alive that long)')
        lines.append(f"| {k} | {_fmt(m.get('rss_last'))} | {_fmt(m.get('shmem_last'))} "
                     f"({_fmt(m.get('shmem_max'))}) | {_fmt(m.get('mapped_max'))} | "
                     f"{_fmt(r['rss_last_mb'].get(k))} | {g:+.1f} | {slope} | "
                     f"{'yes' if f.get('flat') else 'no'} |")
    return lines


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
    lines += _memory_table(r) if 'rss_flat' in r else _rss_table(r)
    lines += ['', 'Every fault (time from the start, what, recovery in s, delivered = what '
              "reached the restarted node's reader over what its senders sent, processed = "
              'what it processed over the same):', '',
              '| t (s) | fault | process | hold (s) | recovery (s) | delivered | processed |',
              '|---|---|---|---|---|---|---|']
    lines += [f"| {f['at_s']} | {f['kind']} | {f['process']} | {f['hold_s']} | "
              f"{_fmt(f['recovery_s'])} | {_fmt(f.get('delivered'))} | "
              f"{_fmt(f.get('processed'))} |" for f in r['faults']]
    return '\n'.join(lines) + '\n'
