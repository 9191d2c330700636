"""The rule-based controller (docs/method.md section 5, the paper's Algorithm 1) and the output
shaping the paper leaves open (limits on speed, yaw rate and their rates of change). No ROS.

REP-103 throughout: positive steering / ``angular.z`` turns LEFT.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from multicam_drive.core.indicators import Indicators

BRANCHES = ('keep', 'avoid', 'navigate')
# compute_indicators takes M_i from the route command (G_i) at Lc >= 0.5 and from the
# obstacle ahead (1 - Lc) below: only the former is a turn (ControllerParams.nav_bearing)
TURN_LC = 0.5


@dataclass(frozen=True)
class ControllerParams:
    sigma: float = 0.5   # Lc below this: obstacle avoidance instead of intersection turns
    m_eps: float = 0.1   # M_i above this takes the navigation branch (docs/method.md, "Why m_eps")
    avoid_hold: float = 0.1  # avoid branch: keep the held side unless the other's mean(W2)
    #                          is larger by more than this (0 = the paper's per-frame argmax)
    # navigate branch: entered only once the turn side's best window W3 lies at least this
    # far off the heading (deg; 0 = the paper, entered wherever M_i > m_eps), then kept
    # while M_i > m_eps (docs/method.md, Departures)
    nav_bearing: float = 60.0
    # navigate branch: steer at least this fraction of the network's steering s_p toward the
    # turn side when s_p points there (0 = the paper: theta_t alone). Into a turn to the
    # traffic side the lane itself bends into the side road and the lane-keeping network
    # steers it (|s_p| ~0.8), while theta_t falls to ~0.2 as the robot turns: the turn ran
    # wide into the other lane (docs/method.md, Departures)
    nav_follow_net: float = 1.0
    # navigate branch: velocity scale Lc * (1 - nav_slow * |steering|) (0 = the paper: Lc).
    # At 1 m/s and the yaw-rate limit a turn cannot be tighter than ~0.67 m, and a turn to
    # the traffic side follows its lane on 0.625 m: slowing with the steering tightens the
    # sharp turn and leaves the wide one (|steering| ~0.3) near full speed
    nav_slow: float = 0.5
    # a turn navigated within this many seconds (fusion keeps the time; 0 = only the frame
    # just before) may resume without the nav_bearing test, and an avoid branch entered
    # from it holds the turn's side as avoid_hold holds its own. P(intersection) on the
    # turn side dips as the robot rotates into the side road, each dip a keep frame whose
    # lane-keeping steering points back along the road being left; a turn so weakened ends
    # facing the corner (Lc < sigma), where the two sides' mean(W2) tie and the per-frame
    # argmax sent the robot back onto the road it was leaving: a missed turn
    nav_turn_hold: float = 0.5
    # the avoid branch begins only once Lc has stayed under sigma for this many seconds
    # (fusion keeps the time; 0 = the paper: the first frame under sigma), and goes on while
    # one of the last avoid_after seconds avoided. Following a car that drives about as fast
    # as the robot, Lc hovers at sigma frame to frame (0.46 / 0.66): each frame under it
    # swerved toward the other lane by ~0.2 and each keep frame steered back by less, so
    # the robot drifted out and drove beside the car, never passing it. An obstacle that
    # truly blocks the lane keeps Lc under sigma, and is avoided avoid_after later
    avoid_after: float = 0.3


@dataclass(frozen=True)
class Decision:
    """The outcome of Algorithm 1 for one step.

    ``steering`` is in [-1, 1]; ``velocity_scale`` = Lc (the navigate branch: Lc * (1 -
    nav_slow * |steering|)), so linear.x = velocity_scale * v_max.
    ``ratios`` = (left, center, right): each camera's share of the indicators that decided
    the step (the paper's Fig. 5), summing to 1. Navigation branches: center = Mc, the chosen
    side = M_i. Keep branch: center = 1 (its steering and Lc decide), the damping side =
    1 - L_i (how much that camera cut the turn back).
    """

    branch: str
    side: str
    steering: float
    velocity_scale: float
    ratios: tuple[float, float, float]


def _shares(left: float, center: float, right: float) -> tuple[float, float, float]:
    total = left + center + right
    if total <= 0.0:
        return (0.0, 1.0, 0.0)
    return (left / total, center / total, right / total)


def _pick(*margins: float, s_p: float) -> str:
    """'left' for the first clearly positive margin, 'right' for a clearly negative one;
    all tied: the side the network steers to (as the keep branch does)."""
    for m in margins:
        if m > 1e-12:
            return 'left'
        if m < -1e-12:
            return 'right'
    return 'left' if s_p > 0 else 'right'


def hold_of(decision: Decision | None) -> str | None:
    """The side an avoid decision holds for the next frame's :func:`decide` (else None)."""
    return decision.side if decision is not None and decision.branch == 'avoid' else None


def turning_of(decision: Decision | None) -> str | None:
    """The side a navigate decision turns to, for the next frame's :func:`decide` (else
    None): a turn once begun is not held back by ``nav_bearing``."""
    return decision.side if decision is not None and decision.branch == 'navigate' else None


def decide(ind: Indicators, s_p: float, params: ControllerParams = ControllerParams(),
           hold: str | None = None, turning: str | None = None,
           may_avoid: bool = True) -> Decision:
    """Algorithm 1: pick the branch and the steering from the indicators and the center
    camera's predicted steering ``s_p`` (in [-1, 1], positive = left).

    ``hold``: the side the previous frame avoided to (:func:`hold_of`; fusion also passes
    a turn navigated within ``params.nav_turn_hold``). Turning toward the
    freer side makes that side less free, so the per-frame argmax of mean(W2) flips side
    every frame or two when the sides are close, and a robot turning on the spot in front
    of an obstacle rocks left-right and never clears it (the simulator's "stuck"). The held
    side is kept unless the other one is freer by more than ``params.avoid_hold``.

    ``turning``: the side the previous frame navigated to (:func:`turning_of`; fusion
    also passes one navigated within ``params.nav_turn_hold``). Before a
    junction the turn side's camera sees the other lane running ahead, its freest window
    the one at the camera's front edge (the smallest bearing): the paper's navigate branch
    steers there from the moment P(intersection) rises, metres early, and cuts the corner
    across the other lane. Here a turn begins (the keep branch until then) once that best
    window lies ``params.nav_bearing`` degrees or more off the heading, where the side road
    is beside the robot, and goes on while M_i > m_eps whatever the bearing as the robot
    turns.

    ``may_avoid``: False keeps the keep branch where Lc < sigma would avoid (fusion: Lc has
    not yet stayed under sigma for ``params.avoid_after``); its speed is still Lc."""
    s_p = max(-1.0, min(1.0, float(s_p)))
    scale = max(0.0, min(1.0, ind.Lc))
    act = ind.M_l > params.m_eps or ind.M_r > params.m_eps
    if act and ind.Lc < params.sigma and not may_avoid:
        act = False
    if act and ind.Lc >= max(params.sigma, TURN_LC) and params.nav_bearing > 0.0:
        # the navigate branch's side (as below): has its turn begun, or may it begin?
        side = _pick(ind.M_l - ind.M_r, s_p=s_p)
        theta_i = ind.theta_l if side == 'left' else ind.theta_r
        act = side == turning or abs(theta_i) >= math.radians(params.nav_bearing)
    if act:
        # exact ties fall through to the next criterion, then to the network's steering,
        # so mirrored inputs always give mirrored outputs
        if ind.Lc < params.sigma:
            branch = 'avoid'
            side = _pick(ind.mean_W2_l - ind.mean_W2_r, ind.M_l - ind.M_r, s_p=s_p)
            # the argmax side's lead in mean(W2) over the held one
            lead = abs(ind.mean_W2_l - ind.mean_W2_r)
            if hold in ('left', 'right') and side != hold and lead <= params.avoid_hold:
                side = hold
        else:
            branch = 'navigate'
            side = _pick(ind.M_l - ind.M_r, s_p=s_p)
        m_i, theta_i = (ind.M_l, ind.theta_l) if side == 'left' else (ind.M_r, ind.theta_r)
        # vector Mc at 0 deg plus vector M_i at theta_i; steering = its angle / 90 deg
        theta_t = math.atan2(m_i * math.sin(theta_i), ind.Mc + m_i * math.cos(theta_i))
        steering = max(-1.0, min(1.0, theta_t / (math.pi / 2.0)))
        if branch == 'navigate':
            toward = 1.0 if side == 'left' else -1.0
            steering = toward * max(toward * steering, params.nav_follow_net * toward * s_p)
            scale *= max(0.0, 1.0 - params.nav_slow * abs(steering))
        ratios = _shares(m_i if side == 'left' else 0.0, ind.Mc,
                         m_i if side == 'right' else 0.0)
    else:
        branch = 'keep'
        side = 'left' if s_p > 0 else 'right'
        l_i = ind.L_l if side == 'left' else ind.L_r
        steering = s_p * l_i
        damp = (1.0 - l_i) if s_p != 0.0 else 0.0
        ratios = _shares(damp if side == 'left' else 0.0, 1.0,
                         damp if side == 'right' else 0.0)
    return Decision(branch=branch, side=side, steering=steering, velocity_scale=scale,
                    ratios=ratios)


@dataclass(frozen=True)
class ShaperParams:
    """Output limits. v_max and max_yaw_rate size the command; the others bound its change."""

    v_max: float = 1.0          # m/s
    max_yaw_rate: float = 1.5   # rad/s at |steering| = 1
    max_accel: float = 1.0      # m/s^2, speeding up
    max_decel: float = 2.0      # m/s^2, slowing down
    max_yaw_accel: float = 6.0  # rad/s^2


def target_command(decision: Decision, v_max: float, max_yaw_rate: float
                   ) -> tuple[float, float]:
    """(linear.x, angular.z) before rate limiting."""
    return decision.velocity_scale * v_max, decision.steering * max_yaw_rate


def _approach(current: float, target: float, up: float, down: float) -> float:
    """Move ``current`` toward ``target`` by at most ``up`` (away from 0) / ``down``
    (toward 0)."""
    delta = target - current
    toward_zero = abs(target) < abs(current) or (current != 0 and target * current < 0)
    limit = down if toward_zero else up
    return current + max(-limit, min(limit, delta))


class CommandShaper:
    """Rate- and magnitude-limits the commands; stateful (the last output)."""

    def __init__(self, params: ShaperParams = ShaperParams()):
        self.params = params
        self.v = 0.0
        self.w = 0.0

    def reset(self) -> None:
        self.v = 0.0
        self.w = 0.0

    def shape(self, v_target: float, w_target: float, dt: float) -> tuple[float, float]:
        p = self.params
        dt = max(0.0, min(float(dt), 0.25))  # a long gap never allows a jump
        v_target = max(0.0, min(p.v_max, v_target))
        w_target = max(-p.max_yaw_rate, min(p.max_yaw_rate, w_target))
        self.v = _approach(self.v, v_target, p.max_accel * dt, p.max_decel * dt)
        self.w = _approach(self.w, w_target, p.max_yaw_accel * dt, p.max_yaw_accel * dt)
        return self.v, self.w


#: the line a driver logs when the supervisor stops driving (state: stale, disabled,
#: estop); the benchmark counts the stale ones to spot a graph that fell behind lock-step
STOPPING_LOG = 'stopping: {state}'


class DriveSupervisor:
    """Safety around the decision fusion made: stale input -> zero, e-stop wins, enable
    gating, output limits, and when a twist goes out at all.

    The one input is Algorithm 1's :class:`Decision` for a frame (indicator_fusion decides,
    once a frame, and publishes it with the indicators); ``target_command`` turns it into
    (v, w) and the shaper limits it. Times are seconds on the node's clock. An input is
    stale ``timeout`` s after it arrived; with ``max_stamp_age`` > 0 also when its frame's
    stamp (ns, given to the setter) is more than that many seconds behind ``now``: a backlog
    delivered late is as old as its frames, not as its arrival (0 = off, for sources whose
    stamps are on another clock than the node's). A clock that runs backwards (sim reset,
    bag loop) drops the input (-> stale).

    :meth:`tick` says what to send, so cmd_vel can be shared with teleop or nav2: a fresh
    input while driving sends its command; stale while enabled sends zeros on every tick
    (the robot must stop and keep stopped); entering ``'disabled'`` or ``'estop'`` sends one
    zero, then nothing (another driver may own cmd_vel), unless ``zero_while_disabled``
    asks for zeros on every tick there too.
    """

    def __init__(self, shaper: ShaperParams = ShaperParams(), timeout: float = 0.5,
                 enabled: bool = False, max_stamp_age: float = 0.0,
                 zero_while_disabled: bool = False):
        self.shaper = CommandShaper(shaper)
        self.timeout = timeout
        self.max_stamp_age = max_stamp_age
        self.enabled = enabled
        self.zero_while_disabled = zero_while_disabled
        self.estopped = False
        self.decision: Decision | None = None
        self.state = 'starting'    # of the last tick: 'driving', 'estop', 'disabled', 'stale'
        self._stamp: int | None = None
        self._rx: float | None = None
        self._last_t: float | None = None
        self._shaped_stamp: int | None = None   # the frame stamp of the last shaped command

    def _clock(self, now: float) -> None:
        if self._last_t is not None and now < self._last_t:
            self.decision = None
            self._rx = self._stamp = None
            self._last_t = self._shaped_stamp = None
            self.shaper.reset()

    def _take(self, now: float, stamp: int | None) -> None:
        self._clock(now)
        self._rx, self._stamp = now, stamp

    def set_decision(self, decision: Decision, now: float, stamp: int | None = None) -> None:
        """``stamp``: the decided frame's (ns), for ``max_stamp_age``."""
        self._take(now, stamp)
        self.decision = decision

    def set_estop(self, active: bool) -> None:
        self.estopped = bool(active)
        if self.estopped:
            self.shaper.reset()
            self._shaped_stamp = None

    def set_enabled(self, enabled: bool) -> None:
        self.enabled = bool(enabled)
        if not self.enabled:
            self.shaper.reset()
            self._shaped_stamp = None

    def stale(self, now: float) -> bool:
        if self._rx is None or not 0.0 <= now - self._rx <= self.timeout:
            return True
        return self.max_stamp_age > 0.0 and self._stamp is not None and \
            now - self._stamp * 1e-9 > self.max_stamp_age

    def state_at(self, now: float) -> str:
        """The state at ``now``; e-stop wins over disabled, disabled over stale."""
        self._clock(now)
        if self.estopped:
            return 'estop'
        if not self.enabled:
            return 'disabled'
        return 'stale' if self.stale(now) else 'driving'

    def command(self, now: float) -> tuple[float, float, str]:
        """(v, w, state) at ``now``: the shaped command while driving, else zero."""
        return self._command(now, self.state_at(now))

    def _command(self, now: float, state: str) -> tuple[float, float, str]:
        dt = 0.0 if self._last_t is None else now - self._last_t
        self._last_t = now
        if state == 'driving':
            v, w = self.shaper.shape(*self._target(), max(dt, self._frame_dt()))
            self._shaped_stamp = self._stamp
            return v, w, state
        self.shaper.reset()
        self._shaped_stamp = None
        return 0.0, 0.0, state

    def zeros_allowed(self) -> bool:
        """Whether a zero twist may go out outside :meth:`tick` (a node rejecting a bad
        frame): while driving, or with ``zero_while_disabled``; disabled or e-stopped, cmd_vel
        belongs to whoever else drives."""
        return (self.enabled and not self.estopped) or self.zero_while_disabled

    def _frame_dt(self) -> float:
        """The time between the frames of this command and the last one (s), at most
        ``timeout``. The limits step over the longer of this and the node clock's step: a
        frame can arrive before the clock message of its own time step (sim time: /clock and
        the results travel on different topics), and its command must then move as far as the
        frames say time went on, not stand still for a zero clock step."""
        if self._stamp is None or self._shaped_stamp is None:
            return 0.0
        return min(max(0.0, (self._stamp - self._shaped_stamp) * 1e-9), self.timeout)

    def tick(self, now: float, fresh_input: bool = False) -> tuple[float, float, str] | None:
        """What to send at ``now``: (v, w, state), or None to stay silent. ``fresh_input``:
        called for a new input (else a timer or an e-stop / enable message)."""
        state = self.state_at(now)
        entered, self.state = state != self.state, state
        if state == 'driving':
            return self._command(now, state) if fresh_input else None
        # a silent tick still counts as a zero step: the first command after it is limited
        # from rest over one tick, not over the whole silence
        out = self._command(now, state)
        return out if state == 'stale' or entered or self.zero_while_disabled else None

    def _target(self) -> tuple[float, float]:
        """(v, w) before shaping: the decision's."""
        p = self.shaper.params
        return target_command(self.decision, p.v_max, p.max_yaw_rate)


class TargetSupervisor(DriveSupervisor):
    """The same safety (stale -> zero, e-stop wins, enable gating, clock jumps, limits, when
    to send) for a policy that yields (v, w) itself (the end-to-end baselines):
    ``set_target`` is its one input and goes stale ``timeout`` after it arrived, or
    (``max_stamp_age`` > 0) once its frame's stamp is older than that."""

    def __init__(self, shaper: ShaperParams = ShaperParams(), timeout: float = 0.5,
                 enabled: bool = False, max_stamp_age: float = 0.0,
                 zero_while_disabled: bool = False):
        super().__init__(shaper, timeout, enabled, max_stamp_age, zero_while_disabled)
        self.target = (0.0, 0.0)

    def set_target(self, v: float, w: float, now: float, stamp: int | None = None) -> None:
        """``stamp``: the camera frame's (ns), for ``max_stamp_age``."""
        self._take(now, stamp)
        self.target = (float(v), float(w))

    def _target(self) -> tuple[float, float]:
        return self.target
