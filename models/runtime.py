"""ONNX model inference for the nodes: numpy in, numpy out, no torch import.

``PerceptionRuntime`` runs the exported perception network (one model serves all three
cameras; a triple is one batch of 3), ``CommandRuntime`` runs MapNet, ``PolicyRuntime`` an
end-to-end baseline policy (``multicam_drive.models.export.export_e2e``). Each checks the file's
inputs and
outputs against the contract when it opens it and raises ``ModelFileError`` naming the file
and what was expected.

Each takes ``runtime`` (:data:`RUNTIMES`): ``onnxruntime`` (fp32, the reference the export
checks against), ``openvino`` (fp32, the same outputs within float rounding),
``openvino-bf16`` (OpenVINO computing in bfloat16 where the CPU has it: about 1.8x faster
per triple on an AVX512-BF16 CPU, outputs within the bounds docs/speed.md measures), or
``auto`` (:func:`resolve_runtime`). The ONNX file is the same for all of them.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from multicam_drive.models import COMMANDS, ROUTE_MAP_SIZE, default_weights_dir
from multicam_drive.models.errors import ModelFileError

__all__ = ['COMMANDS', 'RUNTIMES', 'CommandRuntime', 'ModelFileError', 'PerceptionOutput',
           'PerceptionRuntime', 'PolicyRuntime', 'default_weights_dir',
           'default_perception_path', 'default_mapnet_path', 'default_policy_path',
           'installed_runtimes', 'resolve_runtime']

RUNTIMES = ('onnxruntime', 'openvino', 'openvino-bf16')
RUNTIME_CHOICES = ('auto',) + RUNTIMES

PERCEPTION_OUTPUTS = ('bottom_rows', 'bottom_confidence', 'steering', 'p_intersection')
MAPNET_OUTPUTS = ('command_probs',)
POLICY_OUTPUTS = ('outputs',)


def default_perception_path() -> Path:
    """``perception.onnx`` in :func:`default_weights_dir`."""
    return default_weights_dir() / 'perception.onnx'


def default_mapnet_path() -> Path:
    """``mapnet.onnx`` in :func:`default_weights_dir`."""
    return default_weights_dir() / 'mapnet.onnx'


def default_policy_path(policy: str) -> Path:
    """``e2e_<policy>.onnx`` in :func:`default_weights_dir`."""
    return default_weights_dir() / f'e2e_{policy}.onnx'


@dataclass
class PerceptionOutput:
    """Per-image results of the perception network (N images of width W)."""

    bottom_rows: np.ndarray        # float32 (N, W): argmax row per column, input pixels
    bottom_confidence: np.ndarray  # float32 (N, W): max per-column softmax probability
    steering: np.ndarray           # float32 (N,): [-1, 1], positive = LEFT
    p_intersection: np.ndarray     # float32 (N,): [0, 1]


@lru_cache(maxsize=1)
def _openvino_core():
    """The process's one OpenVINO Core, or None where openvino is not installed."""
    # openvino_telemetry would post usage events to Google Analytics from every node that
    # reads an ONNX file (a thread calling urlopen): a robot does not phone home
    os.environ.setdefault('OPENVINO_TELEMETRY_OPTOUT', '1')
    try:
        import openvino
    except ImportError:
        return None
    return openvino.Core()


def _has_bf16(core) -> bool:
    try:
        return 'BF16' in core.get_property('CPU', 'OPTIMIZATION_CAPABILITIES')
    except Exception:  # noqa: BLE001 - a CPU plugin that cannot say: treat as no bf16
        return False


def installed_runtimes() -> tuple[str, ...]:
    """The runtimes this process can open (onnxruntime is a dependency of the package)."""
    core = _openvino_core()
    if core is None:
        return ('onnxruntime',)
    return RUNTIMES if _has_bf16(core) else ('onnxruntime', 'openvino')


