"""multicam_drive.msg_bridges.encodings: sensor_msgs image_encodings helpers and cv_bridge
getCvType parsing."""
import numpy as np
import pytest

from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges import encodings as enc

# (encoding, dtype, channels, bit_depth, color, mono, bayer, alpha)
NAMED = [
    ('rgb8', np.uint8, 3, 8, True, False, False, False),
    ('bgr8', np.uint8, 3, 8, True, False, False, False),
    ('rgba8', np.uint8, 4, 8, True, False, False, True),
    ('bgra8', np.uint8, 4, 8, True, False, False, True),
    ('rgb16', np.uint16, 3, 16, True, False, False, False),
    ('bgr16', np.uint16, 3, 16, True, False, False, False),
    ('rgba16', np.uint16, 4, 16, True, False, False, True),
    ('bgra16', np.uint16, 4, 16, True, False, False, True),
    ('mono8', np.uint8, 1, 8, False, True, False, False),
    ('mono16', np.uint16, 1, 16, False, True, False, False),
    ('bayer_rggb8', np.uint8, 1, 8, False, False, True, False),
    ('bayer_bggr8', np.uint8, 1, 8, False, False, True, False),
    ('bayer_gbrg8', np.uint8, 1, 8, False, False, True, False),
    ('bayer_grbg8', np.uint8, 1, 8, False, False, True, False),
    ('bayer_rggb16', np.uint16, 1, 16, False, False, True, False),
    ('bayer_bggr16', np.uint16, 1, 16, False, False, True, False),
    ('bayer_gbrg16', np.uint16, 1, 16, False, False, True, False),
    ('bayer_grbg16', np.uint16, 1, 16, False, False, True, False),
    ('yuv422', np.uint8, 2, 8, False, False, False, False),
    ('yuv422_yuy2', np.uint8, 2, 8, False, False, False, False),
    # Jazzy's names and semi-planar encodings (sensor_msgs image_encodings.hpp numChannels)
    ('uyvy', np.uint8, 2, 8, False, False, False, False),
    ('yuyv', np.uint8, 2, 8, False, False, False, False),
    ('nv21', np.uint8, 1, 8, False, False, False, False),
    ('nv24', np.uint8, 2, 8, False, False, False, False),
]
YUV = ('yuv422', 'yuv422_yuy2', 'uyvy', 'yuyv', 'nv21', 'nv24')


@pytest.mark.parametrize('row', NAMED, ids=[r[0] for r in NAMED])
def test_named_encoding_properties(row):
    """Own: each named encoding's dtype/channels/depth/predicates as in image_encodings.hpp."""
    name, dtype, n, bits, color, mono, bayer, alpha = row
    assert enc.cv_type(name) == (np.dtype(dtype), n)
    assert enc.dtype_of(name) == np.dtype(dtype)
    assert enc.num_channels(name) == n
    assert enc.bit_depth(name) == bits
    assert enc.pixel_size(name) == n * bits // 8
    assert (enc.is_color(name), enc.is_mono(name), enc.is_bayer(name),
            enc.has_alpha(name)) == (color, mono, bayer, alpha)
    assert enc.is_color_format(name) == (color or mono or bayer or name in YUV)
    assert enc.is_yuv(name) == (name in YUV)
    assert enc.is_planar(name) == (name in ('nv21', 'nv24'))
    assert not enc.is_generic(name)


GENERIC = [('8U', np.uint8, 8), ('8S', np.int8, 8), ('16U', np.uint16, 16),
           ('16S', np.int16, 16), ('32S', np.int32, 32), ('32F', np.float32, 32),
           ('64F', np.float64, 64)]


@pytest.mark.parametrize('depth,dtype,bits', GENERIC)
def test_generic_encodings(depth, dtype, bits):
    """Own (sensor_msgs numChannels/bitDepth prefix rules): NNXC1..4, NNXC -> 1, NNXC5."""
    for c in (1, 2, 3, 4, 5):
        name = f'{depth}C{c}'
        assert enc.cv_type(name) == (np.dtype(dtype), c)
        assert enc.bit_depth(name) == bits
        assert not enc.is_color_format(name)
        assert enc.is_generic(name)
        assert enc.generic_encoding(dtype, c) == name
    # '8UC' (no digit) is one channel in sensor_msgs; '8U' is one channel in cv_bridge getCvType
    assert enc.num_channels(f'{depth}C') == 1
    assert enc.cv_type(depth) == (np.dtype(dtype), 1)


def test_enumerants_getcvtype():
    """Port of enumerants.py test_enumerants_cv2 (the getCvType assertions)."""
    assert enc.cv_type('32FC4') != enc.cv_type('8UC4')
    assert enc.cv_type('8UC1') == (np.dtype(np.uint8), 1)
    assert enc.cv_type('8U') == (np.dtype(np.uint8), 1)


@pytest.mark.parametrize('bad', ['', 'RGB8', 'rgb 8', 'foo', '8UC0', '8UC513', '12UC1', '8FC1',
                                 'bayer_rggb', 'yuv420', 'nv12x'])
def test_unknown_encoding_raises(bad):
    """Own, cv_bridge getCvType: "Unrecognized image encoding [x]" -> BridgeError('encoding')."""
    with pytest.raises(BridgeError) as ei:
        enc.cv_type(bad)
    assert ei.value.kind == 'encoding'
    assert f'[{bad}]' in str(ei.value) or 'channel count' in str(ei.value)
    assert not enc.is_known(bad)


def test_non_string_encoding_raises():
    """Own: a non-string encoding is an 'encoding' fault naming the value."""
    for bad in (None, 3, ['rgb8']):
        with pytest.raises(BridgeError, match='encoding') as ei:
            enc.num_channels(bad)
        assert ei.value.kind == 'encoding'


def test_generic_encoding_rejects_unsupported_dtype():
    """Own, cv_bridge numpy_type_to_cvtype has no bool/int64/float16 entry."""
    for dt in (np.bool_, np.int64, np.uint32, np.float16, np.complex64):
        with pytest.raises(BridgeError) as ei:
            enc.generic_encoding(dt, 1)
        assert ei.value.kind == 'dtype'
        assert np.dtype(dt).name in str(ei.value)


@pytest.mark.parametrize('name,w,h,rows,min_step', [
    ('rgb8', 640, 480, 480, 1920), ('yuyv', 640, 480, 480, 1280), ('uyvy', 6, 2, 2, 12),
    ('mono16', 5, 3, 3, 10),
    ('nv21', 640, 480, 720, 640),      # luma 480 rows + chroma 240 rows of 640 bytes
    ('nv24', 640, 480, 1440, 640),     # luma 480 rows + chroma 480 rows of 1280 bytes
])
def test_layout(name, w, h, rows, min_step):
    """Own: rows of ``step`` bytes and the smallest step per encoding; nbytes = rows * step
    (nv21 is 1.5 bytes a pixel, nv24 3, yuyv 2)."""
    assert enc.layout(name, w, h) == (rows, min_step, rows * min_step)
    assert enc.layout(name, w, h, min_step + 7) == (rows, min_step, rows * (min_step + 7))
    if name in ('nv21', 'nv24', 'yuyv'):
        assert enc.layout(name, w, h)[2] == {'nv21': 1.5, 'nv24': 3, 'yuyv': 2}[name] * w * h
