"""sensor_msgs image encodings: the constants and helpers of ``sensor_msgs/image_encodings.hpp``.

Plain Python + numpy, no ROS import. Mirrors the C++ helpers that cv_bridge relies on
(``numChannels``, ``bitDepth``, ``isColor``, ``isMono``, ``isBayer``, ``hasAlpha``) and
cv_bridge's ``getCvType`` (here :func:`cv_type`: numpy dtype + channel count).

Generic OpenCV-style encodings are parsed as cv_bridge does: ``'8UC3'`` -> uint8, 3 channels;
``'8UC'`` and ``'8U'`` -> 1 channel; any channel count 1..512 (``CV_CN_MAX``) is accepted.
Unknown encodings raise :class:`multicam_drive.msg_bridges.errors.BridgeError` with kind
``'encoding'``.

YUV encodings of Jazzy's sensor_msgs: ``uyvy`` (= ``yuv422``) and ``yuyv`` (= ``yuv422_yuy2``),
packed 4:2:2, 2 channels; the semi-planar ``nv21`` (4:2:0: a luma plane of ``height`` rows,
then ``height / 2`` rows of interleaved V,U; 1 channel, ``step`` >= width, even sides) and
``nv24`` (4:4:4: a luma plane of ``height`` rows of ``step`` bytes, then ``height`` rows of
``2 * step`` bytes of interleaved U,V, the V4L2 layout; :func:`num_channels` says 2 as
sensor_msgs does, :func:`layout` gives the real row and byte counts).
"""
from __future__ import annotations

import re
from functools import lru_cache

import numpy as np

from multicam_drive.msg_bridges.errors import BridgeError

RGB8 = 'rgb8'
RGBA8 = 'rgba8'
RGB16 = 'rgb16'
RGBA16 = 'rgba16'
BGR8 = 'bgr8'
BGRA8 = 'bgra8'
BGR16 = 'bgr16'
BGRA16 = 'bgra16'
MONO8 = 'mono8'
MONO16 = 'mono16'

TYPE_8UC1, TYPE_8UC2, TYPE_8UC3, TYPE_8UC4 = '8UC1', '8UC2', '8UC3', '8UC4'
TYPE_8SC1, TYPE_8SC2, TYPE_8SC3, TYPE_8SC4 = '8SC1', '8SC2', '8SC3', '8SC4'
TYPE_16UC1, TYPE_16UC2, TYPE_16UC3, TYPE_16UC4 = '16UC1', '16UC2', '16UC3', '16UC4'
TYPE_16SC1, TYPE_16SC2, TYPE_16SC3, TYPE_16SC4 = '16SC1', '16SC2', '16SC3', '16SC4'
TYPE_32SC1, TYPE_32SC2, TYPE_32SC3, TYPE_32SC4 = '32SC1', '32SC2', '32SC3', '32SC4'
TYPE_32FC1, TYPE_32FC2, TYPE_32FC3, TYPE_32FC4 = '32FC1', '32FC2', '32FC3', '32FC4'
TYPE_64FC1, TYPE_64FC2, TYPE_64FC3, TYPE_64FC4 = '64FC1', '64FC2', '64FC3', '64FC4'

BAYER_RGGB8 = 'bayer_rggb8'
BAYER_BGGR8 = 'bayer_bggr8'
BAYER_GBRG8 = 'bayer_gbrg8'
BAYER_GRBG8 = 'bayer_grbg8'
BAYER_RGGB16 = 'bayer_rggb16'
BAYER_BGGR16 = 'bayer_bggr16'
BAYER_GBRG16 = 'bayer_gbrg16'
BAYER_GRBG16 = 'bayer_grbg16'

YUV422 = 'yuv422'            # UYVY
YUV422_YUY2 = 'yuv422_yuy2'  # YUYV
UYVY = 'uyvy'                # Jazzy's name for yuv422
YUYV = 'yuyv'                # Jazzy's name for yuv422_yuy2
NV21 = 'nv21'                # 4:2:0 semi-planar, V before U
NV24 = 'nv24'                # 4:4:4 semi-planar, U before V

COLOR_ENCODINGS = (RGB8, BGR8, RGBA8, BGRA8, RGB16, BGR16, RGBA16, BGRA16)
MONO_ENCODINGS = (MONO8, MONO16)
BAYER_ENCODINGS = (BAYER_RGGB8, BAYER_BGGR8, BAYER_GBRG8, BAYER_GRBG8,
                   BAYER_RGGB16, BAYER_BGGR16, BAYER_GBRG16, BAYER_GRBG16)
PLANAR_ENCODINGS = (NV21, NV24)
YUV_ENCODINGS = (YUV422, YUV422_YUY2, UYVY, YUYV, *PLANAR_ENCODINGS)
GENERIC_DEPTHS = ('8U', '8S', '16U', '16S', '32S', '32F', '64F')
GENERIC_ENCODINGS = tuple(f'{d}C{c}' for d in GENERIC_DEPTHS for c in (1, 2, 3, 4))
#: every named (non-generic) encoding
NAMED_ENCODINGS = COLOR_ENCODINGS + MONO_ENCODINGS + BAYER_ENCODINGS + YUV_ENCODINGS

_DEPTH_DTYPE = {'8U': np.uint8, '8S': np.int8, '16U': np.uint16, '16S': np.int16,
                '32S': np.int32, '32F': np.float32, '64F': np.float64}
DTYPE_DEPTH = {np.dtype(v).name: k for k, v in _DEPTH_DTYPE.items()}
_GENERIC_RE = re.compile(r'^(8U|8S|16U|16S|32S|32F|64F)(?:C([0-9]*))?$')
CV_CN_MAX = 512

