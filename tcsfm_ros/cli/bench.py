"""``tcsfm bench``: latency, throughput, node overhead and accuracy, written to ``benchmarks/``.

Every figure is measured in the run that writes it, and every target is a ratio of two figures
from that run, so the load of the machine cancels as far as it can. Sections:

* ``speed`` (ROS-free core only; what ``benchmarks/gpu.sh`` runs on a GPU): the dense
  reference rates (fp32 2048^3 matmul; bf16 8192^3 on a GPU), per-stage latency (median, p90)
  of the authors' full architecture at 192x640 (random weights: timing does not depend on the
  values) and of the shipped model's architecture at its own resolution, for 1, 2, 4 and 8
  egomotion passes; model FLOPs per frame (``torch.utils.flop_counter``) against the reference
  rate; the paper's ratios; one PFT epoch; the whole tracker per frame; and the before/after
  of the inference-mode, channels-last, batched forward/inverse and cached-grid options.
* ``node``: image-in -> Odometry-out latency of ``vo_node`` over real ROS 2 (in a
  loopback-only network namespace: ``unshare -rn``) minus the tracker's own time, and the
  sustained frame rate in ``latest`` and ``all`` modes.
* ``accuracy``: the shipped model (1-pass, 4-pass, 4-pass + PFT) and the baselines of
  :mod:`tcsfm_ros.evaluation.baselines` on the real KITTI excerpts and held-out synthetic
  routes, tracked and scored with :mod:`tcsfm_ros.evaluation.runner`.

Timing: ``torch.set_num_threads(--threads)`` (2 by default), wall clock with
``time.perf_counter`` on the CPU; on CUDA each sample is bracketed by CUDA events after a
``synchronize``. The first samples of every measurement are warm-up and discarded.
"""

import argparse
import contextlib
import copy
import dataclasses
import json
import math
import os
from pathlib import Path
import platform
import subprocess
import sys
import tempfile
import time
from typing import Callable, Dict, List, Optional, Sequence

from tcsfm_ros.shared_data import find_shared_dir, shared_dir_candidates

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO / 'benchmarks'
SECTIONS = ('speed', 'node', 'accuracy')
PASSES = (1, 2, 4, 8)
# The paper's runtimes on a Titan V (ms): 1-iteration network, 4-iteration network, PFT epoch.
PAPER_MS = {'one_pass': 18.0, 'four_pass': 27.0, 'pft_epoch': 32.0}
TARGETS = {'model_flop_rate_fraction_min': 0.5, 'four_over_one_max': 1.4,
           'node_overhead_fraction_max': 0.05, 'gpu_depth_plus_four_pass_ms_max': 5.0}
KITTI_SIZE = (370, 1226)  # KITTI odometry 06 images (rows, columns): the pre-processing input
KITTI_INTRINSICS = (707.0912, 707.0912, 601.8873, 183.1104)
NODE_DOMAIN_ID = 93
# Half-resolution KITTI colour (rgb8, 340 kB): with the default Fast DDS transports an image
# over ~512 kB (the shared-memory segment) goes by UDP, where a best-effort subscription
# (`latest` mode's sensor-data QoS) loses most full-size 1226x370 rgb8 frames on loopback.
NODE_IMAGE_SIZE = (185, 613)


# -- measuring ----------------------------------------------------------------------------
def _sync(device):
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
    _sync(device)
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


# -- the networks at one size ---------------------------------------------------------------
@dataclasses.dataclass
class Variant:
    """How the networks are run: grad mode, memory format, forward/inverse batching."""

    name: str
    inference_mode: bool = False
    channels_last: bool = False
    batched: bool = True
    weight_cache: bool = True

    @contextlib.contextmanager
    def grad_context(self):
        """Enter the variant's autograd mode and egomotion weight-standardisation cache."""
        import torch

        from tcsfm_ros.core.networks.egomotion import WSConv2d
        previous = WSConv2d.cache_standardised
        WSConv2d.cache_standardised = self.weight_cache
        try:
            with (torch.inference_mode() if self.inference_mode else torch.no_grad()):
                yield
        finally:
            WSConv2d.cache_standardised = previous


VARIANTS = (Variant('before: no_grad, NCHW, standardised weights recomputed every pass',
                    weight_cache=False),
            Variant('no_grad + cached standardised weights'),
            Variant('inference_mode + cached weights', inference_mode=True),
            Variant('channels_last + cached weights', channels_last=True),
            Variant('inference_mode + channels_last + cached weights (the tracker now)',
                    inference_mode=True, channels_last=True),
            Variant('inference_mode + cached weights, forward and inverse unbatched',
                    inference_mode=True, batched=False))


class Workload:
    """Networks, images and intrinsics of one model config on one device."""

    def __init__(self, model, device, seed: int = 0):
        """Build randomly initialised networks for ``model`` and two random frames."""
        import torch

        from tcsfm_ros.core.checkpoint import build_networks
        from tcsfm_ros.core.geometry.camera import Intrinsics
        from tcsfm_ros.core.geometry.warp import WarpConvention
        torch.manual_seed(seed)
        self.model, self.device = model, device
        depth, egomotion = build_networks(model)
        self.depth_network = depth.to(device).eval()
        self.egomotion_network = egomotion.to(device).eval()
        generator = torch.Generator().manual_seed(seed)
        shape = (1, 3, model.image_height, model.image_width)
        self.target = torch.rand(shape, generator=generator).to(device)
        self.source = torch.rand(shape, generator=generator).to(device)
        fx, fy, cx, cy = KITTI_INTRINSICS
        camera = Intrinsics(fx, fy, cx, cy, KITTI_SIZE[1], KITTI_SIZE[0])
        self.k = camera.scaled(model.image_width, model.image_height).batch_matrix(
            1, device=device)
        self.convention = WarpConvention(model.warp_convention.value)
        with torch.no_grad():
            from tcsfm_ros.core.networks.depth import disparity_to_depth
            self.depth = disparity_to_depth(self.depth_network(self.target), model.min_depth,
                                            model.max_depth)[1]

    def networks_for(self, variant: Variant):
        """Return ``(depth, egomotion, target, source)`` in the variant's memory format."""
        import torch
        if not variant.channels_last:
            return self.depth_network, self.egomotion_network, self.target, self.source
        fmt = torch.channels_last
        depth = copy.deepcopy(self.depth_network).to(memory_format=fmt)
        egomotion = copy.deepcopy(self.egomotion_network).to(memory_format=fmt)
        return (depth, egomotion, self.target.contiguous(memory_format=fmt),
                self.source.contiguous(memory_format=fmt))

    def frame_fn(self, passes: int, variant: Variant, with_depth: bool = True,
                 networks=None, forward_only: bool = False):
        """Return a callable: the tracker's per-frame network work.

        Depth of the new frame (``with_depth``) and the ``passes``-pass feedback-coupled
        egomotion in both directions (batched into one call per pass, or run as two calls
        when the variant is unbatched), with the final warp the quality figure needs.
        """
        from tcsfm_ros.core.coupling import forward_inverse_egomotion, iterative_egomotion
        from tcsfm_ros.core.networks.depth import disparity_to_depth
        depth_net, ego_net, target, source = networks or self.networks_for(variant)
        model, k, convention = self.model, self.k, self.convention
        source_depth = self.depth

        def run():
            with variant.grad_context():
                depth = self.depth
                if with_depth:
                    depth = disparity_to_depth(depth_net(target), model.min_depth,
                                               model.max_depth)[1]
                if forward_only:
                    return iterative_egomotion(ego_net, target, source, depth, k, passes,
                                               model.parameterisation, convention, True)
                if variant.batched:
                    return forward_inverse_egomotion(ego_net, target, source, depth,
                                                     source_depth, k, passes,
                                                     model.parameterisation, convention, True)
                return (iterative_egomotion(ego_net, target, source, depth, k, passes,
                                            model.parameterisation, convention, True),
                        iterative_egomotion(ego_net, source, target, source_depth, k, passes,
                                            model.parameterisation, convention, True))
        return run


