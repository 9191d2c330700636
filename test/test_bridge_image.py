"""multicam_drive.msg_bridges.image: cv_bridge's own test cases ported case for case, plus own edge
cases.

Every test names its origin in its docstring: ``Port of <file> <test>`` (ros-perception/
vision_opencv cv_bridge/test/...) or ``Own``. Where cv_bridge raises CvBridgeError /
cv_bridge::Exception we expect BridgeError.
"""
import sys

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CompressedImage, Image

from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges import encodings as enc
from multicam_drive.msg_bridges.image import (
    BridgeTypeError,
    compressed_dims,
    compressed_to_numpy,
    compressed_to_rgb8,
    conversion_steps,
    image_to_numpy,
    image_to_rgb8,
    numpy_to_compressed,
    numpy_to_image,
    parse_compressed_format,
)


def _msg(encoding, height, width, step, data, bigendian=False):
    m = Image()
    m.encoding, m.height, m.width, m.step = encoding, height, width, step
    m.is_bigendian = bigendian
    m.data = bytes(data)
    return m


def _rng_fill(shape, dtype, rng):
    """cv::RNG::fill(UNIFORM, 0, 127) equivalent."""
    if np.dtype(dtype).kind == 'f':
        return rng.uniform(0, 127, size=shape).astype(dtype)
    return rng.integers(0, 127, size=shape).astype(dtype)


# ============================================================== conversions.py
def test_mono16_cv2():
    """Port of conversions.py test_mono16_cv2."""
    rng = np.random.default_rng(0)
    im = rng.integers(0, 255, size=(480, 640, 3)).astype(np.uint8)
    with pytest.raises(BridgeError) as ei:          # 8UC3 has no colour: cannot become mono16
        image_to_numpy(numpy_to_image(im), 'mono16')
    assert ei.value.kind == 'conversion'
    out = image_to_numpy(numpy_to_image(im, 'rgb8'), 'mono16')
    # cv_bridge: RGB2GRAY on 8 bit, then convertTo(CV_16U, 65535/255)
    expect = cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.uint16) * 257
    assert out.dtype == np.uint16 and out.shape == (480, 640)
    np.testing.assert_array_equal(out, expect)


def test_encode_decode_cv2():
    """Port of conversions.py test_encode_decode_cv2 (all w, h in 100..700 step 100, channels
    [], 1..5; like the original the arrays are uint8 whatever the fmt loop says, so the 7x
    duplicated fmt loop is run once; see test_encode_decode_cv2_all_dtypes for real dtypes)."""
    rng = np.random.default_rng(1)
    count = 0
    for w in range(100, 800, 100):
        for h in range(100, 800, 100):
            for channels in ([], 1, 2, 3, 4, 5):
                shape = (h, w) if channels == [] else (h, w, channels)
                original = rng.integers(0, 255, size=shape, dtype=np.uint8)
                rosmsg = numpy_to_image(original)
                newimg = image_to_numpy(rosmsg)
                assert original.dtype == newimg.dtype
                if channels == 1:
                    assert original.shape[:2] == newimg.shape[:2]
                else:
                    assert original.shape == newimg.shape
                assert len(original.tobytes()) == len(newimg.tobytes())
                assert np.array_equal(original.reshape(newimg.shape), newimg)
                count += 1
    assert count == 7 * 7 * 6


@pytest.mark.parametrize('dtype', [np.uint8, np.int8, np.uint16, np.int16, np.int32,
                                   np.float32, np.float64])
def test_encode_decode_cv2_all_dtypes(dtype):
    """Port of conversions.py test_encode_decode_cv2 with its fmts loop honoured (one size)."""
    rng = np.random.default_rng(2)
    for channels in ([], 1, 2, 3, 4, 5):
        shape = (100, 200) if channels == [] else (100, 200, channels)
        original = _rng_fill(shape, dtype, rng)
        msg = numpy_to_image(original)
        assert msg.encoding == f'{enc.DTYPE_DEPTH[np.dtype(dtype).name]}C{channels or 1}'
        newimg = image_to_numpy(msg)
        assert newimg.dtype == original.dtype
        assert np.array_equal(original.reshape(newimg.shape), newimg)


COMPRESSED_FORMATS = ['jpg', 'jpeg', 'jpe', 'png', 'bmp', 'dib', 'sr', 'ras', 'tif', 'tiff']


@pytest.mark.parametrize('fmt', COMPRESSED_FORMATS)
def test_encode_decode_cv2_compressed(fmt):
    """Port of conversions.py test_encode_decode_cv2_compressed (same sizes, formats, channels;
    cv2_to_compressed_imgmsg(original, f) == numpy_to_compressed(original, f, 'passthrough'))."""
    rng = np.random.default_rng(3)
    for w in range(100, 800, 100):
        for h in range(100, 800, 100):
            for channels in ([], 1, 3):
                shape = (h, w) if channels == [] else (h, w, channels)
                original = rng.integers(0, 255, size=shape, dtype=np.uint8)
                compress_rosmsg = numpy_to_compressed(original, fmt, encoding='passthrough')
                assert compress_rosmsg.format == fmt
                newimg = compressed_to_numpy(compress_rosmsg)
                assert original.dtype == newimg.dtype
                if channels == 1:
                    assert original.shape[:2] == newimg.shape[:2]
                else:
                    assert original.shape == newimg.shape
                assert len(original.tobytes()) == len(newimg.tobytes())
                # lossless codecs give the bytes back; OpenCV 5.1's Sun-raster reader returns
                # zeros for 1-channel rasters (an OpenCV bug), so gray sr/ras only checks shape
                lossy = fmt in ('jpg', 'jpeg', 'jpe') or (fmt in ('sr', 'ras') and channels != 3)
                if not lossy:
                    assert np.array_equal(original.reshape(newimg.shape), newimg)


def test_endianness_python():
    """Port of conversions.py test_endianness."""
    rng = np.random.default_rng(4)
    img = rng.integers(0, 255, size=(30, 40))
    msg = numpy_to_image(img.astype(np.dtype('int32').newbyteorder('>')))
    assert msg.is_bigendian is True
    assert msg.encoding == '32SC1'
    assert (image_to_numpy(msg) == img).all()


