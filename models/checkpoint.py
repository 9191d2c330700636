"""Checkpoint files: plain dicts of tensors and JSON-able values, so that
``torch.load(path, weights_only=True)`` reads them. Every failure to read one, or a state
dict that does not fit the network, becomes a one-line ``ModelFileError``. A leaf module:
it knows no network class (``registry`` rebuilds networks from their config).

Layout: ``{'format': CHECKPOINT_FORMAT, 'kind': 'perception' | 'mapnet' | 'e2e', 'config': {...},
'state_dict': {...}, ...}``; training-stage files add ``optimizer``, ``epoch``, ``history``.
"""
from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from multicam_drive.models.errors import ModelFileError

CHECKPOINT_FORMAT = 'multicam_drive.checkpoint/1'


def save_checkpoint(path: str | Path, payload: dict) -> None:
    """Write ``payload`` atomically (temp file + rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + '.tmp')
    torch.save({'format': CHECKPOINT_FORMAT, **payload}, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict:
    """Read a checkpoint with ``weights_only=True``; checks the format tag and ``kind``."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f'{path}: no such file (expected a {kind or "model"} checkpoint)')
    try:
        ckpt = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # corrupt zip, pickle errors, unsupported globals ...
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ModelFileError(f'{path}: not a readable torch checkpoint (expected a dict saved '
                             f'by multicam-drive train): {first}') from None
    if not isinstance(ckpt, dict) or ckpt.get('format') != CHECKPOINT_FORMAT:
        got = ckpt.get('format') if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ModelFileError(f'{path}: format {got!r}, expected {CHECKPOINT_FORMAT!r}')
    for key in ('kind', 'config', 'state_dict'):
        if key not in ckpt:
            raise ModelFileError(f'{path}: missing {key!r} (expected keys kind, config, '
                                 'state_dict)')
    if kind is not None and ckpt['kind'] != kind:
        raise ModelFileError(f'{path}: holds a {ckpt["kind"]!r} model, expected {kind!r}')
    return ckpt


def load_state(net: nn.Module, state_dict: dict, path: str | Path) -> None:
    """``net.load_state_dict(state_dict)`` with a one-line ``ModelFileError`` on mismatch."""
    try:
        net.load_state_dict(state_dict, strict=True)
    except (RuntimeError, KeyError, TypeError) as exc:
        lines = [s.strip() for s in str(exc).splitlines() if s.strip()]
        detail = '; '.join(lines[1:3]) if len(lines) > 1 else (lines or [''])[0]
        raise ModelFileError(f'{path}: weights do not match {type(net).__name__}'
                             f'({_describe(net)}): {detail[:300]}') from None


def _describe(net: nn.Module) -> str:
    cfg = net.config() if hasattr(net, 'config') else {}
    return ', '.join(f'{k}={v}' for k, v in cfg.items() if k != 'arch')

