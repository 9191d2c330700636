"""The inference runtimes of multicam_drive.models.runtime on the shipped ONNX files: OpenVINO
fp32 gives ONNX Runtime's outputs within float rounding, OpenVINO bf16 within the bounds
docs/speed.md states, ``auto`` resolves to one of them, a missing runtime or a bad name is a
ModelFileError naming it."""
from __future__ import annotations

import numpy as np
import pytest

from multicam_drive.core.e2e import SPECS, preprocess
from multicam_drive.models.runtime import (
    RUNTIMES,
    CommandRuntime,
    ModelFileError,
    PerceptionRuntime,
    PolicyRuntime,
    default_policy_path,
    installed_runtimes,
    resolve_runtime,
)

openvino = pytest.importorskip('openvino')


def _frames(n: int = 6) -> np.ndarray:
    # smooth images (a gradient + noise) exercise the network like camera frames do; pure
    # noise leaves every column's argmax at the same row
    rng = np.random.default_rng(7)
    yy, xx = np.mgrid[0:128, 0:160]
    base = np.stack([yy * 2, xx * 1.5, 255 - yy * 2], -1)[None]
    noise = rng.normal(0, 20, (n, 128, 160, 3))
    return np.clip(base + noise + rng.uniform(-60, 60, (n, 1, 1, 3)), 0, 255).astype(np.uint8)


def test_openvino_fp32_matches_onnxruntime():
    x = _frames()
    ref = PerceptionRuntime(runtime='onnxruntime')
    ov = PerceptionRuntime(runtime='openvino')
    assert (ref.runtime, ov.runtime) == ('onnxruntime', 'openvino')
    assert (ov.width, ov.height) == (ref.width, ref.height)
    assert ov.metadata['kind'] == 'perception'
    assert ov.metadata['train_seeds'] == ref.metadata['train_seeds']
    a, b = ref.infer(x), ov.infer(x)
    np.testing.assert_array_equal(b.bottom_rows, a.bottom_rows)
    for f in ('bottom_confidence', 'steering', 'p_intersection'):
        np.testing.assert_allclose(getattr(b, f), getattr(a, f), atol=1e-4, rtol=0)
    # a batch of one (the per-camera node) after a batch of six: the request reshapes
    one = ov.infer(x[2])
    np.testing.assert_allclose(one.steering, a.steering[2:3], atol=1e-4)
    maps = (np.random.default_rng(1).random((4, 50, 50)) < 0.2).astype(np.uint8)
    np.testing.assert_allclose(CommandRuntime(runtime='openvino').infer(maps),
                               CommandRuntime(runtime='onnxruntime').infer(maps), atol=1e-5)


def test_openvino_policy_matches_onnxruntime():
    spec = SPECS['pilotnet']
    frames = _frames(len(spec.cameras) * 2).reshape(2, len(spec.cameras), 128, 160, 3)
    x = np.concatenate([preprocess('pilotnet', list(f)) for f in frames])
    path = default_policy_path('pilotnet')
    ref = PolicyRuntime(path, expected_policy='pilotnet').run_batch(x)
    ov = PolicyRuntime(path, expected_policy='pilotnet', runtime='openvino')
    assert ov.policy == 'pilotnet'
    np.testing.assert_allclose(ov.run_batch(x), ref, atol=1e-4, rtol=0)


@pytest.mark.skipif('openvino-bf16' not in installed_runtimes(), reason='no bf16 CPU')
def test_openvino_bf16_within_its_bounds():
    x = _frames()
    a = PerceptionRuntime(runtime='onnxruntime').infer(x)
    b = PerceptionRuntime(runtime='openvino-bf16').infer(x)
    assert np.abs(b.steering - a.steering).max() < 0.02
    assert np.abs(b.p_intersection - a.p_intersection).max() < 0.02
    # a column's argmax row may flip between two near-equal rows, rarely and by little
    moved = np.abs(b.bottom_rows - a.bottom_rows)
    assert (moved > 0).mean() < 0.05 and np.median(moved) == 0
    assert np.abs(b.steering - a.steering).max() > 0       # bf16 did compute in bf16


def test_auto_and_bad_names(tmp_path):
    have = installed_runtimes()
    assert 'onnxruntime' in have and set(have) <= set(RUNTIMES)
    assert resolve_runtime('auto') == ('openvino-bf16' if 'openvino-bf16' in have
                                       else 'onnxruntime')
    assert PerceptionRuntime(runtime='auto').runtime == resolve_runtime('auto')
    with pytest.raises(ModelFileError, match="runtime 'tensorrt': expected one of auto"):
        PerceptionRuntime(runtime='tensorrt')
    bad = tmp_path / 'perception.onnx'
    bad.write_bytes(b'not an onnx file')
    with pytest.raises(ModelFileError, match='not a loadable ONNX model'):
        PerceptionRuntime(bad, runtime='openvino')
    with pytest.raises(ModelFileError, match='no such file'):
        PerceptionRuntime(tmp_path / 'missing.onnx', runtime='openvino')
    # the MapNet file opened as perception: the contract check is the same on OpenVINO
    with pytest.raises(ModelFileError, match='inputs/outputs do not match'):
        PerceptionRuntime(CommandRuntime().path, runtime='openvino')


def test_node_parameter_offers_every_runtime():
    from multicam_drive.drive_nodes.params import E2E_POLICY, PERCEPTION, ROUTE_COMMAND, by_name
    from multicam_drive.models.runtime import RUNTIME_CHOICES

    for tab in (PERCEPTION, ROUTE_COMMAND, E2E_POLICY):
        p = by_name(tab)['runtime']
        assert p.choices == RUNTIME_CHOICES and p.default == 'auto'
        assert p.check('openvino') is None and 'must be one of' in p.check('tensorrt')


def test_openvino_sends_no_telemetry():
    """OpenVINO's telemetry posts to Google Analytics on every ONNX read unless opted out:
    opening a model through the runtime must not open any URL."""
    import os
    import subprocess
    import sys

    code = ('import urllib.request\n'
            'def spy(*a, **k):\n'
            '    print("URLOPEN", flush=True)\n'
            '    raise OSError("no network")\n'
            'urllib.request.urlopen = spy\n'
            'from multicam_drive.models.runtime import PerceptionRuntime\n'
            'PerceptionRuntime(runtime="openvino")\n'
            'import threading, time\n'
            'for t in threading.enumerate():\n'
            '    if t is not threading.current_thread() and not t.daemon: t.join(5)\n'
            'time.sleep(0.5)\n'
            'print("opened", flush=True)\n')
    env = {k: v for k, v in os.environ.items() if k != 'OPENVINO_TELEMETRY_OPTOUT'}
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    assert 'opened' in out.stdout and 'URLOPEN' not in out.stdout
