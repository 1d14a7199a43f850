"""The on-disk cache of the exported and compiled networks of ``inference.backend`` (issue 32).

Without it, ``inference.backend: auto | onnxruntime | openvino`` exports both networks to ONNX
and compiles them at every start (seconds at 192x640). An entry is a folder under
``ROOT/v1/``, named by its key (the SHA-256 of what it depends on); two kinds:

* ``onnx``: the graph :func:`~tcsfm_ros.core.backends.export_onnx` writes. Its key: the
  fingerprint of the network (:func:`network_fingerprint`: a SHA-256 of the weights actually
  exported, with the architecture that runs them), the network's kind, the input size, the
  dtype, the opset and torch's version. It does not depend on the CPU, so a cache built on
  another machine (``tcsfm export CHECKPOINT --cache`` for a robot's image) serves it.
* ``openvino``: the compiled model (``CompiledModel.export_model``). Its key adds to the ONNX
  entry's key OpenVINO's version, the batch shape, the threads and the compile options, and
  the CPU (:func:`cpu_identity`: the blob is built for its instruction set). ONNX Runtime
  builds a session from the ONNX graph in tens of ms, so it has no compiled entry.

Each entry holds its files and ``manifest.json`` (the key, what it was built from, every
file's size and SHA-256). Writes are atomic: each file goes to a temporary file in the same
folder, then ``os.replace``; the manifest goes last and names files by their content, so a
reader sees a whole entry or none, also while another process writes the same one. Before a
load the manifest and every file's size and SHA-256 are checked: a corrupt, truncated or
stale entry is never handed to a runtime; it is rebuilt, with one INFO line (the
``tcsfm_ros.core.backend_cache`` logger, or the callback given). A cache that cannot be
written (read-only, full) costs the build, never the start.

OpenVINO's own ``CACHE_DIR`` property would do the compiled half, but it keys and writes its
blobs itself (no checksum to check before the import, no atomic replace, no key of ours), so
the same blob is taken through ``export_model``/``import_model`` and kept under this manifest.

The root: ``inference.cache_dir`` (an absolute folder; ``''``: the user cache folder,
:func:`default_cache_dir`; ``'none'``: no cache). Nothing here touches the disk at import time.
"""

import hashlib
import json
import logging
import os
from pathlib import Path
import platform
from typing import Callable, Dict, Mapping, Optional, Tuple
import uuid

#: The layout version: a change of the entries' format or of what is exported bumps it.
CACHE_FORMAT = 1
#: The file of an entry that lists its other files (written last).
MANIFEST = 'manifest.json'
#: ``inference.cache_dir`` that turns the cache off.
DISABLED = 'none'
#: The environment variable that names the root before ``$XDG_CACHE_HOME`` does.
CACHE_DIR_VARIABLE = 'TCSFM_CACHE_DIR'
#: What a lookup found: a whole entry, none, or one that had to be rebuilt.
HIT, MISS, REBUILT = 'hit', 'miss', 'rebuilt'

LOG = logging.getLogger(__name__)


def default_cache_dir(environ: Optional[Mapping[str, str]] = None) -> Path:
    """Return the user cache folder: ``$TCSFM_CACHE_DIR``, else the XDG one + ``tcsfm_ros``.

    XDG: ``$XDG_CACHE_HOME/tcsfm_ros`` when that is an absolute path (the specification
    ignores a relative one), else ``~/.cache/tcsfm_ros``.
    """
    environ = os.environ if environ is None else environ
    if environ.get(CACHE_DIR_VARIABLE):
        return Path(environ[CACHE_DIR_VARIABLE]).expanduser()
    xdg = environ.get('XDG_CACHE_HOME', '')
    if xdg and os.path.isabs(xdg):
        return Path(xdg) / 'tcsfm_ros'
    home = environ.get('HOME') or os.path.expanduser('~')
    return Path(home) / '.cache' / 'tcsfm_ros'


def cache_root(setting: str, environ: Optional[Mapping[str, str]] = None) -> Optional[Path]:
    """Return the folder of ``inference.cache_dir`` ``setting`` (None: ``'none'``, no cache)."""
    if setting == DISABLED:
        return None
    if not setting:
        return default_cache_dir(environ)
    return Path(setting).expanduser()


def _plain(value) -> bool:
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    return isinstance(value, (list, tuple)) and all(_plain(v) for v in value)


def network_fingerprint(network) -> str:
    """Return the SHA-256 (hex) of a network's weights and of the architecture that runs them.

    The architecture: every submodule's name, class and plain attributes (sizes, strides,
    groups, activations, output scales: what a state dict does not hold); the weights: every
    tensor of the state dict (name, dtype, shape and values, whatever its memory format), so
    a checkpoint that differs in one weight, a retrained model or another preset misses.
    """
    import torch
    digest = hashlib.sha256()
    for name, module in network.named_modules():
        attributes = {key: value for key, value in sorted(vars(module).items())
                      if key != 'training' and _plain(value)}
        digest.update(json.dumps([name, type(module).__module__, type(module).__qualname__,
                                  attributes], default=repr).encode())
    for name, tensor in network.state_dict().items():
        tensor = tensor.detach().to('cpu')
        digest.update(json.dumps([name, str(tensor.dtype), list(tensor.shape)]).encode())
        if tensor.dim() == 4:  # hashed in channels-last order: the tracker's, read in place
            tensor = tensor.permute(0, 2, 3, 1)
        if tensor.numel():
            digest.update(tensor.contiguous().reshape(-1).view(torch.uint8).numpy().data)
    return digest.hexdigest()


