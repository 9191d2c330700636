"""The simulator's looks (domains): the one table every entry point reads.

``default`` is the look the shipped networks were trained on: ``world.make_world`` draws it,
and it is never changed, so the benchmark's worlds and every data set stay as they are.
``shifted`` is another look for the same worlds (the same road graph, obstacles, routes and
labels): other asphalt, kerb, sidewalk and grass textures, a solid yellow centre line
instead of the dashed white one, other lighting, and a camera with a colour cast, blur and
more sensor noise. It stands for a robot the shipped weights were not trained for; with a
rig file (``config/rig_shifted.yaml``: lower, wider cameras) it is a different robot too.

The world's part (``world.make_world(..., domain=)``) repaints the ground raster and draws
the lighting from the domain's ranges on its own seeded stream; the camera's part
(``SimEnv``) blurs, tints and adds noise to every rendered frame from the episode's image
stream, so a seed and episode give the same frames every time.

``add_domain_arguments`` is the one definition of ``--domain`` and ``--rig`` for the
commands that simulate (demo, evaluate, dataset, sim snapshot).
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

Range = tuple[float, float]
RGB = tuple[float, float, float]


@dataclass(frozen=True)
class Domain:
    """One look. Colours are RGB 0-255 with a per-world brightness jitter; ranges are drawn
    once per world (uniform)."""

    name: str
    grass: RGB = (70, 110, 50)
    sidewalk: RGB = (150, 140, 125)
    asphalt: RGB = (80, 80, 84)
    kerb: RGB = (175, 175, 170)
    kerb_alt: RGB | None = None        # kerb stones alternate with this colour
    kerb_stone_m: float = 0.5          # length of one kerb stone
    marking: RGB = (235, 235, 225)
    marking_w_m: float = 0.1
    dash_m: float | None = 0.8         # centre-line dash; None = a solid line
    gap_m: float = 0.8                 # between two dashes
    jitter: float = 25.0               # per-world brightness jitter of the palette
    grain: Range = (4.0, 14.0)         # texture noise amplitude (blotches + fine grain)
    grain_fine: float = 0.5            # fine grain, relative to the blotches
    # lighting (world.Appearance)
    elevation: Range = (0.5, 1.3)      # sun elevation, rad
    diffuse: Range = (0.35, 0.7)
    ambient: Range = (0.2, 0.45)
    headlight: Range = (0.05, 0.25)
    gain: Range = (0.8, 1.2)
    # the camera: sensor noise sigma (0-255), colour cast (per-channel gain), blur sigma
    noise: Range = (0.0, 6.0)
    tint: tuple[Range, Range, Range] = ((1.0, 1.0), (1.0, 1.0), (1.0, 1.0))
    blur_px: Range = (0.0, 0.0)        # Gaussian sigma at 160 px image width


DOMAINS: dict[str, Domain] = {
    # world.py's own look; make_world draws it with its own code, untouched
    'default': Domain('default'),
    'shifted': Domain(
        'shifted',
        grass=(150, 138, 82),              # dry grass
        sidewalk=(108, 106, 112),          # dark grey pavers
        asphalt=(122, 114, 102),           # pale, brownish worn asphalt
        kerb=(200, 196, 190), kerb_alt=(170, 48, 40),   # red / white kerb stones
        kerb_stone_m=0.5,
        marking=(235, 196, 40), marking_w_m=0.12,       # solid yellow centre line
        dash_m=None,
        jitter=18.0, grain=(10.0, 18.0), grain_fine=1.0,
        elevation=(0.25, 0.6),             # a low sun: long, bright-dark contrasts
        diffuse=(0.6, 0.9), ambient=(0.15, 0.3), headlight=(0.0, 0.1), gain=(0.9, 1.3),
        noise=(6.0, 10.0),
        tint=((1.02, 1.12), (0.95, 1.02), (0.78, 0.9)),  # a warm colour cast
        blur_px=(0.7, 1.1)),
}
DOMAIN_NAMES = tuple(DOMAINS)


def get_domain(name: str) -> Domain:
    """The domain called ``name``; ValueError naming the choices otherwise."""
    try:
        return DOMAINS[name]
    except KeyError:
        raise ValueError(f'domain must be one of {", ".join(DOMAIN_NAMES)}, got '
                         f'{name!r}') from None


def camera_effects(img: np.ndarray, blur_px: float, tint: tuple[float, float, float],
                   noise: np.ndarray | None) -> np.ndarray:
    """A rendered frame (H, W, 3 uint8) through the domain's camera: optics blur first,
    then the colour cast, then the sensor noise (int16, (H, W, 3), or None)."""
    import cv2

    f = img.astype(np.float32)
    if blur_px > 0:
        f = cv2.GaussianBlur(f, (0, 0), blur_px * img.shape[1] / 160.0)
    f *= np.asarray(tint, np.float32)
    if noise is not None:
        f += noise
    return np.clip(f + 0.5, 0, 255).astype(np.uint8)


def add_domain_arguments(parser: argparse.ArgumentParser) -> None:
    """``--domain`` and ``--rig``, for every command that runs the simulator."""
    parser.add_argument('--domain', choices=DOMAIN_NAMES, default='default',
                        help="the simulator's look (multicam_drive.sim.domain): default (the "
                        'one the shipped weights were trained on) or shifted (other road '
                        'textures, a solid centre line, other light, camera blur and noise)')
    parser.add_argument('--rig', default='', metavar='FILE',
                        help='rig file (docs/rig.md) the simulator renders its three cameras '
                        'with, and perception and indicator_fusion are given (e.g. '
                        'config/rig_shifted.yaml); default the simulated rig')
