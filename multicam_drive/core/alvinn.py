"""ALVINN with expectation-based selective attention (Baluja and Pomerleau): the ROS-free math.

The network (``multicam_drive.models.alvinn``) sees a low-resolution *retina* of the center
camera and answers with Gaussian bumps over ``UNITS`` output units (steering, and the lane
marking's column in retina row ``LANE_ROW``); from its hidden layer it also predicts the
*next* retina (the expectation). Everything around the network lives here, in plain numpy, so that
training, the offline evaluation, ``e2e_policy`` and ``perception`` share one definition:

- ``retina``: the downward crop (rows ``CROP_TOP_FRAC * H`` .. H-1: the road, no sky) of the
  gray image, area-resized to ``RETINA`` = 30 x 32 and scaled to [-1, 1] with the image's
  median (the road's gray in a downward crop) at 0, so that the paper's filter, which moves
  pixels towards 0, moves them towards the road.
- ``gaussian`` / ``decode``: the output code. A position p in [0, UNITS - 1] is the bump
  exp(-(i - p)^2 / (2 SIGMA^2)); decoding fits that bump to the outputs (least squares over
  positions 0.05 units apart), which is robust to a second, smaller bump.
  Steering s in [-1, 1] (positive = LEFT) sits at unit (1 - s) (UNITS - 1) / 2 (unit 0 = sharp
  left, as in ALVINN); a retina column c at unit c (UNITS - 1) / (COLS - 1). The lane marking
  is labelled in retina row ``LANE_ROW``.
- ``shift_columns``: the paper's translation augmentation, rows filled with their last known
  pixel; a shift of k columns moves both targets k columns' worth of units (the steering by
  k (UNITS - 1) / (COLS - 1) units towards the side the road moved to).
- ``saliency`` = 1 - |expected - actual| / ``DIFF_SCALE`` clipped to [0, 1]; ``attend`` moves the
  actual retina towards the background 0 where the map is low (de-emphasise the unexpected,
  for lane keeping); ``column_surprise`` = the mean |expected - actual| of each retina column
  (emphasise the unexpected: an obstacle cue next to the bottom pixels).
- ``AttentionFilter``: the online state (the previous frame's expectation), forgotten after a
  gap in the stamps, so that a stale expectation never filters a new scene.

DIFF_SCALE is 1 (half the input range) rather than the full range 2: with 2, an unexpected
white marking on a road predicted as road would only be halved; with 1 it is removed.
"""
from __future__ import annotations

import cv2
import numpy as np

RETINA = (30, 32)                 # rows, columns
ROWS, COLS = RETINA
UNITS = 30
SIGMA = 1.5                       # output bump's standard deviation, in units
# The paper labels the marking in row 20 of a camera pointed down at it; this rig's forward
# center camera loses the ego's centre line off its left edge below image row ~90 (3/4 of the
# frames at row 100), so the labelled row is retina row 6 (image row 67 at H = 128), where the
# line is in view in about 3/4 of the frames.
LANE_ROW = 6
CROP_TOP_FRAC = 0.4               # below the horizon (row ~0.3 H at the rig's pitch)
MAX_SHIFT = 5                     # paper: up to 5 columns
DIFF_SCALE = 1.0
BACKGROUND = 0.0
MAX_GAP_S = 0.5                   # expectation older than this: forgotten
SURPRISE_THRESHOLD = 0.2          # column_surprise above this: a surprising column
GRAY = np.array([0.299, 0.587, 0.114], np.float32)
_POSITIONS = np.arange(0.0, UNITS - 1 + 1e-9, 0.05)


# ---------------------------------------------------------------- the retina

def crop_top(height: int) -> int:
    """First image row of the retina's crop."""
    return int(CROP_TOP_FRAC * height)


def retina_row_center(height: int, row: int = LANE_ROW) -> float:
    """The image row (pixel-centre convention, may be fractional) that retina row ``row``
    is centred on."""
    top = crop_top(height)
    return top + (row + 0.5) * (height - top) / ROWS - 0.5