def cpu_identity() -> str:
    """Return the machine, the CPU model and a digest of its feature flags (Linux)."""
    model, flags = '', ''
    try:
        with open('/proc/cpuinfo', encoding='utf-8', errors='replace') as stream:
            for line in stream:
                key, _, value = line.partition(':')
                key = key.strip()
                if key in ('model name', 'Model', 'CPU part') and not model:
                    model = value.strip()
                elif key in ('flags', 'Features') and not flags:
                    flags = value.strip()
                if model and flags:
                    break
    except OSError:
        pass
    features = hashlib.sha256(' '.join(sorted(flags.split())).encode()).hexdigest()[:16]
    return f'{platform.machine()} {model or platform.processor()} features {features}'


def entry_key(fields: Mapping[str, object]) -> str:
    """Return the key (SHA-256 hex of the canonical JSON) of an entry built from ``fields``."""
    text = json.dumps({'format': CACHE_FORMAT, **fields}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _write_atomically(folder: Path, name: str, data: bytes) -> None:
    """Write ``data`` to ``folder/name`` via a temporary file in ``folder`` + ``os.replace``.

    The file's mode follows the umask (a cache built into a robot's image by one user is
    readable by the node's).
    """
    temp = str(folder / f'.{name}.{uuid.uuid4().hex}.tmp')
    handle = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(handle, 'wb') as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, folder / name)
    finally:
        if os.path.exists(temp):
            os.remove(temp)


class BackendCache:
    """The entries under ``root/v1/``: checked before a load, written atomically.

    :meth:`load` checks an entry before handing it out, :meth:`store` writes one (see the
    module docstring).

    Args:
        root: the cache folder (created at the first store, not before).
        log: called with each INFO line (a rebuilt entry, a failed write); default: the
            module's logger.

    """

    def __init__(self, root, log: Optional[Callable[[str], None]] = None):
        """Use the folder ``root``; nothing is read or written until a load or a store."""
        self.root = Path(root)
        self._log = log or LOG.info

    def folder(self, fields: Mapping[str, object]) -> Path:
        """Return the folder of the entry of ``fields``."""
        return self.root / f'v{CACHE_FORMAT}' / entry_key(fields)

    def load(self, fields: Mapping[str, object],
             label: str) -> Tuple[Optional[Dict[str, bytes]], str]:
        """Return ``({name: bytes}, HIT)``, or ``(None, MISS | REBUILT)`` to build it afresh.

        ``label`` names the entry in the INFO line logged when one is found but cannot be
        trusted (unreadable or stale manifest, a file missing, truncated or changed).
        """
        folder = self.folder(fields)
        if not folder.is_dir():
            return None, MISS
        try:
            files, problem = self._read(folder, fields)
        except OSError as error:
            files, problem = None, f'unreadable ({error})'
        if files is None:
            self.reject(label, folder, problem)
            return None, REBUILT
        return files, HIT

    def _read(self, folder: Path, fields) -> Tuple[Optional[Dict[str, bytes]], str]:
        try:
            record = json.loads((folder / MANIFEST).read_text(encoding='utf-8'))
        except FileNotFoundError:
            return None, 'incomplete (no manifest: an interrupted or concurrent write)'
        except (ValueError, UnicodeDecodeError):
            return None, 'corrupt (the manifest is not JSON)'
        expected = json.loads(json.dumps(dict(fields), default=str))
        if not isinstance(record, dict) or record.get('format') != CACHE_FORMAT \
                or record.get('key') != entry_key(fields) or record.get('fields') != expected \
                or not isinstance(record.get('files'), dict):
            return None, 'stale (its manifest describes another entry)'
        files = {}
        for name, info in record['files'].items():
            path = folder / str(info.get('file', ''))
            if not path.is_file():
                return None, f'incomplete ({name} is missing)'
            size = path.stat().st_size
            if size != info.get('size'):
                return None, f'truncated ({name}: {size} of {info.get("size")} bytes)'
            data = path.read_bytes()
            if hashlib.sha256(data).hexdigest() != info.get('sha256'):
                return None, f'corrupt ({name}: its SHA-256 differs from the manifest)'
            files[name] = data
        return files, ''

    def reject(self, label: str, folder: Path, problem: str) -> None:
        """Log the one INFO line of an entry that is rebuilt instead of loaded."""
        self._log(f'backend cache: the {label} in {folder} is {problem}; rebuilding it')

    def store(self, fields: Mapping[str, object], files: Mapping[str, bytes]) -> Optional[Path]:
        """Write an entry (files, then the manifest) atomically; return its folder.

        Returns None (and logs why) when the cache cannot be written: the build stands.
        """
        folder = self.folder(fields)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            listed = {}
            for name, data in files.items():
                digest = hashlib.sha256(data).hexdigest()
                stored = f'{name}.{digest[:16]}'
                _write_atomically(folder, stored, data)
                listed[name] = {'file': stored, 'size': len(data), 'sha256': digest}
            record = {'format': CACHE_FORMAT, 'key': entry_key(fields),
                      'fields': json.loads(json.dumps(dict(fields), default=str)),
                      'files': listed}
            _write_atomically(folder, MANIFEST, (json.dumps(record, indent=1) + '\n').encode())
            keep = {info['file'] for info in listed.values()} | {MANIFEST}
            for path in folder.iterdir():  # what a rebuilt entry replaced
                if path.name not in keep and not path.name.startswith('.'):
                    path.unlink(missing_ok=True)
        except OSError as error:
            self._log(f'backend cache: cannot write {folder} ({error}); continuing without '
                      'caching it')
            return None
        return folder
