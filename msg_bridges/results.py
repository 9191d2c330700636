"""Per-frame perception results, route commands, indicators <-> standard ROS messages.

Standard messages only (common_interfaces), each with a ``std_msgs/Header`` that carries the
source camera image's stamp and frame_id, so fusion can match frames by stamp and the
controller can detect staleness.

Mapping (topic: message, layout):

* ``bottom_pixels``: ``sensor_msgs/Image``, encoding ``32FC1``, height 1, width W, little
  endian, step 4W; pixel u = the bottom-pixel row of column u in pixels of the model input
  (0 = top row, H-1 = bottom row).
* ``surprise``: the ``bottom_pixels`` layout; pixel u = how unexpected image column u is
  (``multicam_drive.core.alvinn.column_surprise``: mean |expected - actual| of the retina
  column under it, in [0, 2]).
* ``steering``: ``sensor_msgs/JointState``, name ``['steering']``, position ``[s]``,
  s in [-1, 1], positive = LEFT.
* ``intersection``: ``sensor_msgs/JointState``, name ``['p_intersection']``, position ``[p]``,
  p in [0, 1].
* ``command``: ``sensor_msgs/JointState``, name ``[cmd]``, position ``[confidence]``; cmd one
  of ``turn_left``, ``go_forward``, ``turn_right``; confidence in [0, 1].
* ``indicators``: ``sensor_msgs/JointState``, name = :data:`INDICATOR_FIELDS` in that order,
  position = their values (angles in rad; ``branch`` 0 keep / 1 avoid / 2 navigate; ``side``
  +1 left / -1 right; ``center_only`` 1 when fusion fell back to the center-only rule).

``JointState`` is used as the standard "named float array with a header": it plots by name in
Foxglove / PlotJuggler, echoes readably, and needs no custom interface package. A route command
can be given by hand the same way (``name: [turn_left], position: [1.0]``).

The bottom-pixel row is relative to an image of height H that the message does not carry:
consumers take H as a parameter (``image_height``, the model input height) and every row
must lie in [0, H-1].

Every decoder raises :class:`~multicam_drive.msg_bridges.errors.BridgeError` with a message naming
the field
and the offending value; nothing else escapes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Header

from multicam_drive.core.controller import BRANCHES, Decision
from multicam_drive.core.indicators import COMMANDS, Indicators
from multicam_drive.msg_bridges.errors import BridgeError

_IND_KEYS = tuple(Indicators.__dataclass_fields__)
DECISION_FIELDS = ('branch', 'side', 'steering', 'velocity_scale',
                   'ratio_left', 'ratio_center', 'ratio_right')
INDICATOR_FIELDS = _IND_KEYS + DECISION_FIELDS
MAX_WIDTH = 8192


@dataclass(frozen=True)
class Stamp:
    """A header's stamp (integer nanoseconds) and frame_id."""

    ns: int
    frame_id: str

    @property
    def sec(self) -> float:
        return self.ns * 1e-9


def read_header(header: Header, field: str = 'header') -> Stamp:
    """Validated stamp of a header (nanosec must be < 1e9, sec >= 0)."""
    sec, nsec = int(header.stamp.sec), int(header.stamp.nanosec)
    if sec < 0 or not 0 <= nsec < 1_000_000_000:
        raise BridgeError('stamp', f'{field}.stamp is not a valid time: sec={sec}, '
                                   f'nanosec={nsec}')
    return Stamp(sec * 1_000_000_000 + nsec, str(header.frame_id))


def make_header(stamp_ns: int, frame_id: str = '') -> Header:
    h = Header(frame_id=frame_id)
    h.stamp.sec, h.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return h