def _pft_epoch(work: Workload, reps: int, epochs: int, iterations: int = 4):
    """Time one PFT epoch: ``(T(1 + epochs) - T(1)) / epochs`` of :class:`DepthFineTuner`.

    Differencing two runs of the real ``refine`` removes its fixed cost (the copy of the
    network, the initial and the averaged predictions), which is reported separately.
    """
    import numpy as np

    from tcsfm_ros.core.config import LossConfig, PFTConfig, PFTMode
    from tcsfm_ros.core.pft import DepthFineTuner

    def tuner(count):
        cfg = PFTConfig(mode=PFTMode.PER_FRAME, epochs=count, average_last=1)
        return DepthFineTuner(work.depth_network, work.egomotion_network, work.model,
                              LossConfig.paper(), cfg, iterations)

    short, long = tuner(1), tuner(1 + epochs)
    run_short = lambda: short.refine(work.target, [work.source], work.k)  # noqa: E731
    run_long = lambda: long.refine(work.target, [work.source], work.k)  # noqa: E731
    run_short(), run_long()
    one, many = [], []
    for _ in range(reps):  # interleaved, so drifting machine load hits both alike
        one += measure(run_short, work.device, 1, warmup=0)
        many += measure(run_long, work.device, 1, warmup=0)
    per_epoch = (np.asarray(many) - np.asarray(one)) / epochs
    stats = summary(per_epoch)
    fixed = float(np.median(one)) - stats['median_ms']
    return dict(stats, fixed_cost_ms=fixed, epochs_differenced=epochs,
                refine_1_epoch=summary(one), refine_many_epochs=summary(many))


PFT_EPOCH_CONTENT = (
    'one Adam step on the depth encoder for one causal window (the target and its previous '
    'frame, batch 1, H x W of the model): one depth forward of both views (batch 2) with '
    'autograd, the 4-pass egomotion in both directions (batched) with autograd through every '
    'pass, forward and inverse reconstruction, the paper loss without smoothness (photometric '
    'with self-discovered mask and automask, geometric consistency) plus the 0.1 SSIM prior '
    'toward the initial disparity, backward and the optimiser step. The authors batch 6 '
    'windows of 3 frames per epoch, which a causal tracker does not have.')


def _preprocess_fn(model, device):
    import numpy as np

    from tcsfm_ros.core.config import Config
    from tcsfm_ros.core.geometry.camera import Intrinsics
    from tcsfm_ros.core.tracker import Tracker
    from tcsfm_ros.core.checkpoint import build_networks
    tracker = Tracker(Config(model=model), build_networks(model), device)
    image = np.random.default_rng(0).integers(0, 256, KITTI_SIZE + (3,), dtype=np.uint8)
    camera = Intrinsics(*KITTI_INTRINSICS, KITTI_SIZE[1], KITTI_SIZE[0])

    def run():
        tensor, _, _ = tracker._preprocess(image, camera)
        return tensor
    return run


def _tracker_stream(work: Workload, device, frames: int, passes: int = 4, pft=None):
    """Run the real :class:`Tracker` over ``frames`` frames; per-frame total and stage times.

    The frames are smoothly shifted crops of one random texture at KITTI size, so the
    egomotion and scale stages see a changing image; PFT off unless ``pft`` is given.
    """
    import numpy as np

    from tcsfm_ros.core.config import Config, EgomotionConfig
    from tcsfm_ros.core.geometry.camera import Intrinsics
    from tcsfm_ros.core.tracker import Tracker
    config = Config(model=work.model, egomotion=EgomotionConfig(iterations=passes))
    if pft is not None:
        config = dataclasses.replace(config, pft=pft)
    tracker = Tracker(config, (work.depth_network, work.egomotion_network), device)
    rng = np.random.default_rng(1)
    texture = rng.integers(0, 256, (KITTI_SIZE[0], KITTI_SIZE[1] + 2 * frames + 8, 3),
                           dtype=np.uint8)
    camera = Intrinsics(*KITTI_INTRINSICS, KITTI_SIZE[1], KITTI_SIZE[0])
    totals, stages = [], {}
    for index in range(frames + 2):
        image = np.ascontiguousarray(texture[:, 2 * index:2 * index + KITTI_SIZE[1]])
        _sync(device)
        start = time.perf_counter()
        estimate = tracker.track((index + 1) * 100_000_000, image, camera)
        _sync(device)
        elapsed = 1e3 * (time.perf_counter() - start)
        if index < 2:  # the first frame has no egomotion; the second is warm-up
            continue
        totals.append(elapsed)
        for name, value in estimate.timings_ms.items():
            stages.setdefault(name, []).append(value)
        stages.setdefault('other (integration, output copies)', []).append(
            elapsed - sum(estimate.timings_ms.values()))
    return {'total': summary(totals), 'stages': {k: summary(v) for k, v in stages.items()}}


