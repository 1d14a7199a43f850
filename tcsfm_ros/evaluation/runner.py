"""Run the tracker over a whole sequence and score it: the engine of ``tcsfm eval`` (no ROS).

Two functions are the interface other tools import (``tcsfm bench`` among them):

* :func:`track_sequence` runs :class:`~tcsfm_ros.core.tracker.Tracker` over every frame of a
  sequence and returns a :class:`TrackedSequence`: ``world_T_camera`` ``[N,4,4]`` (metres; the
  camera's optical frame at frame i in the optical frame of frame 0, KITTI's ground-truth
  convention), the metric depth of every frame, scales and per-stage timings.
* :func:`evaluate_odometry` scores a trajectory against ground truth with the KITTI devkit's
  segment errors (t_err %, r_err deg/100 m, :mod:`~tcsfm_ros.evaluation.kitti_odometry`) and the
  ATE (m, :mod:`~tcsfm_ros.evaluation.ate_rpe`), each for the two alignments of the paper's
  protocol: ``'none'`` (raw: the metric scale the tracker recovered from the camera height) and
  ``'scale'`` (one least-squares scale factor for the whole trajectory).

Depth is scored with :func:`evaluate_depth_maps` (Eigen metrics; raw metric depth and per-image
median scaling) against exact synthetic depth or LiDAR frames (Garg crop, 80 m cap), and
:func:`constant_depth_floor` gives the floor any depth prediction must beat.
"""

from dataclasses import dataclass, field
import math
from pathlib import Path
import time
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
from torch import nn

from tcsfm_ros.core.checkpoint import Checkpoint, load_checkpoint
from tcsfm_ros.core.config import Config
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.tracker import Tracker
from tcsfm_ros.evaluation import ate_rpe, kitti_odometry
from tcsfm_ros.evaluation.depth import (depth_error_by_row_band, evaluate_depth_dataset,
                                        MAX_DEPTH, METRIC_NAMES, MIN_DEPTH, RowBandErrors)
from tcsfm_ros.evaluation.kitti_odometry import segment_lengths, SegmentErrors
from tcsfm_ros.evaluation.trajectory import as_poses, path_distances, relative_to_first

#: The two alignments every figure is given for, and what each means.
ALIGNMENTS = {
    'none': 'raw: no alignment, the metric scale the tracker recovered (camera height)',
    'scale': "one least-squares scale factor for the whole trajectory (the paper's protocol; "
             's = sum(gt . est) / sum(est . est) over the first-frame-relative positions)',
}
#: The two depth alignments: the metric depth as output, and per-image median scaling.
DEPTH_ALIGNMENTS = {
    'none': 'raw metric depth (scale from the camera height), clipped to the depth range',
    'median': 'per-image median scaling (median(gt) / median(pred) over the valid pixels)',
}
#: Nominal frame spacing used when plain images come without stamps (10 Hz, ns).
NOMINAL_PERIOD_NS = 100_000_000

Networks = Tuple[nn.Module, nn.Module]
ModelLike = Union[str, Path, Checkpoint, Tuple[Config, Networks]]


# --- tracking ----------------------------------------------------------------------------------

