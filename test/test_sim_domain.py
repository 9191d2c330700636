"""The shifted simulator domain (multicam_drive.sim.domain) and its flags: the default look is
untouched (its texture's hash is pinned), the shifted one repaints the same world (a solid
yellow centre line, another rig in the rendered cameras, seeded camera noise), and
``--domain`` / ``--rig`` reach the simulator, perception and indicator_fusion."""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
from pathlib import Path

os.environ.setdefault('MUJOCO_GL', 'egl')

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from multicam_drive.core.rig import load_rig  # noqa: E402
from multicam_drive.sim import world as W  # noqa: E402
from multicam_drive.sim.domain import DOMAIN_NAMES, add_domain_arguments  # noqa: E402
from multicam_drive.sim.env import SimEnv  # noqa: E402

RIG = Path(__file__).resolve().parents[1] / 'config' / 'rig_shifted.yaml'
# make_world(3, 'complex').texture: the default look every data set and the benchmark use
DEFAULT_TEXTURE_SHA = '1356cf5e8d208cd6'


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


@pytest.fixture(scope='module')
def worlds():
    return W.make_world(3, 'complex'), W.make_world(3, 'complex', domain='shifted')


def test_default_look_is_unchanged_and_shifted_repaints_the_same_world(worlds):
    plain, shifted = worlds
    assert _sha(plain.texture) == DEFAULT_TEXTURE_SHA
    again = W.make_world(3, 'complex', domain='default')
    assert _sha(again.texture) == DEFAULT_TEXTURE_SHA and again.appearance == plain.appearance
    assert plain.domain == 'default' and shifted.domain == 'shifted'
    # the same geometry, obstacles and roads: only the look differs
    np.testing.assert_array_equal(shifted.road_mask, plain.road_mask)
    assert [(o.kind, o.x, o.y) for o in shifted.obstacles] == \
        [(o.kind, o.x, o.y) for o in plain.obstacles]
    # other kerbs: red and white stones, half and half, where the default's are grey
    kerb = np.zeros_like(plain.road_mask, np.uint8)
    W._road_shape(plain, kerb, W.ROAD_HALF + W.KERB_W, 1)
    ring = kerb.astype(bool) & ~plain.road_mask
    red = lambda t: np.mean(t[ring][:, 0].astype(int) - t[ring][:, 1] > 60)  # noqa: E731
    assert 0.35 < red(shifted.texture) < 0.65 and red(plain.texture) < 0.01
    # another asphalt: a warm brownish grey (red over blue), the default's a cool grey
    warm = [float(np.median(t[plain.road_mask][:, 0].astype(int) - t[plain.road_mask][:, 2]))
            for t in (shifted.texture, plain.texture)]
    assert warm[0] >= 10 and warm[1] <= 0
    assert shifted.appearance.blur_px > 0.5 and shifted.appearance.noise_sigma >= 6.0
    assert _sha(W.make_world(3, 'complex', domain='shifted').texture) == _sha(shifted.texture)
    with pytest.raises(ValueError, match='domain must be one of'):
        W.make_world(3, 'complex', domain='nope')


def _centre_samples(world: W.World) -> np.ndarray:
    """Texture pixels every 5 cm along the centre line of the world's longest edge, away from
    its ends (where junction boxes and corners are)."""
    e = max(range(len(world.edges)), key=lambda k: np.linalg.norm(
        np.subtract(*world.nodes[list(world.edges[k])])))
    a, b = world.edges[e]
    d = world.direction(a, b)
    length = float(np.linalg.norm(world.nodes[b] - world.nodes[a]))
    s = np.arange(4.0, length - 4.0, 0.05)
    pts = world.nodes[a] + s[:, None] * d
    ix, iy = (np.floor(pts / world.res).astype(int)).T
    return world.texture[iy, ix].astype(np.int64)


def test_shifted_centre_line_is_solid_yellow_the_default_one_dashed_white(worlds):
    plain, shifted = worlds
    px = _centre_samples(shifted)
    # yellow: red well above blue (the asphalt's grain adds the same to every channel)
    assert np.mean(px[:, 0] - px[:, 2] > 100) > 0.97
    base = _centre_samples(plain)
    bright = base.mean(1) > np.median(plain.texture[plain.road_mask].mean(1)) + 60
    assert 0.35 < bright.mean() < 0.65             # 0.8 m dashes every 1.6 m
    assert np.all(np.abs(base[:, 0] - base[:, 2]) < 60)


