"""Timing primitives of ``tcsfm bench``: wall-clock samples, their summary, FLOPs, matmul rate.

CPU: ``time.perf_counter`` around each call; CUDA: CUDA events after a ``synchronize``. The
first samples of every measurement are warm-up and discarded. Times are milliseconds.
"""

import time
from typing import Callable, Dict, List, Sequence

#: KITTI odometry 06 images (rows, columns): the pre-processing input of the benchmarks.
KITTI_SIZE = (370, 1226)
#: KITTI 06's camera (fx, fy, cx, cy; pixels at :data:`KITTI_SIZE`).
KITTI_INTRINSICS = (707.0912, 707.0912, 601.8873, 183.1104)


def sync(device):
    """Wait for the queued kernels of ``device`` (CUDA only; a no-op on the CPU)."""
    import torch
    if device.type == 'cuda':
        torch.cuda.synchronize(device)


def measure(fn: Callable[[], object], device, reps: int, warmup: int = 2) -> List[float]:
    """Return ``reps`` wall times (ms) of ``fn()`` after ``warmup`` discarded calls.

    CPU: ``perf_counter`` around the call. CUDA: CUDA events around the call after a
    ``synchronize``, so queued work of earlier calls is not counted and the sample waits for
    the call's own kernels.
    """
    import torch
    for _ in range(warmup):
        fn()
    sync(device)
    samples = []
    for _ in range(reps):
        if device.type == 'cuda':
            start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            torch.cuda.synchronize(device)
            start.record()
            fn()
            end.record()
            end.synchronize()
            samples.append(float(start.elapsed_time(end)))
        else:
            start = time.perf_counter()
            fn()
            samples.append(1e3 * (time.perf_counter() - start))
    return samples


def summary(samples: Sequence[float]) -> Dict[str, float]:
    """Return median, p90, min and the count of a list of times (ms)."""
    import numpy as np
    values = np.asarray(samples, dtype=np.float64)
    return {'median_ms': float(np.median(values)), 'p90_ms': float(np.percentile(values, 90)),
            'min_ms': float(values.min()), 'n': int(values.size)}


def count_flops(fn: Callable[[], object]) -> int:
    """Return the FLOPs ``torch.utils.flop_counter.FlopCounterMode`` counts for ``fn()``."""
    from torch.utils.flop_counter import FlopCounterMode
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def reference_rate(device, dtype_name: str, size: int, reps: int) -> Dict[str, float]:
    """Measure a dense ``size``^3 matmul in ``dtype_name``: the machine's attainable rate."""
    import torch
    dtype = getattr(torch, dtype_name)
    generator = torch.Generator().manual_seed(0)
    a = torch.randn(size, size, generator=generator).to(device=device, dtype=dtype)
    b = torch.randn(size, size, generator=generator).to(device=device, dtype=dtype)
    stats = summary(measure(lambda: torch.mm(a, b), device, reps, warmup=2))
    flops = 2 * size ** 3
    return dict(stats, what=f'{dtype_name} {size}^3 matmul', flops=flops,
                gflops_per_s=flops / (stats['median_ms'] * 1e6),
                gflops_per_s_best=flops / (stats['min_ms'] * 1e6))


def texture_frames(count: int, shape=KITTI_SIZE, seed: int = 1):
    """Return ``count`` uint8 RGB frames ``[rows, columns, 3]``: a random texture sliding 2 px.

    ``shape`` is ``(rows, columns)``; frame i is the texture's columns ``2 i .. 2 i + columns``.
    """
    import numpy as np
    rng = np.random.default_rng(seed)
    texture = rng.integers(0, 256, (shape[0], shape[1] + 2 * count + 8, 3), dtype=np.uint8)
    return [np.ascontiguousarray(texture[:, 2 * i:2 * i + shape[1]]) for i in range(count)]