def resolve_runtime(runtime: str) -> str:
    """``auto`` -> the fastest installed runtime on this CPU: ``openvino-bf16`` where
    OpenVINO is installed and the CPU computes bfloat16 (1.8x ONNX Runtime a triple here),
    else ``onnxruntime`` (OpenVINO fp32 is no faster than it on the CPUs measured, and
    ONNX Runtime is the reference). A named runtime is returned as is; one not installed
    raises ``ModelFileError``."""
    if runtime not in RUNTIME_CHOICES:
        raise ModelFileError(f'runtime {runtime!r}: expected one of '
                             f'{", ".join(RUNTIME_CHOICES)}')
    if runtime == 'onnxruntime':
        return runtime     # without importing openvino (30 MB more resident per process)
    have = installed_runtimes()
    if runtime == 'auto':
        return 'openvino-bf16' if 'openvino-bf16' in have else 'onnxruntime'
    if runtime not in have:
        why = ('openvino is not installed (pip install openvino)'
               if _openvino_core() is None else 'this CPU has no bfloat16 arithmetic')
        raise ModelFileError(f'runtime {runtime!r} is not available: {why}')
    return runtime


@dataclass(frozen=True)
class _Arg:
    """One input or output as ``onnxruntime.NodeArg`` describes it (what ``_check_io``
    reads), for a session that is not ONNX Runtime's."""

    name: str
    type: str
    shape: list


class _Meta:
    def __init__(self, props: dict):
        self.custom_metadata_map = props


_OV_TYPES = {'u8': 'tensor(uint8)', 'f32': 'tensor(float)', 'i64': 'tensor(int64)',
             'f16': 'tensor(float16)', 'i32': 'tensor(int32)'}


class _OpenVINOSession:
    """An OpenVINO compiled model behind ONNX Runtime's session interface (``get_inputs``,
    ``get_outputs``, ``get_modelmeta``, ``run``), so the contract checks and the
    ``infer`` methods are the same for both runtimes. One infer request, reused: the nodes
    infer from one thread."""

    def __init__(self, model, compiled):
        def arg(port):
            shape = [d.get_length() if d.is_static else 'batch'
                     for d in port.get_partial_shape()]
            et = port.get_element_type().get_type_name()
            return _Arg(port.get_any_name(), _OV_TYPES.get(et, f'tensor({et})'), shape)

        self._inputs = [arg(p) for p in model.inputs]
        self._outputs = [arg(p) for p in model.outputs]
        self._compiled = compiled
        self._request = compiled.create_infer_request()
        self._ports = {o.name: compiled.output(o.name) for o in self._outputs}
        props = {}
        if model.has_rt_info(['framework']):
            for k, v in model.get_rt_info(['framework']).astype(dict).items():
                props[k] = v.astype(str)
        self._meta = _Meta(props)
        self.precision = str(compiled.get_property('INFERENCE_PRECISION_HINT'))

    def get_inputs(self):
        return self._inputs

    def get_outputs(self):
        return self._outputs

    def get_modelmeta(self):
        return self._meta

    def run(self, names, feeds: dict):
        # share_inputs: the array is read in place (no copy); outputs are copied out of the
        # request's buffers, which the next call overwrites. Several inputs (a recurrent
        # policy's state) go by name.
        arg = list(feeds.values()) if len(feeds) == 1 else dict(feeds)
        res = self._request.infer(arg, share_inputs=True)
        return [res[self._ports[n]] for n in names]


def _open_session(path: str | Path, threads: int, what: str, runtime: str = 'onnxruntime'):
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f'{path}: no such file (expected the {what} ONNX model)')
    runtime = resolve_runtime(runtime)
    if runtime != 'onnxruntime':
        return _open_openvino(path, threads, what, runtime == 'openvino-bf16')
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = max(1, int(threads))
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), opts, providers=['CPUExecutionProvider'])
    except Exception as exc:  # onnxruntime raises its own exception types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelFileError(f'{path}: not a loadable ONNX model (expected the {what} '
                             f'model): {first}') from None


