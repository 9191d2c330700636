"""The end-to-end baseline policies' pure core (numpy only): specs, preprocessing, training
labels, mirror augmentation and the output -> (v, w) laws.

Every e2e network is command-conditioned (CIL style): it returns (3, K) per frame, one branch
per route command (``COMMANDS`` order turn_left, go_forward, turn_right); ``branch`` picks the
current command's row (go_forward when no command is known). Training
(``multicam_drive.models.train_e2e``),
ONNX export and the runtime node all preprocess with ``preprocess`` / ``preprocess_batch``, so
the ONNX input ``image`` is exactly their output.

| name | cameras | input (per frame) | K | outputs per branch |
|---|---|---|---|---|
| pilotnet | center | (3, 66, 200) YUV of rows H/4..H-1, resized | 1 | steering |
| dronet | center | (1, 200, 200) gray: height -> 200, center crop | 2 | steering, collision logit |
| mve2e | left, center, right | (3, 3, 128, 160) RGB in [-1, 1] | 2 | steering, speed (m/s) |
| dave | stereo_left, stereo_right | (6, 58, 149) YUV left then right | 2 | left, right |
| five_action | center | (3, 128, 160) RGB in [-1, 1] | 5 | logits over ``ACTIONS`` |
| alvinn, alvinn_attention | center | (1, 30, 32) the ``core.alvinn`` retina | 30 | steering units |

ALVINN's ONNX files have two more outputs (``PolicySpec.extra_outputs``): ``lane_units``
(N, 30) and ``expected`` (N, 1, 30, 32), the next frame's predicted retina;
alvinn_attention filters each retina with the previous frame's ``expected``
(``multicam_drive.core.alvinn.AttentionFilter``) before the network sees it.

YUV is BT.601 on RGB scaled to [0, 1] (Y in [0, 1], U in +-0.436, V in +-0.615); gray = Y.
"RGB in [-1, 1]" is the perception networks' normalisation (x / 127.5 - 1, NCHW). Resizing is a
deterministic separable bilinear resize with half-pixel centres (like OpenCV INTER_LINEAR /
torch ``align_corners=False`` without antialiasing).

Steering is in [-1, 1], positive = LEFT (REP-103); w = s * max_yaw_rate.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from multicam_drive.core import alvinn
from multicam_drive.core.camera import PinholeCamera
from multicam_drive.core.indicators import COMMANDS

SUPERVISED_POLICIES = ('pilotnet', 'dronet', 'mve2e', 'dave', 'five_action', 'alvinn',
                       'alvinn_attention')
# trained by PPO in the lane-following gym (multicam_drive.sim.lane_gym, models.train_rl)
RL_POLICIES = ('cnn_ppo', 'stack_ppo', 'lstm_ppo', 'gtrxl_ppo')
POLICIES = SUPERVISED_POLICIES + RL_POLICIES
ALVINN_POLICIES = ('alvinn', 'alvinn_attention')
TURN_LEFT, GO_FORWARD, TURN_RIGHT = 0, 1, 2
ACTIONS = ('forward', 'forward_left', 'forward_right', 'rotate_left', 'rotate_right')
# (fraction of v_max, fraction of max_yaw_rate) per action
ACTION_VW = {'forward': (0.6, 0.0), 'forward_left': (0.5, 0.4), 'forward_right': (0.5, -0.4),
             'rotate_left': (0.0, 0.7), 'rotate_right': (0.0, -0.7)}
# index permutations under a horizontal mirror
MIRROR_COMMAND = np.array([TURN_RIGHT, GO_FORWARD, TURN_LEFT])
MIRROR_ACTION = np.array([0, 2, 1, 4, 3])

V_CONST_FRAC = 0.6            # pilotnet / dave constant speed, fraction of v_max
FORWARD_STEER_THR = 0.15      # five-action: |s| below -> forward
ROTATE_SPEED_THR = 0.15       # five-action: speed (m/s) below (and |s| above) -> rotate
COLLISION_RANGE_M = 1.0       # DroNet label: obstacle ground point nearer than this
THREE_BIN_THR = 0.1

# BT.601 RGB -> YUV (analog form), rows Y, U, V
YUV_BT601 = np.array([[0.299, 0.587, 0.114],
                      [-0.14713, -0.28886, 0.436],
                      [0.615, -0.51499, -0.10001]], dtype=np.float32)


# The RL policies' observation (the seed's wrappers): the center image without its top third
# (sky and far buildings), resized to RL_SIDE x RL_SIDE, rounded to uint8 (the gym stores
# it so), then RGB / 255 in [0, 1], NCHW.
RL_SIDE = 84
RL_CROP_TOP = 1 / 3
STACK_FRAMES = 5              # stack_ppo: this frame and the 4 before, on the channel axis
LSTM_HIDDEN = 308             # lstm_ppo: chosen so its parameters match gtrxl_ppo's
GTRXL_LAYERS = 2              # gtrxl_ppo: gated transformer-XL blocks
GTRXL_DIM = 128               # attention dimension
GTRXL_MEMORY = 64             # past embeddings each block attends to


@dataclass(frozen=True)
class PolicySpec:
    name: str
    cameras: tuple[str, ...]
    k: int
    input_shape: tuple[int, ...]     # per frame, without the batch axis
    extra_outputs: tuple[str, ...] = ()   # ONNX outputs besides ``outputs``
    attention: bool = False          # filter the input with the last frame's ``expected``
    # recurrent state: (ONNX input name, shape without the batch axis); the model returns the
    # next state as output ``<name>_out``; all zeros = no past (a new episode)
    state: tuple[tuple[str, tuple[int, ...]], ...] = ()


SPECS: dict[str, PolicySpec] = {
    'pilotnet': PolicySpec('pilotnet', ('center',), 1, (3, 66, 200)),
    'dronet': PolicySpec('dronet', ('center',), 2, (1, 200, 200)),
    'mve2e': PolicySpec('mve2e', ('left', 'center', 'right'), 2, (3, 3, 128, 160)),
    'dave': PolicySpec('dave', ('stereo_left', 'stereo_right'), 2, (6, 58, 149)),
    'five_action': PolicySpec('five_action', ('center',), 5, (3, 128, 160)),
    'alvinn': PolicySpec('alvinn', ('center',), alvinn.UNITS, (1, *alvinn.RETINA),
                         ('lane_units', 'expected')),
    'alvinn_attention': PolicySpec('alvinn_attention', ('center',), alvinn.UNITS,
                                   (1, *alvinn.RETINA), ('lane_units', 'expected'), True),
    'cnn_ppo': PolicySpec('cnn_ppo', ('center',), 2, (3, RL_SIDE, RL_SIDE)),
    'stack_ppo': PolicySpec('stack_ppo', ('center',), 2, (3, RL_SIDE, RL_SIDE),
                            state=(('frames', (3 * (STACK_FRAMES - 1), RL_SIDE, RL_SIDE)),)),
    'lstm_ppo': PolicySpec('lstm_ppo', ('center',), 2, (3, RL_SIDE, RL_SIDE),
                           state=(('h', (LSTM_HIDDEN,)), ('c', (LSTM_HIDDEN,)))),
    'gtrxl_ppo': PolicySpec('gtrxl_ppo', ('center',), 2, (3, RL_SIDE, RL_SIDE),
                            state=(('memory', (GTRXL_LAYERS, GTRXL_MEMORY, GTRXL_DIM)),
                                   ('memory_mask', (GTRXL_MEMORY,)))),
}

# camera name in ``SPECS`` -> the simulator's (and e2e_policy's input) image topic
CAMERA_TOPICS = {'left': 'left/image_raw', 'center': 'center/image_raw',
                 'right': 'right/image_raw', 'stereo_left': 'stereo/left/image_raw',
                 'stereo_right': 'stereo/right/image_raw'}


def spec(name: str) -> PolicySpec:
    """The ``PolicySpec`` of ``name``; ValueError naming the known policies otherwise."""
    try:
        return SPECS[name]
    except KeyError:
        raise ValueError(f'unknown e2e policy {name!r} (expected one of '
                         f'{", ".join(POLICIES)})') from None


# ---------------------------------------------------------------- preprocessing

@lru_cache(maxsize=64)
def _resize_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Half-pixel bilinear taps: (i0, i1, w1) so out[j] = in[i0] * (1 - w1) + in[i1] * w1."""
    x = (np.arange(n_out, dtype=np.float64) + 0.5) * (n_in / n_out) - 0.5
    x = np.clip(x, 0.0, n_in - 1)
    i0 = np.floor(x).astype(np.intp)
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, (x - i0).astype(np.float32)


