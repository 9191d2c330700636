"""Align and compare two ``cmd_vel`` streams by the camera frame that caused each command.

ROS-free. Used by the replay test (``test/test_replay.py``): a live run and a replay of its
recorded camera topics are each observed by a probe that logs, in arrival order, every
``indicators`` message (its header stamp = the source frame's stamp) and every ``cmd_vel``,
and keeps each frame's indicators and center steering by stamp. :func:`attribute` finds the
command that answered each frame (by value: Algorithm 1 on that frame's indicators and a
nearby center steering, since arrival order across topics is not reliable), :func:`compare`
matches two runs' answers by frame stamp, :func:`shifted` is the negative control, and
:func:`after_a_gap` finds the frames whose fusion history differs between the runs.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from multicam_drive.core.controller import ControllerParams, ShaperParams, decide, target_command
from multicam_drive.core.indicators import Indicators

IND = 'ind'
CMD = 'cmd'


@dataclass
class Comparison:
    """Result of :func:`compare` (figures for a report; ``ok`` for a test)."""

    tol: float
    live_frames: int
    replay_frames: int
    matched: int
    match_fraction: float            # matched / live_frames
    max_abs_diff_v: float
    max_abs_diff_w: float
    mismatches: list[tuple[int, tuple[float, float], tuple[float, float]]] = \
        field(default_factory=list)  # (stamp, live, replay) beyond tol

    @property
    def ok(self) -> bool:
        return not self.mismatches


def compare(live: dict[int, tuple[float, float]], replay: dict[int, tuple[float, float]],
            tol: float, exclude: Iterable[int] = ()) -> Comparison:
    """Match the two answer maps by frame stamp (leaving out ``exclude``, e.g. the
    :func:`restarts` of either run); a matched pair differing by more than ``tol`` in
    linear.x or angular.z is a mismatch. ``match_fraction`` counts excluded frames as
    unmatched."""
    if not tol >= 0:
        raise ValueError(f'tol must be >= 0, got {tol}')
    common = sorted((set(live) & set(replay)) - set(exclude))
    dv = dw = 0.0
    bad = []
    for s in common:
        (lv, lw), (rv, rw) = live[s], replay[s]
        ev, ew = abs(lv - rv), abs(lw - rw)
        dv, dw = max(dv, ev), max(dw, ew)
        if ev > tol or ew > tol:
            bad.append((s, live[s], replay[s]))
    return Comparison(tol=tol, live_frames=len(live), replay_frames=len(replay),
                      matched=len(common),
                      match_fraction=len(common) / len(live) if live else 0.0,
                      max_abs_diff_v=dv, max_abs_diff_w=dw, mismatches=bad)


def shifted(stream: dict[int, tuple[float, float]], k: int = 1) -> dict[int, tuple[float, float]]:
    """The same commands assigned to the frame ``k`` later (a replay that is one frame off):
    the negative control that :func:`compare` must reject."""
    stamps = sorted(stream)
    return {stamps[i + k]: stream[stamps[i]] for i in range(len(stamps) - k)}


def expected_command(ind: Indicators, steering: float, params: ControllerParams,
                     shaper: ShaperParams, hold: str | None = None) -> tuple[float, float]:
    """Algorithm 1's command for ``ind`` and the center steering ``steering``, clipped to the
    shaper's magnitude limits (what the controller sends when its rate limits do not bind).
    ``hold``: the avoid side the frame's published decision holds (controller.hold_of)."""
    v, w = target_command(decide(ind, steering, params, hold), shaper.v_max,
                          shaper.max_yaw_rate)
    return (max(0.0, min(shaper.v_max, v)),
            max(-shaper.max_yaw_rate, min(shaper.max_yaw_rate, w)))


@dataclass(frozen=True)
class Answer:
    """The command that answered one frame and the center-steering frame it was made with."""

    v: float
    w: float
    steering_stamp: int


def attribute(events: Sequence[tuple], indicators: dict[int, Indicators],
              steerings: dict[int, float], params: ControllerParams, shaper: ShaperParams,
              tol: float, window: int = 3, frame_ns: int = 50_000_000,
              holds: dict[int, str | None] | None = None) -> dict[int, Answer]:
    """Frame stamp -> the command that answered it, found by value.

    ``events`` in arrival order: ``('ind', stamp_ns)`` and ``('cmd', v, w)``; ``indicators``
    and ``steerings`` the frames' values by stamp. The controller answers indicators k at
    once with Algorithm 1 on them and the newest center steering it has (frame k's, or an
    earlier one when it handled the indicators first), but a probe may see a frame's
    indicators and its answer in either order, so each command is given to the nearby
    unanswered frame (up to ``window`` indicators either side, the nearest first) whose
    :func:`expected_command` with a steering frame within ``window`` frames (the frame's own
    first) equals it within ``tol``; ``holds`` gives each frame's published avoid side
    (controller.hold_of of the decision in its indicators message). Commands nothing
    explains (start-up and watchdog zeros, a rate-limited command right after one) answer no
    frame.
    """
    order: list[int] = []
    answered: dict[int, Answer] = {}
    cmd_at: list[tuple[int, float, float]] = []     # (indicators seen before it, v, w)
    for ev in events:
        if ev[0] == IND:
            order.append(int(ev[1]))
        elif ev[0] == CMD:
            cmd_at.append((len(order), float(ev[1]), float(ev[2])))
        else:
            raise ValueError(f'unknown event kind {ev[0]!r} (expected {IND!r} or {CMD!r})')
    steer_stamps = sorted(steerings)
    for n, v, w in cmd_at:
        before = order[max(0, n - window):n][::-1]
        after = order[n:n + window]
        cands = [k for pair in zip(before + [None] * window, after + [None] * window)
                 for k in pair if k is not None]
        found = None
        for k in cands:
            if k in answered or k not in indicators:
                continue
            near = sorted((s for s in steer_stamps if abs(s - k) <= window * frame_ns),
                          key=lambda s: (abs(s - k), s > k))
            for s in near:
                ev, ew = expected_command(indicators[k], steerings[s], params, shaper,
                                          (holds or {}).get(k))
                if abs(ev - v) <= tol and abs(ew - w) <= tol:
                    found = (k, s)
                    break
            if found:
                break
        if found:
            answered[found[0]] = Answer(v, w, found[1])
    return answered


def after_a_gap(a: dict[int, Indicators], b: dict[int, Indicators], tol: float) -> set[int]:
    """Frames both runs fused but after a frame only one of them fused, up to the first frame
    on which every indicator agrees again (within ``tol``).

    Fusion carries state from frame to frame (min_wc_rise caps how far min(Wc) rises since
    the previous fused frame; the avoid branch holds its side), so a frame one run lost
    changes what the next frames read in the other, until that state has caught up."""
    out: set[int] = set()
    diverged = False
    for k in sorted(set(a) | set(b)):
        if (k in a) != (k in b):
            diverged = True
            continue
        x, y = a[k].as_dict(), b[k].as_dict()
        same = all(abs(x[f] - y[f]) <= tol for f in x)
        if diverged and not same:
            out.add(k)
        else:
            diverged = False
    return out
