"""The networks, frames and tracker runs that ``tcsfm bench``'s speed section times.

:class:`Workload` holds randomly initialised networks of one :class:`ModelConfig` (timing does
not depend on the weights) and two random frames ``[1,3,H,W]`` at the model's size;
:class:`Variant` says how the networks are run (grad mode, memory format, batching).
:func:`tracker_stream` runs the real :class:`~tcsfm_ros.core.tracker.Tracker` over shifted
crops of one texture at KITTI size. Times in ms.
"""

import contextlib
import copy
import dataclasses
import time

from tcsfm_ros.bench.timing import KITTI_INTRINSICS, KITTI_SIZE, measure, summary, sync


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


def pft_epoch(work: Workload, reps: int, epochs: int, iterations: int = 4):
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


def preprocess_fn(model, device):
    """Return a callable: the tracker's pre-processing of one uint8 KITTI-size RGB frame.

    :func:`tcsfm_ros.core.preprocess.network_input` and ``to_tensor``, what
    :class:`~tcsfm_ros.core.tracker.Tracker` runs on every frame (no networks are needed).
    """
    import numpy as np

    from tcsfm_ros.core.config import Config
    from tcsfm_ros.core.geometry.camera import Intrinsics
    from tcsfm_ros.core.preprocess import network_input, to_tensor
    config = Config(model=model)
    image = np.random.default_rng(0).integers(0, 256, KITTI_SIZE + (3,), dtype=np.uint8)
    camera = Intrinsics(*KITTI_INTRINSICS, KITTI_SIZE[1], KITTI_SIZE[0])

    def run():
        return to_tensor(network_input(image, camera, config).image, device)
    return run


def tracker_stream(work: Workload, device, frames: int, passes: int = 4, pft=None,
                   refine=None):
    """Run the real :class:`Tracker` over ``frames`` frames; per-frame total and stage times.

    The frames are smoothly shifted crops of one random texture at KITTI size, so the
    egomotion and scale stages see a changing image; PFT off unless ``pft`` (a
    :class:`PFTConfig`) is given, the pose refinement as the config's default unless
    ``refine`` (an ``egomotion.refine`` value: ``'off'``, ``'photometric'``) is given. The
    forwards run in torch, as every other figure of the ``speed`` section (the ``backends``
    section times the others). Returns ``{'total': summary, 'stages': {stage: summary}}``
    (ms per frame).
    """
    import numpy as np

    from tcsfm_ros.core.config import Config, EgomotionConfig, InferenceConfig
    from tcsfm_ros.core.geometry.camera import Intrinsics
    from tcsfm_ros.core.tracker import Tracker
    config = Config(model=work.model, egomotion=EgomotionConfig(iterations=passes),
                    inference=InferenceConfig(backend='torch'))
    if pft is not None:
        config = dataclasses.replace(config, pft=pft)
    if refine is not None:
        config = config.with_overrides({'egomotion.refine': refine})
    tracker = Tracker(config, (work.depth_network, work.egomotion_network), device)
    rng = np.random.default_rng(1)
    texture = rng.integers(0, 256, (KITTI_SIZE[0], KITTI_SIZE[1] + 2 * frames + 8, 3),
                           dtype=np.uint8)
    camera = Intrinsics(*KITTI_INTRINSICS, KITTI_SIZE[1], KITTI_SIZE[0])
    totals, stages = [], {}
    for index in range(frames + 2):
        image = np.ascontiguousarray(texture[:, 2 * index:2 * index + KITTI_SIZE[1]])
        sync(device)
        start = time.perf_counter()
        estimate = tracker.track((index + 1) * 100_000_000, image, camera)
        sync(device)
        elapsed = 1e3 * (time.perf_counter() - start)
        if index < 2:  # the first frame has no egomotion; the second is warm-up
            continue
        totals.append(elapsed)
        for name, value in estimate.timings_ms.items():
            stages.setdefault(name, []).append(value)
        stages.setdefault('other (integration, output copies)', []).append(
            elapsed - sum(estimate.timings_ms.values()))
    return {'total': summary(totals), 'stages': {k: summary(v) for k, v in stages.items()}}


def has_refine_setting() -> bool:
    """Whether this build's :class:`EgomotionConfig` has the ``refine`` setting (issue 22)."""
    from tcsfm_ros.core.config import EgomotionConfig
    return 'refine' in {f.name for f in dataclasses.fields(EgomotionConfig)}


def refine_cost(work: Workload, device, frames: int, refine_off) -> dict:
    """Time the tracker with ``egomotion.refine: photometric``; its cost against refine off.

    Args:
        work: the networks of one model config.
        device: torch device.
        frames: timed frames (as :func:`tracker_stream`).
        refine_off: :func:`tracker_stream` of the same frames with the refinement off.

    Returns:
        ``{'refine_off', 'refine_on'}`` (whole tracker per frame, ms summaries), the refine-on
        run's ``stages``, ``extra_ms`` (median on - median off) and ``extra_fraction_of_tracker``
        (that over the refine-off median); ``refine_stage`` and its fraction when the tracker
        times the refinement as a stage of its own (a stage named ``refine...``). Without the
        setting in this build: ``{'skipped': why}``.
    """
    if not has_refine_setting():
        return {'skipped': 'this build has no egomotion.refine setting'}
    on = tracker_stream(work, device, frames, refine='photometric')
    off_ms, on_ms = refine_off['total']['median_ms'], on['total']['median_ms']
    stage = next((v for k, v in on['stages'].items() if k.startswith('refine')), None)
    return {'refine_off': refine_off['total'], 'refine_on': on['total'],
            'stages': on['stages'], 'extra_ms': on_ms - off_ms,
            'extra_fraction_of_tracker': (on_ms - off_ms) / off_ms,
            'refine_stage': stage,
            'refine_stage_fraction_of_tracker':
                None if stage is None else stage['median_ms'] / off_ms}