def resize_bilinear(images: np.ndarray, height: int, width: int) -> np.ndarray:
    """(..., H, W, C) -> float32 (..., height, width, C), separable bilinear, half-pixel."""
    x = np.asarray(images, dtype=np.float32)
    h, w = x.shape[-3], x.shape[-2]
    if (h, w) == (height, width):
        return x
    if h != height:
        i0, i1, wt = _resize_taps(h, height)
        wt = wt[:, None, None]
        x = x[..., i0, :, :] * (1.0 - wt) + x[..., i1, :, :] * wt
    if w != width:
        i0, i1, wt = _resize_taps(w, width)
        wt = wt[:, None]
        x = x[..., i0, :] * (1.0 - wt) + x[..., i1, :] * wt
    return x


def rgb_to_yuv(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) RGB 0..255 -> float32 (..., 3) BT.601 YUV of RGB / 255."""
    return np.asarray(rgb, dtype=np.float32) @ (YUV_BT601.T / 255.0)


def _chw(x: np.ndarray) -> np.ndarray:
    """(..., H, W, C) -> (..., C, H, W)."""
    return np.moveaxis(x, -1, -3)


def rl_observation(rgb: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) RGB -> uint8 (..., RL_SIDE, RL_SIDE, 3): the RL policies' crop and
    resize (the gym's observation; ``preprocess`` makes it the ONNX input)."""
    x = np.asarray(rgb)
    top = int(round(x.shape[-3] * RL_CROP_TOP))
    small = resize_bilinear(x[..., top:, :, :], RL_SIDE, RL_SIDE)
    return np.clip(np.rint(small), 0, 255).astype(np.uint8)


