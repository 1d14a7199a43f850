"""Checkpoints: our format (weights + embedded config) and the authors' ``best_model.pt``.

Our format is a ``torch.save``d dict of plain types and tensors only::

    {'format': 'tcsfm_ros.checkpoint', 'version': 1,
     'config': Config.to_dict(),
     'depth_state_dict': {...}, 'egomotion_state_dict': {...},   # CPU tensors
     'metadata': {...}}                                           # plain data

The authors' ``best_model.pt`` is a dict with ``epoch``, ``pose_state_dict``,
``depth_state_dict``, ``optimizer`` and ``best_val_loss``. It carries no usable config (theirs
lives in a separate pickle), so loading it takes a named preset; nothing is guessed. The
optimizer state is ignored.

Every file is read with ``torch.load(..., weights_only=True)`` (:func:`safe_load`): a file
holding pickled Python objects (classes, functions: anything but tensors and plain data) is
refused as such ("refused: holds pickled objects, which could run code"), never executed; a file
that is no complete pickle or torch archive is reported as truncated or corrupt. State dicts are
checked against networks freshly built from the config before they are returned, and every
failure is a :class:`CheckpointError` that names the file and what is wrong.
"""

from dataclasses import dataclass
import hashlib
import io
import math
import os
import pickle
import pickletools
import re
import time
from typing import Any, Dict, Optional, Tuple
import uuid
import zipfile

import torch
from torch import nn

from tcsfm_ros.core.config import Config, ModelConfig
from tcsfm_ros.core.networks.depth import DepthNetwork
from tcsfm_ros.core.networks.egomotion import EgomotionNetwork

FORMAT = 'tcsfm_ros.checkpoint'
VERSION = 1
# Named configs for the authors' checkpoints, which carry none (DESIGN.md §1).
AUTHORS_PRESETS = {
    'authors_kitti': Config.authors_kitti,
}
_MAX_LISTED = 5
# The ImageNet classifier of the ResNet18 encoder: kept in the module tree so torchvision-layout
# checkpoints load strictly, never used by forward(), so a shipped file may leave it out.
CLASSIFIER_KEY = re.compile(r'(^|\.)fc\.(weight|bias)$')


class CheckpointError(RuntimeError):
    """A checkpoint cannot be read, written or used; the message names the file."""