def image_to_retina_col(u, width: int):
    """Image column(s) (pixel centres) -> retina column(s)."""
    return (np.asarray(u, dtype=np.float64) + 0.5) * COLS / width - 0.5


def retina_column_of(width: int) -> np.ndarray:
    """int (width,): the retina column each image column is averaged into."""
    c = np.floor((np.arange(width) + 0.5) * COLS / width).astype(np.int64)
    return np.clip(c, 0, COLS - 1)


def retina_to_image_col(c, width: int):
    """Retina column(s) -> image column(s) (pixel centres)."""
    return (np.asarray(c, dtype=np.float64) + 0.5) * width / COLS - 0.5


def gray_retina(rgb: np.ndarray) -> np.ndarray:
    """One HxWx3 RGB image -> float32 (ROWS, COLS) gray 0..255 of the downward crop."""
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < ROWS or img.shape[1] < COLS:
        raise ValueError(f'image of shape {img.shape}: expected HxWx3 with H >= {ROWS}, '
                         f'W >= {COLS}')
    crop = img[crop_top(img.shape[0]):].astype(np.float32) @ GRAY
    return cv2.resize(crop, (COLS, ROWS), interpolation=cv2.INTER_AREA)


def retina(rgb: np.ndarray) -> np.ndarray:
    """RGB (H, W, 3) or (N, H, W, 3) -> float32 (ROWS, COLS) or (N, ROWS, COLS) in [-1, 1],
    the image's median gray at 0."""
    img = np.asarray(rgb)
    if img.ndim == 4:
        return np.stack([retina(x) for x in img]) if len(img) else np.zeros((0, *RETINA),
                                                                            np.float32)
    g = gray_retina(img)
    return np.clip((g - np.median(g)) / 127.5, -1.0, 1.0).astype(np.float32)


def shift_columns(x: np.ndarray, k) -> np.ndarray:
    """Translate the last axis by ``k`` columns (k > 0: content moves right), each row's
    uncovered end filled with its last known pixel. ``k`` an int, or one per item of the
    first axis of ``x``."""
    x = np.asarray(x)
    n = x.shape[-1]
    k = np.asarray(k, dtype=np.int64)
    if k.ndim == 0:
        return x[..., np.clip(np.arange(n) - int(k), 0, n - 1)]
    idx = np.clip(np.arange(n)[None] - k[:, None], 0, n - 1)          # (B, n)
    idx = idx.reshape(len(k), *([1] * (x.ndim - 2)), n)
    return np.take_along_axis(x, np.broadcast_to(idx, x.shape), axis=-1)


# ---------------------------------------------------------------- the output code

def gaussian(position, units: int = UNITS, sigma: float = SIGMA) -> np.ndarray:
    """float32 (..., units) bumps centred on ``position`` (units; any shape)."""
    p = np.asarray(position, dtype=np.float64)[..., None]
    return np.exp(-0.5 * ((np.arange(units) - p) / sigma) ** 2).astype(np.float32)


_TEMPLATES = gaussian(_POSITIONS).astype(np.float64)            # (M, UNITS)
_TEMPLATE_SQ = (_TEMPLATES ** 2).sum(1)


def decode(outputs: np.ndarray) -> np.ndarray:
    """(..., UNITS) outputs -> (...) position in units of the best-fitting bump (least
    squares: the bump's height is fitted too, so a uniformly weaker answer decodes alike)."""
    o = np.asarray(outputs, dtype=np.float64)
    if o.shape[-1] != UNITS:
        raise ValueError(f'outputs of shape {o.shape}: expected (..., {UNITS})')
    dots = o @ _TEMPLATES.T                                        # (..., M)
    # best height a = dot / |t|^2; residual |o|^2 - dot^2 / |t|^2 (only positive heights)
    score = np.where(dots > 0, dots ** 2 / _TEMPLATE_SQ, -np.inf)
    best = np.argmax(score, axis=-1)
    return _POSITIONS[best]


def steering_to_unit(s):
    return (1.0 - np.clip(np.asarray(s, dtype=np.float64), -1.0, 1.0)) * (UNITS - 1) / 2.0


def unit_to_steering(u):
    return 1.0 - 2.0 * np.asarray(u, dtype=np.float64) / (UNITS - 1)