def _open_openvino(path: Path, threads: int, what: str, bf16: bool) -> _OpenVINOSession:
    core = _openvino_core()
    config = {'INFERENCE_NUM_THREADS': max(1, int(threads)), 'NUM_STREAMS': 1,
              'PERFORMANCE_HINT': 'LATENCY',
              # several inference processes share a few cores: pinned threads would fight
              'ENABLE_CPU_PINNING': False,
              # OpenVINO's own default is bf16 wherever the CPU has it: fp32 must be asked for
              'INFERENCE_PRECISION_HINT': 'bf16' if bf16 else 'f32'}
    try:
        model = core.read_model(str(path))
        compiled = core.compile_model(model, 'CPU', config)
    except Exception as exc:  # openvino raises RuntimeError with a multi-line report
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelFileError(f'{path}: not a loadable ONNX model (expected the {what} '
                             f'model): {first}') from None
    return _OpenVINOSession(model, compiled)


def _runtime_name(session) -> str:
    precision = getattr(session, 'precision', None)
    if precision is None:
        return 'onnxruntime'
    return 'openvino-bf16' if 'bf16' in precision or 'bfloat16' in precision else 'openvino'


def _check_io(session, path, in_name: str, in_rank: int, in_type: str,
              outputs: tuple[str, ...], state: tuple = ()) -> list:
    """Checks the inputs (``in_name``, then the recurrent ``state`` inputs (name, shape
    without the batch axis), float) and the outputs; returns ``in_name``'s shape."""
    ins = session.get_inputs()
    outs = [o.name for o in session.get_outputs()]
    expected = (f"input {in_name!r} {in_type} rank {in_rank}"
                + ''.join(f', {n!r} float [batch, {", ".join(map(str, sh))}]'
                          for n, sh in state) + f", outputs {list(outputs)}")
    state_ok = len(ins) == 1 + len(state) and all(
        i.name == n and i.type == 'tensor(float)' and list(i.shape[1:]) == list(sh)
        for i, (n, sh) in zip(ins[1:], state))
    if (not state_ok or ins[0].name != in_name or ins[0].type != in_type
            or len(ins[0].shape) != in_rank or sorted(outs) != sorted(outputs)):
        got = ', '.join(f'{i.name!r} {i.type} {i.shape}' for i in ins)
        raise ModelFileError(f'{path}: inputs/outputs do not match: expected {expected}; '
                             f'got inputs [{got}], outputs {outs}')
    return list(ins[0].shape)


def _metadata(session) -> dict:
    props = session.get_modelmeta().custom_metadata_map
    out = dict(props)
    for k in ('config', 'train_seeds', 'val_seeds', 'input_shape', 'cameras', 'metrics'):
        if k in out:
            try:
                out[k] = json.loads(out[k])
            except ValueError:
                pass
    return out


class PerceptionRuntime:
    """The perception ONNX model on ``runtime`` (CPU; ``self.runtime`` names the one opened).

    ``infer(images)`` takes uint8 (N, H, W, 3) RGB at the model size (``width``, ``height``,
    read from the file) and returns a ``PerceptionOutput``.
    """

    def __init__(self, path: str | Path | None = None, threads: int = 1,
                 runtime: str = 'onnxruntime'):
        self.path = Path(path) if path is not None else default_perception_path()
        self.session = _open_session(self.path, threads, 'perception', runtime)
        self.runtime = _runtime_name(self.session)
        shape = _check_io(self.session, self.path, 'images', 4, 'tensor(uint8)',
                          PERCEPTION_OUTPUTS)
        h, w, c = shape[1:]
        if not all(isinstance(v, int) for v in (h, w, c)) or c != 3:
            raise ModelFileError(f'{self.path}: input "images" shape {shape}: expected '
                                 '[batch, H, W, 3] with fixed H, W')
        self.height, self.width = int(h), int(w)
        self.metadata = _metadata(self.session)

    def infer(self, images: np.ndarray) -> PerceptionOutput:
        """Run a batch; a single (H, W, 3) image is treated as a batch of one."""
        images = np.asarray(images)
        if images.ndim == 3:
            images = images[None]
        if images.dtype != np.uint8 or images.shape[1:] != (self.height, self.width, 3):
            raise ValueError(f'images: expected uint8 (N, {self.height}, {self.width}, 3), '
                             f'got {images.dtype} {images.shape}')
        res = self.session.run(list(PERCEPTION_OUTPUTS),
                               {'images': np.ascontiguousarray(images)})
        return PerceptionOutput(*(np.asarray(r, dtype=np.float32) for r in res))