def speed_at(model, device, reps: int, pft_reps: int, pft_epochs: int, tracker_frames: int,
             label: str, variants: bool = True) -> Dict[str, object]:
    """Measure every stage, the FLOPs and the variants of one model config on one device."""
    import torch

    from tcsfm_ros.core.coupling import source_T_target_from_vector
    from tcsfm_ros.core.geometry import camera as camera_module
    from tcsfm_ros.core.geometry.warp import inverse_warp
    work = Workload(model, device)
    before = VARIANTS[0]
    # The tracker's mode after the speed-ups: inference_mode when PFT is off, NCHW.
    after = Variant('tracker (after)', inference_mode=True)
    out = {'label': label, 'model': _model_dict(model),
           'weights': 'random (build_networks): the cost does not depend on the values'}
    stages = {}
    stages['preprocess'] = summary(measure(_preprocess_fn(model, device), device, reps))
    with torch.inference_mode():
        stages['depth_forward'] = summary(measure(
            lambda: work.depth_network(work.target), device, reps))
        stacked = torch.cat([torch.cat([work.target, work.source], 1),
                             torch.cat([work.source, work.target], 1)])
        stages['egomotion_network_call_fwd_inv'] = summary(measure(
            lambda: work.egomotion_network(stacked), device, reps))
        xi = torch.zeros(2, 6, device=device)
        xi[:, 2] = -0.5
        pose = source_T_target_from_vector(xi, model.parameterisation)
        both = torch.cat([work.source, work.target])
        depths = torch.cat([work.depth, work.depth])
        ks = torch.cat([work.k, work.k])
        stages['warp_fwd_inv'] = summary(measure(
            lambda: inverse_warp(both, depths, pose, ks, work.convention), device, reps))

        def uncached_warp():
            camera_module._GRID_CACHE.clear()
            return inverse_warp(both, depths, pose, ks, work.convention)
        stages['warp_fwd_inv_grid_rebuilt'] = summary(measure(uncached_warp, device, reps))
    egomotion, frame, forward_only, flops = {}, {}, {}, {}
    for passes in PASSES:
        egomotion[passes] = summary(measure(work.frame_fn(passes, after, with_depth=False),
                                            device, reps))
        frame[passes] = summary(measure(work.frame_fn(passes, after), device, reps))
        flops[passes] = count_flops(work.frame_fn(passes, after))
    for passes in (1, 4):
        forward_only[passes] = summary(measure(work.frame_fn(passes, after, forward_only=True),
                                               device, reps))
    stages['egomotion_passes_fwd_inv'] = {str(p): v for p, v in egomotion.items()}
    stages['depth_plus_egomotion_fwd_inv'] = {str(p): v for p, v in frame.items()}
    stages['depth_plus_egomotion_forward_only'] = {str(p): v for p, v in forward_only.items()}
    stages['pft_epoch'] = _pft_epoch(work, pft_reps, pft_epochs)
    stages['pft_epoch']['contains'] = PFT_EPOCH_CONTENT
    out['stages'] = stages
    out['flops_per_frame'] = {str(p): v for p, v in flops.items()}
    out['flops_depth_forward'] = count_flops(lambda: work.depth_network(work.target))
    out['tracker_per_frame_4_pass'] = _tracker_stream(work, device, tracker_frames)
    if variants:
        rows = []
        for variant in VARIANTS:
            networks = work.networks_for(variant)
            stats = summary(measure(work.frame_fn(4, variant, networks=networks), device, reps))
            rows.append(dict(stats, variant=variant.name))
        base = rows[0]['median_ms']
        for row in rows:
            row['speedup_vs_before'] = base / row['median_ms']
        out['variants_depth_plus_4_pass'] = rows
    out['before_after_note'] = (f'"before" = {before.name}: the tracker before the speed-ups; '
                                '"after" = inference_mode + channels_last + cached weights (the '
                                'tracker now, PFT off)')
    return out


def _model_dict(model) -> Dict[str, object]:
    return {'image_height': model.image_height, 'image_width': model.image_width,
            'encoder_width': model.encoder_width,
            'egomotion_channels': list(model.egomotion_channels)}


def derived(speed: Dict[str, object], reference: Dict[str, float]) -> Dict[str, object]:
    """Compute the ratios and throughputs of one :func:`speed_at` result from its own numbers."""
    stages = speed['stages']
    frame = stages['depth_plus_egomotion_fwd_inv']
    ego = stages['egomotion_passes_fwd_inv']
    forward_only = stages['depth_plus_egomotion_forward_only']
    out = {
        'four_over_one_depth_plus_egomotion': frame['4']['median_ms'] / frame['1']['median_ms'],
        'four_over_one_depth_plus_egomotion_forward_only':
            forward_only['4']['median_ms'] / forward_only['1']['median_ms'],
        'four_over_one_egomotion_only': ego['4']['median_ms'] / ego['1']['median_ms'],
        'pft_epoch_over_four_pass_forward':
            stages['pft_epoch']['median_ms'] / frame['4']['median_ms'],
        'paper_four_over_one': PAPER_MS['four_pass'] / PAPER_MS['one_pass'],
        'paper_pft_epoch_over_four_pass': PAPER_MS['pft_epoch'] / PAPER_MS['four_pass'],
    }
    throughput = {}
    for passes, flops in speed['flops_per_frame'].items():
        rate = flops / (frame[passes]['median_ms'] * 1e6)
        throughput[passes] = {'gflop_per_frame': flops / 1e9, 'gflops_per_s': rate,
                              'fraction_of_reference': rate / reference['gflops_per_s']}
    depth_rate = speed['flops_depth_forward'] / (stages['depth_forward']['median_ms'] * 1e6)
    out['throughput'] = throughput
    out['depth_forward_gflops_per_s'] = depth_rate
    out['depth_forward_fraction_of_reference'] = depth_rate / reference['gflops_per_s']
    out['reference'] = reference['what']
    return out


def speed_section(device, quick: bool, threads: int) -> Dict[str, object]:
    """Run the ``speed`` section on ``device`` (the full architecture and the shipped one)."""
    import torch

    from tcsfm_ros.core.config import ModelConfig
    torch.set_num_threads(threads)
    if quick:
        reps, pft_reps, pft_epochs, frames = 3, 2, 2, 3
        configs = [('tiny (quick test)', ModelConfig(image_height=64, image_width=192,
                                                     encoder_width=8,
                                                     egomotion_channels=(8,) * 7))]
        matmuls = [('float32', 256)]
    else:
        reps, pft_reps, pft_epochs, frames = 15, 5, 3, 10
        if device.type == 'cuda':
            reps, pft_reps, pft_epochs, frames = 50, 10, 5, 30
        configs = [('authors architecture 192x640 (default ModelConfig)', ModelConfig()),
                   ('shipped architecture 64x192 (config/train_synthetic.yaml)', ModelConfig(
                       image_height=64, image_width=192, encoder_width=16,
                       egomotion_channels=(16, 16, 32, 32, 64, 64, 64)))]
        matmuls = [('float32', 2048)]
        if device.type == 'cuda':
            matmuls.append(('bfloat16', 8192))
    result = {'device': _device_name(device), 'threads': torch.get_num_threads(),
              'torch': torch.__version__, 'references': {}}
    for dtype, size in matmuls:
        result['references'][f'{dtype}_{size}'] = reference_rate(device, dtype, size,
                                                                 10 if not quick else 3)
    reference = result['references'][f'{matmuls[-1][0]}_{matmuls[-1][1]}']
    runs = []
    for label, model in configs:
        speed = speed_at(model, device, reps, pft_reps, pft_epochs, frames, label)
        speed['derived'] = derived(speed, reference)
        runs.append(speed)
    # The reference again after the model runs: how much the machine's rate drifted.
    dtype, size = matmuls[-1]
    result['reference_after'] = reference_rate(device, dtype, size, 10 if not quick else 3)
    result['runs'] = runs
    return result


def _device_name(device) -> str:
    import torch
    if device.type == 'cuda':
        return torch.cuda.get_device_name(device)
    name = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                name = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return f'CPU: {name} ({os.cpu_count()} cores visible)'


# -- node overhead (rclpy, inside a loopback-only network namespace) -----------------------
SHIPPED_ARCH = {'image_height': 64, 'image_width': 192, 'encoder_width': 16,
                'egomotion_channels': [16, 16, 32, 32, 64, 64, 64]}
FULL_ARCH = {}  # the default ModelConfig: the authors' architecture at 192x640