def col_to_unit(c):
    return np.asarray(c, dtype=np.float64) * (UNITS - 1) / (COLS - 1)


def unit_to_col(u):
    return np.asarray(u, dtype=np.float64) * (COLS - 1) / (UNITS - 1)


SHIFT_UNITS_PER_COL = (UNITS - 1) / (COLS - 1)


def steering_from_units(outputs: np.ndarray) -> np.ndarray:
    """Decoded steering in [-1, 1] (positive = LEFT) of (..., UNITS) outputs."""
    return unit_to_steering(decode(outputs))


def lane_col_from_units(outputs: np.ndarray) -> np.ndarray:
    """Decoded lane-marking retina column of (..., UNITS) outputs."""
    return unit_to_col(decode(outputs))


# ---------------------------------------------------------------- expectation and saliency

def saliency(expected: np.ndarray, actual: np.ndarray, scale: float = DIFF_SCALE) -> np.ndarray:
    """1 where the actual retina matches the expectation, falling to 0 at a difference of
    ``scale``."""
    d = np.abs(np.asarray(expected, np.float32) - np.asarray(actual, np.float32))
    return np.clip(1.0 - d / scale, 0.0, 1.0).astype(np.float32)


def attend(actual: np.ndarray, saliency_map: np.ndarray,
           background: float = BACKGROUND) -> np.ndarray:
    """The filtered retina: each pixel moved towards ``background`` by 1 - its saliency."""
    a = np.asarray(actual, np.float32)
    return (background + (a - background) * saliency_map).astype(np.float32)