# ============================================================== enumerants.py
def test_enumerants_cv2():
    """Port of enumerants.py test_enumerants_cv2 (getCvType part in test_bridge_encodings)."""
    img_msg = Image()
    img_msg.width = 640
    img_msg.height = 480
    img_msg.encoding = 'rgba8'
    img_msg.step = 640 * 4
    img_msg.data = ((640 * 480) * '1234').encode()
    cvim = image_to_numpy(img_msg, 'rgb8')
    assert sys.getrefcount(cvim) == 2
    assert cvim.shape == (480, 640, 3)
    assert (cvim == np.array([ord('1'), ord('2'), ord('3')], np.uint8)).all()
    # A 3 channel image cannot be sent as an rgba8
    with pytest.raises(BridgeError) as ei:
        numpy_to_image(cvim, 'rgba8')
    assert ei.value.kind == 'shape' and 'rgba8' in str(ei.value) and '8UC3' in str(ei.value)
    # but it can be sent as rgb8 and bgr8
    assert numpy_to_image(cvim, 'rgb8').encoding == 'rgb8'
    assert numpy_to_image(cvim, 'bgr8').encoding == 'bgr8'


def test_numpy_types():
    """Port of enumerants.py test_numpy_types (TypeError; ours is also a BridgeError)."""
    with pytest.raises(TypeError):
        numpy_to_image(1, 'rgba8')
    with pytest.raises(BridgeTypeError) as ei:
        numpy_to_image([[1, 2]], 'mono8')
    assert ei.value.kind == 'type' and 'list' in str(ei.value)


# ============================================================== python_bindings.py
def test_mono8_shape():
    """Port of python_bindings.py test_cvtColorForDisplay, the mono8 shape check (the
    cvtColorForDisplay label-colouring half is not ported: no display API here)."""
    mono = (np.random.default_rng(5).random((100, 100)) * 255).astype(np.uint8)
    input_msg = numpy_to_image(mono, encoding='mono8')
    output = image_to_numpy(input_msg, desired_encoding='mono8')
    assert output.shape == (100, 100)
    assert np.array_equal(output, mono)


# ============================================================== utest.cpp
def test_non_continuous():
    """Port of utest.cpp CvBridgeTest.NonContinuous (#5206)."""
    full = np.eye(8, dtype=np.uint16)
    partial = full[:, 2:5]
    msg = numpy_to_image(partial, 'mono16')
    assert msg.height == 8
    assert msg.width == 3
    assert msg.encoding == 'mono16'
    assert msg.step == 6
    assert np.array_equal(image_to_numpy(msg), partial)


def test_channel_order():
    """Port of utest.cpp CvBridgeTest.ChannelOrder."""
    mat = np.full((200, 200), 1000, np.uint16)
    image = numpy_to_image(mat, 'mono16')
    res = image_to_numpy(image, 'bgr8')
    assert res.dtype == np.uint8
    assert res.shape == (200, 200, enc.num_channels('bgr8'))
    gt = np.full((200, 200, 3), round(1000. * 255. / 65535.), np.uint8)
    assert gt[0, 0, 0] == 4
    assert np.abs(res.astype(int) - gt).max() == 0


def test_initialization():
    """Port of utest.cpp CvBridgeTest.initialization."""
    image = Image()
    image.encoding = 'bgr8'
    image.height = 200
    image.width = 200
    with pytest.raises(BridgeError) as ei:          # step 0, no data: must not segfault
        image_to_numpy(image, 'mono8')
    assert ei.value.kind == 'step' and 'step: 0' in str(ei.value)
    # "Check some normal images with different ratios" (the original never changes height)
    for _height in range(100, 301):
        image.encoding = 'rgb8'
        image.step = image.width * 3
        image.data = bytes(image.height * image.step)
        out = image_to_numpy(image, 'mono8')
        assert out.shape == (200, 200) and out.dtype == np.uint8


def test_image_message_step():
    """Port of utest.cpp CvBridgeTest.imageMessageStep."""
    # Test 1: image step is padded (padding bytes 0xFF must not leak into the image)
    pix = np.arange(220 * 200, dtype=np.uint32).reshape(220, 200).astype(np.uint8)
    padded = np.full((220, 208), 0xFF, np.uint8)
    padded[:, :200] = pix
    image = _msg('mono8', 220, 200, 208, padded.tobytes())
    out = image_to_numpy(image, 'mono8')
    assert out.shape == (220, 200)
    assert np.array_equal(out, pix)
    assert out.strides[0] == 208     # zero-copy view (toCvShare); cv_bridge's toCvCopy copies
    assert np.ascontiguousarray(out).strides[0] == 200
    # Test 2: image step is invalid
    image.step = 199
    with pytest.raises(BridgeError) as ei:
        image_to_numpy(image, 'mono8')
    assert ei.value.kind == 'step' and '199' in str(ei.value)
    # Test 3: image step == image.width * element size * number of channels
    image.step = 200
    image.data = pix.tobytes()
    out = image_to_numpy(image, 'mono8')
    assert out.shape == (220, 200)
    assert out.strides[0] == 200
    assert np.array_equal(out, pix)


# ============================================================== test_endian.cpp
def test_endianness_cpp():
    """Port of test_endian.cpp CvBridgeTest.endianness (32SC2, opposite byte order)."""
    big = sys.byteorder == 'little'
    data = np.array([1, 2], dtype='>i4' if big else '<i4').tobytes()
    msg = _msg('32SC2', 1, 1, 8, data, bigendian=big)
    img = image_to_numpy(msg)
    assert img.shape == (1, 1, 2)
    assert img[0, 0, 0] == 1
    assert img[0, 0, 1] == 2
    assert not np.shares_memory(img, np.frombuffer(msg.data, np.uint8))   # cannot share


# ============================================================== test_compression.cpp
@pytest.mark.parametrize('fmt,n', [('bgr8', 3), ('rgb8', 3), ('bgra8', 4), ('rgba8', 4)])
def test_compression(fmt, n):
    """Port of test_compression.cpp CvBridgeTest.compression (PNG, 10x10, exact)."""
    rng = np.random.default_rng(0)
    im = rng.integers(0, 256, size=(10, 10, n), dtype=np.uint8)
    msg = numpy_to_compressed(im, 'png', encoding=fmt)
    out = compressed_to_numpy(msg, fmt)
    assert out.shape[2] == n
    assert np.abs(out.astype(int) - im).max() == 0