@dataclass
class TrackedSequence:
    """What :func:`track_sequence` returns, one entry per input frame.

    Attributes:
        world_T_camera: ``[N,4,4]`` float64: the camera's optical frame at frame i in the
            optical frame of frame 0 (x right, y down, z forward), metres; the first pose is the
            identity. Comparable with KITTI ground truth re-expressed relative to its first pose.
        depth: ``[N,h,w]`` float32 metric depth (m) at network resolution, scale applied; None
            when ``keep_depth=False``.
        intrinsics: :class:`Intrinsics` of ``depth`` (network resolution).
        stamps_ns: ``[N]`` int64 input stamps.
        scales: ``[N]`` metres per network depth unit used for each frame.
        scale_sources: per frame, the tracker's scale source (``camera_height``, ...).
        quality: ``[N]`` final photometric residual (NaN for frame 0).
        timings_ms: ``{stage: [N] float64}`` per-stage wall time (NaN where a stage did not
            run for a frame, e.g. ``egomotion`` on frame 0, ``pft`` without PFT).
        wall_s: wall time of the whole run (loading the images included).
        config: the config the tracker ran with.

    """

    world_T_camera: np.ndarray
    depth: Optional[np.ndarray]
    intrinsics: Intrinsics
    stamps_ns: np.ndarray
    scales: np.ndarray
    scale_sources: List[str]
    quality: np.ndarray
    timings_ms: Dict[str, np.ndarray]
    wall_s: float
    config: Config = field(repr=False)

    def __len__(self) -> int:
        """Return the number of frames."""
        return int(self.world_T_camera.shape[0])

    def head(self, count: int) -> 'TrackedSequence':
        """Return the first ``count`` frames.

        With the causal window this is exactly what a run on those frames alone gives; with
        the centred window the last of them was finished with its successor in view.
        """
        count = min(int(count), len(self))
        if count < 1:
            raise ValueError(f'count must be >= 1, got {count}')
        return TrackedSequence(
            self.world_T_camera[:count].copy(),
            None if self.depth is None else self.depth[:count],
            self.intrinsics, self.stamps_ns[:count], self.scales[:count],
            self.scale_sources[:count], self.quality[:count],
            {k: v[:count] for k, v in self.timings_ms.items()},
            self.wall_s * count / len(self), self.config)

    def timing_summary(self) -> Dict[str, float]:
        """Return ``{stage: mean ms over the frames it ran on}``, plus ``total`` (ms per frame).

        ``total`` is the mean of the per-frame sums of the stages; ``wall_ms_per_frame`` is the
        run's wall time (image loading included) over the frame count.
        """
        out = {}
        stacked = []
        for stage, values in sorted(self.timings_ms.items()):
            finite = values[np.isfinite(values)]
            out[stage] = float(np.mean(finite)) if finite.size else float('nan')
            stacked.append(np.nan_to_num(values, nan=0.0))
        out['total'] = float(np.mean(np.sum(stacked, axis=0))) if stacked else float('nan')
        out['wall_ms_per_frame'] = 1e3 * self.wall_s / max(len(self), 1)
        return out

    def scale_source_counts(self) -> Dict[str, int]:
        """Return how many frames used each scale source."""
        counts: Dict[str, int] = {}
        for source in self.scale_sources:
            counts[source] = counts.get(source, 0) + 1
        return counts


def evaluation_config(checkpoint_config: Config,
                      overrides: Optional[Mapping[str, Any]] = None) -> Config:
    """Return the config an evaluation runs: the checkpoint's model, loss and iterations.

    Like ``vo_node`` and ``tcsfm replay``, the ``scale``, ``pft``, ``camera`` and ``input``
    sections are the defaults (camera-height scale, 1.65 m; PFT off; level camera), not what
    the checkpoint recorded for training; unlike them, ``egomotion.iterations`` defaults to the
    number the model was *trained* with (the "T/T" evaluation), window causal. ``overrides``
    are dotted names (``{'egomotion.iterations': 4, 'pft.mode': 'per_frame'}``).
    """
    base = Config(model=checkpoint_config.model, loss=checkpoint_config.loss)
    base = base.with_overrides({
        'egomotion.iterations': checkpoint_config.egomotion.iterations,
        'egomotion.average_forward_inverse':
            checkpoint_config.egomotion.average_forward_inverse})
    return base.with_overrides(dict(overrides or {}))


def _resolve_model(model: ModelLike) -> Tuple[Config, Any]:
    """Return ``(config, networks_or_checkpoint)`` for the accepted model forms."""
    if isinstance(model, (str, Path)):
        model = load_checkpoint(model)
    if isinstance(model, Checkpoint):
        return model.config, model
    if (isinstance(model, tuple) and len(model) == 2 and isinstance(model[0], Config)
            and isinstance(model[1], tuple) and len(model[1]) == 2):
        return model
    raise TypeError('model must be a checkpoint path, a Checkpoint or (Config, (depth, '
                    f'egomotion)); got {type(model).__name__}')


