"""sensor_msgs Image / CompressedImage <-> numpy, with cv_bridge semantics (numpy + OpenCV only).

* :func:`image_to_numpy` = cv_bridge ``imgmsg_to_cv2`` (+ ``toCvShare`` zero-copy rules),
* :func:`numpy_to_image` = ``cv2_to_imgmsg``,
* :func:`compressed_to_numpy` / :func:`numpy_to_compressed` = ``compressed_imgmsg_to_cv2`` /
  ``cv2_to_compressed_imgmsg`` with the image_transport ``format`` string convention
  (``"rgb8; jpeg compressed bgr8"``; plain ``"jpeg"`` / ``"png"`` accepted),
* :func:`image_to_rgb8` = the model input (HxWx3 uint8 RGB, optional INTER_AREA resize).

Conversions follow cv_bridge's ``getConversionCode`` / ``cvtColor2`` table exactly: colour
(rgb/bgr/rgba/bgra, 8/16 bit), mono, bayer (source only) and the YUV encodings (source only:
yuv422 = uyvy, yuv422_yuy2 = yuyv, nv21 through OpenCV's own codes; nv24, which cv_bridge and
OpenCV have no code for, through OpenCV's NV12 conversion of the same samples, so all YUV
encodings share OpenCV's BT.601 video-range arithmetic) convert among each other; generic
``NNXCk`` types only convert to generic/colour-less types with the same channel count (plain
``convertTo``, no scaling except 8<->16 bit); everything else raises :class:`BridgeError` kind
``'conversion'``. 8->16 bit scales by 65535/255, 16->8 by 255/65535
(rounded, saturated), as cv_bridge does.

Every bad input raises :class:`multicam_drive.msg_bridges.errors.BridgeError` (kinds
``'encoding'``, ``'size'``,
``'step'``, ``'shape'``, ``'dtype'``, ``'type'``, ``'format'``, ``'decode'``, ``'encode'``,
``'conversion'``); no ``IndexError`` / ``cv2.error`` leaks out.
"""
from __future__ import annotations

import array
import sys

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from multicam_drive.msg_bridges import encodings as enc
from multicam_drive.msg_bridges.errors import BridgeError

__all__ = ['BridgeTypeError', 'image_to_numpy', 'numpy_to_image', 'image_to_rgb8',
           'compressed_to_numpy', 'compressed_to_rgb8', 'numpy_to_compressed', 'convert_encoding',
           'conversion_steps', 'parse_compressed_format', 'compressed_dims', 'MAX_DIM']

#: largest accepted width / height (anything bigger is a corrupt header, not a camera)
MAX_DIM = 1 << 15
#: largest accepted payload in bytes
MAX_BYTES = 1 << 31
PASSTHROUGH = ('passthrough', '')
_HOST_BIG = sys.byteorder == 'big'


class BridgeTypeError(BridgeError, TypeError):
    """A BridgeError that is also a TypeError (cv_bridge raises TypeError for non-arrays)."""


# --------------------------------------------------------------------------- conversion table
_GRAY, _RGB, _BGR, _RGBA, _BGRA = 'GRAY', 'RGB', 'BGR', 'RGBA', 'BGRA'
_FAMILY = {enc.MONO8: _GRAY, enc.MONO16: _GRAY, enc.RGB8: _RGB, enc.RGB16: _RGB,
           enc.BGR8: _BGR, enc.BGR16: _BGR, enc.RGBA8: _RGBA, enc.RGBA16: _RGBA,
           enc.BGRA8: _BGRA, enc.BGRA16: _BGRA, enc.YUV422: 'UYVY', enc.YUV422_YUY2: 'YUY2',
           enc.UYVY: 'UYVY', enc.YUYV: 'YUY2', enc.NV21: 'NV21', enc.NV24: 'NV24'}
for _b in enc.BAYER_ENCODINGS:
    _FAMILY[_b] = _b[:-2] if _b.endswith('16') else _b[:-1]   # 'bayer_rggb'

_DEPTH = 'depth'   # cv_bridge's SAME_FORMAT: convertTo to the destination depth
_C = cv2
# nv24 -> X: OpenCV's NV12 -> X code on a copy whose luma is doubled in both directions
# (see _nv24_via_nv12)
_NV24 = 'nv24'
_CODES: dict[tuple[str, str], tuple] = {(f, f): (_DEPTH,) for f in
                                        (_GRAY, _RGB, _BGR, _RGBA, _BGRA, 'UYVY', 'YUY2',
                                         'NV21', 'NV24')}