# ============================================================== utest2.cpp
UTEST2_ENCODINGS = ['rgb8', 'rgba8', 'rgb16', 'rgba16', 'bgr8', 'bgra8', 'bgr16', 'bgra16',
                    'mono8', 'mono16',
                    '8UC1', '8UC3', '8UC4', '8SC1', '8SC3', '8SC4', '16UC1', '16UC3', '16UC4',
                    '16SC1', '16SC3', '16SC4', '32SC1', '32SC3', '32SC4', '32FC1', '32FC3',
                    '32FC4', '64FC1', '64FC3', '64FC4', 'yuv422', 'yuv422_yuy2']  # (no NV12)


def _is_color_fmt(e):
    return enc.is_color(e) or enc.is_mono(e) or e in ('yuv422', 'yuv422_yuy2')


def _raises(fn):
    with pytest.raises(BridgeError) as ei:
        fn()
    assert ei.value.kind == 'conversion'


@pytest.mark.parametrize('src_encoding', UTEST2_ENCODINGS)
def test_case_encode_decode_matrix(src_encoding):
    """Port of utest2.cpp OpencvTests.testCase_encode_decode (400x400, RNG uniform 0..127),
    for one source encoding against every destination: which pairs throw, which round-trip."""
    dtype, n = enc.cv_type(src_encoding)
    shape = (400, 400) if n == 1 else (400, 400, n)
    image_original = _rng_fill(shape, dtype, np.random.default_rng(77))
    image_msg = numpy_to_image(image_original, src_encoding)
    is_src_color = _is_color_fmt(src_encoding)
    tally = {'throw': 0, 'back_throw': 0, 'converted': 0, 'checked': 0, 'lossy': 0}
    for dst_encoding in UTEST2_ENCODINGS:
        is_dst_color = _is_color_fmt(dst_encoding)
        same_n = enc.num_channels(src_encoding) == enc.num_channels(dst_encoding)
        if not is_src_color:
            if is_dst_color or not same_n:
                _raises(lambda d=dst_encoding: image_to_numpy(image_msg, d))
                tally['throw'] += 1
                continue
            cv_image = image_to_numpy(image_msg, dst_encoding)
        else:
            if not is_dst_color:
                if not same_n:
                    _raises(lambda d=dst_encoding: image_to_numpy(image_msg, d))
                    tally['throw'] += 1
                    continue
                cv_image = image_to_numpy(image_msg, dst_encoding)
                back = numpy_to_image(cv_image, dst_encoding)
                _raises(lambda b=back: image_to_numpy(b, src_encoding))
                tally['back_throw'] += 1
                continue
            if dst_encoding in ('yuv422', 'yuv422_yuy2') and src_encoding != dst_encoding:
                _raises(lambda d=dst_encoding: image_to_numpy(image_msg, d))
                tally['throw'] += 1
                continue
            cv_image = image_to_numpy(image_msg, dst_encoding)
            if src_encoding in ('yuv422', 'yuv422_yuy2') and src_encoding != dst_encoding:
                back = numpy_to_image(cv_image, dst_encoding)
                _raises(lambda b=back: image_to_numpy(b, src_encoding))
                tally['back_throw'] += 1
                continue
        assert cv_image.dtype == enc.dtype_of(dst_encoding)
        image_back = image_to_numpy(numpy_to_image(cv_image, dst_encoding), src_encoding)
        tally['converted'] += 1
        if not same_n:
            continue
        err = np.abs(image_original.astype(np.float64) - image_back.astype(np.float64)).max()
        if enc.bit_depth(src_encoding) >= 32:
            assert err < 1, (src_encoding, dst_encoding)
        elif enc.bit_depth(src_encoding) == 16 and enc.bit_depth(dst_encoding) == 8:
            assert err < 128, (src_encoding, dst_encoding)
            tally['lossy'] += 1
        else:
            assert err == 0, (src_encoding, dst_encoding)
        tally['checked'] += 1
    assert tally['throw'] + tally['back_throw'] + tally['converted'] == len(UTEST2_ENCODINGS)
    if src_encoding == 'rgb8':   # 8 colour + 2 mono convert back; 3-channel generics back-throw
        assert tally == {'throw': 16, 'back_throw': 7, 'converted': 10, 'checked': 4, 'lossy': 0}
    if src_encoding == 'rgb16':  # as rgb8, and the 8-bit 3-channel round trips are lossy
        assert tally == {'throw': 16, 'back_throw': 7, 'converted': 10, 'checked': 4, 'lossy': 2}
    if src_encoding == '32FC3':  # non-colour: only the 7 same-channel generics
        assert tally == {'throw': 26, 'back_throw': 0, 'converted': 7, 'checked': 7, 'lossy': 0}
    if src_encoding == 'yuv422':  # to the 10 colour/mono targets, none come back; to itself
        assert tally == {'throw': 22, 'back_throw': 10, 'converted': 1, 'checked': 1, 'lossy': 0}


# ============================================================== own: conversion rules
def test_depth_scaling_exhaustive():
    """Own: cv_bridge 8<->16 scaling (convertTo 65535/255 and 255/65535, rounded) for all values."""
    v16 = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    out8 = image_to_numpy(numpy_to_image(v16, 'mono16'), 'mono8')
    np.testing.assert_array_equal(out8, np.rint(v16 * 255.0 / 65535.0).astype(np.uint8))
    v8 = np.arange(256, dtype=np.uint8).reshape(16, 16)
    out16 = image_to_numpy(numpy_to_image(v8, 'mono8'), 'mono16')
    np.testing.assert_array_equal(out16, v8.astype(np.uint16) * 257)
    # generic 16UC1 -> 8UC1 also scales (cv_bridge keys on bitDepth, not on the name)
    g = image_to_numpy(numpy_to_image(v16, '16UC1'), '8UC1')
    np.testing.assert_array_equal(g, out8)
    # 32FC1 -> 16SC1: plain convertTo, rounded and saturated
    f = np.array([[-1e6, -1.5, -0.5, 0.5, 1.5, 2.5, 40000.0, 1e9]], np.float32)
    s = image_to_numpy(numpy_to_image(f, '32FC1'), '16SC1')
    np.testing.assert_array_equal(s, [[-32768, -2, 0, 0, 2, 2, 32767, 32767]])


