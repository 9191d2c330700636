"""`multicam-drive export`: trained checkpoints -> ONNX files for ONNX Runtime.

``perception.onnx``: input ``images`` uint8 (N, H, W, 3) RGB, outputs ``bottom_rows``,
``bottom_confidence`` (N, W), ``steering``, ``p_intersection`` (N,); normalisation, the NCHW
transpose, the argmax row, the confidence and the head activations are inside the graph.
``mapnet.onnx``: input ``route_map`` uint8 (N, 50, 50), output ``command_probs`` (N, 3).
Both have a dynamic batch axis and carry the training config and seeds as metadata. Each
export is checked against torch on random input (max abs difference printed).

End-to-end policies (``export_e2e``, called by ``multicam-drive train-e2e``): ``e2e_<name>.onnx``
with input ``image`` float32 (N, *multicam_drive.core.e2e.SPECS[name].input_shape), already
preprocessed by ``multicam_drive.core.e2e.preprocess``, output ``outputs`` float32 (N, 3, K) (raw:
one branch per route command), metadata ``policy``, ``k``, ``input_shape``, ``cameras``,
``config``, ``train_seeds``, ``val_seeds``, ``metrics``.
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from multicam_drive.models.errors import ModelFileError

OPSET = 17


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `multicam-drive export`."""
    parser.add_argument('--checkpoints', required=True,
                        help='folder with perception.pt and/or mapnet.pt (from train --out)')
    parser.add_argument('--out', default=None, help='output folder (default models/weights)')
    parser.add_argument('--only', choices=('perception', 'mapnet'), default=None,
                        help='export one of the two')
    parser.add_argument('--json', action='store_true', help='print the result as JSON')


def run(args: argparse.Namespace) -> int:
    """Entry point; a bad checkpoint gives one error line and exit status 2."""
    from multicam_drive.models import default_weights_dir

    out = Path(args.out) if args.out else default_weights_dir()
    ck = Path(args.checkpoints)
    kinds = [args.only] if args.only else ['perception', 'mapnet']
    result: dict = {}
    try:
        present = [k for k in kinds if (ck / f'{k}.pt').is_file()]
        if not present:
            raise ModelFileError(f'{ck}: none of {[f"{k}.pt" for k in kinds]} found '
                                 '(expected the --out folder of multicam-drive train)')
        out.mkdir(parents=True, exist_ok=True)
        for kind in present:
            result[kind] = export_checkpoint(ck / f'{kind}.pt', out / f'{kind}.onnx', kind)
    except ModelFileError as exc:
        print(f'multicam-drive export: error: {exc}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
    else:
        for kind, r in result.items():
            print(f'{kind}: {r["onnx"]} (max |onnx - torch| = {r["max_abs_diff"]:.2e})')
    return 0


def export_module(module, example, path: str | Path, input_name: str,
                  output_names: list[str], metadata: dict) -> None:
    """Export ``module`` (an ``*Export`` wrapper) to ONNX with a dynamic batch axis and
    string metadata."""
    import onnx
    import torch

    path = Path(path)
    dyn = {input_name: {0: 'batch'}, **{n: {0: 'batch'} for n in output_names}}
    tmp = path.with_name(path.name + '.tmp')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        torch.onnx.export(module, (example,), str(tmp), input_names=[input_name],
                          output_names=output_names, dynamic_axes=dyn, opset_version=OPSET,
                          dynamo=False, do_constant_folding=True)
    model = onnx.load(str(tmp))
    for k, v in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v if isinstance(v, str) else json.dumps(v)
    onnx.save(model, str(tmp))
    tmp.replace(path)


def export_checkpoint(ckpt_path: str | Path, onnx_path: str | Path, kind: str) -> dict:
    """Export one checkpoint; returns {'onnx', 'max_abs_diff', 'config'}."""
    import torch

    from multicam_drive.models.networks import MapNetExport, PerceptionExport
    from multicam_drive.models.registry import load_model
    from multicam_drive.models.runtime import CommandRuntime, PerceptionRuntime

    net, ckpt = load_model(ckpt_path, kind)
    meta = {'format': 'multicam_drive.onnx/1', 'kind': kind, 'config': ckpt['config'],
            'train_seeds': ckpt.get('train_seeds', []), 'val_seeds': ckpt.get('val_seeds', []),
            'stages': ckpt.get('stages', [])}
    gen = torch.Generator().manual_seed(0)
    if kind == 'perception':
        wrapper = PerceptionExport(net).eval()
        example = torch.randint(0, 256, (3, net.height, net.width, 3), dtype=torch.uint8,
                                generator=gen)
        export_module(wrapper, example, onnx_path, 'images',
                      ['bottom_rows', 'bottom_confidence', 'steering', 'p_intersection'], meta)
        with torch.no_grad():
            ref = [t.numpy() for t in wrapper(example)]
        o = PerceptionRuntime(onnx_path).infer(example.numpy())
        got = [o.bottom_rows, o.bottom_confidence, o.steering, o.p_intersection]
    else:
        wrapper = MapNetExport(net).eval()
        example = (torch.rand(3, net.size, net.size, generator=gen) < 0.2).to(torch.uint8)
        export_module(wrapper, example, onnx_path, 'route_map', ['command_probs'], meta)
        with torch.no_grad():
            ref = [wrapper(example).numpy()]
        got = [CommandRuntime(onnx_path).infer(example.numpy())]
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(ref, got))
    return {'onnx': str(onnx_path), 'max_abs_diff': diff, 'config': ckpt['config']}