_CODES.update({
    (_GRAY, _RGB): (_C.COLOR_GRAY2RGB,), (_GRAY, _BGR): (_C.COLOR_GRAY2BGR,),
    (_GRAY, _RGBA): (_C.COLOR_GRAY2RGBA,), (_GRAY, _BGRA): (_C.COLOR_GRAY2BGRA,),
    (_RGB, _GRAY): (_C.COLOR_RGB2GRAY,), (_RGB, _BGR): (_C.COLOR_RGB2BGR,),
    (_RGB, _RGBA): (_C.COLOR_RGB2RGBA,), (_RGB, _BGRA): (_C.COLOR_RGB2BGRA,),
    (_BGR, _GRAY): (_C.COLOR_BGR2GRAY,), (_BGR, _RGB): (_C.COLOR_BGR2RGB,),
    (_BGR, _RGBA): (_C.COLOR_BGR2RGBA,), (_BGR, _BGRA): (_C.COLOR_BGR2BGRA,),
    (_RGBA, _GRAY): (_C.COLOR_RGBA2GRAY,), (_RGBA, _RGB): (_C.COLOR_RGBA2RGB,),
    (_RGBA, _BGR): (_C.COLOR_RGBA2BGR,), (_RGBA, _BGRA): (_C.COLOR_RGBA2BGRA,),
    (_BGRA, _GRAY): (_C.COLOR_BGRA2GRAY,), (_BGRA, _RGB): (_C.COLOR_BGRA2RGB,),
    (_BGRA, _BGR): (_C.COLOR_BGRA2BGR,), (_BGRA, _RGBA): (_C.COLOR_BGRA2RGBA,),
    ('UYVY', _GRAY): (_C.COLOR_YUV2GRAY_UYVY,), ('UYVY', _RGB): (_C.COLOR_YUV2RGB_UYVY,),
    ('UYVY', _BGR): (_C.COLOR_YUV2BGR_UYVY,), ('UYVY', _RGBA): (_C.COLOR_YUV2RGBA_UYVY,),
    ('UYVY', _BGRA): (_C.COLOR_YUV2BGRA_UYVY,),
    ('YUY2', _GRAY): (_C.COLOR_YUV2GRAY_YUY2,), ('YUY2', _RGB): (_C.COLOR_YUV2RGB_YUY2,),
    ('YUY2', _BGR): (_C.COLOR_YUV2BGR_YUY2,), ('YUY2', _RGBA): (_C.COLOR_YUV2RGBA_YUY2,),
    ('YUY2', _BGRA): (_C.COLOR_YUV2BGRA_YUY2,),
    ('NV21', _GRAY): (_C.COLOR_YUV2GRAY_NV21,), ('NV21', _RGB): (_C.COLOR_YUV2RGB_NV21,),
    ('NV21', _BGR): (_C.COLOR_YUV2BGR_NV21,), ('NV21', _RGBA): (_C.COLOR_YUV2RGBA_NV21,),
    ('NV21', _BGRA): (_C.COLOR_YUV2BGRA_NV21,),
    ('NV24', _GRAY): ((_NV24, _C.COLOR_YUV2GRAY_NV12),),
    ('NV24', _RGB): ((_NV24, _C.COLOR_YUV2RGB_NV12),),
    ('NV24', _BGR): ((_NV24, _C.COLOR_YUV2BGR_NV12),),
    ('NV24', _RGBA): ((_NV24, _C.COLOR_YUV2RGBA_NV12),),
    ('NV24', _BGRA): ((_NV24, _C.COLOR_YUV2BGRA_NV12),),
    # cv_bridge's bayer table (OpenCV's BayerXY names are offset by one pixel from ROS's)
    ('bayer_rggb', _GRAY): (_C.COLOR_BayerBG2GRAY,), ('bayer_rggb', _RGB): (_C.COLOR_BayerBG2RGB,),
    ('bayer_rggb', _BGR): (_C.COLOR_BayerBG2BGR,),
    ('bayer_bggr', _GRAY): (_C.COLOR_BayerRG2GRAY,), ('bayer_bggr', _RGB): (_C.COLOR_BayerRG2RGB,),
    ('bayer_bggr', _BGR): (_C.COLOR_BayerRG2BGR,),
    ('bayer_gbrg', _GRAY): (_C.COLOR_BayerGR2GRAY,), ('bayer_gbrg', _RGB): (_C.COLOR_BayerGR2RGB,),
    ('bayer_gbrg', _BGR): (_C.COLOR_BayerGR2BGR,),
    ('bayer_grbg', _GRAY): (_C.COLOR_BayerGB2GRAY,), ('bayer_grbg', _RGB): (_C.COLOR_BayerGB2RGB,),
    ('bayer_grbg', _BGR): (_C.COLOR_BayerGB2BGR,),
})