def _frames(frames, intrinsics: Optional[Intrinsics], stamps_ns, limit: Optional[int]):
    """Yield ``(stamp_ns, image, intrinsics)`` from Frames, a FrameSource or plain images."""
    if stamps_ns is not None:
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    for index, item in enumerate(frames):
        if limit is not None and index >= limit:
            return
        if hasattr(item, 'image'):
            image = item.image
            k = intrinsics if intrinsics is not None else item.intrinsics
            stamp = int(item.stamp_ns) if stamps_ns is None else int(stamps_ns[index])
        else:
            if intrinsics is None:
                raise ValueError('plain images need intrinsics')
            image, k = np.asarray(item), intrinsics
            stamp = index * NOMINAL_PERIOD_NS if stamps_ns is None else int(stamps_ns[index])
        yield stamp, image, k


def track_sequence(model: ModelLike, frames: Union[Sequence, Iterable],
                   intrinsics: Optional[Intrinsics] = None, *,
                   iterations: Optional[int] = None, pft: Union[bool, str, None] = None,
                   scale_source: Optional[str] = None,
                   overrides: Optional[Mapping[str, Any]] = None,
                   stamps_ns: Optional[Sequence[int]] = None, device: Any = 'cpu',
                   limit: Optional[int] = None, keep_depth: bool = True,
                   progress: Optional[Callable[[int, Optional[int]], None]] = None
                   ) -> TrackedSequence:
    """Run the streaming tracker over every frame of a sequence.

    Args:
        model: a checkpoint path, a loaded :class:`Checkpoint`, or ``(config, (depth_network,
            egomotion_network))`` (networks used as given: e.g. oracles in tests). With a
            checkpoint the config is :func:`evaluation_config` of its embedded one; with a
            ``(config, networks)`` pair it is ``config`` itself; the keyword arguments below
            then override it.
        frames: a :class:`~tcsfm_ros.data.frames.FrameSource` or a sequence of ``Frame`` (each
            with ``image``, ``intrinsics``, ``stamp_ns``), or a sequence / ``[N,H,W,3]`` array
            of uint8 RGB images (``[H,W]`` mono8 works too, replicated by the tracker), which
            then need ``intrinsics``.
        intrinsics: of the input images (pixels at the input size); overrides the frames' own.
        iterations: feedback passes at test time (``egomotion.iterations``); None: the config's.
        pft: ``False``/``'off'``, ``True``/``'per_frame'`` (the paper's test-time fine-tuning)
            or ``'continual'``; None: the config's.
        scale_source: ``'camera_height'`` (default of the evaluation config), ``'network'`` or
            ``'fixed'`` (``scale.mode``).
        overrides: further dotted config overrides (``{'egomotion.window': 'centred'}``),
            applied last.
        stamps_ns: ``[N]`` stamps (ns); default the frames' own, or 10 Hz for plain images.
        device: torch device for the networks.
        limit: track only the first ``limit`` frames.
        keep_depth: keep the per-frame depth maps (``[N,h,w]`` float32; 49 MB per 1000 frames
            at 64 x 192).
        progress: called as ``progress(frames_done, total_or_None)`` after every frame.

    Returns:
        A :class:`TrackedSequence` with one pose per input frame (``input.stride`` must be 1).

    """
    config, held = _resolve_model(model)
    if isinstance(held, Checkpoint):
        config = evaluation_config(config)
        networks = held.networks(device)
    else:
        networks = held
    extra: Dict[str, Any] = {}
    if iterations is not None:
        extra['egomotion.iterations'] = int(iterations)
    if pft is not None:
        extra['pft.mode'] = {True: 'per_frame', False: 'off'}.get(pft, pft)
    if scale_source is not None:
        extra['scale.mode'] = scale_source
    extra.update(dict(overrides or {}))
    config = config.with_overrides(extra) if extra else config
    if config.input.stride != 1:
        raise ValueError('track_sequence needs input.stride = 1 (one pose per frame)')
    tracker = Tracker(config, networks, device)
    total = len(frames) if hasattr(frames, '__len__') else None
    if total is not None and limit is not None:
        total = min(total, limit)
    estimates = []
    start = time.perf_counter()
    seen = 0
    for stamp, image, k in _frames(frames, intrinsics, stamps_ns, limit):
        estimate = tracker.track(stamp, image, k)
        if estimate is not None:
            estimates.append(estimate)
        seen += 1
        if progress is not None:
            progress(seen, total)
    last = tracker.finish()
    if last is not None:
        estimates.append(last)
    wall = time.perf_counter() - start
    if not estimates:
        raise ValueError('no frames to track')
    if len(estimates) != seen:
        raise RuntimeError(f'{seen} frames in but {len(estimates)} estimates out')
    odom_T_camera = np.stack([e.odom_T_camera for e in estimates])
    world_T_camera = np.linalg.inv(odom_T_camera[0]) @ odom_T_camera
    stages = sorted({stage for e in estimates for stage in e.timings_ms})
    timings = {stage: np.array([e.timings_ms.get(stage, np.nan) for e in estimates])
               for stage in stages}
    depth = np.stack([e.depth for e in estimates]).astype(np.float32) if keep_depth else None
    return TrackedSequence(
        world_T_camera=world_T_camera, depth=depth, intrinsics=estimates[0].intrinsics,
        stamps_ns=np.array([e.stamp_ns for e in estimates], dtype=np.int64),
        scales=np.array([e.scale for e in estimates]),
        scale_sources=[e.scale_source for e in estimates],
        quality=np.array([e.quality for e in estimates]), timings_ms=timings, wall_s=wall,
        config=config)


