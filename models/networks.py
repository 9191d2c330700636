"""The perception network and MapNet in plain torch (docs/method.md; no torchvision).

``PerceptionNet``: a MobileNetV2 encoder (width 1.0) cut after the 96-channel bottleneck stage
(output stride 16), with three heads on its feature map:

- bottom pixel: 3x3 conv + ReLU, a conv to 16*16 channels and PixelShuffle(16) -> one logit
  per pixel; the softmax over the rows of each column gives K = H classes per column;
- steering: average pooling, two 3x3 conv + ReLU, one fully connected layer (tanh at export);
- intersection: the same shape (sigmoid at export).

``MapNet``: the same head shape on a small strided-conv encoder over the 50 x 50 route map,
three logits over ``models.COMMANDS``.

Every size is derived from the constructor's input size; the image size must be a multiple of
the output stride (16). The ``*Export`` wrappers put the whole pre- and post-processing
(uint8 NHWC in, normalisation, NCHW transpose, argmax row, confidence, activations) inside the
graph, so the ONNX file is the complete contract.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from multicam_drive.models import COMMANDS, ROUTE_MAP_SIZE

OUTPUT_STRIDE = 16
ENCODER_CHANNELS = 96
# MobileNetV2 (t, c, n, s) up to and including the fifth bottleneck stage (96 channels).
MOBILENET_V2_STAGES = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2),
                       (6, 96, 3, 1))


def _conv_bn_relu6(cin: int, cout: int, kernel: int = 3, stride: int = 1,
                   groups: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride, (kernel - 1) // 2, groups=groups, bias=False),
        nn.BatchNorm2d(cout), nn.ReLU6(inplace=True))


class InvertedResidual(nn.Module):
    """MobileNetV2 bottleneck: 1x1 expand, 3x3 depthwise, 1x1 linear projection."""

    def __init__(self, cin: int, cout: int, stride: int, expand: int):
        super().__init__()
        hidden = cin * expand
        layers: list[nn.Module] = []
        if expand != 1:
            layers.append(_conv_bn_relu6(cin, hidden, 1))
        layers += [_conv_bn_relu6(hidden, hidden, 3, stride, groups=hidden),
                   nn.Conv2d(hidden, cout, 1, bias=False), nn.BatchNorm2d(cout)]
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.block(x) if self.residual else self.block(x)


class MobileNetV2Encoder(nn.Module):
    """MobileNetV2 width 1.0 up to the 96-channel stage: (N, 3, H, W) -> (N, 96, H/16, W/16)."""

    def __init__(self, in_channels: int = 3):
        super().__init__()
        layers: list[nn.Module] = [_conv_bn_relu6(in_channels, 32, 3, 2)]
        cin = 32
        for t, c, n, s in MOBILENET_V2_STAGES:
            for i in range(n):
                layers.append(InvertedResidual(cin, c, s if i == 0 else 1, t))
                cin = c
        self.features = nn.Sequential(*layers)
        self.out_channels = cin
        self.stride = OUTPUT_STRIDE
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode='fan_out')
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


class BottomPixelHead(nn.Module):
    """3x3 conv + ReLU, then dense upsampling convolution to a 1 x H x W logit map.

    Returns logits (N, H, W); a softmax over dim 1 (rows) gives each column's row distribution.
    """

    def __init__(self, in_channels: int, stride: int = OUTPUT_STRIDE, mid: int = 128):
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(in_channels, mid, 3, padding=1), nn.ReLU(inplace=True))
        self.duc = nn.Conv2d(mid, stride * stride, 3, padding=1)
        self.shuffle = nn.PixelShuffle(stride)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.shuffle(self.duc(self.conv(feats)))[:, 0]


class PooledHead(nn.Module):
    """Average pooling, two 3x3 conv + ReLU, one fully connected layer -> ``out`` raw values.

    ``feat_hw`` is the (rows, cols) of the incoming feature map; the pooled size and the FC
    input are derived from it.
    """

    def __init__(self, in_channels: int, feat_hw: tuple[int, int], out: int, pool: int = 2,
                 mid: tuple[int, int] = (64, 32)):
        super().__init__()
        ph, pw = (math.ceil(s / pool) for s in feat_hw)
        self.pool = nn.AvgPool2d(pool, ceil_mode=True)
        self.convs = nn.Sequential(
            nn.Conv2d(in_channels, mid[0], 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(mid[0], mid[1], 3, padding=1), nn.ReLU(inplace=True))
        self.fc = nn.Linear(mid[1] * ph * pw, out)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.flatten(self.convs(self.pool(feats)), 1))


def check_image_size(width: int, height: int) -> None:
    """Raise ValueError unless ``width`` x ``height`` is a positive multiple of the stride."""
    if width <= 0 or height <= 0 or width % OUTPUT_STRIDE or height % OUTPUT_STRIDE:
        raise ValueError(f'image size {width}x{height}: width and height must be positive '
                         f'multiples of the output stride {OUTPUT_STRIDE}')


class PerceptionNet(nn.Module):
    """Encoder + bottom-pixel, steering and intersection heads for one ``width`` x ``height``.

    ``forward(x)`` takes normalised float (N, 3, H, W) and returns raw outputs:
    ``(bottom_logits (N, H, W), steering_raw (N,), intersection_logit (N,))``.
    """

    def __init__(self, width: int = 160, height: int = 128):
        super().__init__()
        check_image_size(width, height)
        self.width, self.height = width, height
        self.encoder = MobileNetV2Encoder()
        feat_hw = (height // OUTPUT_STRIDE, width // OUTPUT_STRIDE)
        c = self.encoder.out_channels
        self.bottom = BottomPixelHead(c)
        self.steering = PooledHead(c, feat_hw, 1)
        self.intersection = PooledHead(c, feat_hw, 1)

    def config(self) -> dict:
        """JSON-able constructor arguments."""
        return {'arch': 'PerceptionNet', 'width': self.width, 'height': self.height}

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        f = self.encoder(x)
        return self.bottom(f), self.steering(f)[:, 0], self.intersection(f)[:, 0]


def normalize_images(images: torch.Tensor) -> torch.Tensor:
    """uint8 (or float 0..255) NHWC RGB -> float NCHW in [-1, 1]."""
    return images.permute(0, 3, 1, 2).float() * (1.0 / 127.5) - 1.0


class PerceptionExport(nn.Module):
    """uint8 NHWC images -> (bottom_rows, bottom_confidence, steering, p_intersection)."""

    def __init__(self, net: PerceptionNet):
        super().__init__()
        self.net = net

    def forward(self, images: torch.Tensor):
        logits, steer, inter = self.net(normalize_images(images))
        top, rows = logits.max(dim=1)
        # max softmax probability = 1 / sum(exp(l - max))
        confidence = 1.0 / torch.exp(logits - top.unsqueeze(1)).sum(dim=1)
        return rows.float(), confidence, torch.tanh(steer), torch.sigmoid(inter)


class MapNet(nn.Module):
    """Route-command classifier: (N, 1, S, S) float route map -> (N, 3) logits."""

    def __init__(self, size: int = ROUTE_MAP_SIZE, channels: tuple[int, ...] = (16, 32, 64)):
        super().__init__()
        if size < 8:
            raise ValueError(f'route map size {size}: must be at least 8')
        self.size = size
        layers: list[nn.Module] = []
        cin, s = 1, size
        for c in channels:
            layers += [nn.Conv2d(cin, c, 3, 2, 1, bias=False), nn.BatchNorm2d(c),
                       nn.ReLU(inplace=True)]
            cin, s = c, (s - 1) // 2 + 1
        self.encoder = nn.Sequential(*layers)
        self.head = PooledHead(cin, (s, s), len(COMMANDS))

    def config(self) -> dict:
        """JSON-able constructor arguments."""
        return {'arch': 'MapNet', 'size': self.size}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.encoder(x))


class MapNetExport(nn.Module):
    """uint8 (N, S, S) 0/1 route maps -> (N, 3) command probabilities."""

    def __init__(self, net: MapNet):
        super().__init__()
        self.net = net

    def forward(self, route_map: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.net(route_map.unsqueeze(1).float()), dim=1)