def conversion_steps(src_encoding: str, dst_encoding: str) -> tuple:
    """cv_bridge ``getConversionCode``: the cv2 colour codes (and ``'depth'`` steps) src -> dst.

    Raises BridgeError kind ``'encoding'`` for unknown encodings and ``'conversion'`` for pairs
    cv_bridge refuses (non-colour <-> colour, channel-count changes of non-colour types, to
    bayer/yuv, ...).
    """
    enc.cv_type(src_encoding)
    enc.cv_type(dst_encoding)
    src_col = enc.is_color_format(src_encoding)
    dst_col = enc.is_color_format(dst_encoding)
    same_n = enc.num_channels(src_encoding) == enc.num_channels(dst_encoding)
    if not src_col:
        if dst_col:
            raise BridgeError('conversion', f'encoding: [{src_encoding}] is not a color format but '
                                            f'[{dst_encoding}] is; the conversion does not make '
                                            'sense')
        if not same_n:
            raise BridgeError('conversion', f'encoding: [{src_encoding}] and [{dst_encoding}] do '
                                            'not have the same number of channels')
        return (_DEPTH,)
    if not dst_col:
        if not same_n:
            raise BridgeError('conversion', f'encoding: [{src_encoding}] is a color format but '
                                            f'[{dst_encoding}] is not, so they must have the same '
                                            'number of channels')
        return (_DEPTH,)
    key = (_FAMILY[src_encoding], _FAMILY[dst_encoding])
    steps = _CODES.get(key)
    if steps is None:
        raise BridgeError('conversion', f'encoding: unsupported conversion from [{src_encoding}] '
                                        f'to [{dst_encoding}]')
    if (enc.bit_depth(src_encoding) != enc.bit_depth(dst_encoding)
            and key[0] != key[1]):
        steps = steps + (_DEPTH,)
    return steps


