"""Vectorised training augmentations (torch): random brightness, salt-and-pepper noise and
horizontal flips (docs/method.md, "Training")."""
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


def rotate_maps(maps: torch.Tensor, gen: torch.Generator, max_deg: float,
                ego_row: float) -> torch.Tensor:
    """Rotate each binary route map (B, S, S) by a random angle in [-max_deg, max_deg] about
    the vehicle's pixel (column (S - 1) / 2, row ``ego_row``), bilinear then thresholded at
    0.3 so the map stays 0 / 1; outside the source crop is 0 (no route).

    The crop is heading-up around the vehicle, so a vehicle whose heading is off the road's
    by some angle (swinging wide around an obstacle, recovering from a drift) sees the same
    route rotated by that angle about its own pixel. The command is the route's next turn,
    which does not depend on the heading: the label stays exact. The expert's data holds
    the heading within a few degrees of the road's, the closed loop does not (benchmark
    heading deviation 5-12 degrees a run).
    """
    if max_deg <= 0:
        return maps
    theta = (2 * torch.rand(maps.shape[0], generator=gen) - 1) * (max_deg * torch.pi / 180.0)
    return rotate_maps_by(maps, theta, ego_row)


def rotate_maps_by(maps: torch.Tensor, theta: torch.Tensor, ego_row: float) -> torch.Tensor:
    """Route maps (B, S, S) as seen with the heading ``theta`` (B,) radians further
    counter-clockwise (REP-103 yaw): each rotated about the vehicle's pixel, bilinear then
    thresholded at 0.3 (0 / 1 kept), 0 outside the source crop."""
    s = maps.shape[-1]
    c, si = torch.cos(theta)[:, None, None], torch.sin(theta)[:, None, None]
    rows = torch.arange(s, dtype=torch.float32)[None, :, None] - ego_row
    cols = torch.arange(s, dtype=torch.float32)[None, None, :] - (s - 1) / 2.0
    # output pixel -> source pixel
    src_c = c * cols + si * rows + (s - 1) / 2.0
    src_r = -si * cols + c * rows + ego_row
    grid = torch.stack([src_c * (2.0 / (s - 1)) - 1.0, src_r * (2.0 / (s - 1)) - 1.0], -1)
    out = torch.nn.functional.grid_sample(maps[:, None].float(), grid, mode='bilinear',
                                          padding_mode='zeros', align_corners=True)[:, 0]
    return (out > 0.3).to(maps.dtype)
