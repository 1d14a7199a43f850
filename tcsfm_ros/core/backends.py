"""Inference backends of the tracker's network forwards: ``torch``, ``onnxruntime``, ``openvino``.

:func:`network_runner` returns a callable with the network's own signature (``[B,3,H,W] ->
[B,1,H,W]`` sigmoid disparity for the depth network, ``[B,6,H,W] -> [B,6]`` pose vectors for
the egomotion network, float32 torch tensors on the CPU in and out), so the tracker and
:func:`~tcsfm_ros.core.coupling.iterative_egomotion` call it as they call the network. What is
exported is the network alone; the warp between the egomotion passes, the pose
parameterisation and the depth head's range stay in PyTorch, so the authors' half-pixel warp
needs no exporting and stays exact.

``torch`` is the network itself. ``onnxruntime`` and ``openvino`` export it to ONNX once
(:func:`export_onnx`, the TorchScript-based exporter, opset :data:`OPSET`, the batch dimension
dynamic, height and width the model's) and run it in float32 with the thread pools of
:class:`~tcsfm_ros.core.threads.ThreadSettings`, never spinning while they wait (ONNX Runtime:
``allow_spinning = 0`` on both pools; OpenVINO: no CPU pinning, accuracy mode, f32 precision).
Both are optional extras (``pip install 'tcsfm_ros[onnx]'`` or ``'tcsfm_ros[openvino]'``; the
exporter needs the ``onnx`` package, in both); an absent one raises :class:`BackendError`
naming the extra. They run on the CPU only, in float32.
"""

import copy
import importlib
import io
from typing import Callable, Dict, List, Tuple
import warnings

import torch
from torch import nn

from tcsfm_ros.core.threads import apply_torch_threads, ThreadSettings

#: The backends of ``inference.backend``.
BACKENDS = ('torch', 'onnxruntime', 'openvino')
#: ``auto``'s order: fastest first, as measured by ``tcsfm bench --sections backends`` on a
#: 2-core CPU (benchmarks/backends.md: openvino 1.30x / 2.03x torch, onnxruntime 1.07x / 1.79x).
AUTO_ORDER = ('openvino', 'onnxruntime')
#: backend -> (module it imports, the extra of setup.py that installs it).
EXTRAS = {'onnxruntime': ('onnxruntime', 'onnx'), 'openvino': ('openvino', 'openvino')}
#: The ONNX opset of the exported networks.
OPSET = 17
#: Input and output names of the exported networks.
NETWORK_IO = {'depth': ('image', 'sigma'), 'egomotion': ('stacked', 'xi')}


class BackendError(RuntimeError):
    """A backend cannot be used; the message names the backend and, if missing, its extra."""


def _import(module: str, backend: str):
    extra = EXTRAS[backend][1]
    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise BackendError(
            f"inference.backend: {backend} needs the optional extra '{extra}': "
            f"pip install 'tcsfm_ros[{extra}]' ({module} is not importable: {error})") from None


def require_backend(backend: str):
    """Return the runtime module of ``backend`` (and check the exporter is importable).

    Raises :class:`BackendError` for an unknown backend or an absent extra.
    """
    if backend not in BACKENDS:
        raise BackendError(f'inference.backend: {backend!r} is not one of {", ".join(BACKENDS)}')
    if backend == 'torch':
        return torch
    module = _import(EXTRAS[backend][0], backend)
    _import('onnx', backend)  # torch.onnx.export needs it
    return module


def available_backends() -> List[str]:
    """Return the backends whose extras are installed, ``torch`` first."""
    found = []
    for backend in BACKENDS:
        try:
            require_backend(backend)
        except BackendError:
            continue
        found.append(backend)
    return found


def export_onnx(network: nn.Module, example: torch.Tensor, kind: str) -> bytes:
    """Return the ONNX model (bytes) of ``network`` traced at ``example``'s size.

    Args:
        network: a depth or egomotion network (not changed: a float32 CPU copy is traced,
            in eval mode, in the contiguous memory format).
        example: ``[B,C,H,W]`` input; H and W are fixed in the graph, the batch is dynamic.
        kind: ``depth`` or ``egomotion`` (:data:`NETWORK_IO` names the input and output).

    """
    if kind not in NETWORK_IO:
        raise ValueError(f'kind must be one of {sorted(NETWORK_IO)}, got {kind!r}')
    _import('onnx', 'onnxruntime')
    input_name, output_name = NETWORK_IO[kind]
    traced = copy.deepcopy(network).to('cpu', torch.float32)
    traced = traced.to(memory_format=torch.contiguous_format).eval()
    example = example.detach().to('cpu', torch.float32).contiguous()
    buffer = io.BytesIO()
    with torch.no_grad():
        # One call first: the egomotion network's standardised weights are then cached, and
        # the trace records them as constants instead of re-standardising every call.
        traced(example)
    with torch.no_grad(), warnings.catch_warnings():
        # The shape checks in forward() are constants of a traced graph: expected.
        warnings.simplefilter('ignore')
        torch.onnx.export(traced, (example,), buffer, dynamo=False, opset_version=OPSET,
                          input_names=[input_name], output_names=[output_name],
                          dynamic_axes={input_name: {0: 'batch'}, output_name: {0: 'batch'}},
                          do_constant_folding=True)
    return buffer.getvalue()


