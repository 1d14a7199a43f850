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

:func:`tracker_forwards` keeps what it exports and compiles in the on-disk cache of
``inference.cache_dir`` (:mod:`tcsfm_ros.core.backend_cache`): a start with a warm cache reads
the compiled model (openvino) or the ONNX graph (onnxruntime) instead of exporting and
compiling, and does not import the exporter. What a runner holds is built when it is made
(each network at the input shape the tracker feeds); reading its settings never compiles.
"""

import copy
import importlib
import importlib.util
import io
import time
from typing import Callable, Dict, List, Optional, Tuple
import warnings

import torch
from torch import nn

from tcsfm_ros.core.backend_cache import (BackendCache, cache_root, cpu_identity, entry_key,
                                          network_fingerprint, REBUILT)
from tcsfm_ros.core.threads import ThreadSettings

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
    _exporter_installed(backend)
    return module


def _exporter_installed(backend: str) -> None:
    """Raise :class:`BackendError` unless ``onnx`` (torch.onnx.export needs it) is installed.

    Found, not imported (a second): a start with a warm cache does not export.
    """
    try:
        found = importlib.util.find_spec('onnx') is not None
    except (ImportError, ValueError):  # ValueError: a module in sys.modules without a spec
        found = False
    if not found:
        _import('onnx', backend)  # raises, naming the extra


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

    OpenVINO compiles for static shapes best: one compiled model per batch size.
    :meth:`prepare` compiles one (or, given a cache, imports it from there); a call with a
    batch size not prepared compiles it then.
    """

    backend = 'openvino'

    def __init__(self, model, threads: ThreadSettings, cache: Optional[BackendCache] = None,
                 onnx_key: str = '', label: str = 'network'):
        """Hold ``model`` (ONNX bytes, or a callable that returns them when first needed).

        With ``cache`` (and ``onnx_key``, the key of the ONNX graph's entry), :meth:`prepare`
        reads and writes the compiled model there; ``label`` names it in the cache's lines.
        """
        ov = require_backend('openvino')
        self._core = ov.Core()
        self._source = model
        self._config = {'INFERENCE_NUM_THREADS': threads.intra_op, 'NUM_STREAMS': 1,
                        'ENABLE_CPU_PINNING': False, 'PERFORMANCE_HINT': 'LATENCY',
                        'INFERENCE_PRECISION_HINT': 'f32', 'EXECUTION_MODE_HINT': 'ACCURACY'}
        self._compiled = {}
        self._cache, self._onnx_key, self._label = cache, onnx_key, label
        self.version = ov.__version__

    def _model(self) -> bytes:
        if callable(self._source):
            self._source = self._source()
        return self._source

    def _compile(self, shape: Tuple[int, ...]):
        model = self._core.read_model(self._model())
        model.reshape(list(shape))
        return self._core.compile_model(model, 'CPU', self._config)

    def compiled_fields(self, shape: Tuple[int, ...]) -> Dict[str, object]:
        """Return what the compiled model of ``shape`` depends on (its cache entry's key)."""
        return {'entry': 'openvino', 'onnx': self._onnx_key, 'version': self.version,
                'shape': list(shape), 'config': {k: str(v) for k, v in self._config.items()},
                'cpu': cpu_identity()}

    def prepare(self, shape: Tuple[int, ...]) -> str:
        """Compile the model for input ``shape`` (or import it from the cache).

        Returns the cache's answer: ``hit``, ``miss`` or ``rebuilt`` (``off``: no cache).
        """
        shape = tuple(shape)
        if self._cache is None:
            self._compiled[shape] = self._compile(shape)
            return 'off'
        fields = self.compiled_fields(shape)
        files, status = self._cache.load(fields, f'compiled OpenVINO model of the {self._label}')
        if files is not None:
            try:
                self._compiled[shape] = self._core.import_model(
                    io.BytesIO(files['compiled']), 'CPU', self._config)
                return status
            except Exception as error:  # checked, yet refused by OpenVINO: rebuild it
                self._cache.reject(f'compiled OpenVINO model of the {self._label}',
                                   self._cache.folder(fields),
                                   f'refused by OpenVINO {self.version} ({error})')
                status = REBUILT
        compiled = self._compile(shape)
        blob = io.BytesIO()
        compiled.export_model(blob)
        self._cache.store(fields, {'compiled': blob.getvalue()})
        self._compiled[shape] = compiled
        return status

    def _compiled_for(self, shape: Tuple[int, ...]):
        compiled = self._compiled.get(shape)
        if compiled is None:
            compiled = self._compiled[shape] = self._compile(shape)
        return compiled

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Run the network on ``x`` ``[B,C,H,W]`` (float32 CPU); return a float32 CPU tensor."""
        array = _as_array(x)
        return torch.from_numpy(self._compiled_for(tuple(array.shape))(array)[0].copy())

    def settings(self) -> Dict[str, object]:
        """Return the compiled model's settings as OpenVINO reports them back.

        Before anything is compiled, the settings requested (``compiled``: False); this never
        compiles.
        """
        compiled = next(iter(self._compiled.values()), None)
        if compiled is None:
            config = self._config
            return {'backend': self.backend, 'version': self.version,
                    'intra_op': int(config['INFERENCE_NUM_THREADS']), 'inter_op': 1,
                    'streams': int(config['NUM_STREAMS']),
                    'cpu_pinning': bool(config['ENABLE_CPU_PINNING']),
                    'execution_mode': str(config['EXECUTION_MODE_HINT']),
                    'precision': str(config['INFERENCE_PRECISION_HINT']), 'compiled': False}
        read = {name: compiled.get_property(name) for name in
                ('INFERENCE_NUM_THREADS', 'NUM_STREAMS', 'ENABLE_CPU_PINNING',
                 'EXECUTION_MODE_HINT')}
        return {'backend': self.backend, 'version': self.version,
                'intra_op': int(read['INFERENCE_NUM_THREADS']), 'inter_op': 1,
                'streams': int(read['NUM_STREAMS']),
                'cpu_pinning': bool(read['ENABLE_CPU_PINNING']),
                'execution_mode': str(read['EXECUTION_MODE_HINT']),
                'precision': str(compiled.get_property('INFERENCE_PRECISION_HINT'))}


def onnx_fields(network: nn.Module, example: torch.Tensor, kind: str) -> Dict[str, object]:
    """Return what the ONNX graph of ``network`` depends on (its cache entry's key).

    The fingerprint of the weights exported (the network's as given: the tracker's own),
    the kind, the input's channels, height and width (the batch is dynamic), the dtype,
    the opset and torch's version.
    """
    return {'entry': 'onnx', 'kind': kind, 'network': network_fingerprint(network),
            'input': list(example.shape[1:]), 'dtype': 'float32', 'opset': OPSET,
            'torch': torch.__version__}


def onnx_graph(network: nn.Module, example: torch.Tensor, kind: str,
               cache: Optional[BackendCache] = None, fields=None) -> Tuple[bytes, str]:
    """Return ``(the ONNX graph of network, the cache's answer)``: read it or export it.

    The answer: ``hit``, ``miss`` (exported and stored), ``rebuilt`` (an entry that could not
    be trusted, exported again) or ``off`` (no cache: exported). ``fields``: the entry's
    :func:`onnx_fields`, when already computed.
    """
    if cache is None:
        return export_onnx(network, example, kind), 'off'
    fields = fields or onnx_fields(network, example, kind)
    files, status = cache.load(fields, f'ONNX graph of the {kind} network')
    if files is not None:
        return files['model.onnx'], status
    model = export_onnx(network, example, kind)
    cache.store(fields, {'model.onnx': model})
    return model, status


def network_runner(network: nn.Module, backend: str, example: torch.Tensor, kind: str,
                   threads: ThreadSettings, cache: Optional[BackendCache] = None
                   ) -> Callable[[torch.Tensor], torch.Tensor]:
    """Return the forward of ``network`` on ``backend`` (the network itself for ``torch``).

    Args:
        network: the depth or egomotion network.
        backend: one of :data:`BACKENDS`.
        example: an input ``[B,C,H,W]`` of the size the tracker feeds (the model's input
            size; the exported graph fixes H and W, the batch stays dynamic; openvino
            compiles for this shape now).
        kind: ``depth`` or ``egomotion``.
        threads: pool sizes of the runtime's session (torch's own pools are set once at
            start-up by :func:`~tcsfm_ros.core.threads.apply_torch_threads`).
        cache: where the ONNX graph and the compiled model are read from and written to
            (None: exported and compiled afresh). The runner's ``cache`` attribute says what
            each lookup found (``{'onnx': ..., 'openvino': ...}``).

    """
    require_backend(backend)
    if backend == 'torch':
        return network
    if backend == 'onnxruntime':
        model, status = onnx_graph(network, example, kind, cache)
        runner = OnnxRuntimeNetwork(model, threads)
        runner.cache = {'onnx': status}
        return runner
    fields = onnx_fields(network, example, kind) if cache is not None else None
    found = {}

    def graph() -> bytes:  # read (or exported) only when something has to be compiled
        model, found['onnx'] = onnx_graph(network, example, kind, cache, fields)
        return model
    runner = OpenVinoNetwork(graph, threads, cache, entry_key(fields) if fields else '',
                             f'{kind} network')
    compiled = runner.prepare(tuple(example.shape))
    runner.cache = {'onnx': found.get('onnx', 'not read'), 'openvino': compiled}
    return runner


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

    ``inference.threads`` sizes the runtimes' own sessions; torch's process-wide pools are
    left as they are: the process's entry point sizes them once
    (:func:`~tcsfm_ros.core.threads.apply_torch_threads`: ``vo_node``, and the ``tcsfm``
    commands whose ``--set`` names ``inference.threads``). The exported and
    compiled networks are read from and written to the cache of ``inference.cache_dir``
    (:mod:`~tcsfm_ros.core.backend_cache`); each network's entry of ``what runs what`` says
    what the cache found (``cache``) and how long its runner took to make (``build_s``).
    Raises :class:`BackendError` naming the setting at fault.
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
    root = cache_root(inference.cache_dir) if backend != 'torch' else None
    cache = BackendCache(root) if root is not None else None
    height, width = model.image_height, model.image_width
    backends = {'depth': 'torch' if pft_on else backend, 'egomotion': backend}
    examples = {'depth': torch.zeros(1, 3, height, width),
                'egomotion': torch.zeros(2, 6, height, width)}
    networks = {'depth': depth_network, 'egomotion': egomotion_network}
    runners, what = {}, {}
    for kind in ('depth', 'egomotion'):
        start = time.perf_counter()
        runners[kind] = network_runner(networks[kind], backends[kind], examples[kind], kind,
                                       threads, cache)
        what[kind] = runner_settings(runners[kind], dtype)
        if hasattr(runners[kind], 'cache'):
            what[kind]['cache'] = dict(runners[kind].cache, dir=str(root) if root else 'off')
        what[kind]['build_s'] = time.perf_counter() - start
    if pft_on and backend != 'torch':
        what['depth']['note'] = 'pft.mode is not off: the fine-tuned depth network runs in torch'
    return runners['depth'], runners['egomotion'], what


def cache_summary(info: Dict[str, object]) -> str:
    """Return what the cache found for one network (``''`` for torch), e.g. ``openvino hit``.

    ``off`` where no cache is used; a lookup that was not needed (the ONNX graph behind a
    compiled model read from the cache) is left out.
    """
    cache = info.get('cache')
    if not cache:
        return ''
    found = {k: v for k, v in cache.items() if k != 'dir' and v != 'not read'}
    if all(v == 'off' for v in found.values()):
        return 'off'
    return ', '.join(f'{k} {v}' for k, v in found.items())


def describe_forwards(what: Dict[str, Dict[str, object]]) -> str:
    """Return one line: which backend runs each network, with its threads, waiting and cache."""
    parts = []
    for name, info in what.items():
        spin = ''
        if 'intra_op_allow_spinning' in info:
            spin = ', spinning ' + ('off' if info['intra_op_allow_spinning'] == '0' else 'on')
        cache = cache_summary(info)
        cache = f', cache: {cache}' if cache else ''
        parts.append(f'{name} {info["backend"]} {info["version"]} ({info["intra_op"]} intra-op, '
                     f'{info["inter_op"]} inter-op threads{spin}, {info["precision"]}{cache})')
    return '; '.join(parts)