def _convert_depth(a: np.ndarray, src_bits: int, dst_dtype: np.dtype, dst_bits: int) -> np.ndarray:
    """cv::Mat::convertTo with cv_bridge's 8<->16 bit scaling (round to nearest, saturate)."""
    if src_bits == 8 and dst_bits == 16:
        scale = 65535.0 / 255.0
    elif src_bits == 16 and dst_bits == 8:
        scale = 255.0 / 65535.0
    else:
        scale = 1.0
    if a.dtype == dst_dtype and scale == 1.0:
        return a
    if a.dtype == np.uint8 and dst_dtype == np.uint16:           # exact: v * 257
        return a.astype(np.uint16) * np.uint16(257)
    if a.dtype == np.uint16 and dst_dtype == np.uint8:           # exact rint(v * 255 / 65535)
        return ((a.astype(np.uint32) + 128) // 257).astype(np.uint8)
    if dst_dtype.kind == 'f':
        out = a.astype(dst_dtype)
        return out * dst_dtype.type(scale) if scale != 1.0 else out
    info = np.iinfo(dst_dtype)
    if a.dtype.kind == 'f' or scale != 1.0:
        x = a.astype(np.float64)
        if scale != 1.0:
            x *= scale
        x = np.rint(np.nan_to_num(x, nan=0.0))
        return np.clip(x, info.min, info.max).astype(dst_dtype)
    return np.clip(a.astype(np.int64), info.min, info.max).astype(dst_dtype)


def _cv2(fn, *args, what: str):
    try:
        return fn(*args)
    except cv2.error as e:
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else repr(e)
        raise BridgeError('conversion', f'{what}: OpenCV refused ({msg})') from None


def convert_encoding(arr: np.ndarray, src_encoding: str, dst_encoding: str) -> np.ndarray:
    """cv_bridge ``cvtColor2``: convert an array holding ``src_encoding`` data to ``dst_encoding``.

    Same encoding returns ``arr`` itself (no copy).
    """
    if dst_encoding in PASSTHROUGH or dst_encoding == src_encoding:
        enc.cv_type(src_encoding)
        return arr
    steps = conversion_steps(src_encoding, dst_encoding)
    src_bits, dst_bits = enc.bit_depth(src_encoding), enc.bit_depth(dst_encoding)
    dst_dtype = enc.dtype_of(dst_encoding)
    out = arr
    for step in steps:
        if step == _DEPTH:
            out = _convert_depth(out, src_bits, dst_dtype, dst_bits)
        elif isinstance(step, tuple):
            out = _nv24_via_nv12(out, step[1], what=f'encoding {src_encoding} -> '
                                 f'{dst_encoding} (shape {arr.shape})')
        else:
            out = _cv2(cv2.cvtColor, out, step,
                       what=f'encoding {src_encoding} -> {dst_encoding} (shape {arr.shape})')
    return out


def _nv24_via_nv12(arr: np.ndarray, code: int, what: str) -> np.ndarray:
    """nv24 (a 3H x W array: H luma rows, then the H x 2W interleaved U,V plane) -> ``code``'s
    output. An NV12 image of 2H x 2W whose every 2x2 luma block repeats one nv24 luma sample
    has exactly nv24's chroma plane as its own (one U,V pair per 2x2 block), so OpenCV's NV12
    conversion of it, read at every second row and column, is OpenCV's arithmetic applied to
    each nv24 pixel."""
    if arr.ndim != 2 or arr.shape[0] % 3:
        raise BridgeError('shape', f'{what}: nv24 data must be a 2-D array of 3 * height rows')
    h = arr.shape[0] // 3
    luma = np.repeat(np.repeat(arr[:h], 2, axis=0), 2, axis=1)
    nv12 = np.concatenate([luma, arr[h:].reshape(h, -1)], axis=0)
    return np.ascontiguousarray(_cv2(cv2.cvtColor, nv12, code, what=what)[::2, ::2])


# --------------------------------------------------------------------------- Image
def _int_field(msg, name: str) -> int:
    try:
        return int(getattr(msg, name))
    except (TypeError, ValueError, AttributeError):
        value = getattr(msg, name, None)
        raise BridgeError('size', f'{name}: not an integer ({value!r})') from None


def _as_bytes(data, field: str = 'data') -> np.ndarray:
    """The message payload as a flat uint8 array, without copying where possible."""
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8:
            data = np.ascontiguousarray(data).view(np.uint8)
        return data.reshape(-1)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError, BufferError):
        pass
    try:
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        raise BridgeError('size', f'{field}: not a byte buffer ({type(data).__name__})') from None


def image_to_numpy(msg: Image, desired_encoding: str = 'passthrough') -> np.ndarray:
    """sensor_msgs/Image -> numpy (cv_bridge ``imgmsg_to_cv2``).

    Returns HxW for one channel, HxWxC otherwise, in the host byte order. With
    ``desired_encoding`` 'passthrough' (or equal to ``msg.encoding``) and host byte order the
    result is a zero-copy view of ``msg.data`` (row padding of ``step`` is skipped by strides).
    Otherwise converts per :func:`convert_encoding`.
    """
    encoding = msg.encoding
    dtype, n = enc.cv_type(encoding)
    h, w, step = _int_field(msg, 'height'), _int_field(msg, 'width'), _int_field(msg, 'step')
    if not (0 < h <= MAX_DIM and 0 < w <= MAX_DIM):
        raise BridgeError('size', f'width x height: {w} x {h} is not in 1..{MAX_DIM}')
    if enc.is_planar(encoding):
        return convert_encoding(_planar_to_numpy(msg, encoding, w, h, step), encoding,
                                desired_encoding)
    row = w * n * dtype.itemsize
    if step < row:
        raise BridgeError('step', f'step: {step} < width * byte_depth * num_channels = '
                                  f'{w} * {dtype.itemsize} * {n} = {row} ({encoding})')
    if h * step > MAX_BYTES:
        raise BridgeError('size', f'height * step: {h} * {step} exceeds {MAX_BYTES} bytes')
    buf = _as_bytes(msg.data)
    if buf.size != h * step:
        what = 'truncated' if buf.size < h * step else 'oversized'
        raise BridgeError('size', f'data: len {buf.size} != height * step = {h} * {step} = '
                                  f'{h * step} ({what})')
    rows = buf.reshape(h, step)
    if step != row:
        rows = rows[:, :row]
    if dtype.itemsize > 1 and (bool(msg.is_bigendian) != _HOST_BIG):
        if step % dtype.itemsize:       # unaligned rows: one copy to realign, then swap
            rows = np.ascontiguousarray(rows)
        arr = rows.view(dtype).byteswap()
    else:
        arr = rows.view(dtype)
    if n > 1:
        arr = arr.reshape(h, w, n)
    return convert_encoding(arr, encoding, desired_encoding)