def _as_array(x: torch.Tensor):
    if x.device.type != 'cpu':
        raise BackendError(f'the onnxruntime and openvino backends run on the CPU; the input '
                           f'is on {x.device}')
    return x.detach().to(torch.float32).contiguous().numpy()


class OnnxRuntimeNetwork:
    """A network forward in ONNX Runtime (CPU, float32, non-spinning pools)."""

    backend = 'onnxruntime'

    def __init__(self, model: bytes, threads: ThreadSettings):
        """Create the session of ``model`` (ONNX bytes) with ``threads``' pool sizes."""
        ort = require_backend('onnxruntime')
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads.intra_op
        options.inter_op_num_threads = threads.inter_op
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.add_session_config_entry('session.intra_op.allow_spinning', '0')
        options.add_session_config_entry('session.inter_op.allow_spinning', '0')
        self.session = ort.InferenceSession(model, options,
                                            providers=['CPUExecutionProvider'])
        self.input_name = self.session.get_inputs()[0].name
        self.version = ort.__version__

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Run the network on ``x`` ``[B,C,H,W]`` (float32 CPU); return a float32 CPU tensor."""
        return torch.from_numpy(self.session.run(None, {self.input_name: _as_array(x)})[0])

    def settings(self) -> Dict[str, object]:
        """Return the session's thread settings as ONNX Runtime reports them back."""
        options = self.session.get_session_options()
        return {'backend': self.backend, 'version': self.version,
                'intra_op': options.intra_op_num_threads,
                'inter_op': options.inter_op_num_threads,
                'intra_op_allow_spinning':
                    options.get_session_config_entry('session.intra_op.allow_spinning'),
                'inter_op_allow_spinning':
                    options.get_session_config_entry('session.inter_op.allow_spinning'),
                'precision': 'float32'}


class OpenVinoNetwork:
    """A network forward in OpenVINO (CPU plugin, f32, accuracy mode, no pinning).

    OpenVINO compiles for static shapes best: one compiled model per batch size seen.
    """

    backend = 'openvino'

    def __init__(self, model: bytes, threads: ThreadSettings):
        """Read ``model`` (ONNX bytes); compile it at the first call of each batch size."""
        ov = require_backend('openvino')
        self._core = ov.Core()
        self._model = model
        self._config = {'INFERENCE_NUM_THREADS': threads.intra_op, 'NUM_STREAMS': 1,
                        'ENABLE_CPU_PINNING': False, 'PERFORMANCE_HINT': 'LATENCY',
                        'INFERENCE_PRECISION_HINT': 'f32', 'EXECUTION_MODE_HINT': 'ACCURACY'}
        self._compiled = {}
        self.version = ov.__version__

    def _compiled_for(self, shape: Tuple[int, ...]):
        compiled = self._compiled.get(shape)
        if compiled is None:
            model = self._core.read_model(self._model)
            model.reshape(list(shape))
            compiled = self._core.compile_model(model, 'CPU', self._config)
            self._compiled[shape] = compiled
        return compiled

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Run the network on ``x`` ``[B,C,H,W]`` (float32 CPU); return a float32 CPU tensor."""
        array = _as_array(x)
        return torch.from_numpy(self._compiled_for(tuple(array.shape))(array)[0].copy())

    def settings(self) -> Dict[str, object]:
        """Return the compiled model's settings as OpenVINO reports them back."""
        compiled = next(iter(self._compiled.values()), None)
        if compiled is None:
            compiled = self._compiled_for((1,) + tuple(self._input_shape()[1:]))
        read = {name: compiled.get_property(name) for name in
                ('INFERENCE_NUM_THREADS', 'NUM_STREAMS', 'ENABLE_CPU_PINNING',
                 'EXECUTION_MODE_HINT')}
        return {'backend': self.backend, 'version': self.version,
                'intra_op': int(read['INFERENCE_NUM_THREADS']), 'inter_op': 1,
                'streams': int(read['NUM_STREAMS']),
                'cpu_pinning': bool(read['ENABLE_CPU_PINNING']),
                'execution_mode': str(read['EXECUTION_MODE_HINT']),
                'precision': str(compiled.get_property('INFERENCE_PRECISION_HINT'))}

    def _input_shape(self):
        shape = self._core.read_model(self._model).inputs[0].get_partial_shape()
        return [d.get_length() if d.is_static else 1 for d in shape]


