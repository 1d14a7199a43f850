"""Reference fills and inputs of ``shared/reference/README.md`` §3, for conformance tests."""

import contextlib
import importlib.util
import json
from pathlib import Path

import torch

from tcsfm_ros.evaluation.reference_weights import (fill_b_state_dict,  # noqa: F401
                                                    splitmix64_uniform)


_CONFTEST = None
#: torch runs AVX-512 code on this CPU (see :func:`reference_kernels`).
_AVX512 = torch.backends.cpu.get_cpu_capability().startswith('AVX512')


def conftest_module():
    """Return ``test/conftest.py``, loaded by path under a name of its own.

    pytest keeps the last conftest it imported (``test/ros/conftest.py``, say) as the module
    ``conftest``, so ``import conftest`` does not reliably give this one.
    """
    global _CONFTEST
    if _CONFTEST is None:
        path = Path(__file__).resolve().parents[1] / 'conftest.py'
        spec = importlib.util.spec_from_file_location('tcsfm_test_conftest', path)
        _CONFTEST = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(_CONFTEST)
    return _CONFTEST


def shared_dir() -> Path:
    """Locate the shared data folder (the lookup of ``test/conftest.py``)."""
    return conftest_module().shared_dir()


def load_json(name: str) -> dict:
    """Load ``shared/reference/<name>``."""
    with open(shared_dir() / 'reference' / name) as handle:
        return json.load(handle)


def reference_images(height: int, width: int, dtype=torch.float64):
    """Return ``(I_t, I_s)`` ``[1,3,H,W]`` of README §3 (computed in float64)."""
    y, x = torch.meshgrid(torch.arange(height, dtype=torch.float64),
                          torch.arange(width, dtype=torch.float64), indexing='ij')
    c = torch.arange(3, dtype=torch.float64)[:, None, None]
    target = 0.5 + 0.4 * torch.sin(0.11 * x + 0.07 * y + c)
    source = 0.5 + 0.4 * torch.sin(0.11 * (x + 2) + 0.07 * y + c)
    return target[None].to(dtype), source[None].to(dtype)


@contextlib.contextmanager
def reference_kernels():
    """Return a context in which torch's convolutions round as the references' did.

    The float32 references and their recommended tolerances (``shared/reference/README.md``)
    hold for torch's own convolutions and oneDNN's AVX2 ones, not for oneDNN's AVX-512 kernels:
    on an AVX-512 AMD EPYC they moved the pose after 3-4 feedback passes by 9.3e-5 against a
    tolerance of 5e-6 (the failure reproduced at 53960f3; ``ONEDNN_MAX_CPU_ISA=AVX2`` or oneDNN
    off made it pass). On a CPU where torch runs AVX-512 code oneDNN is off inside the context;
    elsewhere nothing changes. The package itself never changes the kernels.
    """
    previous = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = previous and not _AVX512
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = previous