def _texture_frames(count: int, shape=KITTI_SIZE, seed: int = 1):
    """Return ``count`` RGB uint8 frames: a random texture sliding 2 px per frame."""
    import numpy as np
    rng = np.random.default_rng(seed)
    texture = rng.integers(0, 256, (shape[0], shape[1] + 2 * count + 8, 3), dtype=np.uint8)
    return [np.ascontiguousarray(texture[:, 2 * i:2 * i + shape[1]]) for i in range(count)]


def _node_camera(spec):
    """Return ``(rows, columns, Intrinsics)`` of the images the node benchmark publishes."""
    from tcsfm_ros.core.geometry.camera import Intrinsics
    rows, columns = spec['image_size']
    camera = Intrinsics(*KITTI_INTRINSICS, KITTI_SIZE[1], KITTI_SIZE[0])
    return rows, columns, camera.scaled(columns, rows)


def _node_harness(args) -> int:
    """Camera + recorder process: publish frames to vo_node, time the Odometry that comes back.

    Image stamps are the wall clock at publication (``time.time_ns``, shared by the processes
    of one machine), so ``receipt - stamp`` is the end-to-end latency of each frame.
    """
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CameraInfo, Image

    from tcsfm_ros.ros.spinning import Spinner
    spec = json.loads(Path(args.node_harness).read_text())
    reliable = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_camera', context=context, namespace=spec['namespace'])
    image_pub = node.create_publisher(Image, 'image', reliable)
    info_pub = node.create_publisher(CameraInfo, 'camera_info', reliable)
    received = {}
    odometry = node.create_subscription(Odometry, 'odom', lambda msg: received.setdefault(
        msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, time.time_ns()),
        reliable)
    spinner = Spinner(context, [node]).start()
    height, width, camera = _node_camera(spec)
    frames = _texture_frames(spec['latency_frames'] + spec['sustained_frames'], (height, width))
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy

    def publish(image):
        stamp = time.time_ns()
        msg = Image()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.header.frame_id = 'camera_optical_frame'
        msg.height, msg.width, msg.encoding, msg.step = height, width, 'rgb8', 3 * width
        msg.data = image.tobytes()
        info = CameraInfo()
        info.header = msg.header
        info.width, info.height = width, height
        info.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
        info.p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        info.distortion_model, info.d = 'plumb_bob', [0.0] * 5
        info_pub.publish(info)
        image_pub.publish(msg)
        return stamp

    deadline = time.monotonic() + 20
    while (image_pub.get_subscription_count() == 0 or info_pub.get_subscription_count() == 0
           or odometry.get_publisher_count() == 0) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    latency_stamps = []
    for image in frames[:spec['latency_frames']]:  # one frame in flight at a time
        stamp = publish(image)
        latency_stamps.append(stamp)
        deadline = time.monotonic() + spec['timeout_s']
        while stamp not in received and time.monotonic() < deadline:
            time.sleep(0.0005)
        time.sleep(0.05)  # let the node finish publishing depth and path before the next one
    period = 1.0 / spec['rate_hz']
    sustained_stamps = []
    start = time.monotonic()
    for index, image in enumerate(frames[spec['latency_frames']:]):
        while time.monotonic() < start + index * period:
            time.sleep(0.0005)
        sustained_stamps.append(publish(image))
    published_s = time.monotonic() - start
    deadline = time.monotonic() + spec['drain_s']
    while time.monotonic() < deadline and not all(s in received for s in sustained_stamps):
        time.sleep(0.01)
    time.sleep(0.3)
    Path(spec['out']).write_text(json.dumps({
        'latency': [[s, received.get(s)] for s in latency_stamps],
        'sustained': [[s, received.get(s)] for s in sustained_stamps],
        'published_s': published_s, 'received': len(received)}))
    spinner.stop()
    node.destroy_node()
    rclpy.shutdown(context=context)
    return 0


def _node_driver(args) -> int:
    """Run vo_node in this process and the camera harness in a child; write the figures."""
    import rclpy
    from rclpy.parameter import Parameter
    import torch

    from tcsfm_ros.core.checkpoint import build_networks
    from tcsfm_ros.core.config import Config, ModelConfig
    from tcsfm_ros.core.tracker import Tracker
    from tcsfm_ros.ros.spinning import Spinner
    from tcsfm_ros.ros.vo_node import VoNode
    spec = json.loads(Path(args.node_driver).read_text())
    torch.set_num_threads(spec['threads'])
    model = ModelConfig(**spec['model'])
    rows, columns, camera = _node_camera(spec)
    # The bare tracker on the same frames, in this process, before any DDS runs.
    torch.manual_seed(0)
    bare = Tracker(Config(model=model), build_networks(model), 'cpu')
    bare_ms = []
    for index, image in enumerate(_texture_frames(spec['latency_frames'] + 2, (rows, columns))):
        start = time.perf_counter()
        bare.track((index + 1) * 100_000_000, image, camera)
        if index >= 2:
            bare_ms.append(1e3 * (time.perf_counter() - start))
    results = {'model': spec['model'], 'bare_tracker': summary(bare_ms), 'modes': {}}
    for mode in ('latest', 'all'):
        context = rclpy.Context()
        rclpy.init(context=context)
        namespace = f'/bench_{mode}_{os.getpid()}'
        torch.manual_seed(0)
        vo = VoNode(networks=build_networks(model), model_config=Config(model=model),
                    context=context, namespace=namespace,
                    parameter_overrides=[Parameter('queue.mode', value=mode),
                                         Parameter('device', value='cpu')])
        tracked = {}
        track = vo.tracker.track

        def timed_track(stamp_ns, image, intrinsics, _track=track, _tracked=tracked):
            start = time.perf_counter()
            try:
                return _track(stamp_ns, image, intrinsics)
            finally:
                _tracked[stamp_ns] = 1e3 * (time.perf_counter() - start)
        vo.tracker.track = timed_track  # instrumentation only: times the node's own tracker
        spinner = Spinner(context, [vo]).start()  # the executor vo_node's main uses
        with tempfile.TemporaryDirectory() as folder:
            harness_spec = dict(spec, namespace=namespace, out=str(Path(folder) / 'h.json'))
            spec_path = Path(folder) / 'spec.json'
            spec_path.write_text(json.dumps(harness_spec))
            child = subprocess.run([sys.executable, '-m', 'tcsfm_ros.cli.bench',
                                    '--node-harness', str(spec_path)],
                                   timeout=spec['harness_timeout_s'], capture_output=True,
                                   text=True, env=dict(os.environ, OMP_NUM_THREADS='1'))
            written = Path(folder) / 'h.json'
            if not written.exists():
                raise RuntimeError(f'node harness failed ({child.returncode}): '
                                   f'{child.stderr[-2000:]}')
            recorded = json.loads(written.read_text())
        counters = vo._counters
        node_counts = {'received': counters.received, 'processed': counters.processed,
                       'dropped': counters.dropped, 'rejected': counters.rejected,
                       'failed': counters.failed, 'tracked': len(tracked)}
        spinner.stop()
        vo.destroy_node()
        rclpy.shutdown(context=context)
        results['modes'][mode] = _node_figures(recorded, tracked, spec)
        results['modes'][mode]['node_counters'] = node_counts
    Path(spec['out']).write_text(json.dumps(results))
    return 0


