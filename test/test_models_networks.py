"""Networks, augmentations and the data reader of ``models`` (no training here)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from multicam_drive.models.augment import (
    augment_images,
    flip_bottom,
    rotate_maps,
    rotate_maps_by,
    shift_maps,
)
from multicam_drive.models.data import Dataset, load_npz_mmap, split_seeds
from multicam_drive.models.errors import DatasetError
from multicam_drive.models.networks import (
    MapNet,
    MapNetExport,
    PerceptionExport,
    PerceptionNet,
)
from multicam_drive.models.registry import build_from_config
from multicam_drive.models.synthetic import make_synthetic_dataset


@pytest.mark.parametrize('width,height', [(160, 128), (224, 192)])
def test_perception_shapes_follow_input_size(width, height):
    torch.manual_seed(0)
    net = PerceptionNet(width, height).eval()
    x = torch.randn(2, 3, height, width)
    with torch.no_grad():
        feats = net.encoder(x)
        logits, steer, inter = net(x)
    assert feats.shape == (2, 96, height // 16, width // 16)
    assert logits.shape == (2, height, width)
    assert steer.shape == (2,) and inter.shape == (2,)
    assert build_from_config(net.config()).steering.fc.in_features == \
        net.steering.fc.in_features == 32 * ((height // 16 + 1) // 2) * ((width // 16 + 1) // 2)


@pytest.mark.parametrize('width,height', [(160, 128), (320, 256)])
def test_export_wrapper_output_ranges(width, height):
    torch.manual_seed(1)
    net = PerceptionNet(width, height).eval()
    with torch.no_grad():  # make the heads saturate so the activations are exercised
        net.steering.fc.bias.fill_(50.0)
        net.intersection.fc.bias.fill_(-50.0)
        images = torch.randint(0, 256, (3, height, width, 3), dtype=torch.uint8)
        rows, conf, steer, p = PerceptionExport(net)(images)
        logits = net(images.permute(0, 3, 1, 2).float() / 127.5 - 1)[0]
    assert rows.shape == conf.shape == (3, width) and rows.dtype == torch.float32
    assert torch.equal(rows, logits.argmax(1).float())
    assert rows.min() >= 0 and rows.max() <= height - 1
    assert torch.all(conf > 1.0 / height) and torch.all(conf <= 1.0)
    torch.testing.assert_close(conf, torch.softmax(logits, 1).max(1).values)
    assert torch.allclose(steer, torch.ones(3)) and torch.all(p < 1e-6)


def test_bad_image_size_is_refused():
    with pytest.raises(ValueError, match='multiples of the output stride 16'):
        PerceptionNet(150, 128)


def test_mapnet_probabilities():
    torch.manual_seed(0)
    net = MapNet(50).eval()
    maps = (torch.rand(4, 50, 50) < 0.3).to(torch.uint8)
    with torch.no_grad():
        probs = MapNetExport(net)(maps)
        logits = net(maps[:, None].float())
    assert probs.shape == (4, 3) and logits.shape == (4, 3)
    torch.testing.assert_close(probs.sum(1), torch.ones(4))
    assert torch.all(probs > 0) and torch.all(probs < 1)


def test_augment_flip_brightness_and_noise():
    gen = torch.Generator().manual_seed(0)
    img = torch.zeros(2, 8, 16, 3, dtype=torch.uint8)
    img[:, :, :4] = 200  # bright band on the left
    flip = torch.tensor([True, False])
    out = augment_images(img, gen, flip)
    assert out.dtype == torch.float32 and out.min() >= 0 and out.max() <= 255
    # flipped image has the band on the right, the other on the left
    assert out[0, :, -4:].mean() > out[0, :, :4].mean() + 50
    assert out[1, :, :4].mean() > out[1, :, -4:].mean() + 50
    labels = torch.arange(16).repeat(2, 1)
    flipped = flip_bottom(labels, flip)
    assert flipped[0].tolist() == list(range(15, -1, -1)) and flipped[1].tolist() == \
        list(range(16))
    # salt-and-pepper touches at most 2 % of the pixels of a flat grey image
    grey = torch.full((8, 64, 64, 3), 128, dtype=torch.uint8)
    noisy = augment_images(grey, gen)
    extreme = ((noisy[..., 0] == 0) | (noisy[..., 0] == 255)).float().mean()
    assert 0 < extreme <= 0.02


def test_shift_maps_translates_the_whole_route_and_fills_with_zero():
    gen = torch.Generator().manual_seed(1)
    maps = torch.zeros(64, 9, 9, dtype=torch.uint8)
    maps[:, 4, 4] = 1                    # one route pixel in the centre ...
    maps[:, 4, 8] = 2                    # ... and one on the right edge
    out = shift_maps(maps, gen, 2)
    assert out.dtype == maps.dtype and out.shape == maps.shape
    shifts = set()
    for m in out:
        (r, c), = (m == 1).nonzero().tolist()
        dr, dc = r - 4, c - 4
        assert abs(dr) <= 2 and abs(dc) <= 2
        shifts.add((dr, dc))
        # the other pixel moved by the same amount, or left the crop (no wrap-around)
        edge = (m == 2).nonzero().tolist()
        assert edge == ([[4 + dr, 8 + dc]] if 8 + dc <= 8 else [])
        assert int((m > 0).sum()) == 1 + len(edge)
    assert len(shifts) > 10                # 25 possible shifts, 64 draws
    assert torch.equal(shift_maps(maps, gen, 0), maps)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum()) / max(float((a | b).sum()), 1.0)


def test_rotate_maps_is_the_crop_seen_with_another_heading():
    """A heading error of d rotates the heading-up crop by d about the vehicle's pixel: the
    rotated map of a route equals the simulator's crop drawn with yaw + d (up to the 2 px
    line's rasterisation), and not the crop with yaw - d."""
    import math

    from multicam_drive.sim.env import MAP_EGO_ROW, draw_route_map

    t = np.linspace(-4.0, 8.0, 60)
    r = np.linspace(0.0, 12.0, 60)
    # straight ahead (+x) for 8 m, then a right turn (-y)
    pts = np.concatenate([np.stack([t, np.zeros_like(t)], 1),
                          np.stack([np.full_like(r, 8.0), -r], 1)])
    base = draw_route_map(pts, (0.0, 0.0, 0.0))
    assert base[MAP_EGO_ROW, 24] or base[MAP_EGO_ROW, 25]      # the route under the vehicle
    maps = torch.from_numpy(np.stack([base] * 4))
    degs = [10.0, -10.0, 20.0, -20.0]
    out = rotate_maps_by(maps, torch.tensor([math.radians(d) for d in degs]), MAP_EGO_ROW).numpy()
    assert out.dtype == np.uint8 and set(np.unique(out)) <= {0, 1}
    for d, got in zip(degs, out):
        same = _iou(got, draw_route_map(pts, (0.0, 0.0, math.radians(d))))
        other = _iou(got, draw_route_map(pts, (0.0, 0.0, math.radians(-d))))
        assert same > 0.7 and other < 0.35, (d, same, other)
    # no rotation: the map itself; rotate_maps draws angles within the bound
    assert np.array_equal(rotate_maps_by(maps[:1], torch.zeros(1), MAP_EGO_ROW)[0].numpy(), base)
    gen = torch.Generator().manual_seed(0)
    assert rotate_maps(maps, gen, 0.0, MAP_EGO_ROW) is maps
    rnd = rotate_maps(torch.from_numpy(np.stack([base] * 32)), gen, 20.0, MAP_EGO_ROW).numpy()
    best = [max(_iou(m, draw_route_map(pts, (0.0, 0.0, math.radians(a))))
                for a in range(-20, 21, 2)) for m in rnd]
    assert min(best) > 0.6 and len({m.tobytes() for m in rnd}) > 10


