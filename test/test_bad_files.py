"""Bad files: one clear error naming the file and the problem, non-zero exit, nothing
written half way.

Bags (truncated, corrupted, without the camera topics, not a bag) through ``multicam-drive
bench`` and ``bag info``; perception models (corrupt, wrong shape, missing) through
``bench`` and the perception node; params files with out-of-range values through
``multicam-drive up`` and the nodes' own ``-p`` checks.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import BIN

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)

pytestmark = pytest.mark.timeout(120)


def run_cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / 'multicam-drive'), *args], capture_output=True,
                          text=True, timeout=timeout)


def error_lines(r: subprocess.CompletedProcess) -> list[str]:
    """stderr lines that are not library noise (tqdm bars are disabled off a terminal)."""
    return [ln for ln in r.stderr.splitlines() if ln.strip()]


def make_bag(path: Path, topics=('/left/image_raw', '/center/image_raw', '/right/image_raw'),
             triples: int = 40) -> Path:
    from rclpy.serialization import serialize_message

    from multicam_drive.bags.rosbag2 import write_bag
    from multicam_drive.msg_bridges.image import numpy_to_image
    from multicam_drive.msg_bridges.results import make_header

    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (128, 160, 3), dtype=np.uint8)
    records = []
    for i in range(triples):
        stamp = (10 + i) * 50_000_000
        for t in topics:
            data = serialize_message(numpy_to_image(img, 'rgb8', make_header(stamp, t)))
            records.append((t, 'sensor_msgs/msg/Image', stamp, data))
    write_bag(path, records)
    return path


def storage_file(bag: Path) -> Path:
    return next(bag.glob('*.mcap'))


@pytest.fixture(scope='module')
def good_bag(tmp_path_factory) -> Path:
    return make_bag(tmp_path_factory.mktemp('bags') / 'good')


def _copy(bag: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(bag, dst)
    return dst


def test_good_bag_reads(good_bag):
    from multicam_drive.tools.bench_graph import read_triples

    triples = read_triples(good_bag)
    assert len(triples) == 40 and all(len(t) == 3 for t in triples)


@pytest.mark.parametrize('damage', ['truncated', 'corrupted', 'no_topics', 'not_a_bag',
                                    'missing'])
def test_bad_bag_one_line_exit_1_nothing_written(good_bag, tmp_path, damage):
    bag = tmp_path / 'bag'
    if damage == 'truncated':
        f = storage_file(_copy(good_bag, bag))
        data = f.read_bytes()
        f.write_bytes(data[:len(data) // 2])
        problem = 'bag'
    elif damage == 'corrupted':
        f = storage_file(_copy(good_bag, bag))
        data = bytearray(f.read_bytes())
        data[8:72] = b'\xff' * 64                 # the record headers after the magic
        f.write_bytes(bytes(data))
        problem = 'bag'
    elif damage == 'no_topics':
        make_bag(bag, topics=('/camera/image_raw',), triples=3)
        problem = 'topic(s) not in bag: /left/image_raw, /center/image_raw, /right/image_raw'
    elif damage == 'not_a_bag':
        bag.mkdir()
        (bag / 'notes.txt').write_text('hello')
        problem = 'not a rosbag2: metadata.yaml is missing'
    else:
        problem = 'no such bag'
    work = tmp_path / 'work'
    r = run_cli('bench', '--bag', str(bag), '--work-dir', str(work), '--json')
    lines = error_lines(r)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert len(lines) == 1 and 'Traceback' not in r.stderr, r.stderr
    assert lines[0].startswith(f'multicam-drive bench: error: {bag}: '), lines
    assert problem in lines[0], lines
    assert r.stdout == ''
    assert not work.exists()                      # nothing written half way


def test_corrupted_bag_is_named_by_bag_info_too(good_bag, tmp_path):
    f = storage_file(_copy(good_bag, tmp_path / 'bag'))
    f.write_bytes(f.read_bytes()[:200])
    r = run_cli('bag', 'info', str(tmp_path / 'bag'))
    assert r.returncode == 1 and len(error_lines(r)) == 1, r.stderr
    assert str(tmp_path / 'bag') in r.stderr and 'Traceback' not in r.stderr


def _wrong_shape_onnx(path: Path) -> Path:
    """Right input/output names, but 1-channel 64x64 images."""
    import onnx
    from onnx import TensorProto, helper

    inp = helper.make_tensor_value_info('images', TensorProto.UINT8, ['batch', 64, 64, 1])
    outs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, None)
            for n in ('bottom_rows', 'bottom_confidence', 'steering', 'p_intersection')]
    nodes = [helper.make_node('Cast', ['images'], [n], to=TensorProto.FLOAT)
             for n in ('bottom_rows', 'bottom_confidence', 'steering', 'p_intersection')]
    model = helper.make_model(helper.make_graph(nodes, 'wrong', [inp], outs),
                              opset_imports=[helper.make_opsetid('', 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


@pytest.fixture
def bad_models(tmp_path, onnx_models):  # noqa: F811
    corrupt = tmp_path / 'corrupt.onnx'
    data = onnx_models.perception.read_bytes()
    corrupt.write_bytes(data[:len(data) // 3])
    return {'corrupt': (corrupt, 'not a loadable ONNX model'),
            'wrong_shape': (_wrong_shape_onnx(tmp_path / 'wrong.onnx'),
                            'expected [batch, H, W, 3]'),
            'mapnet_as_perception': (onnx_models.mapnet, 'inputs/outputs do not match'),
            'missing': (tmp_path / 'nope.onnx', 'no such file')}


@pytest.mark.parametrize('which', ['corrupt', 'wrong_shape', 'mapnet_as_perception',
                                   'missing'])
def test_bad_model_bench_one_line_exit_1_nothing_written(good_bag, bad_models, tmp_path,
                                                         which):
    path, problem = bad_models[which]
    work = tmp_path / 'work'
    r = run_cli('bench', '--bag', str(good_bag), '--model', str(path), '--work-dir',
                str(work))
    lines = error_lines(r)
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert f'{path}: ' in lines[0] and problem in lines[0], lines
    assert not work.exists()


@pytest.mark.parametrize('which', ['corrupt', 'wrong_shape'])
def test_bad_model_perception_node_exit_2_one_line(bad_models, which):
    path, problem = bad_models[which]
    r = subprocess.run([str(BIN / 'perception'), '--ros-args', '-p', f'model:={path}'],
                       capture_output=True, text=True, timeout=60)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and str(path) in lines[0] and problem in lines[0], lines


@pytest.mark.parametrize('body,key,what', [
    ('drive_controller:\n  ros__parameters:\n    v_max: 9.0\n',
     'drive_controller.ros__parameters.v_max', 'v_max'),
    ('/**:\n  ros__parameters:\n    timeout: -1.0\n', '/**.ros__parameters.timeout',
     'timeout'),
    ('left/camera_ingest:\n  ros__parameters:\n    width: 100000\n',
     'left/camera_ingest.ros__parameters.width', 'width'),
    ('indicator_fusion:\n  ros__parameters:\n    side_timeout: 0.0\n',
     'indicator_fusion.ros__parameters.side_timeout', 'side_timeout'),
])
def test_out_of_range_params_file_up_exit_2_nothing_written(tmp_path, body, key, what):
    params = tmp_path / 'robot.yaml'
    params.write_text(body)
    run_dir = tmp_path / 'run'
    r = run_cli('up', '--params', str(params), '--run-dir', str(run_dir))
    lines = error_lines(r)
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f'error: {params}: {key}: '), lines
    assert what in lines[0] and 'Traceback' not in r.stderr
    assert not run_dir.exists()


def test_out_of_range_parameter_on_the_command_line_exit_2(tmp_path):
    r = subprocess.run([str(BIN / 'drive_controller'), '--ros-args', '-p', 'v_max:=9.0'],
                       capture_output=True, text=True, timeout=60)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert 'v_max' in lines[0] and 'Traceback' not in r.stderr