_NAMED: dict[str, tuple[type, int]] = {
    RGB8: (np.uint8, 3), BGR8: (np.uint8, 3), RGBA8: (np.uint8, 4), BGRA8: (np.uint8, 4),
    RGB16: (np.uint16, 3), BGR16: (np.uint16, 3), RGBA16: (np.uint16, 4), BGRA16: (np.uint16, 4),
    MONO8: (np.uint8, 1), MONO16: (np.uint16, 1),
    YUV422: (np.uint8, 2), YUV422_YUY2: (np.uint8, 2), UYVY: (np.uint8, 2),
    YUYV: (np.uint8, 2), NV21: (np.uint8, 1), NV24: (np.uint8, 2),
}
for _b in BAYER_ENCODINGS:
    _NAMED[_b] = (np.uint16 if _b.endswith('16') else np.uint8, 1)


def _parse(encoding: str) -> tuple[np.dtype, int]:
    if not isinstance(encoding, str):
        raise BridgeError('encoding', f'encoding must be a string, got {encoding!r}')
    return _parse_str(encoding)


@lru_cache(maxsize=256)
def _parse_str(encoding: str) -> tuple[np.dtype, int]:
    if encoding in _NAMED:
        dt, n = _NAMED[encoding]
        return np.dtype(dt), n
    m = _GENERIC_RE.match(encoding)
    if m is None:
        raise BridgeError('encoding', f'encoding: unrecognized image encoding [{encoding}]')
    depth, chans = m.group(1), m.group(2)
    n = 1 if not chans else int(chans)
    if not 1 <= n <= CV_CN_MAX:
        raise BridgeError('encoding', f'encoding [{encoding}]: channel count {n} not in '
                                      f'1..{CV_CN_MAX}')
    return np.dtype(_DEPTH_DTYPE[depth]), n


def cv_type(encoding: str) -> tuple[np.dtype, int]:
    """``(numpy dtype, channels)`` of an encoding (cv_bridge ``getCvType``); BridgeError if not."""
    return _parse(encoding)


def dtype_of(encoding: str) -> np.dtype:
    """Numpy dtype of one channel of ``encoding`` (native byte order)."""
    return _parse(encoding)[0]


def num_channels(encoding: str) -> int:
    """Number of channels (``numChannels``): ``'8UC'`` -> 1, ``'yuv422'`` -> 2, ``'rgba8'`` -> 4."""
    return _parse(encoding)[1]


def bit_depth(encoding: str) -> int:
    """Bits per channel (``bitDepth``): 8, 16, 32 or 64."""
    return _parse(encoding)[0].itemsize * 8


def pixel_size(encoding: str) -> int:
    """Bytes per pixel: channels * bytes per channel."""
    dt, n = _parse(encoding)
    return dt.itemsize * n


def is_known(encoding: str) -> bool:
    """True if ``encoding`` is a named or generic encoding this bridge understands."""
    try:
        _parse(encoding)
    except BridgeError:
        return False
    return True


def is_color(encoding: str) -> bool:
    """rgb8/bgr8/rgba8/bgra8 and their 16-bit variants (``isColor``)."""
    return encoding in COLOR_ENCODINGS


def is_mono(encoding: str) -> bool:
    """mono8 / mono16 (``isMono``)."""
    return encoding in MONO_ENCODINGS


def is_bayer(encoding: str) -> bool:
    """Any bayer_* pattern, 8 or 16 bit (``isBayer``)."""
    return encoding in BAYER_ENCODINGS


def is_yuv(encoding: str) -> bool:
    """yuv422 / uyvy, yuv422_yuy2 / yuyv, nv21 or nv24."""
    return encoding in YUV_ENCODINGS


def is_planar(encoding: str) -> bool:
    """nv21 / nv24: a luma plane followed by a chroma plane (``isPlanar``)."""
    return encoding in PLANAR_ENCODINGS


def layout(encoding: str, width: int, height: int, step: int | None = None
           ) -> tuple[int, int, int]:
    """``(rows, min_step, nbytes)`` of a ``width`` x ``height`` image: the number of
    ``step``-byte rows in ``data``, the smallest valid ``step`` and ``rows * step`` (``step``
    defaults to the smallest). Planar encodings hold more rows than pixels: nv21 1.5 x
    height (its chroma plane is half as tall), nv24 3 x height (its chroma rows are twice as
    long as a luma row, counted as two)."""
    dt, n = _parse(encoding)
    if encoding == NV21:
        rows, min_step = height + height // 2, width
    elif encoding == NV24:
        rows, min_step = 3 * height, width
    else:
        rows, min_step = height, width * n * dt.itemsize
    step = min_step if step is None else step
    return rows, min_step, rows * step


def has_alpha(encoding: str) -> bool:
    """rgba8/bgra8/rgba16/bgra16 (``hasAlpha``)."""
    return encoding in (RGBA8, BGRA8, RGBA16, BGRA16)


def is_generic(encoding: str) -> bool:
    """True for OpenCV-style content encodings (``8UC3``, ``32FC1``, ``16U`` ...)."""
    return isinstance(encoding, str) and _GENERIC_RE.match(encoding) is not None


def is_color_format(encoding: str) -> bool:
    """cv_bridge's "has colour information": colour, mono, bayer or yuv422(_yuy2)."""
    return (is_color(encoding) or is_mono(encoding) or is_bayer(encoding)
            or is_yuv(encoding))


def generic_encoding(dtype, channels: int) -> str:
    """The generic encoding for a numpy dtype and channel count, e.g. uint8, 3 -> ``'8UC3'``."""
    name = np.dtype(dtype).name
    if name not in DTYPE_DEPTH:
        raise BridgeError('dtype', f'dtype {name} has no image encoding (use uint8, int8, '
                                   'uint16, int16, int32, float32 or float64)')
    return f'{DTYPE_DEPTH[name]}C{int(channels)}'