def rl_normalise(obs: np.ndarray) -> np.ndarray:
    """uint8 (..., RL_SIDE, RL_SIDE, 3) -> float32 (..., 3, RL_SIDE, RL_SIDE) in [0, 1]."""
    return np.ascontiguousarray(_chw(np.asarray(obs, np.float32) * (1.0 / 255.0)))


def preprocess_batch(name: str, frames: np.ndarray) -> np.ndarray:
    """(N, ncam, H, W, 3) RGB (uint8, or float in [0, 255]) in ``spec.cameras`` order ->
    float32 (N, *spec.input_shape), the ONNX input ``image``."""
    sp = spec(name)
    frames = np.asarray(frames)
    if frames.ndim != 5 or frames.shape[1] != len(sp.cameras) or frames.shape[-1] != 3:
        raise ValueError(f'{name}: frames of shape {frames.shape}, expected '
                         f'(N, {len(sp.cameras)}, H, W, 3) for cameras {sp.cameras}')
    n, _, h, w, _ = frames.shape
    if name == 'pilotnet':
        crop = frames[:, 0, int(h // 4):]
        out = _chw(rgb_to_yuv(resize_bilinear(crop, *sp.input_shape[1:])))
    elif name == 'dronet':
        side = sp.input_shape[1]
        new_w = max(side, int(round(w * side / h)))
        x0 = (new_w - side) // 2
        gray = resize_bilinear(frames[:, 0], side, new_w)[:, :, x0:x0 + side]
        out = (gray @ (YUV_BT601[0] / 255.0))[:, None]
    elif name in ALVINN_POLICIES:
        out = alvinn.retina(frames[:, 0])[:, None]
    elif name in RL_POLICIES:
        out = rl_normalise(rl_observation(frames[:, 0]))
    elif name == 'dave':
        yuv = _chw(rgb_to_yuv(resize_bilinear(frames, *sp.input_shape[1:])))  # N,2,3,h,w
        out = yuv.reshape(n, 6, *sp.input_shape[1:])
    else:  # mve2e, five_action: perception normalisation at the model size
        hh, ww = sp.input_shape[-2:]
        x = _chw(resize_bilinear(frames, hh, ww) * (1.0 / 127.5) - 1.0)     # N,ncam,3,h,w
        out = x if name == 'mve2e' else x[:, 0]
    return np.ascontiguousarray(out, dtype=np.float32)


def preprocess(name: str, images: Sequence[np.ndarray]) -> np.ndarray:
    """One frame: the cameras' HxWx3 uint8 RGB images in ``spec.cameras`` order ->
    float32 (1, *spec.input_shape). All cameras must have one size."""
    sp = spec(name)
    if len(images) != len(sp.cameras):
        raise ValueError(f'{name}: {len(images)} images, expected {len(sp.cameras)} '
                         f'({", ".join(sp.cameras)})')
    shapes = {np.shape(im) for im in images}
    if len(shapes) != 1:
        raise ValueError(f'{name}: the cameras differ in size {sorted(shapes)}')
    return preprocess_batch(name, np.stack(images)[None])


# ---------------------------------------------------------------- labels

def five_action_labels(steering: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """int64 (N,) index into ``ACTIONS`` from the expert's (s, speed)."""
    s = np.asarray(steering, dtype=np.float64)
    v = np.asarray(speed, dtype=np.float64)
    left = s > 0
    out = np.where(left, 1, 2)                                   # forward_left / right
    out = np.where(v < ROTATE_SPEED_THR, np.where(left, 3, 4), out)
    out = np.where(np.abs(s) < FORWARD_STEER_THR, 0, out)
    return out.astype(np.int64)


def collision_labels(bottom: np.ndarray, height: int,
                     range_m: float = COLLISION_RANGE_M) -> np.ndarray:
    """float32 (N,) 1 where the center camera's nearest non-traversable ground in its middle
    third of columns is nearer than ``range_m``. ``bottom`` (N, 3, W) or (N, W) (center)."""
    b = np.asarray(bottom)
    if b.ndim == 3:
        b = b[:, 1]
    w = b.shape[-1]
    cam = PinholeCamera(width=w, height=height, yaw_deg=0.0)
    lo, hi = w // 3, (2 * w) // 3
    u = np.arange(lo, hi, dtype=np.float64)
    rows = b[:, lo:hi].astype(np.float64)
    ground = rows > cam.horizon_row                  # at the horizon: free, infinitely far
    with np.errstate(invalid='ignore'):
        ranges = cam.ground_ranges(np.broadcast_to(u, rows.shape),
                                   np.where(ground, rows, cam.height - 1.0))
    ranges = np.where(ground, ranges, np.inf)
    return (ranges.min(axis=1) < range_m).astype(np.float32)


def labels(name: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Training targets from a shard's arrays (docs/DATASET.md keys).

    Returns ``command`` int64 (N,) and ``target``: pilotnet, alvinn float32 (N, 1) [s]; dronet
    (N, 2) [s, collision 0/1]; mve2e (N, 2) [s, speed]; dave (N, 2) [max(s, 0), max(-s, 0)];
    five_action int64 (N,) action index. The height for the collision geometry comes from
    ``images`` (or ``arrays['height']``, default 128).
    """
    spec(name)
    s = np.asarray(arrays['steering'], dtype=np.float32)
    command = np.asarray(arrays['command'], dtype=np.int64)
    if name == 'pilotnet' or name in ALVINN_POLICIES:
        target = s[:, None]
    elif name == 'dronet':
        if 'images' in arrays:
            height = int(np.shape(arrays['images'])[2])
        else:
            height = int(arrays.get('height', 128))
        target = np.stack([s, collision_labels(arrays['bottom'], height)], axis=1)
    elif name == 'mve2e':
        target = np.stack([s, np.asarray(arrays['speed'], dtype=np.float32)], axis=1)
    elif name == 'dave':
        target = np.stack([np.maximum(s, 0.0), np.maximum(-s, 0.0)], axis=1)
    else:
        target = five_action_labels(s, arrays['speed'])
    return {'command': command, 'target': np.asarray(target)}


# ---------------------------------------------------------------- mirror

def mirror_frames(name: str, frames: np.ndarray) -> np.ndarray:
    """Horizontal mirror of (N, ncam, H, W, 3) frames: every image flipped; for the two- and
    three-camera policies the outer cameras swap (left <-> right, stereo left <-> right)."""
    spec(name)
    out = np.asarray(frames)[:, :, :, ::-1]
    if out.shape[1] > 1:
        out = out[:, ::-1]
    return out


def mirror_targets(name: str, target: np.ndarray) -> np.ndarray:
    """The targets of the mirrored frames (``labels``' ``target`` layout)."""
    spec(name)
    t = np.array(target, copy=True)
    if name == 'five_action':
        return MIRROR_ACTION[t]
    if name == 'dave':
        return t[:, ::-1].copy()
    t[:, 0] = -t[:, 0]            # steering; collision and speed are symmetric
    return t


def mirror_command(command: np.ndarray) -> np.ndarray:
    """turn_left <-> turn_right."""
    return MIRROR_COMMAND[np.asarray(command, dtype=np.int64)]


def mirror(name: str, frames: np.ndarray, target: np.ndarray,
           command: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(frames, target, command) of the horizontally mirrored samples."""
    return mirror_frames(name, frames), mirror_targets(name, target), mirror_command(command)


# ---------------------------------------------------------------- laws

MAX_FRAME_DT = 0.25   # s: a long gap between frames never lets a law take one huge step


def frame_dt(last_stamp: int | None, stamp: int, default_dt: float) -> tuple[float, bool]:
    """(dt, restart) of a law step for the frame stamped ``stamp`` (ns): the stamp
    difference to the last frame (at most MAX_FRAME_DT), ``default_dt`` for the first frame
    or a repeated stamp; ``restart`` when the stamps ran backwards (a sim reset, a bag loop),
    so the law's memory is stale and must be reset."""
    if last_stamp is None or stamp <= last_stamp:
        return default_dt, last_stamp is not None and stamp < last_stamp
    return min((stamp - last_stamp) / 1e9, MAX_FRAME_DT), False


STATE_MAX_GAP_S = 0.5   # s: a longer gap between frames forgets a recurrent policy's state


class PolicyState:
    """A recurrent policy's state between frames (the ONNX state inputs by name): zeros
    (no past) at the start, after ``reset`` (a rejected frame), when the stamps run backwards
    (a sim reset, a bag loop) or jump by more than ``max_gap_s`` (a new scene: an LSTM state
    or a frame stack of another place would steer this one). ``zeros`` is
    ``PolicyRuntime.zero_state()``."""

    def __init__(self, zeros: dict[str, np.ndarray], max_gap_s: float = STATE_MAX_GAP_S):
        self.zeros = {k: np.array(v, np.float32) for k, v in zeros.items()}
        self.max_gap_ns = int(max_gap_s * 1e9)
        self.resets = 0
        self.reset()

    def reset(self) -> None:
        self.state = {k: v.copy() for k, v in self.zeros.items()}
        self.stamp: int | None = None

    def current(self, stamp: int) -> dict[str, np.ndarray]:
        """The state to run the frame stamped ``stamp`` (ns) with."""
        if self.stamp is not None and not 0 <= stamp - self.stamp <= self.max_gap_ns:
            self.resets += 1
            self.reset()
        return self.state

    def update(self, state: dict[str, np.ndarray], stamp: int) -> None:
        """Keep the network's next state; ValueError (and no past kept) for a missing,
        misshaped or non-finite one, which must never steer the next frame."""
        for k, z in self.zeros.items():
            v = np.asarray(state.get(k), dtype=np.float32) if k in state else None
            if v is None or v.shape != z.shape or not np.all(np.isfinite(v)):
                self.reset()
                raise ValueError(f'recurrent state {k!r}: expected finite {z.shape}, got '
                                 f'{None if v is None else v.shape}')
        self.state = {k: np.asarray(state[k], np.float32) for k in self.zeros}
        self.stamp = int(stamp)


def branch(outputs: np.ndarray, command: int | None) -> np.ndarray:
    """The (K,) row of (3, K) ``outputs`` for ``command`` (go_forward when None)."""
    out = np.asarray(outputs)
    if out.ndim != 2 or out.shape[0] != len(COMMANDS):
        raise ValueError(f'outputs of shape {out.shape}, expected (3, K)')
    c = GO_FORWARD if command is None else int(command)
    if not 0 <= c < len(COMMANDS):
        raise ValueError(f'command {command!r}: expected 0..2 or None')
    return out[c]


def three_bin(s, thr: float = THREE_BIN_THR) -> np.ndarray:
    """Steering bins: -1 right (s < -thr), 0 straight, +1 left (s > thr)."""
    s = np.asarray(s, dtype=np.float64)
    return np.where(s > thr, 1, np.where(s < -thr, -1, 0)).astype(np.int64)


def _sigmoid(x: float) -> float:
    return 0.5 * (1.0 + math.tanh(0.5 * x))


class Law:
    """Maps one frame's branch outputs (K,) to (v, w). ``step`` raises ValueError for a wrong
    length or non-finite outputs (the caller must then not drive on them)."""

    k = 1

    def __init__(self, v_max: float = 1.0, max_yaw_rate: float = 1.5, dt: float = 0.05,
                 v_const_frac: float = V_CONST_FRAC):
        self.v_max = float(v_max)
        self.max_yaw_rate = float(max_yaw_rate)
        self.dt = float(dt)
        self.v_const = v_const_frac * self.v_max

    def reset(self) -> None:
        """Forget any filter state."""

    def _check(self, outputs: np.ndarray) -> np.ndarray:
        o = np.asarray(outputs, dtype=np.float64).reshape(-1)
        if o.shape != (self.k,) or not np.all(np.isfinite(o)):
            raise ValueError(f'{type(self).__name__}: outputs {o.tolist()}, expected {self.k} '
                             'finite values')
        return o

    def _w(self, s: float) -> float:
        return float(np.clip(s, -1.0, 1.0)) * self.max_yaw_rate

    def step(self, outputs: np.ndarray, dt: float | None = None) -> tuple[float, float]:
        raise NotImplementedError


class PilotNetLaw(Law):
    """v = v_const, w = clip(s) * max_yaw_rate."""

    k = 1

    def step(self, outputs, dt=None):
        o = self._check(outputs)
        return self.v_const, self._w(o[0])


class DroNetLaw(Law):
    """DroNet (Loquercio et al. 2018): p = sigmoid(collision logit);
    v_k = (1 - a) v_{k-1} + a (1 - p) v_max, and v = 0 (the state too) when
    (1 - p) v_max < stop_frac * v_max; yaw_k = (1 - b) yaw_{k-1} + b s max_yaw_rate.
    ``a`` and ``b`` are per nominal ``dt``; another ``dt`` uses 1 - (1 - a) ** (dt / dt0)."""

    k = 2

    def __init__(self, v_max=1.0, max_yaw_rate=1.5, dt=0.05, alpha: float = 0.7,
                 beta: float = 0.5, stop_frac: float = 0.1, **kw):
        super().__init__(v_max, max_yaw_rate, dt, **kw)
        self.alpha, self.beta, self.stop_frac = float(alpha), float(beta), float(stop_frac)
        self.reset()

    def reset(self) -> None:
        self.v = 0.0
        self.yaw = 0.0

    def _gain(self, g: float, dt: float | None) -> float:
        if dt is None or not dt > 0 or abs(dt - self.dt) < 1e-12:
            return g
        return 1.0 - (1.0 - g) ** (dt / self.dt)

    def step(self, outputs, dt=None):
        o = self._check(outputs)
        p = _sigmoid(o[1])
        target = (1.0 - p) * self.v_max
        if target < self.stop_frac * self.v_max:
            self.v = 0.0
        else:
            a = self._gain(self.alpha, dt)
            self.v = (1.0 - a) * self.v + a * target
        b = self._gain(self.beta, dt)
        self.yaw = (1.0 - b) * self.yaw + b * self._w(o[0])
        return self.v, self.yaw


class MVE2ELaw(Law):
    """v = clip(speed, 0, v_max), w = clip(s) * max_yaw_rate."""

    k = 2

    def step(self, outputs, dt=None):
        o = self._check(outputs)
        return float(np.clip(o[1], 0.0, self.v_max)), self._w(o[0])


class DaveLaw(Law):
    """s = clip(left - right, -1, 1); v = v_const, w = s * max_yaw_rate."""

    k = 2

    def step(self, outputs, dt=None):
        o = self._check(outputs)
        return self.v_const, self._w(o[0] - o[1])


class FiveActionLaw(Law):
    """argmax of the 5 logits -> ``ACTION_VW`` (fractions of v_max, max_yaw_rate)."""

    k = 5

    def action(self, outputs) -> str:
        return ACTIONS[int(np.argmax(self._check(outputs)))]

    def step(self, outputs, dt=None):
        fv, fw = ACTION_VW[self.action(outputs)]
        return fv * self.v_max, fw * self.max_yaw_rate


class AlvinnLaw(Law):
    """The steering units' best-fitting bump (``alvinn.steering_from_units``) -> s;
    v = v_const, w = s * max_yaw_rate."""

    k = alvinn.UNITS

    def step(self, outputs, dt=None):
        o = self._check(outputs)
        return self.v_const, self._w(float(alvinn.steering_from_units(o)))


def wheels_to_twist(action, v_max: float, max_yaw_rate: float) -> tuple[float, float]:
    """The RL policies' action (2,) -> (v, w): the seed drives the two wheels, so each
    component (clipped to [-1, 1]) is one wheel's speed, (a + 1) / 2 of its top speed
    (left, right; never backwards); v = v_max (l + r) / 2, w = max_yaw_rate (r - l)."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f'wheel action {a.tolist()}: expected 2 finite values')
    left, right = (np.clip(a, -1.0, 1.0) + 1.0) / 2.0
    return float(v_max * (left + right) / 2.0), float(max_yaw_rate * (right - left))


class WheelLaw(Law):
    """The RL policies: the action's mean -> ``wheels_to_twist``."""

    k = 2

    def step(self, outputs, dt=None):
        return wheels_to_twist(self._check(outputs), self.v_max, self.max_yaw_rate)


LAWS = {'pilotnet': PilotNetLaw, 'dronet': DroNetLaw, 'mve2e': MVE2ELaw, 'dave': DaveLaw,
        'five_action': FiveActionLaw, 'alvinn': AlvinnLaw, 'alvinn_attention': AlvinnLaw,
        **{name: WheelLaw for name in RL_POLICIES}}


def make_law(name: str, v_max: float = 1.0, max_yaw_rate: float = 1.5, dt: float = 0.05,
             **kw) -> Law:
    """The law of policy ``name``; ``kw``: ``v_const_frac`` (all), ``alpha``, ``beta``,
    ``stop_frac`` (dronet)."""
    spec(name)
    return LAWS[name](v_max=v_max, max_yaw_rate=max_yaw_rate, dt=dt, **kw)