def _finite(value: float, field: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise BridgeError('nan', f'{field} must be a finite number, got {v!r}')
    return v


# --- bottom pixels -----------------------------------------------------------------------

def bottom_pixels_to_msg(rows: np.ndarray, header: Header) -> Image:
    rows = np.ascontiguousarray(rows, dtype='<f4').reshape(-1)
    msg = Image(header=header, height=1, width=int(rows.shape[0]), encoding='32FC1',
                is_bigendian=0, step=4 * int(rows.shape[0]))
    msg.data = rows.tobytes()
    return msg


def msg_to_bottom_pixels(msg: Image, image_height: int) -> tuple[Stamp, np.ndarray]:
    """(stamp, rows float64 (W,)) of a ``bottom_pixels`` message."""
    stamp = read_header(msg.header)
    if msg.encoding != '32FC1':
        raise BridgeError('encoding', f'bottom_pixels.encoding must be 32FC1, got '
                                      f'{msg.encoding!r}')
    if msg.height != 1:
        raise BridgeError('shape', f'bottom_pixels.height must be 1, got {msg.height}')
    width = int(msg.width)
    if not 4 <= width <= MAX_WIDTH:
        raise BridgeError('shape', f'bottom_pixels.width must be in [4, {MAX_WIDTH}], got '
                                   f'{width}')
    if msg.step < 4 * width:
        raise BridgeError('step', f'bottom_pixels.step {msg.step} is smaller than 4*width '
                                  f'= {4 * width}')
    data = msg.data
    if len(data) < 4 * width:
        raise BridgeError('size', f'bottom_pixels.data has {len(data)} bytes, needs '
                                  f'{4 * width}')
    big = bool(msg.is_bigendian)
    dtype = '>f4' if big else '<f4'
    rows = np.frombuffer(bytes(data[:4 * width]), dtype=dtype).astype(np.float64)
    if not np.all(np.isfinite(rows)):
        bad = int(np.flatnonzero(~np.isfinite(rows))[0])
        raise BridgeError('nan', f'bottom_pixels column {bad} is {rows[bad]!r}; rows must be '
                                 'finite')
    if rows.min() < 0 or rows.max() > image_height - 1:
        bad = int(np.argmax((rows < 0) | (rows > image_height - 1)))
        raise BridgeError('range', f'bottom_pixels column {bad} = {rows[bad]:g} is outside '
                                   f'[0, image_height-1 = {image_height - 1}]')
    return stamp, rows


# --- surprise (the expectation filter's obstacle cue) --------------------------------------

SURPRISE_MAX = 2.0     # mean |expected - actual| of retinas in [-1, 1]


def surprise_to_msg(scores: np.ndarray, header: Header) -> Image:
    """Per image column surprise (multicam_drive.core.alvinn.column_surprise) in the
    ``bottom_pixels`` layout: 32FC1, height 1, width W."""
    return bottom_pixels_to_msg(scores, header)


def msg_to_surprise(msg: Image) -> tuple[Stamp, np.ndarray]:
    """(stamp, scores float64 (W,)) of a ``surprise`` message; every score in
    [0, SURPRISE_MAX]."""
    stamp = read_header(msg.header)
    if msg.encoding != '32FC1' or msg.height != 1:
        raise BridgeError('encoding', f'surprise must be 32FC1 of height 1, got '
                                      f'{msg.encoding!r} height {msg.height}')
    width = int(msg.width)
    if not 1 <= width <= MAX_WIDTH or msg.step < 4 * width or len(msg.data) < 4 * width:
        raise BridgeError('shape', f'surprise: width {width}, step {msg.step}, '
                                   f'{len(msg.data)} bytes do not fit')
    dtype = '>f4' if msg.is_bigendian else '<f4'
    scores = np.frombuffer(bytes(msg.data[:4 * width]), dtype=dtype).astype(np.float64)
    if not np.all(np.isfinite(scores)) or scores.min() < 0 or scores.max() > SURPRISE_MAX:
        bad = int(np.argmax(~np.isfinite(scores) | (scores < 0) | (scores > SURPRISE_MAX)))
        raise BridgeError('range', f'surprise column {bad} = {scores[bad]!r} is outside '
                                   f'[0, {SURPRISE_MAX:g}]')
    return stamp, scores


# --- named scalars (JointState) ---------------------------------------------------------

def _named_to_msg(names: tuple[str, ...] | list[str], values, header: Header) -> JointState:
    return JointState(header=header, name=list(names), position=[float(v) for v in values])


def _msg_to_named(msg: JointState, topic: str) -> tuple[Stamp, list[str], list[float]]:
    stamp = read_header(msg.header)
    names, values = list(msg.name), list(msg.position)
    if len(names) != len(values) or not names:
        raise BridgeError('shape', f'{topic}: name ({len(names)}) and position '
                                   f'({len(values)}) must have the same non-zero length')
    return stamp, names, [_finite(v, f'{topic}.position[{i}]') for i, v in enumerate(values)]


def scalar_to_msg(name: str, value: float, header: Header) -> JointState:
    return _named_to_msg([name], [value], header)


def msg_to_scalar(msg: JointState, name: str, lo: float, hi: float) -> tuple[Stamp, float]:
    """A one-value result (``steering`` in [-1, 1], ``p_intersection`` in [0, 1])."""
    stamp, names, values = _msg_to_named(msg, name)
    if names[0] != name:
        raise BridgeError('name', f'{name}: name[0] must be {name!r}, got {names[0]!r}')
    v = values[0]
    if not lo - 1e-6 <= v <= hi + 1e-6:
        raise BridgeError('range', f'{name} = {v:g} is outside [{lo:g}, {hi:g}]')
    return stamp, min(hi, max(lo, v))


def steering_to_msg(s: float, header: Header) -> JointState:
    return scalar_to_msg('steering', s, header)


def msg_to_steering(msg: JointState) -> tuple[Stamp, float]:
    return msg_to_scalar(msg, 'steering', -1.0, 1.0)


def intersection_to_msg(p: float, header: Header) -> JointState:
    return scalar_to_msg('p_intersection', p, header)


def msg_to_intersection(msg: JointState) -> tuple[Stamp, float]:
    return msg_to_scalar(msg, 'p_intersection', 0.0, 1.0)


def command_to_msg(command: str, confidence: float, header: Header) -> JointState:
    if command not in COMMANDS:
        raise BridgeError('command', f'command {command!r} is not one of {COMMANDS}')
    return _named_to_msg([command], [confidence], header)


def msg_to_command(msg: JointState) -> tuple[Stamp, str, float]:
    stamp, names, values = _msg_to_named(msg, 'command')
    if names[0] not in COMMANDS:
        raise BridgeError('command', f'command.name[0] = {names[0]!r} is not one of '
                                     f'{COMMANDS}')
    conf = values[0]
    if not 0.0 <= conf <= 1.0:
        raise BridgeError('range', f'command confidence {conf:g} is outside [0, 1]')
    return stamp, names[0], conf


# --- indicators + decision ----------------------------------------------------------------

def indicators_to_msg(ind: Indicators, decision: Decision, header: Header) -> JointState:
    d = ind.as_dict()
    values = [d[k] for k in _IND_KEYS] + [
        float(BRANCHES.index(decision.branch)), 1.0 if decision.side == 'left' else -1.0,
        decision.steering, decision.velocity_scale, *decision.ratios]
    return _named_to_msg(INDICATOR_FIELDS, values, header)


def msg_to_indicators(msg: JointState) -> tuple[Stamp, Indicators, Decision]:
    stamp, names, values = _msg_to_named(msg, 'indicators')
    if tuple(names) != INDICATOR_FIELDS:
        missing = [k for k in INDICATOR_FIELDS if k not in names]
        raise BridgeError('name', f'indicators.name must list {len(INDICATOR_FIELDS)} fields '
                                  f'in order; missing or misplaced: {missing or names[:3]}')
    d = dict(zip(names, values))
    ind = Indicators(**{k: d[k] for k in _IND_KEYS if k != 'center_only'},
                     center_only=d['center_only'] >= 0.5)
    branch = int(round(d['branch']))
    if branch not in range(len(BRANCHES)):
        raise BridgeError('range', f'indicators.branch = {d["branch"]:g} is not 0, 1 or 2')
    # the controller drives these two as they are: out of range is a bad message, not a
    # command to clip
    for key, lo, hi in (('steering', -1.0, 1.0), ('velocity_scale', 0.0, 1.0)):
        if not lo - 1e-6 <= d[key] <= hi + 1e-6:
            raise BridgeError('range', f'indicators.{key} = {d[key]:g} is outside '
                                       f'[{lo:g}, {hi:g}]')
    dec = Decision(branch=BRANCHES[branch], side='left' if d['side'] > 0 else 'right',
                   steering=d['steering'], velocity_scale=d['velocity_scale'],
                   ratios=(d['ratio_left'], d['ratio_center'], d['ratio_right']))
    return stamp, ind, dec