class CommandRuntime:
    """MapNet on ``runtime``: ``infer(route_maps uint8 (N, 50, 50) 0/1) -> (N, 3)``
    probabilities over ``COMMANDS``."""

    def __init__(self, path: str | Path | None = None, threads: int = 1,
                 runtime: str = 'onnxruntime'):
        self.path = Path(path) if path is not None else default_mapnet_path()
        self.session = _open_session(self.path, threads, 'MapNet', runtime)
        self.runtime = _runtime_name(self.session)
        shape = _check_io(self.session, self.path, 'route_map', 3, 'tensor(uint8)',
                          MAPNET_OUTPUTS)
        if shape[1:] != [ROUTE_MAP_SIZE, ROUTE_MAP_SIZE]:
            raise ModelFileError(f'{self.path}: input "route_map" shape {shape}: expected '
                                 f'[batch, {ROUTE_MAP_SIZE}, {ROUTE_MAP_SIZE}]')
        self.size = ROUTE_MAP_SIZE
        self.metadata = _metadata(self.session)

    def infer(self, route_maps: np.ndarray) -> np.ndarray:
        """Run a batch; a single (50, 50) map is treated as a batch of one. Nonzero = route."""
        maps = np.asarray(route_maps)
        if maps.ndim == 2:
            maps = maps[None]
        if maps.shape[1:] != (self.size, self.size):
            raise ValueError(f'route_maps: expected (N, {self.size}, {self.size}), '
                             f'got {maps.shape}')
        maps = np.ascontiguousarray(maps > 0, dtype=np.uint8)
        (probs,) = self.session.run(['command_probs'], {'route_map': maps})
        return np.asarray(probs, dtype=np.float32)


