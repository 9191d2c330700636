"""Fine-tune from shipped weights: a trainable ``PerceptionNet`` or ``MapNet`` rebuilt from a
``perception.onnx`` / ``mapnet.onnx`` (``multicam-drive train --init models/weights``).

The exporter folds every encoder BatchNorm into the convolution before it (the ONNX graph
holds one weight and one bias per conv), so the BatchNorm parameters are gone. They are
rebuilt so that the network computes exactly what the ONNX file computes, in eval mode and,
on images like the calibration batch, in train mode too:

* each encoder conv takes the folded weight ``W`` (bias-free, as in the network);
* its BatchNorm gets, from one pass of ``calibration`` images, the mean ``m`` and variance
  ``s^2`` of ``W * x`` per channel: ``running_mean = m``, ``running_var = s^2``,
  ``weight = sqrt(s^2 + eps)``, ``bias = m + b`` (``b`` the folded bias). In eval mode that
  is ``W * x + b`` exactly; in train mode the batch statistics are close to ``m, s^2``, so
  the first fine-tuning steps start from the shipped function, not a renormalised one.

The heads' layers are stored under their own names in the ONNX file and are copied as they
are. ``max_abs_diff`` (rebuilt net against ONNX Runtime on the calibration images) checks it.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from multicam_drive.models.errors import ModelFileError


def _load_onnx(path: Path, kind: str):
    import onnx

    if not path.is_file():
        raise ModelFileError(f'{path}: no such file (expected a {kind}.onnx)')
    try:
        model = onnx.load(str(path))
    except Exception as exc:  # truncated protobuf, not an ONNX file ...
        raise ModelFileError(f'{path}: not a readable ONNX model: {exc}') from None
    meta = {p.key: p.value for p in model.metadata_props}
    if meta.get('kind') != kind:
        raise ModelFileError(f'{path}: kind {meta.get("kind")!r}, expected {kind!r} '
                             f'(a {kind}.onnx written by multicam-drive export)')
    return model, json.loads(meta.get('config', '{}'))


def _rebuild_folded(path: Path, model, net, encoder, x) -> None:
    """Copy the ONNX file's weights into ``net`` (in eval mode afterwards): the named layers
    as they are, each conv + BatchNorm pair of ``encoder`` from its folded conv, the
    BatchNorm statistics from ``x`` (the encoder's input, a calibration batch)."""
    import torch
    from onnx import numpy_helper
    from torch import nn

    inits = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
    state = net.state_dict()
    named = {k: inits[f'net.{k}'] for k in state if f'net.{k}' in inits}
    prefix = next(k for k, m in net.named_modules() if m is encoder) + '.'
    encoder_pairs = []          # (conv, batchnorm) in forward order
    modules = list(encoder.modules())
    for i, m in enumerate(modules):
        if isinstance(m, nn.Conv2d):
            bn = modules[i + 1]
            if not isinstance(bn, nn.BatchNorm2d):
                raise ModelFileError(f'{path}: encoder conv {i} is not followed by a BatchNorm')
            encoder_pairs.append((m, bn))
    folded = [(np.array(inits[n.input[1]]), np.array(inits[n.input[2]])) for n in model.graph.node
              if n.op_type == 'Conv' and len(n.input) == 3 and n.input[1] in inits
              and not n.input[1].startswith('net.')]
    head_keys = [k for k in state if not k.startswith(prefix)
                 and not k.endswith('num_batches_tracked')]
    missing = [k for k in head_keys if k not in named]
    if missing or len(folded) != len(encoder_pairs):
        raise ModelFileError(f'{path}: does not match {net.config()}: {len(folded)} folded '
                             f'encoder convs for {len(encoder_pairs)}, missing {missing[:3]}')
    with torch.no_grad():
        for k, v in named.items():
            state[k].copy_(torch.from_numpy(np.array(v)))
        biases = []
        for (conv, bn), (w, b) in zip(encoder_pairs, folded):
            if tuple(conv.weight.shape) != w.shape:
                raise ModelFileError(f'{path}: encoder conv weight {w.shape}, expected '
                                     f'{tuple(conv.weight.shape)}')
            conv.weight.copy_(torch.from_numpy(w))
            # identity BatchNorm plus the folded bias: exact in eval mode
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
            bn.weight.fill_(1.0)
            bn.bias.copy_(torch.from_numpy(b))
            biases.append(torch.from_numpy(b).clone())
        stats = {}
        hooks = [bn.register_forward_pre_hook(
            lambda mod, inp, j=j: stats.__setitem__(j, (inp[0].mean((0, 2, 3)),
                                                         inp[0].var((0, 2, 3)))))
            for j, (_, bn) in enumerate(encoder_pairs)]
        net.eval()
        encoder(x)
        for h in hooks:
            h.remove()
        for j, (_, bn) in enumerate(encoder_pairs):
            m, var = stats[j]
            bn.running_mean.copy_(m)
            bn.running_var.copy_(var)
            bn.weight.copy_(torch.sqrt(var + bn.eps))
            bn.bias.copy_(m + biases[j])


def perception_from_onnx(path: str | Path, calibration: np.ndarray):
    """(PerceptionNet in eval mode, report) from ``path``; ``calibration``: uint8
    (N, H, W, 3) RGB images at the file's input size (a few hundred training images).
    ``report``: {'config', 'calibration_images', 'max_abs_diff' (steering, P(intersection),
    confidence), 'bottom_rows_equal' (share of columns whose row is the same)}."""
    import torch

    from multicam_drive.models.networks import normalize_images
    from multicam_drive.models.registry import build_from_config
    from multicam_drive.models.runtime import PerceptionRuntime

    path = Path(path)
    model, config = _load_onnx(path, 'perception')
    net = build_from_config(config)
    x = normalize_images(torch.from_numpy(np.ascontiguousarray(calibration)))
    _rebuild_folded(path, model, net, net.encoder, x)
    with torch.no_grad():
        bottom, steer, inter = net(x)
        prob = torch.softmax(bottom, dim=1)
        conf, rows = prob.max(dim=1)
    ref = PerceptionRuntime(path).infer(calibration)
    diff = max(float(np.abs(np.tanh(steer.numpy()) - ref.steering.ravel()).max()),
               float(np.abs(torch.sigmoid(inter).numpy() - ref.p_intersection.ravel()).max()),
               float(np.abs(conf.numpy() - ref.bottom_confidence.reshape(conf.shape)).max()))
    same = float((rows.numpy() == ref.bottom_rows.reshape(rows.shape)).mean())
    return net, {'config': config, 'calibration_images': int(len(calibration)),
                 'max_abs_diff': diff, 'bottom_rows_equal': same}


def mapnet_from_onnx(path: str | Path, calibration: np.ndarray):
    """(MapNet in eval mode, report) from a ``mapnet.onnx``; ``calibration``: uint8
    (N, S, S) 0/1 route maps (a few hundred training maps). ``report``: {'config',
    'calibration_maps', 'max_abs_diff' (command probabilities against ONNX Runtime),
    'commands_equal' (share of maps whose most likely command is the same)}."""
    import torch

    from multicam_drive.models.registry import build_from_config
    from multicam_drive.models.runtime import CommandRuntime

    path = Path(path)
    model, config = _load_onnx(path, 'mapnet')
    net = build_from_config(config)
    maps = np.ascontiguousarray(calibration, np.uint8)
    x = torch.from_numpy(maps).float()[:, None]
    _rebuild_folded(path, model, net, net.encoder, x)
    with torch.no_grad():
        prob = torch.softmax(net(x), dim=1).numpy()
    ref = CommandRuntime(path).infer(maps)
    return net, {'config': config, 'calibration_maps': int(len(maps)),
                 'max_abs_diff': float(np.abs(prob - ref).max()),
                 'commands_equal': float((prob.argmax(1) == ref.argmax(1)).mean())}
