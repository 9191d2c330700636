"""Rebuilding a network from its stored ``config()`` and loading a checkpoint into it.

The one module that knows every network class (perception, MapNet, the end-to-end
baselines), so ``networks``, ``baselines`` and ``checkpoint`` need not know each other.
"""
from __future__ import annotations

from pathlib import Path

from torch import nn

from multicam_drive.models import baselines
from multicam_drive.models.checkpoint import load_checkpoint, load_state
from multicam_drive.models.errors import ModelFileError
from multicam_drive.models.networks import MapNet, PerceptionNet

KIND_ARCH = {'perception': 'PerceptionNet', 'mapnet': 'MapNet', 'e2e': 'E2E'}


def build_from_config(config: dict) -> nn.Module:
    """Rebuild a network from its ``config()`` dict (as stored in a checkpoint)."""
    arch = config.get('arch')
    if arch == 'PerceptionNet':
        return PerceptionNet(int(config['width']), int(config['height']))
    if arch == 'MapNet':
        return MapNet(int(config['size']))
    if arch == 'E2E':
        return baselines.build_from_config(config)
    raise ValueError(f'unknown arch {arch!r} (expected PerceptionNet, MapNet or E2E)')


def load_model(path: str | Path, kind: str) -> tuple[nn.Module, dict]:
    """Rebuild and load the network stored in a checkpoint; returns (net in eval mode, ckpt)."""
    ckpt = load_checkpoint(path, kind)
    config = ckpt['config']
    if not isinstance(config, dict) or config.get('arch') != KIND_ARCH[kind]:
        raise ModelFileError(f'{path}: config {config!r}, expected arch {KIND_ARCH[kind]!r}')
    try:
        net = build_from_config(config)
    except (ValueError, KeyError, TypeError) as exc:
        raise ModelFileError(f'{path}: bad config {config!r}: {exc}') from None
    load_state(net, ckpt['state_dict'], path)
    return net.eval(), ckpt