class PolicyRuntime:
    """An end-to-end policy ONNX model (``e2e_<policy>.onnx``) on ``runtime`` (CPU).

    ``policy`` and ``k`` come from the file's metadata and must match
    ``multicam_drive.core.e2e.SPECS`` (input ``image`` float32 (batch, *input_shape), output
    ``outputs`` (batch, 3, K)); ``expected_policy`` makes a file of another policy an error.
    ``run(x)`` takes one preprocessed frame (``multicam_drive.core.e2e.preprocess``, with or without
    the batch axis of 1) and returns float32 (3, K); ``run_batch(x)`` (N, 3, K).
    """

    def __init__(self, path: str | Path, threads: int = 1, expected_policy: str | None = None,
                 runtime: str = 'onnxruntime'):
        from multicam_drive.core.e2e import SPECS

        self.path = Path(path)
        what = f'e2e {expected_policy}' if expected_policy else 'e2e policy'
        self.session = _open_session(self.path, threads, what, runtime)
        self.runtime = _runtime_name(self.session)
        self.metadata = _metadata(self.session)
        policy = self.metadata.get('policy')
        if policy not in SPECS:
            raise ModelFileError(f'{self.path}: metadata policy {policy!r}, expected one of '
                                 f'{", ".join(SPECS)} (an e2e model from multicam-drive '
                                 'train-e2e)')
        if expected_policy is not None and policy != expected_policy:
            raise ModelFileError(f'{self.path}: holds policy {policy!r}, expected '
                                 f'{expected_policy!r}')
        spec = SPECS[policy]
        self.state_names = tuple(n for n, _ in spec.state)
        self.output_names = POLICY_OUTPUTS + spec.extra_outputs + tuple(
            f'{n}_out' for n in self.state_names)
        shape = _check_io(self.session, self.path, 'image', len(spec.input_shape) + 1,
                          'tensor(float)', self.output_names, spec.state)
        k = self.metadata.get('k')
        if list(shape[1:]) != list(spec.input_shape) or str(k) != str(spec.k):
            raise ModelFileError(f'{self.path}: input "image" {shape}, k {k!r}: expected '
                                 f'[batch, {", ".join(map(str, spec.input_shape))}], k '
                                 f'{spec.k} for policy {policy!r}')
        self.policy, self.k, self.spec = policy, spec.k, spec
        self.input_shape = spec.input_shape

    def run_batch(self, x: np.ndarray) -> np.ndarray:
        """float32 (N, *input_shape) -> (N, 3, K) raw outputs."""
        x = np.asarray(x, dtype=np.float32)
        if x.shape[1:] != self.input_shape:
            raise ValueError(f'image: expected float32 (N, *{self.input_shape}), '
                             f'got {x.shape}')
        feeds = {'image': np.ascontiguousarray(x), **self.zero_state(x.shape[0])}
        (out,) = self.session.run(list(POLICY_OUTPUTS), feeds)
        return np.asarray(out, dtype=np.float32)

    def run_all(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """float32 (N, *input_shape) -> every output (``outputs`` and the spec's
        ``extra_outputs``, e.g. ALVINN's ``expected``) by name."""
        x = self._batch(x)
        feeds = {'image': np.ascontiguousarray(x), **self.zero_state(x.shape[0])}
        res = self.session.run(list(self.output_names), feeds)
        return {n: np.asarray(r, dtype=np.float32) for n, r in zip(self.output_names, res)}

    def _batch(self, x: np.ndarray) -> np.ndarray:
        """float32 (N, *input_shape), one image given alone made a batch of one; ValueError
        naming the expected shape otherwise."""
        x = np.asarray(x, dtype=np.float32)
        if x.shape == self.input_shape:
            x = x[None]
        if x.shape[1:] != self.input_shape:
            raise ValueError(f'image: expected float32 (N, *{self.input_shape}), '
                             f'got {x.shape}')
        return x

    def zero_state(self, batch: int = 1) -> dict[str, np.ndarray]:
        """The recurrent policies' state with no past (a new episode): zeros."""
        return {n: np.zeros((batch, *shape), np.float32) for n, shape in self.spec.state}

    def run_state(self, x: np.ndarray, state: dict[str, np.ndarray]
                  ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """A recurrent policy's step: float32 (N, *input_shape) and its state (by input
        name, ``zero_state``) -> ((N, 3, K) outputs, the next state)."""
        x = self._batch(x)
        feeds = {'image': np.ascontiguousarray(x)}
        for n, shape in self.spec.state:
            s = np.asarray(state[n], dtype=np.float32)
            if s.shape != (x.shape[0], *shape):
                raise ValueError(f'{n}: expected float32 ({x.shape[0]}, *{shape}), '
                                 f'got {s.shape}')
            feeds[n] = np.ascontiguousarray(s)
        names = ['outputs'] + [f'{n}_out' for n in self.state_names]
        res = self.session.run(names, feeds)
        return (np.asarray(res[0], dtype=np.float32),
                {n: np.asarray(r, dtype=np.float32) for n, r in zip(self.state_names, res[1:])})

    def run(self, x: np.ndarray) -> np.ndarray:
        """One frame (*input_shape) or (1, *input_shape) -> (3, K)."""
        x = np.asarray(x, dtype=np.float32)
        if x.shape == self.input_shape:
            x = x[None]
        if x.shape[0] != 1:
            raise ValueError(f'image: expected one frame, got {x.shape}')
        return self.run_batch(x)[0]