# --- odometry metrics --------------------------------------------------------------------------

@dataclass(frozen=True)
class OdometryMetrics:
    """Odometry figures of one trajectory (or a pool of them) under one alignment.

    Attributes:
        alignment: ``'none'`` or ``'scale'`` (see :data:`ALIGNMENTS`).
        t_err_percent: mean devkit translational segment error (%), NaN without segments.
        r_err_deg_per_100m: mean devkit rotational segment error (deg/100 m), NaN likewise.
        ate_m: ATE, RMSE of the position errors (m) after the alignment (evo's APE, translation
            part), over the first-frame-relative trajectories.
        scale: the factor applied to the estimated translations (1 for ``none``).
        scale_defined: False when the estimate has no translation at all, so every scale fits
            equally (then ``scale`` = 1 and the figures equal the raw ones).
        lengths_m: the segment lengths used (m).
        num_segments: segments averaged.
        num_frames: poses compared.
        path_length_m: ground-truth path length (m).
        segments: the per-segment devkit errors (for pooling sequences).
        ate_sse: sum of squared position errors (m^2, for pooling).

    """

    alignment: str
    t_err_percent: float
    r_err_deg_per_100m: float
    ate_m: float
    scale: float
    scale_defined: bool
    lengths_m: Tuple[float, ...]
    num_segments: int
    num_frames: int
    path_length_m: float
    segments: SegmentErrors = field(repr=False)
    ate_sse: float = field(repr=False, default=float('nan'))

    def as_dict(self) -> Dict[str, Any]:
        """Return the figures as plain data (no per-segment arrays)."""
        return {'alignment': self.alignment, 't_err_percent': self.t_err_percent,
                'r_err_deg_per_100m': self.r_err_deg_per_100m, 'ate_m': self.ate_m,
                'scale': self.scale, 'scale_defined': self.scale_defined,
                'lengths_m': list(self.lengths_m), 'num_segments': self.num_segments,
                'num_frames': self.num_frames, 'path_length_m': self.path_length_m}