def test_alpha_add_drop_and_mono_color():
    """Own: alpha added as full scale (255 / 65535), dropped on the way back; mono<->colour."""
    rgb = np.random.default_rng(6).integers(0, 256, (4, 6, 3), dtype=np.uint8)
    m = numpy_to_image(rgb, 'rgb8')
    rgba = image_to_numpy(m, 'rgba8')
    assert rgba.shape == (4, 6, 4) and (rgba[..., 3] == 255).all()
    assert np.array_equal(rgba[..., :3], rgb)
    bgra16 = image_to_numpy(m, 'bgra16')
    assert (bgra16[..., 3] == 65535).all()
    np.testing.assert_array_equal(bgra16[..., :3], rgb[..., ::-1].astype(np.uint16) * 257)
    back = image_to_numpy(numpy_to_image(rgba, 'rgba8'), 'bgr8')
    assert np.array_equal(back, rgb[..., ::-1])
    gray = image_to_numpy(m, 'mono8')
    np.testing.assert_array_equal(gray, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    tri = image_to_numpy(numpy_to_image(gray, 'mono8'), 'rgb8')
    assert (tri == gray[..., None]).all()


BAYER_OFFSETS = {'rggb': ('R', 'G', 'G', 'B'), 'bggr': ('B', 'G', 'G', 'R'),
                 'gbrg': ('G', 'B', 'R', 'G'), 'grbg': ('G', 'R', 'B', 'G')}


@pytest.mark.parametrize('pattern', sorted(BAYER_OFFSETS))
@pytest.mark.parametrize('bits', [8, 16])
def test_bayer_demosaic_pattern(pattern, bits):
    """Own: cv_bridge's bayer table (RGGB -> cv BayerBG, ...) gives the right colours."""
    color = {'R': 200, 'G': 100, 'B': 30}
    tl, tr, bl, br = (color[c] for c in BAYER_OFFSETS[pattern])
    tile = np.array([[tl, tr], [bl, br]])
    dt = np.uint8 if bits == 8 else np.uint16
    mosaic = np.tile(tile, (8, 8)).astype(dt) * (1 if bits == 8 else 257)
    msg = numpy_to_image(mosaic, f'bayer_{pattern}{bits}')
    rgb = image_to_numpy(msg, 'rgb8')
    assert rgb.shape == (16, 16, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb[4:12, 4:12].reshape(-1, 3).min(0), [200, 100, 30])
    np.testing.assert_array_equal(rgb[4:12, 4:12].reshape(-1, 3).max(0), [200, 100, 30])
    bgr = image_to_numpy(msg, 'bgr8')
    assert np.array_equal(bgr[4:12, 4:12], rgb[4:12, 4:12, ::-1])
    assert image_to_numpy(msg, 'mono8').shape == (16, 16)
    # colour -> bayer, bayer -> rgba and bayer -> other bayer are not in cv_bridge's table
    for bad_src, bad_dst in (('rgb8', f'bayer_{pattern}8'), (f'bayer_{pattern}{bits}', 'rgba8'),
                             (f'bayer_{pattern}{bits}', 'bayer_rggb8')):
        if bad_src == bad_dst:
            continue
        with pytest.raises(BridgeError) as ei:
            conversion_steps(bad_src, bad_dst)
        assert ei.value.kind == 'conversion' and bad_dst in str(ei.value)


def test_yuv422_uyvy_and_yuy2():
    """Own: yuv422 (UYVY) and yuv422_yuy2 (YUYV) -> rgb8 / bgr8 / mono8; never the reverse."""
    h, w = 4, 6
    y = np.arange(h * w, dtype=np.uint8).reshape(h, w) * 7 + 16
    uyvy = np.empty((h, w, 2), np.uint8)
    uyvy[..., 0] = 128               # U,V alternate in channel 0; no chroma -> grey
    uyvy[..., 1] = y
    yuy2 = uyvy[..., ::-1].copy()
    for e, data in (('yuv422', uyvy), ('yuv422_yuy2', yuy2)):
        msg = numpy_to_image(data, e)
        assert np.array_equal(image_to_numpy(msg, 'mono8'), y)
        rgb = image_to_numpy(msg, 'rgb8')
        assert rgb.shape == (h, w, 3)
        assert (np.abs(rgb.astype(int) - rgb[..., :1]) <= 1).all()     # grey: R == G == B
        ref = {'yuv422': cv2.COLOR_YUV2RGB_UYVY, 'yuv422_yuy2': cv2.COLOR_YUV2RGB_YUY2}[e]
        assert np.array_equal(rgb, cv2.cvtColor(data, ref))
        assert np.array_equal(image_to_numpy(msg, 'bgr8'), rgb[..., ::-1])
        assert image_to_numpy(msg, 'mono16').dtype == np.uint16
        with pytest.raises(BridgeError):
            image_to_numpy(numpy_to_image(rgb, 'rgb8'), e)
    odd = _msg('yuv422', 2, 3, 6, bytes(12))          # odd width: OpenCV refuses; no cv2.error
    with pytest.raises(BridgeError) as ei:
        image_to_numpy(odd, 'rgb8')
    assert ei.value.kind == 'conversion'


# ============================================================== own: layout, endianness
def test_passthrough_is_zero_copy():
    """Own: passthrough (and desired == encoding) returns a view of msg.data."""
    a = np.random.default_rng(7).integers(0, 256, (128, 160, 3), dtype=np.uint8)
    msg = numpy_to_image(a, 'rgb8')
    raw = np.frombuffer(msg.data, np.uint8)
    for desired in ('passthrough', 'rgb8'):
        v = image_to_numpy(msg, desired)
        assert np.shares_memory(v, raw)
        assert np.array_equal(v, a)
    assert np.shares_memory(image_to_rgb8(msg), raw)
    assert not np.shares_memory(image_to_numpy(msg, 'bgr8'), raw)


@pytest.mark.parametrize('step_pad', [0, 1, 2, 5])
def test_big_endian_padded_16bit(step_pad):
    """Own: mono16 / rgb16 big-endian with padded (also odd, unaligned) step."""
    rng = np.random.default_rng(8)
    for e, shape in (('mono16', (5, 7)), ('rgb16', (5, 7, 3))):
        a = rng.integers(0, 65536, shape).astype(np.uint16)
        row = a.reshape(5, -1).astype('>u2').view(np.uint8)
        buf = np.zeros((5, row.shape[1] + step_pad), np.uint8)
        buf[:, :row.shape[1]] = row
        msg = _msg(e, 5, 7, buf.shape[1], buf.tobytes(), bigendian=True)
        out = image_to_numpy(msg)
        assert out.dtype.isnative and out.shape == shape
        assert np.array_equal(out, a)
        assert np.array_equal(image_to_numpy(msg, 'rgb8' if e == 'rgb16' else 'mono8'),
                              ((a.astype(np.uint32) + 128) // 257).astype(np.uint8))


# ============================================================== own: image_to_rgb8
def test_image_to_rgb8():
    """Own: model input from rgb8 / bgr8 / mono8 / rgba8 / mono16, with INTER_AREA resize."""
    rgb = np.random.default_rng(9).integers(0, 256, (128, 160, 3), dtype=np.uint8)
    assert np.array_equal(image_to_rgb8(numpy_to_image(rgb, 'rgb8')), rgb)
    assert np.array_equal(image_to_rgb8(numpy_to_image(rgb[..., ::-1].copy(), 'bgr8')), rgb)
    rgba = np.dstack([rgb, np.full(rgb.shape[:2], 7, np.uint8)])
    assert np.array_equal(image_to_rgb8(numpy_to_image(rgba, 'rgba8')), rgb)
    g = rgb[..., 0].copy()
    assert np.array_equal(image_to_rgb8(numpy_to_image(g, 'mono8')), np.dstack([g, g, g]))
    g16 = g.astype(np.uint16) * 257
    assert np.array_equal(image_to_rgb8(numpy_to_image(g16, 'mono16')), np.dstack([g, g, g]))
    for e, src in (('rgb8', rgb), ('bgr8', rgb[..., ::-1])):     # padded step (rows of 500 B)
        pad = np.zeros((128, 500), np.uint8)
        pad[:, :480] = src.reshape(128, 480)
        assert np.array_equal(image_to_rgb8(_msg(e, 128, 160, 500, pad.tobytes())), rgb)
    small = image_to_rgb8(numpy_to_image(rgb, 'rgb8'), width=80, height=64)
    assert small.shape == (64, 80, 3) and small.dtype == np.uint8
    assert np.array_equal(small, cv2.resize(rgb, (80, 64), interpolation=cv2.INTER_AREA))
    same = image_to_rgb8(numpy_to_image(rgb, 'rgb8'), width=160, height=128)
    assert np.array_equal(same, rgb)
    with pytest.raises(BridgeError) as ei:
        image_to_rgb8(numpy_to_image(rgb, 'rgb8'), width=80)
    assert ei.value.kind == 'size'
    with pytest.raises(BridgeError) as ei:
        image_to_rgb8(numpy_to_image(rgb, 'rgb8'), width=0, height=10)
    assert ei.value.kind == 'size' and '0 x 10' in str(ei.value)
    with pytest.raises(BridgeError) as ei:
        image_to_rgb8(numpy_to_image(np.zeros((4, 4), np.float32), '32FC1'))
    assert ei.value.kind == 'conversion' and '32FC1' in str(ei.value)


# ============================================================== own: compressed
def test_png_16bit_round_trip():
    """Own (16-bit PNG): mono16 and rgb16 survive PNG exactly; format names the encodings."""
    rng = np.random.default_rng(10)
    m16 = rng.integers(0, 65536, (12, 9)).astype(np.uint16)
    msg = numpy_to_compressed(m16, 'png', encoding='mono16')
    assert msg.format == 'mono16; png compressed mono16'
    out = compressed_to_numpy(msg)
    assert out.dtype == np.uint16 and np.array_equal(out, m16)
    assert np.array_equal(compressed_to_numpy(msg, 'mono16'), m16)
    c16 = rng.integers(0, 65536, (12, 9, 3)).astype(np.uint16)
    msg = numpy_to_compressed(c16, 'png', encoding='rgb16')
    assert msg.format == 'rgb16; png compressed bgr16'
    assert np.array_equal(compressed_to_numpy(msg, 'rgb16'), c16)
    assert np.array_equal(compressed_to_numpy(msg), c16[..., ::-1])   # passthrough = BGR
    # jpeg cannot hold 16 bit: mono16 is scaled to mono8 first
    msg = numpy_to_compressed(m16, 'jpeg', encoding='mono16')
    assert msg.format == 'mono16; jpeg compressed mono8'
    assert compressed_to_numpy(msg).dtype == np.uint8


def test_jpeg_round_trip_and_formats():
    """Own: image_transport format strings; jpeg of a smooth image is close; plain formats."""
    yy, xx = np.mgrid[0:64, 0:80]
    rgb = np.dstack([xx * 3, yy * 3, (xx + yy) * 1.5]).astype(np.uint8)
    msg = numpy_to_compressed(rgb, 'jpg', encoding='rgb8')
    assert msg.format == 'rgb8; jpeg compressed bgr8'
    assert bytes(msg.data[:2]) == b'\xff\xd8'
    out = compressed_to_numpy(msg, 'rgb8')
    assert out.shape == rgb.shape and np.abs(out.astype(int) - rgb).mean() < 2.0
    bgr = compressed_to_numpy(msg)                           # cv_bridge: decoded BGR
    assert np.array_equal(bgr, out[..., ::-1])
    png = numpy_to_compressed(rgb[..., ::-1].copy(), 'png')  # default encoding bgr8
    assert png.format == 'bgr8; png compressed bgr8'
    for fmt in ('png', 'PNG', '', 'bgr8; png compressed bgr8', 'rgb8; png compressed bgr8'):
        png.format = fmt
        assert np.array_equal(compressed_to_numpy(png, 'rgb8'), rgb), fmt
    assert parse_compressed_format('rgb8; jpeg compressed bgr8') == ('rgb8', 'jpeg', 'bgr8')
    assert parse_compressed_format('mono8; jpeg compressed ') == ('mono8', 'jpeg', None)
    assert parse_compressed_format('jpg') == (None, 'jpeg', None)
    assert np.array_equal(compressed_to_rgb8(png), rgb)
    half = compressed_to_rgb8(png, width=40, height=32)
    assert np.array_equal(half, cv2.resize(rgb, (40, 32), interpolation=cv2.INTER_AREA))
    with pytest.raises(BridgeError) as ei:
        compressed_to_rgb8(png, height=3)
    assert ei.value.kind == 'size'
    gray = numpy_to_compressed(rgb[..., 0].copy(), 'jpeg', encoding='mono8')
    assert gray.format == 'mono8; jpeg compressed mono8'
    assert compressed_to_numpy(gray).shape == (64, 80)
    assert compressed_to_numpy(gray, 'rgb8').shape == (64, 80, 3)


@pytest.mark.parametrize('fmt', ['h264', 'rgb8; jpeg compressedDepth', 'png; x', 'foo8; png',
                                 'rgb8; png compressed nope', 'rgb8; png squashed bgr8', 7])
def test_bad_compressed_format(fmt):
    """Own: unknown codec, compressedDepth, malformed convention -> BridgeError('format')."""
    msg = numpy_to_compressed(np.zeros((4, 4, 3), np.uint8), 'png')
    msg.format = fmt if isinstance(fmt, str) else 'png'
    if not isinstance(fmt, str):
        with pytest.raises(BridgeError) as ei:
            parse_compressed_format(fmt)
    else:
        with pytest.raises(BridgeError) as ei:
            compressed_to_numpy(msg)
    assert ei.value.kind == 'format' and 'format' in str(ei.value)


def test_corrupt_compressed_payloads():
    """Own: empty, truncated, garbage JPEG/PNG payloads -> BridgeError('decode')."""
    good = numpy_to_compressed(np.full((32, 32, 3), 90, np.uint8), 'jpeg')
    cases = [b'', b'\xff\xd8\xff', bytes(good.data[:20]), b'not an image at all' * 5,
             b'\x89PNG\r\n\x1a\n' + b'\x00' * 40]
    for payload in cases:
        m = CompressedImage()
        m.format = 'jpeg'
        m.data = payload
        with pytest.raises(BridgeError) as ei:
            compressed_to_numpy(m)
        assert ei.value.kind == 'decode' and 'data' in str(ei.value)


def test_decompression_bomb_is_refused_before_decoding():
    """Own: a header that declares more than MAX_DIM pixels a side -> BridgeError('size'),
    read from the PNG IHDR / JPEG SOF without decoding."""
    img = np.full((24, 32, 3), 90, np.uint8)
    for fmt in ('jpeg', 'png'):
        data = bytes(numpy_to_compressed(img, fmt).data)
        assert compressed_dims(data) == (32, 24), fmt
    png = bytearray(numpy_to_compressed(img, 'png').data)
    png[16:24] = (40000).to_bytes(4, 'big') + (40000).to_bytes(4, 'big')
    jpg = bytearray(numpy_to_compressed(img, 'jpeg').data)
    sof = next(i for i in range(2, len(jpg) - 1) if jpg[i] == 0xFF and jpg[i + 1] == 0xC0)
    jpg[sof + 5:sof + 7] = (65000).to_bytes(2, 'big')
    for fmt, payload, dims in (('png', png, '40000 x 40000'), ('jpeg', jpg, '32 x 65000')):
        assert compressed_dims(bytes(payload)) is not None
        m = CompressedImage()
        m.format = fmt
        m.data = bytes(payload)
        with pytest.raises(BridgeError) as ei:
            compressed_to_numpy(m)
        assert ei.value.kind == 'size' and dims in str(ei.value)
        assert 'refused before decoding' in str(ei.value)
    assert compressed_dims(b'GIF89a' + bytes(20)) is None


def test_numpy_to_compressed_errors():
    """Own: unknown dst_format, mismatched encoding, unencodable dtype."""
    a = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(BridgeError) as ei:
        numpy_to_compressed(a, 'webpx')
    assert ei.value.kind == 'format' and 'webpx' in str(ei.value)
    with pytest.raises(BridgeError) as ei:
        numpy_to_compressed(a, 'png', encoding='mono8')
    assert ei.value.kind == 'shape'
    with pytest.raises(BridgeError) as ei:
        numpy_to_compressed(np.zeros((4, 4), np.float64), 'jpeg', encoding='passthrough')
    assert ei.value.kind == 'encode'
    with pytest.raises(TypeError):
        numpy_to_compressed('x', 'png')
    # OpenCV returns ok=False (PPM wants BGR): reported, not a cv2.error or an empty payload
    with pytest.raises(BridgeError) as ei:
        numpy_to_compressed(np.zeros((4, 4), np.uint8), 'ppm', encoding='passthrough')
    assert ei.value.kind == 'encode' and 'ppm' in str(ei.value)


# ============================================================== own: validation
@pytest.mark.parametrize('case,kind,needle', [
    (dict(encoding='rgb9'), 'encoding', '[rgb9]'),
    (dict(width=0), 'size', '0 x 4'),
    (dict(height=0), 'size', '4 x 0'),
    (dict(width=1 << 20, step=3 << 20), 'size', str(1 << 20)),
    (dict(step=11), 'step', 'step: 11'),
    (dict(data=bytes(47)), 'size', 'truncated'),
    (dict(data=bytes(49)), 'size', 'oversized'),
    (dict(data=b''), 'size', 'len 0'),
])
def test_image_validation(case, kind, needle):
    """Own: bad Image fields raise BridgeError(kind) naming field and value."""
    fields = dict(encoding='rgb8', height=4, width=4, step=12, data=bytes(48))
    fields.update(case)
    msg = _msg(fields['encoding'], fields['height'], fields['width'], fields['step'],
               fields['data'])
    with pytest.raises(BridgeError) as ei:
        image_to_numpy(msg)
    assert ei.value.kind == kind
    assert needle in str(ei.value)


def test_unknown_desired_encoding():
    """Own: an unknown desired encoding is an 'encoding' fault."""
    msg = numpy_to_image(np.zeros((2, 2, 3), np.uint8), 'rgb8')
    with pytest.raises(BridgeError) as ei:
        image_to_numpy(msg, 'rgb9')
    assert ei.value.kind == 'encoding' and 'rgb9' in str(ei.value)


@pytest.mark.parametrize('arr,encoding,kind', [
    (np.zeros((4, 4, 3), np.uint8), 'rgb16', 'dtype'),
    (np.zeros((4, 4, 3), np.uint16), 'rgb8', 'dtype'),
    (np.zeros((4, 4), np.uint8), 'rgb8', 'shape'),
    (np.zeros((4, 4, 4), np.uint8), 'bgr8', 'shape'),
    (np.zeros((4,), np.uint8), 'mono8', 'shape'),
    (np.zeros((2, 4, 4, 3), np.uint8), 'rgb8', 'shape'),
    (np.zeros((0, 4), np.uint8), 'mono8', 'shape'),
    (np.zeros((4, 4), np.bool_), 'passthrough', 'dtype'),
    (np.zeros((4, 4), np.int64), 'passthrough', 'dtype'),
    (np.zeros((4, 4), np.uint8), 'nope', 'encoding'),
])
def test_numpy_to_image_checks(arr, encoding, kind):
    """Own (cv2_to_imgmsg checks): encoding / channel / dtype mismatch raises."""
    with pytest.raises(BridgeError) as ei:
        numpy_to_image(arr, encoding)
    assert ei.value.kind == kind


# ============================================================== own: property test
ROUND_TRIP_ENCODINGS = (list(enc.COLOR_ENCODINGS) + list(enc.MONO_ENCODINGS)
                        + [f'{d}C{c}' for d in enc.GENERIC_DEPTHS for c in (1, 2, 3, 4)])


@st.composite
def _images(draw):
    e = draw(st.sampled_from(ROUND_TRIP_ENCODINGS))
    dtype, n = enc.cv_type(e)
    h, w = draw(st.integers(1, 9)), draw(st.integers(1, 9))
    shape = (h, w) if n == 1 else (h, w, n)
    raw = draw(st.binary(min_size=h * w * n * dtype.itemsize,
                         max_size=h * w * n * dtype.itemsize))
    big = draw(st.booleans())
    arr = np.frombuffer(raw, dtype.newbyteorder('>' if big else '<')).reshape(shape)
    return e, arr, draw(st.integers(0, 17))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_images())
def test_property_round_trip_padded(case):
    """Own (hypothesis): any valid image round-trips numpy_to_image -> padded step ->
    image_to_numpy bit-exactly, in either byte order, for every non-bayer/non-yuv encoding."""
    e, arr, pad = case
    msg = numpy_to_image(arr, e)
    assert msg.encoding == e and msg.is_bigendian == (arr.dtype.byteorder == '>')
    rows = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)
    padded = np.full((msg.height, msg.step + pad), 0xA5, np.uint8)
    padded[:, :msg.step] = rows
    msg.step += pad
    msg.data = padded.tobytes()
    out = image_to_numpy(msg)
    assert out.dtype.isnative and out.shape == arr.shape
    assert out.tobytes() == arr.astype(arr.dtype.newbyteorder('=')).tobytes()
    again = numpy_to_image(out, e)
    assert image_to_numpy(again).tobytes() == out.tobytes()


# ============================================================== Jazzy's YUV encodings
def _bt601_rgb(y, u, v):
    """BT.601 video range with the coefficients of OpenCV's YUV -> RGB codes, in floating
    point (OpenCV computes them in 20-bit fixed point)."""
    c = np.maximum(y.astype(np.float64) - 16.0, 0.0)
    d, e = u.astype(np.float64) - 128.0, v.astype(np.float64) - 128.0
    rgb = np.stack([1.164 * c + 1.596 * e, 1.164 * c - 0.391 * d - 0.813 * e,
                    1.164 * c + 2.018 * d], axis=-1)
    return np.clip(np.rint(rgb), 0, 255)


@pytest.mark.parametrize('pad', [0, 5])
def test_jazzy_packed_yuv_names(pad):
    """Own: uyvy and yuyv (Jazzy's names) convert exactly as yuv422 / yuv422_yuy2 and as
    OpenCV's UYVY / YUY2 codes, to rgb8, bgr8 and mono8, with and without row padding."""
    rng = np.random.default_rng(7)
    h, w = 6, 8
    rows = rng.integers(0, 256, (h, 2 * w), dtype=np.uint8)
    padded = np.concatenate([rows, np.full((h, pad), 0xA5, np.uint8)], axis=1)
    for name, alias, code in (('uyvy', 'yuv422', cv2.COLOR_YUV2RGB_UYVY),
                              ('yuyv', 'yuv422_yuy2', cv2.COLOR_YUV2RGB_YUY2)):
        ref = cv2.cvtColor(rows.reshape(h, w, 2), code)
        msg = _msg(name, h, w, 2 * w + pad, padded.tobytes())
        assert np.array_equal(image_to_rgb8(msg), ref)
        assert np.array_equal(image_to_numpy(msg, 'bgr8'), ref[..., ::-1])
        assert np.array_equal(image_to_rgb8(msg),
                              image_to_rgb8(_msg(alias, h, w, 2 * w + pad, padded.tobytes())))
        gray = {'uyvy': cv2.COLOR_YUV2GRAY_UYVY, 'yuyv': cv2.COLOR_YUV2GRAY_YUY2}[name]
        assert np.array_equal(image_to_numpy(msg, 'mono8'),
                              cv2.cvtColor(rows.reshape(h, w, 2), gray))
        with pytest.raises(BridgeError) as ei:            # one byte short of a row
            image_to_rgb8(_msg(name, h, w, 2 * w - 1, bytes(h * (2 * w - 1))))
        assert ei.value.kind == 'step'
        with pytest.raises(BridgeError) as ei:
            image_to_numpy(_msg('rgb8', h, w, 3 * w, ref.tobytes()), name)
        assert ei.value.kind == 'conversion'             # to yuv: source only, as cv_bridge


@pytest.mark.parametrize('pad', [0, 3])
def test_nv21_against_opencv(pad):
    """Own: nv21 (luma rows, then half-height interleaved V,U rows of the same step) ->
    rgb8 / bgr8 / mono8 equal OpenCV's NV21 codes on the same bytes; row padding skipped."""
    rng = np.random.default_rng(11)
    h, w = 8, 10
    planes = rng.integers(0, 256, (h * 3 // 2, w), dtype=np.uint8)
    padded = np.concatenate([planes, np.full((h * 3 // 2, pad), 7, np.uint8)], axis=1)
    msg = _msg('nv21', h, w, w + pad, padded.tobytes())
    assert np.array_equal(image_to_rgb8(msg), cv2.cvtColor(planes, cv2.COLOR_YUV2RGB_NV21))
    assert np.array_equal(image_to_numpy(msg, 'bgr8'),
                          cv2.cvtColor(planes, cv2.COLOR_YUV2BGR_NV21))
    assert np.array_equal(image_to_numpy(msg, 'mono8'), planes[:h])
    assert np.array_equal(image_to_numpy(msg), planes)           # passthrough: both planes
    small = image_to_rgb8(msg, 5, 4)
    assert small.shape == (4, 5, 3)
    # V before U: swapping the chroma bytes of every pair is nv12, OpenCV's other code
    nv12 = planes.copy()
    nv12[h:] = planes[h:].reshape(h // 2, w // 2, 2)[..., ::-1].reshape(h // 2, w)
    assert np.array_equal(image_to_rgb8(msg), cv2.cvtColor(nv12, cv2.COLOR_YUV2RGB_NV12))
    back = numpy_to_image(planes, 'nv21')
    assert (back.height, back.width, back.step) == (h, w, w)
    assert np.array_equal(image_to_numpy(back), planes)


def test_nv24_against_opencv():
    """Own: nv24 (H luma rows of step bytes, then H rows of 2*step bytes of interleaved U,V)
    -> rgb8: equal to OpenCV's NV12 conversion wherever the two formats hold the same image
    (chroma constant over 2x2 blocks), and within 1 of BT.601 for full-resolution chroma
    (each pixel uses its own U,V, not a neighbour's); padding skipped in both planes."""
    rng = np.random.default_rng(5)
    h, w, pad = 6, 8, 4
    y = rng.integers(0, 256, (h, w), dtype=np.uint8)
    u4 = rng.integers(0, 256, (h // 2, w // 2), dtype=np.uint8)
    v4 = rng.integers(0, 256, (h // 2, w // 2), dtype=np.uint8)
    nv12 = np.concatenate([y, np.stack([u4, v4], -1).reshape(h // 2, w)])

    def nv24(u, v, step):
        luma = np.full((h, step), 0xEE, np.uint8)
        luma[:, :w] = y
        chroma = np.full((h, 2 * step), 0xEE, np.uint8)
        chroma[:, :2 * w] = np.stack([u, v], -1).reshape(h, 2 * w)
        return _msg('nv24', h, w, step, luma.tobytes() + chroma.tobytes())

    def up(a):
        return np.repeat(np.repeat(a, 2, 0), 2, 1)

    for step in (w, w + pad):
        msg = nv24(up(u4), up(v4), step)
        assert np.array_equal(image_to_rgb8(msg), cv2.cvtColor(nv12, cv2.COLOR_YUV2RGB_NV12))
        assert np.array_equal(image_to_numpy(msg, 'bgr8'),
                              cv2.cvtColor(nv12, cv2.COLOR_YUV2BGR_NV12))
        assert np.array_equal(image_to_numpy(msg, 'mono8'), y)
    u = rng.integers(16, 240, (h, w), dtype=np.uint8)
    v = rng.integers(16, 240, (h, w), dtype=np.uint8)
    out = image_to_rgb8(nv24(u, v, w + pad)).astype(np.int64)
    assert np.abs(out - _bt601_rgb(y, u, v)).max() <= 1
    planes = image_to_numpy(nv24(u, v, w))
    assert planes.shape == (3 * h, w)
    back = numpy_to_image(planes, 'nv24')
    assert (back.height, back.width, back.step) == (h, w, w)
    assert np.array_equal(image_to_rgb8(back), out.astype(np.uint8))


@pytest.mark.parametrize('encoding,h,w,step,size,kind,needle', [
    ('nv21', 4, 5, 5, 30, 'size', 'even width'),
    ('nv21', 3, 4, 4, 18, 'size', 'even width'),
    ('nv21', 4, 4, 3, 18, 'step', 'step: 3 < width = 4'),
    ('nv21', 4, 4, 4, 16, 'size', 'truncated'),               # the chroma plane is missing
    ('nv21', 4, 4, 4, 25, 'size', 'oversized'),
    ('nv24', 4, 4, 4, 32, 'size', '3 * height * step'),        # 2 bytes a pixel: no
    ('nv24', 4, 4, 3, 36, 'step', 'luma row'),
    ('nv24', 2, 2, 2, 13, 'size', 'oversized'),
    ('yuyv', 2, 4, 8, 15, 'size', 'truncated'),
    ('uyvy', 2, 4, 6, 12, 'step', 'step: 6 <'),
])
def test_yuv_validation(encoding, h, w, step, size, kind, needle):
    """Own: wrong sizes and steps of the YUV encodings are BridgeErrors naming the rule."""
    with pytest.raises(BridgeError) as ei:
        image_to_rgb8(_msg(encoding, h, w, step, bytes(size)))
    assert ei.value.kind == kind and needle in str(ei.value)


@pytest.mark.parametrize('arr,encoding', [
    (np.zeros((7, 4), np.uint8), 'nv21'), (np.zeros((6, 5), np.uint8), 'nv21'),
    (np.zeros((6, 4, 2), np.uint8), 'nv24'), (np.zeros((6, 4), np.uint16), 'nv24'),
    (np.zeros((0, 4), np.uint8), 'nv21')])
def test_numpy_to_image_planar_checks(arr, encoding):
    """Own: numpy_to_image refuses arrays that cannot hold nv21 / nv24 planes."""
    with pytest.raises(BridgeError) as ei:
        numpy_to_image(arr, encoding)
    assert ei.value.kind == 'shape'
