"""Vectorised training augmentations (torch): random brightness, salt-and-pepper noise and
horizontal flips (METHOD.md section 1)."""
from __future__ import annotations

import torch

BRIGHTNESS_SCALE = (0.6, 1.4)
BRIGHTNESS_OFFSET = 25.0
SALT_PEPPER_MAX = 0.02


def augment_images(images: torch.Tensor, gen: torch.Generator,
                   flip: torch.Tensor | None = None) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> float (B, H, W, 3) in [0, 255]: per-image brightness (scale and
    offset), salt-and-pepper noise on up to 2 % of the pixels, and a horizontal flip where
    ``flip`` (bool (B,)) is set."""
    b = images.shape[0]
    x = images.float()
    if flip is not None and bool(flip.any()):
        x = torch.where(flip[:, None, None, None], x.flip(2), x)
    lo, hi = BRIGHTNESS_SCALE
    scale = lo + (hi - lo) * torch.rand(b, 1, 1, 1, generator=gen)
    offset = BRIGHTNESS_OFFSET * (2 * torch.rand(b, 1, 1, 1, generator=gen) - 1)
    x = x * scale + offset
    p = SALT_PEPPER_MAX * torch.rand(b, 1, 1, generator=gen)
    u = torch.rand(images.shape[:3], generator=gen)
    x = torch.where((u < p * 0.5)[..., None], 0.0, x)
    x = torch.where(((u >= p * 0.5) & (u < p))[..., None], 255.0, x)
    return x.clamp_(0.0, 255.0)


def flip_bottom(labels: torch.Tensor, flip: torch.Tensor) -> torch.Tensor:
    """Mirror the per-column bottom-pixel label rows (B, W) where ``flip`` is set."""
    return torch.where(flip[:, None], labels.flip(1), labels)


def shift_maps(maps: torch.Tensor, gen: torch.Generator, max_shift: int) -> torch.Tensor:
    """Translate each route map (B, S, S) by a random whole number of pixels in
    [-max_shift, max_shift] along both axes, filling with 0 (no route).

    A route map is drawn around a noisy GPS fix, so the ego position in the crop is uncertain
    by a few pixels while the drawn route itself (whose start lies a fixed distance behind the
    true position) fixes the distance to the next turn: shifting the whole crop keeps the
    command label exact and teaches MapNet to read the route, not the crop centre.
    """
    if max_shift <= 0:
        return maps
    b, s = maps.shape[0], maps.shape[-1]
    d = torch.randint(-max_shift, max_shift + 1, (b, 2), generator=gen)
    idx = torch.arange(s)
    rows = idx[None, :] - d[:, :1]                      # source row of each output row
    cols = idx[None, :] - d[:, 1:]
    valid = ((rows >= 0) & (rows < s))[:, :, None] & ((cols >= 0) & (cols < s))[:, None, :]
    r = rows.clamp(0, s - 1)[:, :, None].expand(b, s, s)
    c = cols.clamp(0, s - 1)[:, None, :].expand(b, s, s)
    out = maps[torch.arange(b)[:, None, None], r, c]
    return torch.where(valid, out, torch.zeros((), dtype=maps.dtype))
