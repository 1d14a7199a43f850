"""Run the tracker over a whole sequence: :func:`track_sequence` and its :class:`TrackedSequence`.

No ROS. :func:`track_sequence` runs :class:`~tcsfm_ros.core.tracker.Tracker` over every frame
of a sequence and returns ``world_T_camera`` ``[N,4,4]`` (metres; the camera's optical frame at
frame i in the optical frame of frame 0, KITTI's ground-truth convention), the metric depth of
every frame, scales, the sources of every frame's motion and per-stage timings.
:func:`evaluation_config` is the config it runs.
"""


from dataclasses import dataclass, field
from pathlib import Path
import time
from types import SimpleNamespace
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from torch import nn

from tcsfm_ros.core.checkpoint import Checkpoint, load_checkpoint
from tcsfm_ros.core.config import Config
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.sources import SOURCE_FIELDS, sources_summary
from tcsfm_ros.core.tracker import Tracker


NOMINAL_PERIOD_NS = 100_000_000
#: The per-frame source fields of :class:`TrackedSequence` (sliced by ``head``).
_PER_FRAME_SOURCES = ('rotation_sources', 'direction_sources', 'step_sources',
                      'geometry_fallbacks', 'geometry_tracks', 'geometry_inliers')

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
        rotation_sources, direction_sources, step_sources: per frame, where its rotation,
            translation direction and step length came from (the Estimate's
            ``rotation_source``, ...; ``geometry``, ``network``, ``road``, ...).
        geometry_fallbacks: per frame, why the geometric stage fell back ('' when it was
            used or is off).
        geometry_tracks, geometry_inliers: ``[N]`` int tracked corners and essential-matrix
            inliers (0 with ``geometry.mode: off``).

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
    rotation_sources: List[str] = field(default_factory=list)
    direction_sources: List[str] = field(default_factory=list)
    step_sources: List[str] = field(default_factory=list)
    geometry_fallbacks: List[str] = field(default_factory=list)
    geometry_tracks: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    geometry_inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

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
            self.wall_s * count / len(self), self.config,
            **{name: getattr(self, name)[:count] for name in _PER_FRAME_SOURCES})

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

    def source_frames(self) -> List[SimpleNamespace]:
        """Return one Estimate-like record of the source fields per frame (for pooling)."""
        return [SimpleNamespace(**dict(zip(SOURCE_FIELDS, values)), geometry_tracks=int(tracks),
                                geometry_inliers=int(inliers))
                for *values, tracks, inliers in zip(
                    self.rotation_sources, self.direction_sources, self.step_sources,
                    self.geometry_fallbacks, self.geometry_tracks, self.geometry_inliers)]

    def source_counts(self) -> Dict[str, Any]:
        """Return the frames per rotation, direction and step source and per fallback.

        :func:`tcsfm_ros.core.sources.sources_summary`: ``{'rotation_sources': {'geometry':
        40, ...}, 'direction_sources': ..., 'step_sources': ..., 'geometry_fallbacks': ...,
        'geometry_inliers_median': ..., 'geometry_frames': ...}`` (an empty value, a
        fallback of '', is not counted).
        """
        return sources_summary(self.source_frames())


def evaluation_config(checkpoint_config: Config,
                      overrides: Optional[Mapping[str, Any]] = None) -> Config:
    """Return the config an evaluation runs: the checkpoint's model, loss and iterations.

    Like ``vo_node`` and ``tcsfm replay``, the ``scale``, ``pft``, ``camera`` and ``input``
    sections are :meth:`Config.run_defaults` (camera-height scale, 1.65 m; PFT off; level
    camera; the geometric stage with the road step), not what
    the checkpoint recorded for training; unlike them, ``egomotion.iterations`` defaults to the
    number the model was *trained* with (the "T/T" evaluation), window causal. ``overrides``
    are dotted names (``{'egomotion.iterations': 4, 'pft.mode': 'per_frame'}``).
    """
    base = Config.run_defaults(checkpoint_config.model, checkpoint_config.loss)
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
        frames: a :class:`~tcsfm_ros.data.frames.FrameSource` or a sequence of its
            ``DatasetFrame`` (each with ``image``, ``intrinsics``, ``stamp_ns``), or a
            sequence / ``[N,H,W,3]`` array of uint8 RGB images (``[H,W]`` mono8 works too,
            replicated by the tracker), which then need ``intrinsics``.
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
    config, networks = _tracking_setup(model, device, iterations, pft, scale_source, overrides)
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
    return _tracked_sequence(estimates, wall, keep_depth, config)


def _tracking_setup(model: ModelLike, device, iterations, pft, scale_source,
                    overrides) -> Tuple[Config, Networks]:
    """Return the config and networks :func:`track_sequence` runs (its arguments' meaning)."""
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
    return config, networks


def _tracked_sequence(estimates, wall: float, keep_depth: bool,
                      config: Config) -> TrackedSequence:
    """Stack the tracker's per-frame estimates into a :class:`TrackedSequence`."""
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
        config=config, rotation_sources=[e.rotation_source for e in estimates],
        direction_sources=[e.direction_source for e in estimates],
        step_sources=[e.step_source for e in estimates],
        geometry_fallbacks=[e.geometry_fallback for e in estimates],
        geometry_tracks=np.array([e.geometry_tracks for e in estimates], dtype=np.int64),
        geometry_inliers=np.array([e.geometry_inliers for e in estimates], dtype=np.int64))
