"""The end-to-end baseline networks (plain torch), command-conditioned like CIL.

Each takes the preprocessed ``image`` tensor of ``multicam_drive.core.e2e.SPECS[name].input_shape``
(batch first; ``multicam_drive.core.e2e.preprocess_batch`` makes it) and returns raw outputs
(N, 3, K): one branch of K values per route command (turn_left, go_forward, turn_right). The
branches share the trunk and differ in the last layer (a linear layer to 3 * K outputs, i.e.
three independent output heads). No activation is applied to the outputs: the laws in
``multicam_drive.core.e2e`` clip steering, take the sigmoid of DroNet's collision logit and the
argmax of the five-action logits.

- ``PilotNet`` (Bojarski et al. 2016): fixed input normalisation, 5 conv (24, 36, 48 5x5
  stride 2; 64, 64 3x3) + 3 FC (100, 50, 10), ELU, then the branch layer.
- ``DroNet`` (Loquercio et al. 2018): ResNet-8, 5x5/2 conv with 32 filters, 3x3/2 max pool,
  three residual blocks (32, 64, 128 filters, stride 2, BN-ReLU-conv), dropout 0.5; outputs
  [steering, collision logit] per branch.
- ``MVE2E``: one small conv encoder shared by the three cameras (5 stride-2 conv + BN + ReLU,
  a 1x1 conv to 32 channels), the per-camera features concatenated in camera order, an MLP.
- ``Dave`` (LeCun et al. 2005, DAVE): the 6-layer net of the paper on 6 YUV planes of 149x58:
  3x3 conv to 6 maps, 3x4 average subsampling, 5x3 conv to 24 maps, 5x3 average
  subsampling, a full 9x4 conv to 100 units, the output layer; tanh as the sigmoid. Deviation:
  the paper's sparse connection tables (layer 1: one map per eye and 4 binocular maps; layer 3:
  96 kernels) are simplified to full connections (so ~90 k parameters instead of ~72 k).
- ``FiveAction``: ``multicam_drive.models.networks.MobileNetV2Encoder`` + ``PooledHead`` ->
  3 x 5 logits;
  ``freeze`` 'none' | 'some' (stem and the 16/24/32-channel stages fixed) | 'most' (the whole
  encoder fixed); frozen layers keep their BatchNorm statistics (eval mode).
  ``init_encoder_from(path)`` copies the encoder of a perception checkpoint (``multicam-drive
  train``'s ``stage1.pt``, ``best_stage1.pt`` or ``perception.pt``).
"""
from __future__ import annotations

import torch
from torch import nn

from multicam_drive.core.e2e import SPECS, spec
from multicam_drive.models.alvinn import NETWORKS as ALVINN_NETWORKS
from multicam_drive.models.checkpoint import load_checkpoint, load_state
from multicam_drive.models.networks import OUTPUT_STRIDE, MobileNetV2Encoder, PooledHead

N_BRANCHES = 3
FREEZE = ('none', 'some', 'most')
# MobileNetV2Encoder.features: [stem, 1 (t1,c16), 2 (c24), 3 (c32), 4 (c64), 3 (c96)]
FREEZE_LAYERS = {'none': 0, 'some': 7, 'most': 14}


class _Policy(nn.Module):
    """Common part: the policy name, ``k`` and ``config()``."""

    policy = ''

    def __init__(self):
        super().__init__()
        self.k = SPECS[self.policy].k
        self.input_shape = SPECS[self.policy].input_shape

    def config(self) -> dict:
        return {'arch': 'E2E', 'policy': self.policy}

    def _branches(self, y: torch.Tensor) -> torch.Tensor:
        return y.reshape(-1, N_BRANCHES, self.k)


class PilotNet(_Policy):
    policy = 'pilotnet'

    # per-channel shift/scale of the YUV input (Y in [0, 1], U, V signed): the paper's
    # hard-coded normalisation layer
    def __init__(self):
        super().__init__()
        self.register_buffer('shift', torch.tensor([0.5, 0.0, 0.0]).view(1, 3, 1, 1))
        self.register_buffer('scale', torch.tensor([2.0, 2.0, 2.0]).view(1, 3, 1, 1))
        act = nn.ELU
        self.convs = nn.Sequential(
            nn.Conv2d(3, 24, 5, 2), act(), nn.Conv2d(24, 36, 5, 2), act(),
            nn.Conv2d(36, 48, 5, 2), act(), nn.Conv2d(48, 64, 3), act(),
            nn.Conv2d(64, 64, 3), act())
        # 66x200 -> 31x98 -> 14x47 -> 5x22 -> 3x20 -> 1x18
        self.fcs = nn.Sequential(nn.Flatten(), nn.Linear(64 * 1 * 18, 100), act(),
                                 nn.Linear(100, 50), act(), nn.Linear(50, 10), act())
        self.out = nn.Linear(10, N_BRANCHES * self.k)

    def forward(self, x):
        return self._branches(self.out(self.fcs(self.convs((x - self.shift) * self.scale))))