def network_runner(network: nn.Module, backend: str, example: torch.Tensor, kind: str,
                   threads: ThreadSettings) -> Callable[[torch.Tensor], torch.Tensor]:
    """Return the forward of ``network`` on ``backend`` (the network itself for ``torch``).

    Args:
        network: the depth or egomotion network.
        backend: one of :data:`BACKENDS`.
        example: an input ``[B,C,H,W]`` of the size the tracker feeds (the model's input
            size; the exported graph fixes H and W, the batch stays dynamic).
        kind: ``depth`` or ``egomotion``.
        threads: pool sizes of the runtime's session (torch's own pools are set once at
            start-up by :func:`~tcsfm_ros.core.threads.apply_torch_threads`).

    """
    require_backend(backend)
    if backend == 'torch':
        return network
    model = export_onnx(network, example, kind)
    runner = OnnxRuntimeNetwork if backend == 'onnxruntime' else OpenVinoNetwork
    return runner(model, threads)


def runner_settings(runner, dtype=torch.float32) -> Dict[str, object]:
    """Return what runs a forward and with which threads (``torch``: torch's own pools).

    ``dtype`` is the precision a torch forward runs in (the tracker's ``inference.dtype``).
    """
    if hasattr(runner, 'settings'):
        return runner.settings()
    return {'backend': 'torch', 'version': torch.__version__,
            'intra_op': torch.get_num_threads(), 'inter_op': torch.get_num_interop_threads(),
            'precision': str(dtype).replace('torch.', '')}


def resolve_backend(backend: str, device, dtype) -> str:
    """Return the backend ``inference.backend`` names; ``auto`` becomes a concrete one.

    ``auto``: the first installed of :data:`AUTO_ORDER` on a CPU in float32, else torch.
    """
    if backend != 'auto':
        return backend
    if torch.device(device).type != 'cpu' or dtype != torch.float32:
        return 'torch'
    installed = available_backends()
    return next((b for b in AUTO_ORDER if b in installed), 'torch')


def tracker_forwards(inference, pft_on: bool, model, depth_network: nn.Module,
                     egomotion_network: nn.Module, device, dtype):
    """Return ``(depth forward, egomotion forward, what runs what)`` of a tracker.

    Args:
        inference: the config's ``inference`` section (``backend``, ``threads``,
            ``inter_op_threads``).
        pft_on: ``pft.mode`` is not ``off``: the depth network is fine-tuned by autograd, so
            it stays in torch; the egomotion passes after PFT run in the backend.
        model: the :class:`~tcsfm_ros.core.config.ModelConfig` (input size of the exports).
        depth_network: the tracker's depth network.
        egomotion_network: the tracker's egomotion network.
        device: the tracker's; another backend than torch needs the CPU.
        dtype: the tracker's; another backend than torch needs float32.

    A non-zero ``inference.threads`` also sizes torch's own pools
    (:func:`~tcsfm_ros.core.threads.apply_torch_threads`), so ``--set inference.threads=N``
    holds for ``tcsfm replay``, ``eval`` and ``bench`` as for the node. Raises
    :class:`BackendError` naming the setting at fault.
    """
    backend = resolve_backend(inference.backend, device, dtype)
    if backend != 'torch':
        if torch.device(device).type != 'cpu':
            raise BackendError(f'inference.backend: {backend} runs on the CPU; the tracker '
                               f'is on {device} (use inference.backend=torch there)')
        if dtype != torch.float32:
            raise BackendError(f'inference.backend: {backend} runs in float32; '
                               f'inference.dtype is {str(dtype).replace("torch.", "")}')
    threads = ThreadSettings.resolve(inference.threads, inference.inter_op_threads)
    if inference.threads:  # given explicitly: torch's pools too (vo_node sizes them always)
        apply_torch_threads(threads)
    height, width = model.image_height, model.image_width
    depth_backend = 'torch' if pft_on else backend
    depth = network_runner(depth_network, depth_backend, torch.zeros(1, 3, height, width),
                           'depth', threads)
    egomotion = network_runner(egomotion_network, backend, torch.zeros(2, 6, height, width),
                               'egomotion', threads)
    what = {'depth': runner_settings(depth, dtype),
            'egomotion': runner_settings(egomotion, dtype)}
    if pft_on and backend != 'torch':
        what['depth']['note'] = 'pft.mode is not off: the fine-tuned depth network runs in torch'
    return depth, egomotion, what


def describe_forwards(what: Dict[str, Dict[str, object]]) -> str:
    """Return one line: which backend runs each network, with its threads and waiting."""
    parts = []
    for name, info in what.items():
        spin = ''
        if 'intra_op_allow_spinning' in info:
            spin = ', spinning ' + ('off' if info['intra_op_allow_spinning'] == '0' else 'on')
        parts.append(f'{name} {info["backend"]} {info["version"]} ({info["intra_op"]} intra-op, '
                     f'{info["inter_op"]} inter-op threads{spin}, {info["precision"]})')
    return '; '.join(parts)