E2E_FORMAT = 'multicam_drive.onnx/1'


def e2e_metadata(net, extra: dict | None = None) -> dict:
    """The e2e ONNX contract's metadata: ``policy``, ``k``, ``input_shape``, ``cameras``,
    ``config`` (+ ``extra``)."""
    from multicam_drive.core.e2e import spec

    sp = spec(net.policy)
    return {'format': E2E_FORMAT, 'kind': 'e2e', 'policy': sp.name, 'k': str(sp.k),
            'input_shape': list(sp.input_shape), 'cameras': list(sp.cameras),
            'config': net.config(), **(extra or {})}


def export_policy(net, path: str | Path, extra_metadata: dict | None = None,
                  seed: int = 0) -> float:
    """Export an e2e network (``multicam_drive.models.baselines``) to ONNX: input ``image`` float32
    (batch, *input_shape), output ``outputs`` float32 (batch, 3, K), ``e2e_metadata``.
    Returns max |onnx - torch| on a seeded random batch of 2."""
    import torch

    from multicam_drive.models.runtime import PolicyRuntime

    net = net.eval()
    gen = torch.Generator().manual_seed(seed)
    example = torch.rand(2, *net.input_shape, generator=gen) * 2 - 1
    # ALVINN exports its expectation head too (``export_module``, ``output_names``)
    module = net.export_module().eval() if hasattr(net, 'export_module') else net
    names = list(getattr(net, 'output_names', ('outputs',)))
    export_module(module, example, path, 'image', names, e2e_metadata(net, extra_metadata))
    with torch.no_grad():
        ref = module(example)
    ref = [r.numpy() for r in (ref if isinstance(ref, tuple) else (ref,))]
    got = PolicyRuntime(path).run_all(example.numpy())
    return max(float(np.max(np.abs(r - got[n]))) for r, n in zip(ref, names))


def export_e2e(ckpt_path: str | Path, onnx_path: str | Path) -> dict:
    """Export an e2e checkpoint (``multicam-drive train-e2e``); returns
    {'onnx', 'policy', 'max_abs_diff', 'config'}."""
    from multicam_drive.models.registry import load_model

    net, ckpt = load_model(ckpt_path, 'e2e')
    extra = {'train_seeds': ckpt.get('train_seeds', []), 'val_seeds': ckpt.get('val_seeds', []),
             'metrics': ckpt.get('metrics', {}), 'init': ckpt.get('init') or ''}
    diff = export_policy(net, onnx_path, extra)
    return {'onnx': str(onnx_path), 'policy': net.policy, 'max_abs_diff': diff,
            'config': ckpt['config']}


def export_random_policy(name: str, path: str | Path, seed: int = 0) -> Path:
    """A seeded, randomly initialised policy network exported to ``path`` (test fixtures)."""
    import torch

    from multicam_drive.models.baselines import build_policy

    torch.manual_seed(seed)
    export_policy(build_policy(name), path, {'random_init_seed': str(seed)})
    return Path(path)