def _node_figures(recorded, tracked, spec) -> Dict[str, object]:
    """Turn the harness's stamps and the node's tracker times into latency and rate figures."""
    import numpy as np
    latency_rows = [(s, r) for s, r in recorded['latency'][2:] if r is not None]  # 2 warm-up
    e2e = [(r - s) / 1e6 for s, r in latency_rows]
    tracker = [tracked[s] for s, _ in latency_rows if s in tracked]
    overhead = [(r - s) / 1e6 - tracked[s] for s, r in latency_rows if s in tracked]
    sustained = recorded['sustained']
    got = sorted(r for _, r in sustained if r is not None)
    rate = (len(got) - 1) / ((got[-1] - got[0]) / 1e9) if len(got) > 1 else 0.0
    out = {'latency_frames': len(e2e),
           'end_to_end': summary(e2e) if e2e else None,
           'tracker_in_node': summary(tracker) if tracker else None,
           'overhead': summary(overhead) if overhead else None,
           'sustained': {'published': len(sustained), 'input_rate_hz': spec['rate_hz'],
                         'published_rate_hz': len(sustained) / recorded['published_s'],
                         'odometry_out': len(got), 'dropped_or_lost': len(sustained) - len(got),
                         'output_rate_hz': rate}}
    if overhead and tracker:
        out['overhead_fraction_of_tracker'] = float(np.median(overhead)) / float(
            np.median(tracker))
    return out


def node_section(quick: bool, threads: int, archs=None) -> Dict[str, object]:
    """Run the node benchmark in a loopback-only network namespace (``unshare -rn``)."""
    try:
        import rclpy  # noqa: F401
    except ImportError as error:
        return {'skipped': f'rclpy is not importable: {error}'}
    archs = archs or ([('tiny (quick test)', {'image_height': 64, 'image_width': 192,
                                              'encoder_width': 8,
                                              'egomotion_channels': [8] * 7})] if quick else
                      [('shipped architecture 64x192', SHIPPED_ARCH),
                       ('authors architecture 192x640', FULL_ARCH)])
    out = {}
    for label, arch in archs:
        full = arch is FULL_ARCH
        spec = {'model': arch, 'threads': threads, 'image_size': list(NODE_IMAGE_SIZE),
                'latency_frames': 5 if quick else (8 if full else 22),
                'sustained_frames': 8 if quick else (12 if full else 60),
                'rate_hz': 30.0, 'timeout_s': 60.0, 'drain_s': 60.0 if not full else 120.0,
                'harness_timeout_s': 600}
        with tempfile.TemporaryDirectory() as folder:
            spec['out'] = str(Path(folder) / 'node.json')
            spec_path = Path(folder) / 'spec.json'
            spec_path.write_text(json.dumps(spec))
            inner = (f'ip link set lo up && ROS_DOMAIN_ID={NODE_DOMAIN_ID} '
                     f'RMW_IMPLEMENTATION=rmw_fastrtps_cpp {sys.executable} -m '
                     f'tcsfm_ros.cli.bench --node-driver {spec_path}')
            command = ['unshare', '-rn', 'sh', '-c', inner]
            child = subprocess.run(command, capture_output=True, text=True, timeout=900,
                                   cwd=str(REPO))
            if child.returncode != 0:
                raise RuntimeError(f'node benchmark failed ({child.returncode}): '
                                   f'{child.stderr[-3000:]}')
            result = json.loads(Path(spec['out']).read_text())
        result['label'] = label
        result['conditions'] = (
            f'vo_node (SingleThreadedExecutor, as its main) in one process, the camera and the '
            f'Odometry recorder in a second, over Fast DDS on loopback in a private network '
            f'namespace; rgb8 {NODE_IMAGE_SIZE[1]}x{NODE_IMAGE_SIZE[0]} images with CameraInfo; '
            f'latency: one frame in flight; sustained: {spec["sustained_frames"]} frames '
            f'published at {spec["rate_hz"]:g} Hz')
        out[label] = result
    return out


# -- accuracy ------------------------------------------------------------------------------
def _kitti_root() -> Path:
    """Return the shared KITTI excerpts (see :mod:`tcsfm_ros.shared_data`)."""
    shared = find_shared_dir('data/kitti_odometry/sequences')
    if shared is None:
        return shared_dir_candidates()[0] / 'data' / 'kitti_odometry'
    return shared / 'data' / 'kitti_odometry'


def _kitti_sequences(limit: Optional[int]):
    """Return ``[(name, images, intrinsics, gt)]`` of the shared real KITTI excerpts."""
    from tcsfm_ros.data.kitti import KittiOdometrySequence
    out = []
    root = _kitti_root()
    if not (root / 'sequences').is_dir():
        print(f'tcsfm bench: no KITTI excerpts at {root} (set TCSFM_SHARED_DIR): the accuracy '
              'section has no real sequences', file=sys.stderr)
    for name in ('06', '01'):
        if not (root / 'sequences' / name).is_dir():
            continue
        sequence = KittiOdometrySequence(root, name, camera=0)
        count = len(sequence) if limit is None else min(limit, len(sequence))
        frames = [sequence.frame(i) for i in range(count)]
        out.append((f'KITTI {name} (frames 0-{count - 1}, real, grey)', frames,
                    sequence.intrinsics, sequence.poses[:count]))
    return out


def _heldout_sequences(frames: int):
    """Return the first ``frames`` frames of every held-out route, rendered in memory."""
    import numpy as np

    from tcsfm_ros.evaluation.heldout import load_heldout
    heldout = load_heldout()
    out = []
    for seed in heldout.seeds:
        route = heldout.sequence(seed)
        count = min(frames, len(route))
        rendered = [route.render(i).as_frame() for i in range(count)]
        out.append((f'held-out synthetic {seed} (frames 0-{count - 1})', rendered,
                    route.intrinsics, np.stack([f.world_T_camera for f in rendered])))
    return out, heldout.config_hash()


def _odometry_row(evaluate, gt, estimate, seconds: float, extra=None) -> Dict[str, object]:
    metrics = evaluate(gt, estimate)
    row = {alignment: m.as_dict() for alignment, m in metrics.items()}
    row['seconds'] = seconds
    row.update(extra or {})
    return row