def column_surprise(expected: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """(..., COLS): the mean |expected - actual| of each retina column, in [0, 2]."""
    d = np.abs(np.asarray(expected, np.float32) - np.asarray(actual, np.float32))
    return d.mean(axis=-2)


def surprise_to_image_columns(surprise: np.ndarray, width: int) -> np.ndarray:
    """(COLS,) per-retina-column scores -> float32 (width,) per image column: each image
    column takes the score of the retina column it was averaged into (the layout of the
    bottom pixels)."""
    s = np.asarray(surprise, np.float64).reshape(-1)
    if s.shape != (COLS,):
        raise ValueError(f'surprise of shape {s.shape}: expected ({COLS},)')
    return s[retina_column_of(width)].astype(np.float32)


def filter_image(rgb: np.ndarray, saliency_map: np.ndarray) -> np.ndarray:
    """The camera image under the retina's saliency: inside the crop every pixel is moved
    towards the crop's median colour (the retina's background) by 1 - the map of the retina
    pixel it falls in; rows above the crop are kept. uint8 (H, W, 3)."""
    img = np.asarray(rgb)
    h, w = img.shape[:2]
    top = crop_top(h)
    # nearest: each retina pixel's saliency applies to the block of pixels it averages
    m = cv2.resize(np.asarray(saliency_map, np.float32), (w, h - top),
                   interpolation=cv2.INTER_NEAREST)[..., None]
    crop = img[top:].astype(np.float32)
    bg = np.median(crop.reshape(-1, 3), axis=0)
    out = img.copy()
    out[top:] = np.clip(bg + (crop - bg) * m + 0.5, 0, 255).astype(np.uint8)
    return out


class AttentionFilter:
    """The online filter: ``apply`` filters a retina with the expectation of the previous
    frame, ``update`` stores the network's expectation for the next one. The expectation is
    forgotten when the stamps jump by more than ``max_gap_s`` or run backwards (a new scene:
    filtering it with an old expectation would remove the very road)."""

    def __init__(self, max_gap_s: float = MAX_GAP_S, scale: float = DIFF_SCALE):
        self.max_gap_ns = int(max_gap_s * 1e9)
        self.scale = float(scale)
        self.reset()

    def reset(self) -> None:
        self.expected: np.ndarray | None = None
        self.stamp: int | None = None
        self.resets = 0

    def _fresh(self, stamp: int | None) -> bool:
        if self.expected is None:
            return False
        if stamp is None or self.stamp is None:
            return True
        return 0 <= stamp - self.stamp <= self.max_gap_ns

    def apply(self, actual: np.ndarray, stamp: int | None = None
              ) -> tuple[np.ndarray, np.ndarray | None]:
        """(filtered retina, saliency map or None when there is no fresh expectation: the
        retina then passes unchanged)."""
        a = np.asarray(actual, np.float32)
        if not self._fresh(stamp):
            if self.expected is not None:
                self.resets += 1
            self.expected = None
            return a, None
        m = saliency(self.expected, a, self.scale)
        return attend(a, m), m

    def surprise(self, actual: np.ndarray, stamp: int | None = None) -> np.ndarray | None:
        """``column_surprise`` against the fresh expectation, None without one."""
        if not self._fresh(stamp):
            return None
        return column_surprise(self.expected, actual)

    def update(self, expected: np.ndarray, stamp: int | None = None) -> None:
        e = np.asarray(expected, np.float32).reshape(RETINA)
        if not np.all(np.isfinite(e)):
            raise ValueError('expectation has non-finite values')
        self.expected = np.clip(e, -1.0, 1.0)
        self.stamp = stamp


def run_sequence(step, retinas: np.ndarray, attention: bool,
                 scale: float = DIFF_SCALE) -> dict[str, np.ndarray]:
    """Run ``step(x (ROWS, COLS)) -> (steer_units (3, UNITS), lane_units (UNITS,),
    expected (ROWS, COLS))`` over consecutive retinas of one episode, filtering each with the
    previous frame's expectation when ``attention`` (the first frame passes unfiltered).
    Returns the stacked ``steer``, ``lane``, ``expected`` (for frame t + 1), ``inputs`` (what
    the network saw), ``saliency`` (ones for the first frame or without attention) and
    ``surprise`` (per column, NaN for the first frame)."""
    n = len(retinas)
    filt = AttentionFilter(max_gap_s=1e9, scale=scale)
    steer = np.zeros((n, 3, UNITS), np.float32)
    lane = np.zeros((n, UNITS), np.float32)
    expected = np.zeros((n, *RETINA), np.float32)
    inputs = np.zeros((n, *RETINA), np.float32)
    sal = np.ones((n, *RETINA), np.float32)
    surprise = np.full((n, COLS), np.nan, np.float32)
    for t in range(n):
        x = np.asarray(retinas[t], np.float32)
        s = filt.surprise(x)
        if s is not None:
            surprise[t] = s
        if attention:
            x, m = filt.apply(x)
            if m is not None:
                sal[t] = m
        out = step(x)
        steer[t], lane[t], expected[t] = out[0], out[1], np.reshape(out[2], RETINA)
        inputs[t] = x
        filt.update(expected[t])
    return {'steer': steer, 'lane': lane, 'expected': expected, 'inputs': inputs,
            'saliency': sal, 'surprise': surprise}


class ImageAttention:
    """The filter in front of another network's steering head (``perception``'s
    ``attention_model``): each camera image's retina is filtered by the expectation formed
    from the previous frame, ``expect`` (a retina -> the next retina expected, e.g. an
    ALVINN ONNX file's ``expected``) forms the next one from the filtered retina, and the
    camera image is moved towards its road colour where the retina's saliency is low
    (``filter_image``). ``step`` also returns the per-image-column surprise (the obstacle
    cue), None while there is no fresh expectation."""

    def __init__(self, expect, max_gap_s: float = MAX_GAP_S, scale: float = DIFF_SCALE):
        self.expect = expect
        self.filter = AttentionFilter(max_gap_s, scale)

    def reset(self) -> None:
        self.filter.reset()

    def step(self, rgb: np.ndarray, stamp: int | None = None
             ) -> tuple[np.ndarray, np.ndarray | None]:
        """(the image the steering head should see, surprise (W,) or None)."""
        x = retina(rgb)
        s = self.filter.surprise(x, stamp)
        filtered, m = self.filter.apply(x, stamp)
        self.filter.update(self.expect(filtered), stamp)
        out = rgb if m is None else filter_image(rgb, m)
        return out, (None if s is None else surprise_to_image_columns(s, rgb.shape[1]))