def _planar_to_numpy(msg: Image, encoding: str, w: int, h: int, step: int) -> np.ndarray:
    """nv21 / nv24 data as OpenCV holds them: one 2-D uint8 array, the luma rows then the
    chroma plane (nv21: 1.5 H x W; nv24: 3 H x W, each 2W-byte chroma row as two rows)."""
    rows, min_step, nbytes = enc.layout(encoding, w, h, step)
    if encoding == enc.NV21 and (w % 2 or h % 2):
        raise BridgeError('size', f'width x height: {w} x {h}: {encoding} needs an even width '
                                  'and height (one chroma pair per 2x2 block)')
    if step < min_step:
        raise BridgeError('step', f'step: {step} < width = {w} ({encoding}: step is the '
                                  'length of one luma row in bytes)')
    if nbytes > MAX_BYTES:
        raise BridgeError('size', f'data: {nbytes} bytes exceeds {MAX_BYTES}')
    buf = _as_bytes(msg.data)
    if buf.size != nbytes:
        what = 'truncated' if buf.size < nbytes else 'oversized'
        shape = '1.5 * height' if encoding == enc.NV21 else '3 * height'
        raise BridgeError('size', f'data: len {buf.size} != {shape} * step = {rows} * {step} '
                                  f'= {nbytes} ({encoding}, {what})')
    if encoding == enc.NV21:
        return buf.reshape(rows, step)[:, :w]
    luma = buf[:h * step].reshape(h, step)[:, :w]
    chroma = buf[h * step:].reshape(h, 2 * step)[:, :2 * w].reshape(2 * h, w)
    return np.concatenate([luma, chroma], axis=0)


def _check_array(arr, encoding: str, func: str) -> tuple[np.ndarray, str]:
    """Validate an array for an encoding; returns (arr, resolved encoding)."""
    if not isinstance(arr, np.ndarray):
        raise BridgeTypeError('type', f'{func}: image must be a numpy array, got '
                                      f'{type(arr).__name__}')
    if arr.ndim not in (2, 3):
        raise BridgeError('shape', f'image shape {arr.shape}: expected HxW or HxWxC')
    h, w = arr.shape[:2]
    n = arr.shape[2] if arr.ndim == 3 else 1
    if not (0 < h <= MAX_DIM and 0 < w <= MAX_DIM) or not 0 < n <= enc.CV_CN_MAX:
        raise BridgeError('shape', f'image shape {arr.shape}: sides must be in 1..{MAX_DIM}, '
                                   f'channels in 1..{enc.CV_CN_MAX}')
    cv_name = enc.generic_encoding(arr.dtype.newbyteorder('='), n)
    if encoding in PASSTHROUGH:
        return arr, cv_name
    e_dtype, e_n = enc.cv_type(encoding)
    if e_n != n:
        raise BridgeError('shape', f'encoding specified as {encoding}, but image has '
                                   f'incompatible type {cv_name} ({n} channels, shape '
                                   f'{arr.shape})')
    if e_dtype != arr.dtype.newbyteorder('='):
        raise BridgeError('dtype', f'encoding specified as {encoding}, but image has '
                                   f'incompatible type {cv_name} (dtype {arr.dtype})')
    return arr, encoding


def _to_byte_array(a: np.ndarray) -> array.array:
    out = array.array('B')
    out.frombytes(np.ascontiguousarray(a).reshape(-1).view(np.uint8))
    return out