def accuracy_section(quick: bool, threads: int, model_path: Optional[str]) -> Dict[str, object]:
    """Track the KITTI excerpts and held-out routes with the model and the baselines.

    Modes of the model: its trained passes at test time (4), 1 pass, and 4 passes + PFT
    (per frame, the paper's 20 epochs) on the frames that fit the time budget. Baselines on
    the same frames: zero motion, constant velocity (the ground-truth motion of the first
    pair: an oracle start) and ORB VO scaled by the same camera height (1.65 m).
    """
    import torch

    from tcsfm_ros.evaluation import baselines
    from tcsfm_ros.shipped_model import find_shipped_model
    try:
        from tcsfm_ros.evaluation.runner import evaluate_odometry, track_sequence
    except ImportError as error:
        return {'skipped': f'tcsfm_ros.evaluation.runner is not importable ({error})'}
    torch.set_num_threads(threads)
    path = Path(model_path) if model_path else find_shipped_model()
    if path is None or not Path(path).is_file():
        return {'skipped': f'no model: {model_path or "the shipped model is not committed yet"}'}
    from tcsfm_ros.core.checkpoint import load_checkpoint
    checkpoint = load_checkpoint(path)
    trained = checkpoint.config.egomotion.iterations
    if quick:
        kitti_frames, heldout_frames, pft_frames, pft_epochs = 6, 6, 3, 2
    else:
        kitti_frames, heldout_frames, pft_frames, pft_epochs = None, 300, 51, 20
    sequences = _kitti_sequences(kitti_frames)
    heldout, heldout_hash = _heldout_sequences(heldout_frames)
    sequences += heldout
    result = {'model': str(path), 'model_config': _model_dict(checkpoint.config.model),
              'trained_iterations': trained, 'heldout_config_hash': heldout_hash,
              'scale': 'camera height 1.65 m (DNet ground plane) for the model and ORB VO',
              'protocol': ('causal window, metric scale from the camera height; devkit '
                           't_err/r_err at the segment lengths that fit the path (10-50 m '
                           'when it is shorter than 100 m: not the KITTI benchmark lengths), '
                           'ATE RMSE; raw and with one least-squares scale factor'),
              'pft': {'epochs': pft_epochs, 'frames': pft_frames, 'mode': 'per_frame'},
              'sequences': {}}
    for name, frames, intrinsics, gt in sequences:
        rows = {}
        for label, kwargs, limit in (
                (f'model, {trained} passes', {'iterations': trained}, None),
                ('model, 1 pass', {'iterations': 1}, None),
                (f'model, {trained} passes + PFT', {
                    'iterations': trained, 'pft': 'per_frame',
                    'overrides': {'pft.epochs': pft_epochs,
                                  'pft.average_last': min(5, pft_epochs)}}, pft_frames)):
            count = len(frames) if limit is None else min(limit, len(frames))
            start = time.perf_counter()
            tracked = track_sequence(checkpoint, frames[:count], keep_depth=False, **kwargs)
            rows[label] = _odometry_row(evaluate_odometry, gt[:count], tracked.world_T_camera,
                                        time.perf_counter() - start,
                                        {'frames': count,
                                         'scale_sources': tracked.scale_source_counts()})
        images = [f.image for f in frames]
        rows['zero motion'] = _odometry_row(evaluate_odometry, gt,
                                            baselines.zero_motion(len(frames)), 0.0,
                                            {'frames': len(frames)})
        motion = baselines.first_pair_motion(gt)
        rows['constant velocity (GT first-pair motion)'] = _odometry_row(
            evaluate_odometry, gt, baselines.constant_velocity(len(frames), motion), 0.0,
            {'frames': len(frames)})
        start = time.perf_counter()
        orb = baselines.orb_vo(images, intrinsics)
        rows['ORB VO + camera-height scale'] = _odometry_row(
            evaluate_odometry, gt, orb.world_T_camera, time.perf_counter() - start,
            dict(orb.summary(), frames=len(frames)))
        result['sequences'][name] = rows
    return result


def _accuracy_tables(accuracy) -> List[str]:
    if 'skipped' in accuracy:
        return [f'Not run: {accuracy["skipped"]}']
    lines = [f'Model `{accuracy["model"]}` ({accuracy["model_config"]}); '
             f'{accuracy["protocol"]}. Scale: {accuracy["scale"]}. PFT: '
             f'{accuracy["pft"]["epochs"]} epochs per frame on the first '
             f'{accuracy["pft"]["frames"]} frames. Held-out set hash '
             f'`{accuracy["heldout_config_hash"][:12]}`.', '']
    for name, rows in accuracy['sequences'].items():
        lengths = next(iter(rows.values()))['none']['lengths_m']
        lines += [f'### {name}', '', f'Segment lengths {lengths} m.', '',
                  '| method | frames | t_err % | r_err deg/100 m | ATE m | t_err % (scaled) | '
                  'ATE m (scaled) | scale factor | s |', '|---|---|---|---|---|---|---|---|---|']
        for method, row in rows.items():
            raw, scaled = row['none'], row['scale']
            lines.append(f'| {method} | {row["frames"]} | {_num(raw["t_err_percent"])} | '
                         f'{_num(raw["r_err_deg_per_100m"])} | {_num(raw["ate_m"])} | '
                         f'{_num(scaled["t_err_percent"])} | {_num(scaled["ate_m"])} | '
                         f'{_num(scaled["scale"])} | {row["seconds"]:.1f} |')
        lines.append('')
    return lines