class _ResBlock(nn.Module):
    """DroNet's residual block: BN-ReLU-conv3x3/2, BN-ReLU-conv3x3, 1x1/2 shortcut."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.BatchNorm2d(cin), nn.ReLU(inplace=True), nn.Conv2d(cin, cout, 3, 2, 1),
            nn.BatchNorm2d(cout), nn.ReLU(inplace=True), nn.Conv2d(cout, cout, 3, 1, 1))
        self.short = nn.Conv2d(cin, cout, 1, 2)

    def forward(self, x):
        return self.body(x) + self.short(x)


class DroNet(_Policy):
    policy = 'dronet'

    def __init__(self, filters: int = 32):
        super().__init__()
        f = filters
        self.stem = nn.Sequential(nn.Conv2d(1, f, 5, 2, 2), nn.MaxPool2d(3, 2, 1))
        self.blocks = nn.Sequential(_ResBlock(f, f), _ResBlock(f, 2 * f),
                                    _ResBlock(2 * f, 4 * f))
        # 200 -> 100 -> 50 -> 25 -> 13 -> 7
        self.head = nn.Sequential(nn.Flatten(), nn.ReLU(), nn.Dropout(0.5),
                                  nn.Linear(4 * f * 7 * 7, N_BRANCHES * self.k))

    def forward(self, x):
        return self._branches(self.head(self.blocks(self.stem(x))))


def _conv_bn_relu(cin: int, cout: int, kernel: int, stride: int) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, kernel, stride, kernel // 2, bias=False), nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True)]


class MVE2E(_Policy):
    policy = 'mve2e'

    def __init__(self, channels=(16, 32, 48, 64, 64), feat: int = 32, hidden: int = 128):
        super().__init__()
        layers: list[nn.Module] = []
        cin = 3
        for i, c in enumerate(channels):
            layers += _conv_bn_relu(cin, c, 5 if i < 2 else 3, 2)
            cin = c
        layers += _conv_bn_relu(cin, feat, 1, 1)
        self.encoder = nn.Sequential(*layers)
        ncam, _, h, w = self.input_shape
        for _ in channels:
            h, w = (h + 1) // 2, (w + 1) // 2
        self.ncam, self.feat_size = ncam, feat * h * w        # 32 * 4 * 5 per camera
        self.mlp = nn.Sequential(nn.Linear(ncam * self.feat_size, hidden), nn.ReLU(inplace=True),
                                 nn.Dropout(0.2), nn.Linear(hidden, 64), nn.ReLU(inplace=True),
                                 nn.Linear(64, N_BRANCHES * self.k))

    def forward(self, x):
        _, c, h, w = self.input_shape
        f = self.encoder(x.reshape(-1, c, h, w))
        return self._branches(self.mlp(f.reshape(-1, self.ncam * self.feat_size)))


class Dave(_Policy):
    policy = 'dave'

    def __init__(self):
        super().__init__()
        act = nn.Tanh
        self.net = nn.Sequential(
            nn.Conv2d(6, 6, 3), act(),                       # 6 x 56 x 147
            nn.AvgPool2d((4, 3)),                            # 6 x 14 x 49
            nn.Conv2d(6, 24, (3, 5)), act(),                 # 24 x 12 x 45
            nn.AvgPool2d((3, 5)),                            # 24 x 4 x 9
            nn.Conv2d(24, 100, (4, 9)), act(),               # 100 x 1 x 1
            nn.Flatten(), nn.Linear(100, N_BRANCHES * self.k))

    def forward(self, x):
        return self._branches(self.net(x))


class FiveAction(_Policy):
    policy = 'five_action'

    def __init__(self, freeze: str = 'none'):
        super().__init__()
        if freeze not in FREEZE:
            raise ValueError(f'freeze {freeze!r}: expected one of {", ".join(FREEZE)}')
        self.freeze = freeze
        self.encoder = MobileNetV2Encoder()
        _, h, w = self.input_shape
        self.head = PooledHead(self.encoder.out_channels,
                               (h // OUTPUT_STRIDE, w // OUTPUT_STRIDE), N_BRANCHES * self.k)
        self._apply_freeze()

    def config(self) -> dict:
        return {**super().config(), 'freeze': self.freeze}

    def _frozen(self) -> list[nn.Module]:
        return list(self.encoder.features[:FREEZE_LAYERS[self.freeze]])

    def _apply_freeze(self) -> None:
        for m in self._frozen():
            for p in m.parameters():
                p.requires_grad_(False)

    def train(self, mode: bool = True):
        super().train(mode)
        for m in self._frozen():
            m.eval()
        return self

    def init_encoder_from(self, path) -> dict:
        """Load the encoder weights of a perception checkpoint; returns the checkpoint."""
        ckpt = load_checkpoint(path, 'perception')
        enc = {k[len('encoder.'):]: v for k, v in ckpt['state_dict'].items()
               if k.startswith('encoder.')}
        load_state(self.encoder, enc, path)
        return ckpt

    def forward(self, x):
        return self._branches(self.head(self.encoder(x)))


NETWORKS = {'pilotnet': PilotNet, 'dronet': DroNet, 'mve2e': MVE2E, 'dave': Dave,
            'five_action': FiveAction, **ALVINN_NETWORKS}


def build_policy(name: str, **kw) -> _Policy:
    """A freshly initialised network of policy ``name`` (``freeze`` for five_action)."""
    spec(name)
    return NETWORKS[name](**kw)


def build_from_config(config: dict) -> _Policy:
    """Rebuild from ``config()`` (``{'arch': 'E2E', 'policy': ..., ...}``)."""
    kw = {k: v for k, v in config.items() if k not in ('arch', 'policy')}
    return build_policy(str(config.get('policy')), **kw)