def numpy_to_image(arr: np.ndarray, encoding: str = 'passthrough',
                   header: Header | None = None) -> Image:
    """numpy -> sensor_msgs/Image (cv_bridge ``cv2_to_imgmsg``).

    'passthrough' names the generic type (``8UC3``, ``32FC1``...). A named encoding must match
    the array's dtype and channel count, else BridgeError ('dtype' / 'shape'). A big-endian
    array keeps its bytes and sets ``is_bigendian``. ``step`` = width * pixel size.
    """
    if isinstance(encoding, str) and enc.is_planar(encoding):
        return _planar_to_image(arr, encoding, header)
    arr, encoding = _check_array(arr, encoding, 'numpy_to_image')
    msg = Image()
    if header is not None:
        msg.header = header
    h, w = arr.shape[:2]
    msg.height, msg.width = int(h), int(w)
    msg.encoding = encoding
    bo = arr.dtype.byteorder
    msg.is_bigendian = bool(bo == '>' or (bo == '=' and _HOST_BIG))
    msg.step = int(w * arr.dtype.itemsize * (arr.shape[2] if arr.ndim == 3 else 1))
    msg.data = _to_byte_array(arr)
    return msg


def _planar_to_image(arr, encoding: str, header: Header | None) -> Image:
    """nv21 / nv24 in the 2-D form :func:`image_to_numpy` returns -> Image (height = rows /
    1.5 or / 3, step = width), as cv_bridge's ``toImageMsg`` does for nv21."""
    if not isinstance(arr, np.ndarray):
        raise BridgeTypeError('type', f'numpy_to_image: image must be a numpy array, got '
                                      f'{type(arr).__name__}')
    div = 3 if encoding == enc.NV24 else 1.5
    if arr.ndim != 2 or arr.dtype != np.uint8 or arr.shape[0] % 3 or not 0 < arr.size \
            or (encoding == enc.NV21 and arr.shape[1] % 2):
        raise BridgeError('shape', f'{encoding}: expected a 2-D uint8 array of {div:g} * height '
                                   f'rows{" and an even width" if div == 1.5 else ""}, got '
                                   f'shape {arr.shape} dtype {arr.dtype}')
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(arr.shape[0] // div), int(arr.shape[1])
    msg.encoding, msg.is_bigendian, msg.step = encoding, False, int(arr.shape[1])
    msg.data = _to_byte_array(arr)
    return msg


def image_to_rgb8(msg: Image, width: int | None = None, height: int | None = None) -> np.ndarray:
    """The model input: HxWx3 uint8 RGB from any convertible Image, optionally resized.

    rgb8 input without resize is a zero-copy (read-only in spirit) view of ``msg.data``;
    bgr8 is one cv2 channel swap. ``width``/``height`` must be given together; a resize uses
    ``cv2.INTER_AREA``.
    """
    width, height = _check_size(width, height)
    arr = image_to_numpy(msg)
    if msg.encoding == enc.BGR8:
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
    elif msg.encoding != enc.RGB8:
        arr = convert_encoding(arr, msg.encoding, enc.RGB8)
    return _resize(arr, width, height)


def _check_size(width, height) -> tuple[int | None, int | None]:
    if (width is None) != (height is None):
        raise BridgeError('size', f'width, height: give both or neither (got {width}, {height})')
    if width is None:
        return None, None
    try:
        width, height = int(width), int(height)
    except (TypeError, ValueError):
        raise BridgeError('size', f'width, height: not integers ({width!r}, {height!r})') from None
    if not (0 < width <= MAX_DIM and 0 < height <= MAX_DIM):
        raise BridgeError('size', f'width x height: {width} x {height} not in 1..{MAX_DIM}')
    return width, height


def _resize(arr: np.ndarray, width: int | None, height: int | None) -> np.ndarray:
    if width is not None and (arr.shape[1] != width or arr.shape[0] != height):
        arr = cv2.resize(arr, (width, height), interpolation=cv2.INTER_AREA)
    return arr


# --------------------------------------------------------------------------- CompressedImage
#: codec name -> file extension for cv2.imencode (cv_bridge's Format list)
_CODECS = {'jpeg': '.jpg', 'jpg': '.jpg', 'jpe': '.jpg', 'png': '.png', 'bmp': '.bmp',
           'dib': '.bmp', 'tif': '.tif', 'tiff': '.tif', 'sr': '.sr', 'ras': '.ras',
           'pbm': '.pbm', 'pgm': '.pgm', 'ppm': '.ppm', 'jp2': '.jp2'}
_CANON = {'jpg': 'jpeg', 'jpe': 'jpeg'}
#: sample types each codec stores without OpenCV silently squashing them to 8 bit
_CODEC_DTYPES = {'.png': ('uint8', 'uint16'), '.jp2': ('uint8', 'uint16'),
                 '.pgm': ('uint8', 'uint16'), '.ppm': ('uint8', 'uint16'),
                 '.tif': ('uint8', 'uint16', 'int8', 'int16', 'int32', 'float32', 'float64')}


def parse_compressed_format(fmt: str) -> tuple[str | None, str | None, str | None]:
    """Parse a CompressedImage ``format``: ``(original_encoding, codec, compressed_encoding)``.

    ``"rgb8; jpeg compressed bgr8"`` -> ``('rgb8', 'jpeg', 'bgr8')``; ``"png"`` ->
    ``(None, 'png', None)``; ``""`` -> ``(None, None, None)`` (codec sniffed from the payload).
    compressedDepth and unknown codecs raise BridgeError kind ``'format'``.
    """
    if not isinstance(fmt, str):
        raise BridgeError('format', f'format: not a string ({fmt!r})')
    s = fmt.strip()
    if not s:
        return None, None, None
    original = None
    if ';' in s:
        original, s = (p.strip() for p in s.split(';', 1))
        original = original or None
        if original is not None and not enc.is_known(original):
            raise BridgeError('format', f'format {fmt!r}: unknown original encoding '
                                        f'[{original}]')
    toks = s.split()
    if not toks:
        raise BridgeError('format', f'format {fmt!r}: no codec')
    codec = toks[0].lower()
    if codec == 'compresseddepth' or (len(toks) > 1 and toks[1] == 'compressedDepth'):
        raise BridgeError('format', f'format {fmt!r}: compressedDepth is not supported')
    if codec not in _CODECS:
        raise BridgeError('format', f'format {fmt!r}: unknown codec {toks[0]!r}')
    target = None
    if len(toks) > 1:
        if toks[1] != 'compressed' or len(toks) > 3:
            raise BridgeError('format', f'format {fmt!r}: expected "<enc>; <codec> compressed '
                                        '[<enc>]"')
        if len(toks) == 3:
            target = toks[2]
            if not enc.is_known(target):
                raise BridgeError('format', f'format {fmt!r}: unknown compressed encoding '
                                            f'[{target}]')
    return original, _CANON.get(codec, codec), target


def _decoded_encoding(im: np.ndarray, original: str | None, target: str | None) -> str:
    n = 1 if im.ndim == 2 else im.shape[2]
    for cand in (target, original if target is None else None):
        if cand is not None and enc.cv_type(cand) == (im.dtype, n):
            return cand
    if im.dtype in (np.uint8, np.uint16):
        bits = '8' if im.dtype == np.uint8 else '16'
        name = {1: 'mono', 3: 'bgr', 4: 'bgra'}.get(n)
        if name is not None:
            return name + bits
    return enc.generic_encoding(im.dtype, n)


_JPEG_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD,
                       0xCE, 0xCF})