def sha256_of(path) -> str:
    """Return the hex SHA-256 of a file (``path``: str or Path), read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, 'rb') as stream:
        for block in iter(lambda: stream.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


def build_networks(model: ModelConfig) -> Tuple[DepthNetwork, EgomotionNetwork]:
    """Build freshly initialised ``(depth, egomotion)`` networks for a model config.

    This is the one factory for the networks: every caller that needs them from a config goes
    through here, so the architecture fields of :class:`ModelConfig` (``encoder_width``,
    ``egomotion_channels``, ``translation_scale``, ``rotation_scale``) mean the same everywhere.
    """
    depth = DepthNetwork(model.encoder_width)
    depth.initialise_output_depth(math.sqrt(model.min_depth * model.max_depth),
                                  model.min_depth, model.max_depth)
    egomotion = EgomotionNetwork(model.egomotion_channels,
                                 translation_scale=model.translation_scale,
                                 rotation_scale=model.rotation_scale)
    return depth, egomotion


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """A loaded checkpoint: config, validated CPU state dicts and plain metadata.

    Attributes:
        config: the embedded config (our format) or the preset's (the authors' format).
        depth_state_dict, egomotion_state_dict: float32 CPU tensors matching
            :func:`build_networks` for ``config.model`` (keys and shapes checked).
        metadata: plain data; always ``source_format`` (``'tcsfm'`` or ``'authors'``),
            ``preset`` (``None`` for our format) and ``path``, plus what the file recorded
            (ours: whatever the saver passed, ``saved_unix_time``, ``torch_version``, ``half``;
            the authors': ``epoch`` and ``best_val_loss``).

    """

    config: Config
    depth_state_dict: Dict[str, torch.Tensor]
    egomotion_state_dict: Dict[str, torch.Tensor]
    metadata: Dict[str, Any]

    @property
    def run_config(self) -> Config:
        """Return the config a tracker runs this checkpoint with (vo_node's and replay's base).

        The authors' format: the whole preset (their pipeline, :meth:`Config.authors_kitti`).
        Ours: the embedded ``model`` and ``loss``, :meth:`Config.run_defaults` elsewhere (the
        embedded sections say how the model was trained, not how a robot runs it).
        """
        if self.metadata.get('source_format') == 'authors':
            return self.config
        return Config.run_defaults(self.config.model, self.config.loss)

    def networks(self, device='cpu') -> Tuple[DepthNetwork, EgomotionNetwork]:
        """Return ``(depth, egomotion)`` with the weights loaded strictly, on device, in eval()."""
        depth, egomotion = build_networks(self.config.model)
        depth.load_state_dict(self.depth_state_dict, strict=True)
        egomotion.load_state_dict(self.egomotion_state_dict, strict=True)
        return depth.to(device).eval(), egomotion.to(device).eval()


def save_checkpoint(path, config: Config, depth_network: nn.Module,
                    egomotion_network: nn.Module, metadata: Optional[Dict[str, Any]] = None,
                    half: bool = False, drop_classifier: bool = False) -> None:
    """Write networks and config to ``path`` in our format, atomically.

    Args:
        path: destination file; its folder must exist. An existing file is replaced only once
            the new one is completely written (temp file in the same folder + ``os.replace``).
        config: the config the networks were built from (embedded in the file).
        depth_network: the depth network; DataParallel / DDP / torch.compile wrappers are
            unwrapped, and its state dict must match ``config.model``.
        egomotion_network: the egomotion network, likewise.
        metadata: plain data only (None, bool, int, float, str, lists/tuples, dicts with str
            keys), e.g. step, command line, provenance.
        half: store floating-point tensors as float16 (half the size; loading casts back to
            float32).
        drop_classifier: leave out the encoder's unused ImageNet classifier (``...fc.weight``,
            ``...fc.bias``); recorded as ``metadata['classifier'] = 'dropped'`` and filled
            with zeros on loading, since no forward pass reads it.

    """
    path = os.fspath(path)
    metadata = dict(metadata or {})
    _check_plain(path, metadata, 'metadata')
    depth_state = _cpu_state_dict(depth_network, half)
    egomotion_state = _cpu_state_dict(egomotion_network, half)
    _validate(path, config, depth_state, egomotion_state)
    if drop_classifier:
        depth_state = {k: v for k, v in depth_state.items() if not CLASSIFIER_KEY.search(k)}
        metadata['classifier'] = 'dropped'
    metadata['saved_unix_time'] = time.time()
    metadata['torch_version'] = str(torch.__version__)  # TorchVersion: refused by weights_only
    metadata['half'] = bool(half)
    payload = {'format': FORMAT, 'version': VERSION, 'config': config.to_dict(),
               'depth_state_dict': depth_state, 'egomotion_state_dict': egomotion_state,
               'metadata': metadata}
    try:
        save_atomically(payload, path)
    except OSError as error:
        raise CheckpointError(f'{path}: cannot write checkpoint: {error}') from error


def save_atomically(payload: dict, path) -> None:
    """``torch.save`` ``payload`` to ``path`` via a temp file in the same folder + ``os.replace``.

    A crash or an interrupt never leaves a truncated file at ``path``; the temp file is removed
    on any failure, and the error propagates.
    """
    folder = os.path.dirname(os.path.abspath(path))
    temp = os.path.join(folder, f'.{os.path.basename(path)}.{uuid.uuid4().hex}.tmp')
    try:
        with open(temp, 'xb') as handle:
            torch.save(payload, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp, path)
    finally:
        if os.path.exists(temp):
            os.remove(temp)


def load_checkpoint(path, preset: Optional[str] = None) -> Checkpoint:
    """Read a checkpoint in our format or the authors' ``best_model.pt`` format.

    Args:
        path: the file.
        preset: config for the authors' format, which carries none; one of
            ``AUTHORS_PRESETS`` (``'authors_kitti'``). Ignored for our format, whose embedded
            config is authoritative.

    Returns:
        The :class:`Checkpoint`, state dicts validated against the config's networks.

    Raises:
        CheckpointError: naming the file and the problem (missing, empty, corrupt, unsafe,
            unknown format, bad config, missing preset, mismatching weights).

    """
    path = os.fspath(path)
    data = _read(path)
    if not isinstance(data, dict):
        raise CheckpointError(f'{path}: not a checkpoint: the file holds a '
                              f'{type(data).__name__}, expected a dict')
    if 'format' in data:
        config, depth_state, egomotion_state, metadata = _from_ours(path, data)
        egomotion_name = 'egomotion_state_dict'
    elif 'depth_state_dict' in data and 'pose_state_dict' in data:
        config, depth_state, egomotion_state, metadata = _from_authors(path, data, preset)
        egomotion_name = 'pose_state_dict'
    else:
        keys = ', '.join(repr(k) for k in list(data)[:10])
        raise CheckpointError(
            f"{path}: neither a tcsfm_ros checkpoint (no 'format' key) nor the authors' "
            f"best_model.pt (no 'depth_state_dict' + 'pose_state_dict'); top-level keys: "
            f'[{keys}]')
    depth_state = _as_float32(path, 'depth_state_dict', depth_state)
    egomotion_state = _as_float32(path, egomotion_name, egomotion_state)
    expected = tuple(network.state_dict() for network in build_networks(config.model))
    if metadata.get('classifier') == 'dropped':
        depth_state = _with_zero_classifier(expected[0], depth_state)
    _validate(path, config, depth_state, egomotion_state, egomotion_name, expected)
    metadata['path'] = path
    return Checkpoint(config, depth_state, egomotion_state, metadata)


def _read(path: str):
    if not os.path.exists(path):
        raise CheckpointError(f'{path}: checkpoint file does not exist')
    if os.path.isdir(path):
        raise CheckpointError(f'{path}: is a directory, not a checkpoint file')
    if os.path.getsize(path) == 0:
        raise CheckpointError(f'{path}: checkpoint file is empty (0 bytes)')
    return safe_load(path)


def safe_load(path, kind: str = 'torch checkpoint'):
    """Return ``torch.load(path, weights_only=True)`` on the CPU; every failure is named.

    Args:
        path: the file (a torch zip archive or a legacy pickle).
        kind: what the file should be, for the message (``'training state'`` ...).

    Raises:
        CheckpointError: naming the file: "refused: holds pickled objects, which could run
            code" (with the global or pickle opcode) when the safe loader refused objects other
            than tensors and plain data; "truncated or corrupt" otherwise. Nothing in the file
            is ever executed (the refusal is read from torch's message, or from a static
            ``pickletools`` scan of the pickle stream, which runs no code).

    """
    path = os.fspath(path)
    try:
        return torch.load(path, map_location='cpu', weights_only=True)
    except Exception as error:  # torch raises many types for corrupt files; map them all.
        message = str(error)
        refused = re.search(r'unsupported global:?\s+GLOBAL\s+(\S+)', message, re.IGNORECASE)
        pickled = (f'global {refused.group(1)}' if refused
                   else _pickled_object(path) if isinstance(error, pickle.UnpicklingError)
                   else None)
        if pickled:
            raise CheckpointError(
                f'{path}: refused: holds pickled objects, which could run code ({pickled}); '
                f'refused for safety by torch.load(weights_only=True), which reads only tensors '
                f'and plain data, so no non-tensor Python objects were unpickled') from None
        detail = re.search(r'WeightsUnpickler error:\s*([^\n]+)', message)
        detail = detail.group(1) if detail else (message.strip().splitlines() or [''])[0]
        raise CheckpointError(f'{path}: not a readable {kind} (truncated or corrupt): '
                              f'{type(error).__name__}: {detail}') from None


# Pickle opcodes that import a global or build an object (what can run code when unpickled).
_OBJECT_OPCODES = {'GLOBAL', 'STACK_GLOBAL', 'INST', 'OBJ', 'NEWOBJ', 'NEWOBJ_EX', 'REDUCE',
                   'BUILD', 'EXT1', 'EXT2', 'EXT4'}
_MEMO_OPCODES = {'MEMOIZE', 'PUT', 'BINPUT', 'LONG_BINPUT'}


def _pickled_object(path: str) -> Optional[str]:
    """Return the first object-building item of the file's (first) pickle, statically.

    Reads ``data.pkl`` of a torch zip archive, else the file itself, with
    ``pickletools.genops`` (a parser: nothing is imported or run). Returns e.g.
    ``'global posix.system'`` or ``'pickle opcode REDUCE'``; None when the stream is no
    complete pickle (truncated or corrupt) or builds no object.
    """
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as archive:
                names = [n for n in archive.namelist() if n.rsplit('/', 1)[-1] == 'data.pkl']
                if not names:
                    return None
                data = archive.read(names[0])
        else:
            with open(path, 'rb') as handle:
                data = handle.read()
        found, strings = None, []
        for opcode, arg, _ in pickletools.genops(io.BytesIO(data)):
            if found is None and opcode.name in ('GLOBAL', 'INST'):
                found = 'global ' + str(arg).replace(' ', '.')
            elif found is None and opcode.name == 'STACK_GLOBAL' and len(strings) == 2:
                found = f'global {strings[0]}.{strings[1]}'
            elif found is None and opcode.name in _OBJECT_OPCODES:
                found = f'pickle opcode {opcode.name}'
            if opcode.name not in _MEMO_OPCODES:  # memo writes sit between the two names
                strings = (strings + [arg])[-2:] if isinstance(arg, str) else []
        return found  # genops raised on a truncated or malformed stream
    except Exception:  # noqa: B902 (any parse failure means: not a complete pickle)
        return None


def _from_ours(path: str, data: dict):
    if data['format'] != FORMAT:
        raise CheckpointError(f'{path}: unknown checkpoint format {data["format"]!r} '
                              f'(expected {FORMAT!r})')
    if data.get('version') != VERSION:
        raise CheckpointError(f'{path}: unsupported {FORMAT} version {data.get("version")!r} '
                              f'(this build reads version {VERSION})')
    for key in ('config', 'depth_state_dict', 'egomotion_state_dict'):
        if not isinstance(data.get(key), dict):
            raise CheckpointError(f'{path}: {FORMAT} file lacks a {key!r} dict')
    try:
        config = Config.from_dict(data['config'])
    except (ValueError, TypeError) as error:  # ConfigError is a ValueError
        raise CheckpointError(f'{path}: embedded config is invalid: {error}') from error
    metadata = data.get('metadata') or {}
    if not isinstance(metadata, dict):
        raise CheckpointError(f'{path}: metadata must be a dict, got {type(metadata).__name__}')
    metadata = dict(metadata, source_format='tcsfm', preset=None)
    return config, data['depth_state_dict'], data['egomotion_state_dict'], metadata


def _from_authors(path: str, data: dict, preset: Optional[str]):
    valid = sorted(AUTHORS_PRESETS)
    if preset is None:
        raise CheckpointError(
            f"{path}: the authors' checkpoint (best_model.pt format) carries no usable config; "
            f'pass preset= one of {valid}')
    if preset not in AUTHORS_PRESETS:
        raise CheckpointError(f"{path}: unknown preset {preset!r} for the authors' checkpoint "
                              f'(which carries no usable config); valid presets: {valid}')
    metadata = {'source_format': 'authors', 'preset': preset}
    for key in ('epoch', 'best_val_loss'):
        value = data.get(key)
        if isinstance(value, torch.Tensor) and value.numel() == 1:
            value = value.item()
        if isinstance(value, (int, float)):
            metadata[key] = value
    for key in ('depth_state_dict', 'pose_state_dict'):
        if not isinstance(data[key], dict):
            raise CheckpointError(f'{path}: {key} is a {type(data[key]).__name__}, not a dict')
    return (AUTHORS_PRESETS[preset](), data['depth_state_dict'], data['pose_state_dict'],
            metadata)


def _with_zero_classifier(expected_depth_state: dict,
                          depth_state: dict) -> Dict[str, torch.Tensor]:
    """Add zero tensors for the classifier keys a file left out (never read by forward)."""
    filled = dict(depth_state)
    for key, tensor in expected_depth_state.items():
        if CLASSIFIER_KEY.search(key) and key not in filled:
            filled[key] = torch.zeros_like(tensor)
    return filled


def _unwrap(network: nn.Module) -> nn.Module:
    if isinstance(network, (nn.DataParallel, nn.parallel.DistributedDataParallel)):
        network = network.module
    return getattr(network, '_orig_mod', network)  # torch.compile wrapper


def _cpu_state_dict(network: nn.Module, half: bool) -> Dict[str, torch.Tensor]:
    out = {}
    for key, tensor in _unwrap(network).state_dict().items():
        tensor = tensor.detach().cpu()
        if half and tensor.is_floating_point():
            tensor = tensor.half()
        out[key] = tensor
    return out


def _as_float32(path: str, name: str, state: dict) -> Dict[str, torch.Tensor]:
    out = {}
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f'{path}: {name}[{key!r}] is a {type(value).__name__}, '
                                  f'not a tensor')
        out[key] = value.float() if value.dtype == torch.float16 else value
    return out


def _validate(path: str, config: Config, depth_state: dict, egomotion_state: dict,
              egomotion_name: str = 'egomotion_state_dict', expected=None) -> None:
    """Check keys and shapes against networks built from ``config.model``.

    ``expected``: their ``(depth, egomotion)`` state dicts when the caller built them already.
    """
    if expected is None:
        expected = tuple(network.state_dict() for network in build_networks(config.model))
    for name, expected_state, state in (('depth_state_dict', expected[0], depth_state),
                                        (egomotion_name, expected[1], egomotion_state)):
        problems = []
        for key, tensor in expected_state.items():
            if key not in state:
                problems.append(f'missing {key!r} (expected {list(tensor.shape)})')
            elif tuple(state[key].shape) != tuple(tensor.shape):
                problems.append(f'{key!r} expected {list(tensor.shape)}, found '
                                f'{list(state[key].shape)}')
        problems += [f'unexpected {key!r} (found {list(state[key].shape)})'
                     for key in state if key not in expected_state]
        if problems:
            model = config.model
            listed = '; '.join(problems[:_MAX_LISTED])
            more = len(problems) - _MAX_LISTED
            more = f'; ... and {more} more' if more > 0 else ''
            raise CheckpointError(
                f'{path}: {name} does not match the network built from the config '
                f'(model.encoder_width={model.encoder_width}, '
                f'model.egomotion_channels={list(model.egomotion_channels)}): '
                f'{len(problems)} problem(s): {listed}{more}')


def _check_plain(path: str, value, where: str) -> None:
    """Refuse metadata that ``weights_only`` loading would reject (anything but plain data).

    Types are checked exactly: subclasses (``np.float64``, str enums, ``TorchVersion``) pickle
    as their own class, which ``weights_only`` refuses.
    """
    if value is None or type(value) in (bool, int, float, str):
        return
    if type(value) in (list, tuple):
        for index, item in enumerate(value):
            _check_plain(path, item, f'{where}[{index}]')
        return
    if type(value) is dict:
        for key, item in value.items():
            if type(key) is not str:
                raise CheckpointError(f'{path}: {where} keys must be str, got {key!r}')
            _check_plain(path, item, f'{where}.{key}')
        return
    raise CheckpointError(f'{path}: {where} is a {type(value).__name__}; metadata may hold '
                          f'only None, bool, int, float, str, lists and str-keyed dicts')