def test_shipped_rig_is_rendered_and_camera_noise_is_seeded():
    rig = load_rig(RIG)
    env = SimEnv(700, 'simple', domain='shifted', cameras=rig)
    try:
        m = env.model
        fx = 80.0 / math.tan(math.radians(35.0))
        for name, yaw in (('left', 55.0), ('center', 0.0), ('right', -55.0)):
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name)
            np.testing.assert_allclose(m.cam_pos[i], [0.0, 0.0, 0.30])
            assert m.cam_fovy[i] == pytest.approx(math.degrees(2 * math.atan(64 / fx)),
                                                  abs=1e-5)
            assert env.cams[name].yaw_deg == yaw
            assert env.camera_info(name)['fx'] == pytest.approx(fx)
        first = env.reset(0).images
        again = env.reset(0).images
        other = env.reset(1).images
    finally:
        env.close()
    for c in first:
        np.testing.assert_array_equal(first[c], again[c])     # same seed + episode
    diff = np.abs(first['center'].astype(int) - other['center'].astype(int))
    assert diff.mean() > 2.0                                 # another episode, other noise
    plain = SimEnv(700, 'simple', cameras=rig)
    try:
        img = plain.reset(0).images['center'].astype(np.float64)
    finally:
        plain.close()
    # the shifted camera's warm cast: less blue relative to red than the default camera
    sh = first['center'].astype(np.float64)
    assert sh[..., 2].mean() / sh[..., 0].mean() < img[..., 2].mean() / img[..., 0].mean() - 0.1


def test_flags_reach_the_simulator_perception_and_fusion(tmp_path):
    from multicam_drive import graph
    from multicam_drive.drive_nodes.params import SIM_DOMAINS
    from multicam_drive.sim import dataset
    from multicam_drive.tools import evaluate

    assert SIM_DOMAINS == DOMAIN_NAMES
    p = argparse.ArgumentParser()
    add_domain_arguments(p)
    args = p.parse_args(['--domain', 'shifted', '--rig', str(RIG)])
    rig = str(RIG.resolve())
    for specs in (graph.eval_graph(graph.EvalConfig(domain=args.domain, rig_file=args.rig)),
                  graph.sim_graph(graph.DemoConfig(perception='onnx', domain=args.domain,
                                                   rig_file=args.rig))):
        by = {s.script: s.params for s in specs}
        assert by['perception']['rig_file'] == rig and by['indicator_fusion']['rig_file'] == rig
        assert by['sim_vehicle']['domain'] == 'shifted' and by['sim_vehicle']['rig_file'] == rig
    expert = graph.sim_graph(graph.DemoConfig(driver='expert', domain='shifted',
                                              rig_file=str(RIG)))
    assert expert[-1].params['domain'] == 'shifted' and expert[-1].params['rig_file'] == rig
    plain = {s.script: s.params for s in graph.eval_graph(graph.EvalConfig())}
    assert 'domain' not in plain['sim_vehicle'] and 'rig_file' not in plain['perception']
    with pytest.raises(ValueError, match='domain must be one of'):
        graph.eval_graph(graph.EvalConfig(domain='nope'))
    # an episode of another look or rig is never reused for this one
    ep = evaluate.Episode('ours', 'with_map', 'simple', 0, 700, domain='shifted', rig=rig)
    m = {'seed': 700, 'scenario': 'simple', 'task': 'with_map', 'distractors': False}
    assert not evaluate.same_world(ep, m)
    assert not evaluate.same_world(ep, {**m, 'domain': 'shifted'})
    assert evaluate.same_world(ep, {**m, 'domain': 'shifted', 'rig_file': rig})
    meta = dataset.write_meta(tmp_path, [], 160, 128, domain='shifted', rig=rig)
    assert meta['domain'] == 'shifted' and meta['camera_yaws_deg'] == [55.0, 0.0, -55.0]
    assert meta['hfov_deg'] == 70.0 and meta['rig']['mount_height_m'] == pytest.approx(0.30)
    assert json.loads((tmp_path / 'meta.json').read_text())['rig']['file'] == rig
    from multicam_drive.tools import benchmark_report

    md = benchmark_report.markdown({'config': {'domain': 'shifted', 'rig_file': rig}})
    assert f'Simulator domain **shifted** (multicam_drive.sim.domain), rig {rig}.' in md
    assert 'Simulator domain' not in benchmark_report.markdown({'config': {}})
