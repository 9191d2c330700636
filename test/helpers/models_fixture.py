"""Randomly initialised (seeded) perception and MapNet ONNX files for the node tests.

Trained weights are not shipped with the tests, so the node tests export fresh networks with
the models package's own export code (``multicam_drive.models.export.export_module`` and the
``*Export``
wrappers) once per test session into a temporary folder. Tests may import torch; the nodes
under test never do.

Use in a test module::

    from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)

    def test_x(onnx_models):
        onnx_models.perception, onnx_models.mapnet   # paths

and ``onnx_pilotnet`` (import it the same way) for a seeded random PilotNet e2e policy.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

SEED = 1234
_CACHE: dict = {}


@dataclass(frozen=True)
class Models:
    """Paths of the exported ONNX files."""

    perception: Path
    mapnet: Path


def export_random_models(folder: Path, seed: int = SEED) -> Models:
    """Export a seeded random PerceptionNet (160x128) and MapNet to ``folder``."""
    import torch

    from multicam_drive.models.export import export_module
    from multicam_drive.models.networks import MapNet, MapNetExport, PerceptionExport, PerceptionNet

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    meta = {'format': 'multicam_drive.onnx/1', 'config': {'random_init_seed': seed}}
    net = PerceptionNet(160, 128).eval()
    example = torch.randint(0, 256, (3, 128, 160, 3), dtype=torch.uint8, generator=gen)
    perception = folder / 'perception.onnx'
    export_module(PerceptionExport(net).eval(), example, perception, 'images',
                  ['bottom_rows', 'bottom_confidence', 'steering', 'p_intersection'],
                  {**meta, 'kind': 'perception'})
    mnet = MapNet().eval()
    maps = (torch.rand(3, 50, 50, generator=gen) < 0.2).to(torch.uint8)
    mapnet = folder / 'mapnet.onnx'
    export_module(MapNetExport(mnet).eval(), maps, mapnet, 'route_map', ['command_probs'],
                  {**meta, 'kind': 'mapnet'})
    return Models(perception, mapnet)


@pytest.fixture(scope='session')
def onnx_models(tmp_path_factory) -> Models:
    """One export per session, shared by every module that imports this fixture."""
    if 'models' not in _CACHE:
        _CACHE['models'] = export_random_models(tmp_path_factory.mktemp('onnx_models'))
    return _CACHE['models']


def export_random_policy(folder: Path, policy: str = 'pilotnet', seed: int = SEED) -> Path:
    """Export a seeded random e2e ``policy`` network (``multicam_drive.models.baselines``) to
    ``folder/e2e_<policy>.onnx`` with the package's own e2e export (its metadata included)."""
    import torch

    from multicam_drive.models.baselines import build_policy
    from multicam_drive.models.export import export_policy

    torch.manual_seed(seed)
    path = folder / f'e2e_{policy}.onnx'
    export_policy(build_policy(policy), path, {'random_init_seed': str(seed)}, seed=seed)
    return path


@pytest.fixture(scope='session')
def onnx_pilotnet(tmp_path_factory) -> Path:
    """A seeded random PilotNet ONNX file, exported once per session."""
    if 'pilotnet' not in _CACHE:
        _CACHE['pilotnet'] = export_random_policy(tmp_path_factory.mktemp('onnx_e2e'))
    return _CACHE['pilotnet']