def evaluate_odometry(gt, estimate, lengths: Optional[Sequence[float]] = None,
                      step_size: int = kitti_odometry.STEP_SIZE) -> Dict[str, OdometryMetrics]:
    """Score an estimated trajectory against ground truth, raw and scale-aligned.

    Args:
        gt: ``[N,4,4]`` ground-truth ``world_T_camera`` (camera optical frame, metres; any
            world frame: both are re-expressed relative to their first pose).
        estimate: ``[N,4,4]`` estimated ``world_T_camera`` of the same frames (e.g.
            :attr:`TrackedSequence.world_T_camera`), metres.
        lengths: devkit segment lengths (m); default :func:`segment_lengths` of the GT path
            length (the devkit's 100..800 m shorter than the path, else 10..50 m).
        step_size: segment start spacing in frames (devkit: 10).

    Returns:
        ``{'none': OdometryMetrics, 'scale': OdometryMetrics}``: t_err (%) and r_err
        (deg/100 m) from :func:`tcsfm_ros.evaluation.kitti_odometry.evaluate` (the official
        devkit segment errors) and ATE (m) from :func:`tcsfm_ros.evaluation.ate_rpe.ape`, for
        no alignment and for one least-squares scale factor (the same factor for all three
        figures). The scale alignment never rotates or shifts the estimate.
    """
    gt = relative_to_first(as_poses(gt))
    estimate = relative_to_first(as_poses(estimate))
    if gt.shape != estimate.shape:
        raise ValueError(f'{gt.shape[0]} GT poses vs {estimate.shape[0]} estimated poses')
    path_length = float(path_distances(gt)[-1]) if len(gt) else 0.0
    lengths = tuple(float(x) for x in (segment_lengths(path_length) if lengths is None
                                       else lengths))
    moving = bool(np.any(np.abs(estimate[:, :3, 3]) > 0))
    out = {}
    for alignment in ALIGNMENTS:
        devkit_alignment = alignment if (moving or alignment == 'none') else 'none'
        result = kitti_odometry.evaluate(gt, estimate, devkit_alignment, lengths, step_size)
        ape = ate_rpe.ape(gt, estimate, alignment=devkit_alignment)
        if devkit_alignment == 'scale' and not math.isclose(ape.transform.scale, result.scale,
                                                            rel_tol=1e-9):
            raise RuntimeError('the devkit and the ATE used different scale factors')
        out[alignment] = OdometryMetrics(
            alignment, result.t_err_percent, result.r_err_deg_per_100m, ape.stats.rmse,
            float(result.scale), moving or alignment == 'none', lengths,
            result.num_segments, int(gt.shape[0]), path_length, result.segments,
            ape.stats.sse)
    return out


def frame_yaws(poses) -> np.ndarray:
    """Return ``[N-1]`` rotations (rad) about the camera's y (down) axis between frames.

    ``poses`` ``[N,4,4]`` ``world_T_camera`` in the camera optical frame (x right, y down, z
    forward); the yaw of ``camera_{i}_T_camera_{i+1}`` is ``atan2(R[0,2], R[2,2])``, positive
    for a turn to the right.
    """
    poses = as_poses(poses)
    relative = np.linalg.inv(poses[:-1]) @ poses[1:]
    return np.arctan2(relative[:, 0, 2], relative[:, 2, 2])


def yaw_rate_gain(gts: Sequence, estimates: Sequence) -> Dict[str, float]:
    """Fit ``estimated yaw = gain * true yaw + offset`` over all consecutive frame pairs.

    A gain below 1 means turns are under-rotated (heading drifts in every turn), an offset a
    steady bias on straight road. ``gts`` and ``estimates`` are lists of ``[N_k,4,4]``
    ``world_T_camera`` trajectories (same frames). Returns ``{'gain', 'offset_deg_per_frame',
    'pairs', 'turning_pairs'}`` (turning: |true yaw| > 0.2 deg); gain and offset are NaN when
    the true yaws do not vary (a straight route).
    """
    if len(gts) != len(estimates):
        raise ValueError(f'{len(gts)} GT trajectories vs {len(estimates)} estimates')
    true, estimated = [], []
    for gt, estimate in zip(gts, estimates):
        gt, estimate = as_poses(gt), as_poses(estimate)
        if gt.shape != estimate.shape:
            raise ValueError(f'{gt.shape[0]} GT poses vs {estimate.shape[0]} estimated poses')
        if len(gt) > 1:
            true.append(frame_yaws(gt))
            estimated.append(frame_yaws(estimate))
    true = np.concatenate(true) if true else np.zeros(0)
    estimated = np.concatenate(estimated) if estimated else np.zeros(0)
    gain = offset = float('nan')
    if true.size >= 2 and np.std(true) > 1e-6:
        gain, offset = np.polyfit(true, estimated, 1)
    return {'gain': float(gain), 'offset_deg_per_frame': float(np.degrees(offset)),
            'pairs': int(true.size),
            'turning_pairs': int(np.sum(np.abs(true) > math.radians(0.2)))}


