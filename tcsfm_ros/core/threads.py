"""CPU thread pools of the network forwards: how many threads, and how they wait.

One setting for every backend (``inference.threads``, ``inference.inter_op_threads``):

* ``threads`` is the intra-op pool (the threads one convolution is split over); 0 means the
  cores this process may use, measured at start-up: the CPU affinity mask
  (``os.sched_getaffinity``) capped by a cgroup v2 CPU quota (``/sys/fs/cgroup/cpu.max``),
  so a container limited to 1.5 CPUs gets 2, not the host's count;
* ``inter_op_threads`` is the pool that runs independent operators side by side (1: the
  tracker's forwards are one chain of operators; a second pool only competes for the cores).

Waiting: a pool that spins while it waits for work burns the cores another process (a
detector on the same robot) needs, and two spinning pools on the same cores stall each other.
Every backend here waits without spinning: ONNX Runtime with ``allow_spinning = 0`` on both
pools, OpenVINO without CPU pinning, and PyTorch's OpenMP pool with ``OMP_WAIT_POLICY=PASSIVE``
-- which OpenMP reads once, when PyTorch is loaded, so :func:`prefer_passive_waiting` must run
before ``import torch``. The process entry points call it first thing in their ``main()``,
before they import anything that loads torch: ``tcsfm`` (:func:`tcsfm_ros.cli.main.main`,
``python -m tcsfm_ros.cli.bench`` and ``.cli.train``), ``vo_node``
(:mod:`tcsfm_ros.ros.vo_node_main`) and the bench's ROS harness
(:mod:`tcsfm_ros.ros.bench_node`); importing a module of the package sets nothing. An
``OMP_WAIT_POLICY`` the user set is kept.

The pools are sized once per process, by its entry point, from the config's ``inference``
section (:func:`apply_torch_threads`): ``vo_node`` always, the ``tcsfm`` commands where
``--set inference.threads=N`` names them; making a tracker never changes them.

Nothing here imports torch at import time.
"""

from dataclasses import dataclass
import math
import os
import sys
from typing import Dict, Optional

#: The OpenMP setting :func:`prefer_passive_waiting` puts in the environment.
PASSIVE_WAIT = {'OMP_WAIT_POLICY': 'PASSIVE'}


def prefer_passive_waiting(environ=None) -> bool:
    """Ask OpenMP (PyTorch's CPU pool) to sleep, not spin, while it waits; before ``import torch``.

    Sets ``OMP_WAIT_POLICY=PASSIVE`` in ``environ`` (default ``os.environ``) unless it is
    already set. Returns whether the policy in ``environ`` is passive and can still take effect
    (torch not yet imported in this process).
    """
    environ = os.environ if environ is None else environ
    for name, value in PASSIVE_WAIT.items():
        environ.setdefault(name, value)
    return environ.get('OMP_WAIT_POLICY', '').upper() == 'PASSIVE' and 'torch' not in sys.modules


def cgroup_cpu_limit(path: str = '/sys/fs/cgroup/cpu.max') -> Optional[float]:
    """Return the cgroup v2 CPU quota in CPUs (``quota / period``), or None when unlimited."""
    try:
        with open(path) as handle:
            quota, period = handle.read().split()[:2]
    except (OSError, ValueError):
        return None
    if quota == 'max':
        return None
    try:
        limit = float(quota) / float(period)
    except (ValueError, ZeroDivisionError):
        return None
    return limit if limit > 0 else None


def available_cores() -> int:
    """Return the cores this process may run on: its affinity mask, capped by a CPU quota."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    limit = cgroup_cpu_limit()
    if limit is not None:
        cores = min(cores, max(1, math.ceil(limit)))
    return max(1, cores)


@dataclass(frozen=True)
class ThreadSettings:
    """Resolved thread pools of the network forwards (see the module docstring).

    Attributes:
        intra_op: threads one operator is split over (>= 1).
        inter_op: threads that run independent operators side by side (>= 1).
        source: ``'inference.threads'`` when given, or what the automatic default measured.

    """

    intra_op: int
    inter_op: int = 1
    source: str = 'inference.threads'

    @classmethod
    def resolve(cls, threads: int = 0, inter_op_threads: int = 1) -> 'ThreadSettings':
        """Return the settings for ``threads`` (0: :func:`available_cores`) and ``inter_op``."""
        for name, value in (('threads', threads), ('inter_op_threads', inter_op_threads)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f'inference.{name}: must be an integer >= 0 (0 = automatic), '
                                 f'got {value!r}')
        if threads:
            return cls(threads, max(1, inter_op_threads))
        cores = available_cores()
        return cls(cores, max(1, inter_op_threads),
                   f'automatic: {cores} core(s) this process may use (affinity, cgroup quota)')


def apply_torch_threads(settings: ThreadSettings) -> Dict[str, object]:
    """Set PyTorch's intra-op and inter-op pools and OpenCV's pool once; return them.

    OpenCV's pool (the geometric stage's tracking and the road step) gets ``intra_op``
    threads too, rather than its default of every core.

    The inter-op pool can only be sized before PyTorch first uses it; when that has happened
    already, its size is left as it is and ``inter_op_note`` says so. Returns
    ``{'intra_op', 'inter_op', 'omp_wait_policy', 'opencv', 'inter_op_note'}`` as read back.
    """
    import cv2
    import torch
    torch.set_num_threads(settings.intra_op)
    cv2.setNumThreads(settings.intra_op)
    note = ''
    if torch.get_num_interop_threads() != settings.inter_op:
        try:
            torch.set_num_interop_threads(settings.inter_op)
        except RuntimeError as error:
            note = f'not changed: {error}'
    return {'intra_op': torch.get_num_threads(), 'inter_op': torch.get_num_interop_threads(),
            'omp_wait_policy': os.environ.get('OMP_WAIT_POLICY', 'unset (OpenMP spins a while)'),
            'opencv': cv2.getNumThreads(),
            'inter_op_note': note}