def _num(value, digits=3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return 'n/a'
    return f'{value:.{digits}f}'


# -- verdicts and the report ------------------------------------------------------------------
def verdicts(results: Dict[str, object]) -> List[Dict[str, object]]:
    """Compare every measured ratio with its target; each verdict says by how much."""
    rows = []
    speed = results.get('speed')
    if speed:
        for run in speed['runs']:
            d, label = run['derived'], run['label']
            rate = d['throughput']['4']['fraction_of_reference']
            rows.append(_verdict(f'model FLOP rate / {d["reference"]} ({label}, depth + 4 '
                                 f'passes)', rate, TARGETS['model_flop_rate_fraction_min'],
                                 higher_is_better=True))
            rows.append(_verdict(f'4-pass / 1-pass depth + egomotion cost ({label})',
                                 d['four_over_one_depth_plus_egomotion'],
                                 TARGETS['four_over_one_max'], higher_is_better=False))
            rows.append({'what': f'PFT epoch / 4-pass forward ({label})',
                         'value': d['pft_epoch_over_four_pass_forward'],
                         'target': f'paper {PAPER_MS["pft_epoch"]:g}/{PAPER_MS["four_pass"]:g}'
                                   f' = {d["paper_pft_epoch_over_four_pass"]:.3f}',
                         'met': None, 'by': 'reported next to the paper (no target)'})
        if speed['device'].startswith('CPU'):
            rows.append({'what': 'GPU: depth + 4 passes at 192x640 <= 5 ms', 'value': None,
                         'target': TARGETS['gpu_depth_plus_four_pass_ms_max'], 'met': None,
                         'by': 'not measured in this run (no GPU); see benchmarks/gpu.sh'})
        else:
            full = speed['runs'][0]
            ms = full['stages']['depth_plus_egomotion_fwd_inv']['4']['median_ms']
            rows.append(_verdict(f'{speed["device"]}: depth + 4 passes at 192x640 (ms)', ms,
                                 TARGETS['gpu_depth_plus_four_pass_ms_max'],
                                 higher_is_better=False))
    node = results.get('node')
    if node and 'skipped' not in node:
        for label, result in node.items():
            for mode, figures in result['modes'].items():
                if 'overhead_fraction_of_tracker' in figures:
                    rows.append(_verdict(f'node overhead / tracker time ({label}, {mode})',
                                         figures['overhead_fraction_of_tracker'],
                                         TARGETS['node_overhead_fraction_max'],
                                         higher_is_better=False))
    return rows


def _verdict(what, value, target, higher_is_better):
    met = value >= target if higher_is_better else value <= target
    if met:
        by = 'met'
    elif higher_is_better:
        short = 100 * (target - value) / target
        by = f'missed: {value / target:.2f}x the target ({short:.0f} % short)'
    else:
        over = 100 * (value - target) / target
        by = f'missed: {value / target:.2f}x the target ({over:.0f} % over)'
    return {'what': what, 'value': value, 'target': target, 'met': bool(met), 'by': by}


def _ms(stats) -> str:
    if not stats:
        return 'n/a'
    return f'{stats["median_ms"]:.2f} / {stats["p90_ms"]:.2f}'


def _speed_tables(speed) -> List[str]:
    lines = [f'Device: **{speed["device"]}**, torch {speed["torch"]}, '
             f'`torch.set_num_threads({speed["threads"]})`.', '']
    lines += ['| reference | median ms | GFLOP/s (median) | GFLOP/s (best) |', '|---|---|---|---|']
    for key, ref in list(speed['references'].items()) + [('after', speed['reference_after'])]:
        name = ref['what'] + (' (again, after the model runs)' if key == 'after' else '')
        lines.append(f'| {name} | {ref["median_ms"]:.2f} | {ref["gflops_per_s"]:.1f} | '
                     f'{ref["gflops_per_s_best"]:.1f} |')
    for run in speed['runs']:
        st, d = run['stages'], run['derived']
        lines += ['', f'### {run["label"]}', '', f'Weights: {run["weights"]}. Times in ms, '
                  'median / p90.', '', '| stage | median / p90 ms |', '|---|---|']
        lines.append(f'| pre-processing (uint8 {KITTI_SIZE[1]}x{KITTI_SIZE[0]} RGB -> resize '
                     f'-> tensor) | {_ms(st["preprocess"])} |')
        lines.append(f'| depth forward (1 frame) | {_ms(st["depth_forward"])} |')
        lines.append('| one egomotion pass (one network call, forward + inverse batched) | '
                     f'{_ms(st["egomotion_network_call_fwd_inv"])} |')
        lines.append(f'| warp (forward + inverse batched) | {_ms(st["warp_fwd_inv"])} |')
        lines.append('| warp, pixel grid rebuilt every call | '
                     f'{_ms(st["warp_fwd_inv_grid_rebuilt"])} |')
        for p in PASSES:
            lines.append(f'| {p}-pass egomotion (fwd + inv, with final warp) | '
                         f'{_ms(st["egomotion_passes_fwd_inv"][str(p)])} |')
        for p in PASSES:
            lines.append(f'| depth + {p}-pass egomotion (the per-frame network work) | '
                         f'{_ms(st["depth_plus_egomotion_fwd_inv"][str(p)])} |')
        for p in (1, 4):
            lines.append(f'| depth + {p}-pass egomotion, forward direction only | '
                         f'{_ms(st["depth_plus_egomotion_forward_only"][str(p)])} |')
        pft = st['pft_epoch']
        lines.append(f'| one PFT epoch (see below) | {_ms(pft)} |')
        lines.append(f'| PFT fixed cost per window (weight copy, initial + averaged '
                     f'predictions) | {pft["fixed_cost_ms"]:.2f} |')
        tr = run['tracker_per_frame_4_pass']
        lines.append(f'| **whole tracker per frame** (Tracker.track, 4 passes, camera-height '
                     f'scale) | {_ms(tr["total"])} |')
        for name, stats in tr['stages'].items():
            lines.append(f'| &nbsp; of which {name} | {_ms(stats)} |')
        lines += ['', '| ratio | this run | paper (Titan V) |', '|---|---|---|']
        lines.append(f'| 4-pass / 1-pass, depth + egomotion (fwd + inv) | '
                     f'{d["four_over_one_depth_plus_egomotion"]:.3f} | 27/18 = '
                     f'{d["paper_four_over_one"]:.3f} |')
        lines.append(f'| 4-pass / 1-pass, depth + egomotion (forward only) | '
                     f'{d["four_over_one_depth_plus_egomotion_forward_only"]:.3f} | 27/18 = '
                     f'{d["paper_four_over_one"]:.3f} |')
        lines.append(f'| 4-pass / 1-pass, egomotion alone | '
                     f'{d["four_over_one_egomotion_only"]:.3f} | – |')
        lines.append(f'| PFT epoch / 4-pass forward | {d["pft_epoch_over_four_pass_forward"]:.3f}'
                     f' | 32/27 = {d["paper_pft_epoch_over_four_pass"]:.3f} |')
        lines += ['', f'Throughput against the {d["reference"]} of this run:', '',
                  '| passes | GFLOP / frame | GFLOP/s achieved | fraction of the matmul rate |',
                  '|---|---|---|---|']
        for p in PASSES:
            t = d['throughput'][str(p)]
            lines.append(f'| {p} | {t["gflop_per_frame"]:.3f} | {t["gflops_per_s"]:.1f} | '
                         f'{100 * t["fraction_of_reference"]:.1f} % |')
        lines.append(f'| depth forward alone | {run["flops_depth_forward"] / 1e9:.3f} | '
                     f'{d["depth_forward_gflops_per_s"]:.1f} | '
                     f'{100 * d["depth_forward_fraction_of_reference"]:.1f} % |')
        if 'variants_depth_plus_4_pass' in run:
            lines += ['', 'Before/after, depth + 4-pass egomotion, same run:', '',
                      '| variant | median / p90 ms | speed-up vs before |', '|---|---|---|']
            for row in run['variants_depth_plus_4_pass']:
                lines.append(f'| {row["variant"]} | {_ms(row)} | '
                             f'{row["speedup_vs_before"]:.2f}x |')
        lines += ['', f'One PFT epoch = {pft["contains"]}']
    return lines


def render(results: Dict[str, object], gpu: Sequence[Dict[str, object]] = ()) -> str:
    """Return the markdown report of a results dict (and of committed GPU results)."""
    before, after = results['conditions_before'], results['conditions_after']
    lines = ['# tcsfm_ros benchmarks', '',
             f'Command: `{results["command"]}` ({results["wall_s"]:.0f} s). '
             f'Threads: `torch.set_num_threads({results["threads"]})`. '
             f'`tcsfm train` processes running: {before["tcsfm_train_processes"]} at the start, '
             f'{after["tcsfm_train_processes"]} at the end; load average at the start '
             f'{_load(before)}, at the end {_load(after)}.', '']
    if results['quick']:
        lines += ['**Quick run** (tiny sizes, few repetitions): a test of the machinery, not '
                  'figures to quote.', '']
    lines += ['## Targets', '', '| target | measured | goal | verdict |', '|---|---|---|---|']
    for row in results['verdicts']:
        value = 'n/a' if row['value'] is None else f'{row["value"]:.3f}'
        goal = row['target'] if isinstance(row['target'], str) else f'{row["target"]:g}'
        lines.append(f'| {row["what"]} | {value} | {goal} | {row["by"]} |')
    if 'speed' in results:
        lines += ['', '## Latency and throughput (CPU)', ''] + _speed_tables(results['speed'])
    lines += ['', '## GPU', '']
    if gpu:
        for entry in gpu:
            lines += [f'From `benchmarks/{entry["file"]}` (`benchmarks/gpu.sh`).', '']
            lines += _speed_tables(entry['speed'])
    else:
        lines.append('GPU figures are **not measured yet**: no GPU was available to this run. '
                     '`benchmarks/gpu.sh` (ROS-free core only, under 6 minutes) writes '
                     '`benchmarks/gpu_<card>.json` on a machine with one; this report includes '
                     'it when it is committed.')
    if 'node' in results:
        lines += ['', '## Node overhead (vo_node over real ROS 2)', '']
        lines += _node_tables(results['node'])
    if 'accuracy' in results:
        lines += ['', '## Accuracy', ''] + _accuracy_tables(results['accuracy'])
    return '\n'.join(lines) + '\n'


def _load(conditions) -> str:
    load = conditions.get('load_average_1_5_15')
    return 'n/a' if not load else '/'.join(f'{x:.2f}' for x in load)


def _node_tables(node) -> List[str]:
    if 'skipped' in node:
        return [f'Not run: {node["skipped"]}']
    lines = []
    for label, result in node.items():
        lines += [f'### {label}', '', result['conditions'] + '.', '',
                  f'Bare tracker (no ROS, same process, same frames): '
                  f'{_ms(result["bare_tracker"])} ms.', '',
                  '| mode | end-to-end ms | tracker in node ms | overhead ms | overhead / '
                  'tracker | sustained out Hz (in Hz) | published / odometry out |',
                  '|---|---|---|---|---|---|---|']
        for mode, f in result['modes'].items():
            s = f['sustained']
            fraction = f.get('overhead_fraction_of_tracker')
            fraction = 'n/a' if fraction is None else f'{100 * fraction:.1f} %'
            lines.append(f'| {mode} | {_ms(f["end_to_end"])} | {_ms(f["tracker_in_node"])} | '
                         f'{_ms(f["overhead"])} | {fraction} | {s["output_rate_hz"]:.2f} '
                         f'({s["published_rate_hz"]:.1f}) | {s["published"]} / '
                         f'{s["odometry_out"]} |')
        lines.append('')
    return lines


# -- the command -----------------------------------------------------------------------------
def _conditions() -> Dict[str, object]:
    """Record what else ran on the machine (training jobs contaminate CPU timings)."""
    others = []
    try:
        listing = subprocess.run(['pgrep', '-af', 'tcsfm train'], capture_output=True,
                                 text=True, timeout=10).stdout
        others = [line for line in listing.splitlines() if 'pgrep' not in line]
    except (OSError, subprocess.SubprocessError):
        pass
    load = os.getloadavg() if hasattr(os, 'getloadavg') else None
    return {'unix_time': time.time(), 'host_cpus': os.cpu_count(),
            'load_average_1_5_15': list(load) if load else None,
            'tcsfm_train_processes': len(others), 'python': platform.python_version()}


def run(args) -> Dict[str, object]:
    """Run the selected sections and return the results dict (also written to JSON + md)."""
    import torch

    from tcsfm_ros.core.device import select_device
    device = select_device(args.device)
    torch.set_num_threads(args.threads)
    sections = [s.strip() for s in args.sections.split(',') if s.strip()]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        raise SystemExit(f'tcsfm bench: unknown section(s) {unknown} (known: {SECTIONS})')
    results = {'command': ' '.join(['tcsfm', 'bench'] + list(args.argv)), 'quick': args.quick,
               'threads': args.threads, 'conditions_before': _conditions(), 'targets': TARGETS,
               'paper_ms_titan_v': PAPER_MS}
    started = time.perf_counter()
    if 'speed' in sections:
        print('speed ...', flush=True)
        results['speed'] = speed_section(device, args.quick, args.threads)
    if 'node' in sections:
        print('node ...', flush=True)
        results['node'] = node_section(args.quick, args.threads)
    if 'accuracy' in sections:
        print('accuracy ...', flush=True)
        results['accuracy'] = accuracy_section(args.quick, args.threads, args.model)
    results['conditions_after'] = _conditions()
    results['wall_s'] = time.perf_counter() - started
    results['verdicts'] = verdicts(results)
    return results


def main(argv=None) -> int:
    """Entry point of ``python -m tcsfm_ros.cli.bench`` (also the hidden node workers)."""
    parser = argparse.ArgumentParser(prog='tcsfm bench')
    _arguments(parser)
    parser.add_argument('--node-driver', help=argparse.SUPPRESS)
    parser.add_argument('--node-harness', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.node_driver:
        return _node_driver(args)
    if args.node_harness:
        return _node_harness(args)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    return _handle(args)


def _arguments(parser):
    parser.add_argument('--quick', action='store_true',
                        help='tiny sizes and few repetitions (a test of the machinery, not '
                             'figures to quote)')
    parser.add_argument('--sections', default=','.join(SECTIONS),
                        help=f'comma-separated subset of {",".join(SECTIONS)} (default: all)')
    parser.add_argument('--device', default='cpu', help='cpu | cuda | cuda:N | auto')
    parser.add_argument('--threads', type=int, default=2,
                        help='torch.set_num_threads (default 2: this machine)')
    parser.add_argument('--model', default=None,
                        help='checkpoint for the accuracy section (default: the shipped model)')
    parser.add_argument('--out', default=str(DEFAULT_OUT),
                        help='folder for the JSON and markdown results (default: benchmarks/)')
    parser.add_argument('--name', default=None,
                        help='base name of the files (default: results, or results_quick)')
    parser.add_argument('--no-markdown', action='store_true', help='write the JSON only')


def _handle(args) -> int:
    results = run(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = args.name or ('results_quick' if args.quick else 'results')
    json_path = out / f'{name}.json'
    json_path.write_text(json.dumps(results, indent=1, default=_plain) + '\n')
    written = [json_path]
    if not args.no_markdown:
        markdown = render(results, _load_gpu(out))
        md_path = out / f'{name}.md'
        md_path.write_text(markdown)
        written.append(md_path)
        print(markdown)
    print('wrote ' + ', '.join(str(p) for p in written))
    return 0


def _load_gpu(out: Path) -> List[Dict[str, object]]:
    found = []
    for path in sorted(out.glob('gpu_*.json')):
        try:
            found.append(dict(json.loads(path.read_text()), file=path.name))
        except (OSError, ValueError):
            continue
    return found


def _plain(value):
    if hasattr(value, 'item'):
        return value.item()
    if dataclasses.is_dataclass(value):
        return dataclasses.asdict(value)
    raise TypeError(f'not JSON serialisable: {type(value).__name__}')


def add_parser(subparsers):
    """Register ``bench``."""
    parser = subparsers.add_parser(
        'bench', help='latency, throughput, node overhead and accuracy benchmarks',
        description='Measure per-stage latency, FLOP rate against a matmul measured in the '
                    'same run, node overhead over ROS 2 and accuracy against baselines; write '
                    'benchmarks/results.json and results.md.')
    _arguments(parser)

    def handler(args):
        args.argv = sys.argv[2:] if len(sys.argv) > 2 and sys.argv[1] == 'bench' else []
        return _handle(args)
    parser.set_defaults(handler=handler)


if __name__ == '__main__':
    sys.exit(main())