def pool_odometry(results: Sequence[Mapping[str, OdometryMetrics]]
                  ) -> Dict[str, OdometryMetrics]:
    """Pool several sequences' :func:`evaluate_odometry` results, as the devkit does.

    t_err / r_err are the means over the segments of *all* sequences; the ATE is the RMSE over
    the frames of all sequences (each aligned on its own); ``scale`` is the mean of the
    per-sequence factors; ``path_length_m`` the sum.
    """
    if not results:
        raise ValueError('nothing to pool')
    out = {}
    for alignment in ALIGNMENTS:
        parts = [r[alignment] for r in results]
        segments = SegmentErrors.concatenate([p.segments for p in parts])
        t_err, r_err = segments.mean()
        frames = sum(p.num_frames for p in parts)
        lengths = tuple(sorted({x for p in parts for x in p.lengths_m}))
        out[alignment] = OdometryMetrics(
            alignment, t_err, r_err, math.sqrt(sum(p.ate_sse for p in parts) / frames),
            float(np.mean([p.scale for p in parts])), all(p.scale_defined for p in parts),
            lengths, len(segments), frames, sum(p.path_length_m for p in parts), segments,
            sum(p.ate_sse for p in parts))
    return out


# --- depth metrics -----------------------------------------------------------------------------

def resize_depth(depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize a depth map as monodepth2 does: bilinear on the disparity, then inverted."""
    depth = np.asarray(depth, dtype=np.float32)
    if depth.shape == (height, width):
        return depth
    disparity = 1.0 / np.maximum(depth, 1e-6)
    resized = cv2.resize(disparity, (width, height), interpolation=cv2.INTER_LINEAR)
    return 1.0 / np.maximum(resized, 1e-9)


@dataclass(frozen=True)
class DepthMetrics:
    """Depth figures of a set of images under one alignment.

    Attributes:
        alignment: ``'none'`` or ``'median'`` (see :data:`DEPTH_ALIGNMENTS`).
        metrics: the means over images of :data:`~tcsfm_ros.evaluation.depth.METRIC_NAMES`
            (``abs_rel``, ``sq_rel``, ``rmse`` m, ``rmse_log``, ``a1`` = delta < 1.25, ``a2``,
            ``a3``).
        num_images: images averaged.
        crop: ``'garg'`` or None (whole image).
        max_depth_m: the cap (GT beyond it is not evaluated; predictions are clipped to it).
        ratio_median: median of the per-image median-scaling ratios (1 for ``none``).
        per_image: ``{name: [num_images]}`` (for pooling).

    """

    alignment: str
    metrics: Dict[str, float]
    num_images: int
    crop: Optional[str]
    max_depth_m: float
    ratio_median: float
    per_image: Dict[str, np.ndarray] = field(repr=False)

    def as_dict(self) -> Dict[str, Any]:
        """Return the figures as plain data."""
        return {'alignment': self.alignment, **self.metrics, 'num_images': self.num_images,
                'crop': self.crop, 'max_depth_m': self.max_depth_m,
                'ratio_median': self.ratio_median}


def evaluate_depth_maps(gt_depths: Iterable[np.ndarray], pred_depths: Iterable[np.ndarray],
                        crop: Optional[str] = None, min_depth: float = MIN_DEPTH,
                        max_depth: float = MAX_DEPTH,
                        alignments: Sequence[str] = tuple(DEPTH_ALIGNMENTS)
                        ) -> Dict[str, DepthMetrics]:
    """Score predicted depth maps against GT depth, raw and per-image median-scaled.

    Args:
        gt_depths: ``[H,W]`` GT depth maps (m, 0 = no measurement): exact synthetic depth or
            projected LiDAR.
        pred_depths: matching predictions (m) at any resolution (e.g. the network's, from
            :attr:`TrackedSequence.depth`); each is resized to its GT's size with
            :func:`resize_depth`.
        crop: ``'garg'`` (the Eigen-split crop, for KITTI-sized LiDAR frames) or None.
        min_depth: GT must exceed it; predictions are clipped to ``[min_depth, max_depth]``.
        max_depth: GT must be below it (80 m: the synthetic sky at exactly 80 m is excluded).
        alignments: which of :data:`DEPTH_ALIGNMENTS` to compute.

    Returns:
        ``{alignment: DepthMetrics}``.
    """
    pairs = [(np.asarray(g, dtype=np.float64), resize_depth(p, *np.shape(g)))
             for g, p in zip(gt_depths, pred_depths)]
    if not pairs:
        raise ValueError('no depth maps to evaluate')
    out = {}
    for alignment in alignments:
        if alignment not in DEPTH_ALIGNMENTS:
            raise ValueError(f'unknown depth alignment {alignment!r}: one of '
                             f'{sorted(DEPTH_ALIGNMENTS)}')
        result = evaluate_depth_dataset(pairs, min_depth=min_depth, max_depth=max_depth,
                                        crop=crop, median_scaling=alignment == 'median')
        out[alignment] = DepthMetrics(alignment, dict(result.metrics), len(pairs), crop,
                                      max_depth, float(np.median(result.ratios)),
                                      result.per_image)
    return out


def pool_depth(results: Sequence[DepthMetrics]) -> DepthMetrics:
    """Pool :class:`DepthMetrics` of one alignment: the mean over all images of all sets."""
    if not results:
        raise ValueError('nothing to pool')
    per_image = {name: np.concatenate([r.per_image[name] for r in results])
                 for name in METRIC_NAMES}
    first = results[0]
    return DepthMetrics(first.alignment, {n: float(np.mean(v)) for n, v in per_image.items()},
                        sum(r.num_images for r in results), first.crop, first.max_depth_m,
                        float(np.median([r.ratio_median for r in results])), per_image)


def constant_depth_floor(gt_depths: Iterable[np.ndarray], crop: Optional[str] = None,
                         min_depth: float = MIN_DEPTH,
                         max_depth: float = MAX_DEPTH) -> DepthMetrics:
    """Return the depth metrics of a constant prediction, median-scaled per image.

    Every image is predicted as one constant depth; median scaling then makes it the median
    GT depth of the image. A depth network must beat this floor to have learned anything
    about the scene's structure (0.403 Abs Rel on the shared LiDAR frames, no crop).
    """
    gts = [np.asarray(g, dtype=np.float64) for g in gt_depths]
    return evaluate_depth_maps(gts, [np.ones_like(g, dtype=np.float32) for g in gts], crop,
                               min_depth, max_depth, alignments=('median',))['median']


def depth_maps_by_row_band(gt_depths: Iterable[np.ndarray],
                           pred_depths: Optional[Iterable[np.ndarray]] = None, bands: int = 6,
                           crop: Optional[str] = None, max_depth: float = MAX_DEPTH,
                           median_scaling: bool = True) -> RowBandErrors:
    """Return where the depth error is (:func:`depth_error_by_row_band`) for depth maps.

    Args:
        gt_depths: ``[H,W]`` GT depth maps (m, 0 = no measurement).
        pred_depths: matching predictions (m) at any resolution, resized to the GT's size with
            :func:`resize_depth` as :func:`evaluate_depth_maps` does; None: the constant-depth
            floor (one depth per image, so median scaling makes it the image's median GT).
        bands: horizontal bands, top to bottom.
        crop: ``'garg'`` or None.
        max_depth: the cap (m).
        median_scaling: per-image median scaling (as the ``median`` alignment).
    """
    gts = [np.asarray(g, dtype=np.float64) for g in gt_depths]
    preds = [np.ones_like(g) for g in gts] if pred_depths is None else list(pred_depths)
    if len(preds) != len(gts):
        raise ValueError(f'{len(gts)} GT depth maps but {len(preds)} predictions')
    preds = [resize_depth(p, *g.shape) for g, p in zip(gts, preds)]
    return depth_error_by_row_band(zip(gts, preds), bands=bands, max_depth=max_depth,
                                   crop=crop, median_scaling=median_scaling)