def compressed_dims(buf: bytes | np.ndarray) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR or a JPEG's start-of-frame header, read without
    decoding; None for other formats or a header that could not be read."""
    b = bytes(buf[:1 << 16]) if not isinstance(buf, bytes) else buf[:1 << 16]
    if b[:8] == b'\x89PNG\r\n\x1a\n' and len(b) >= 24 and b[12:16] == b'IHDR':
        return int.from_bytes(b[16:20], 'big'), int.from_bytes(b[20:24], 'big')
    if b[:2] != b'\xff\xd8':
        return None
    i = 2
    while i + 9 <= len(b):
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker == 0xFF:              # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):     # markers without a length
            i += 2
            continue
        length = int.from_bytes(b[i + 2:i + 4], 'big')
        if marker in _JPEG_SOF:
            return int.from_bytes(b[i + 7:i + 9], 'big'), int.from_bytes(b[i + 5:i + 7], 'big')
        if length < 2:
            return None
        i += 2 + length
    return None


def compressed_to_numpy(msg: CompressedImage, desired_encoding: str = 'passthrough') -> np.ndarray:
    """sensor_msgs/CompressedImage -> numpy (cv_bridge ``compressed_imgmsg_to_cv2``).

    Decodes with ``cv2.IMREAD_UNCHANGED`` (16-bit PNG stays 16-bit, alpha is kept). The decoded
    image is BGR(A) for colour, as in cv_bridge; 'passthrough' returns it as decoded, any other
    ``desired_encoding`` converts from the decoded encoding (the format's compressed encoding,
    else bgr8/bgra8/mono8 or their 16-bit variants by channel count and depth).
    """
    original, _codec, target = parse_compressed_format(msg.format)
    buf = _as_bytes(msg.data)
    if buf.size == 0:
        raise BridgeError('decode', f'data: empty payload (format {msg.format!r})')
    if buf.size > MAX_BYTES:
        raise BridgeError('size', f'data: {buf.size} bytes exceeds {MAX_BYTES}')
    dims = compressed_dims(buf)
    if dims is not None and not (0 < dims[0] <= MAX_DIM and 0 < dims[1] <= MAX_DIM):
        # checked before decoding: a small file may declare a frame of gigabytes
        raise BridgeError('size', f'data: the {msg.format!r} header declares {dims[0]} x '
                                  f'{dims[1]} pixels, not in 1..{MAX_DIM} (refused before '
                                  'decoding)')
    try:
        im = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    except cv2.error:
        im = None
    if im is None or im.size == 0:
        raise BridgeError('decode', f'data: {buf.size} bytes could not be decoded as '
                                    f'{msg.format!r} (corrupt or truncated payload)')
    if desired_encoding in PASSTHROUGH:
        return im
    return convert_encoding(im, _decoded_encoding(im, original, target), desired_encoding)


def compressed_to_rgb8(msg: CompressedImage, width: int | None = None,
                       height: int | None = None) -> np.ndarray:
    """Like :func:`image_to_rgb8` for a CompressedImage: decode, to HxWx3 uint8 RGB, resize."""
    width, height = _check_size(width, height)
    return _resize(compressed_to_numpy(msg, enc.RGB8), width, height)


def numpy_to_compressed(arr: np.ndarray, dst_format: str = 'jpeg', encoding: str = 'bgr8',
                        header: Header | None = None) -> CompressedImage:
    """numpy -> sensor_msgs/CompressedImage (cv_bridge ``cv2_to_compressed_imgmsg``).

    ``encoding`` names what ``arr`` holds. 'passthrough' encodes the array as is and sets
    ``format`` to the codec name (cv_bridge). A named encoding is converted the way
    image_transport's compressed publisher does — colour to bgr8 (png keeps 16 bit and alpha:
    bgr16/bgra8/bgra16), mono16 to mono8 for jpeg — and ``format`` becomes
    ``"<encoding>; <codec> compressed <encoded encoding>"``.
    """
    if not isinstance(dst_format, str) or dst_format.strip().lower().lstrip('.') not in _CODECS:
        raise BridgeError('format', f'dst_format: unknown codec {dst_format!r} (use one of '
                                    f'{sorted(_CODECS)})')
    codec = dst_format.strip().lower().lstrip('.')
    ext, canon = _CODECS[codec], _CANON.get(codec, codec)
    arr, resolved = _check_array(arr, encoding, 'numpy_to_compressed')
    if encoding in PASSTHROUGH:
        image, fmt = arr, codec
    else:
        bits = enc.bit_depth(resolved)
        keep16 = canon in ('png', 'tif', 'tiff') and bits == 16
        if enc.is_color(resolved) or enc.is_bayer(resolved) or enc.is_yuv(resolved):
            alpha = enc.has_alpha(resolved) and canon in ('png', 'tif', 'tiff')
            target = ('bgra' if alpha else 'bgr') + ('16' if keep16 else '8')
        elif enc.is_mono(resolved):
            target = resolved if keep16 or bits == 8 else enc.MONO8
        else:
            target = resolved
        image = convert_encoding(arr, resolved, target)
        fmt = f'{resolved}; {canon} compressed {target}'
    if not image.dtype.isnative:
        image = image.astype(image.dtype.newbyteorder('='))
    allowed = _CODEC_DTYPES.get(ext, ('uint8',))
    if image.dtype.name not in allowed:
        raise BridgeError('encode', f'dst_format {dst_format!r}: cannot store dtype '
                                    f'{image.dtype} (allowed: {", ".join(allowed)})')
    try:
        ok, buf = cv2.imencode(ext, image)
    except cv2.error as e:
        ok, buf = False, str(e).strip().splitlines()[-1:]
    if not ok:
        raise BridgeError('encode', f'dst_format {dst_format!r}: OpenCV cannot encode an image '
                                    f'of shape {image.shape} dtype {image.dtype} ({buf})')
    msg = CompressedImage()
    if header is not None:
        msg.header = header
    msg.format = fmt
    msg.data = _to_byte_array(buf)
    return msg