def test_runtime_import_does_not_import_torch():
    code = ('import sys, multicam_drive.models, multicam_drive.models.runtime as rt; '
            'print("torch" in sys.modules, rt.default_perception_path().name)')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ['False', 'perception.onnx']


def test_dataset_reader_and_seed_split(tmp_path):
    root = make_synthetic_dataset(tmp_path / 'd', seeds=(3, 5, 7, 11, 13), frames=4)
    data = Dataset(root)
    assert data.seeds == [3, 5, 7, 11, 13]
    shard = root / 'shard_simple_000005.npz'
    mm = load_npz_mmap(shard)
    ref = np.load(shard)
    assert isinstance(mm['images'], np.memmap)
    for key in ref.files:
        assert np.array_equal(mm[key], ref[key]), key
    train, val = split_seeds(data.seeds, 0.2, seed=0)
    assert len(val) == 1 and set(train) | set(val) == set(data.seeds) and not set(train) & set(
        val)
    assert split_seeds(data.seeds, 0.2, seed=0) == (train, val)
    assert len(split_seeds(list(range(10)), 0.2, seed=4)[1]) == 2
    sub = data.subset(val)
    assert len(sub) == 4 and sub.seeds == val
    imgs = sub.images(np.array([0, 3]), np.array([1, 2]))
    assert np.array_equal(imgs[1], np.load(root / f'shard_simple_{val[0]:06d}.npz')['images'][3,
                                                                                          2])


def test_dataset_errors_name_file_and_field(tmp_path):
    with pytest.raises(DatasetError, match='meta.json: no such file'):
        Dataset(tmp_path)
    root = make_synthetic_dataset(tmp_path / 'd', seeds=(1,), frames=2)
    meta = json.loads((root / 'meta.json').read_text())
    meta['width'] = 96
    (root / 'meta.json').write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"shard_simple_000001.npz: array 'images' has shape"):
        Dataset(root)
