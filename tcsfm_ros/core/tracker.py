"""The streaming API: ``Tracker(config, networks, device).track(stamp_ns, image, intrinsics)``.

One implementation serves the ROS node, bag replay, evaluation and benchmarks. Per frame:

1. pre-process: RGB uint8 ``[H,W,3]`` (or mono ``[H,W]``, replicated and flagged) -> optional
   centre crop to the network's aspect ratio -> resize to the network input, intrinsics
   rescaled the way the model expects (pixel-centre correct for ours, the authors' plain
   scaling for imported checkpoints);
2. depth of the new frame, computed once and cached for the next frame;
3. optional PFT of the depth encoder on the window (``pft.mode``), then the T-pass
   feedback-coupled egomotion between the previous frame (source) and this one (target) on
   the (refined) depth; then, with ``egomotion.refine: photometric``, each direction's pose is
   refined photometrically (:mod:`tcsfm_ros.core.refine`, networks frozen, kept only where the
   photometric error fell); optionally averaged with the inverse direction;
4. scale (network unit, camera height with a temporal median, or fixed), the optional motion
   prior of a ground vehicle on the metric motion (``motion.model``, :mod:`tcsfm_ros.core.
   motion`), and integration: ``odom_T_base`` per REP-105 (the odometry frame is the base
   frame at the first frame).

The window is causal by default (the source precedes the target): a robot cannot wait for the
next frame. ``egomotion.window: centred`` is the paper's window: a frame is finished when the
next one arrives, so PFT sees both neighbours, and output is one frame late.
"""

from collections import deque
from dataclasses import dataclass, field
import time
from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np
import torch
from torch import nn

from tcsfm_ros.core import losses
from tcsfm_ros.core.backends import tracker_forwards
from tcsfm_ros.core.config import CameraConfig, Config, PFTMode, ScaleMode
from tcsfm_ros.core.coupling import (average_forward_inverse, forward_inverse_egomotion,
                                     motion_from_vector)
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.geometry.warp import WarpConvention
from tcsfm_ros.core.hybrid import HybridMotion, MotionSources
from tcsfm_ros.core.motion import MotionPrior
from tcsfm_ros.core.networks.depth import disparity_to_depth, flip_post_process
from tcsfm_ros.core.pft import DepthFineTuner
from tcsfm_ros.core.preprocess import network_input, PreprocessError, to_tensor
from tcsfm_ros.core.refine import refine_pose, RefineSettings
from tcsfm_ros.core.scale import estimate_camera_height


def base_T_camera_matrix(camera: CameraConfig) -> np.ndarray:
    """Return the ``[4,4]`` float64 pose (m) of the camera's optical frame in the base frame.

    From ``camera.base_T_camera_rpy`` (rad, fixed axes X, Y, Z) and ``base_T_camera_xyz`` (m);
    the default is the REP-103 optical rotation with no offset.
    """
    rotation = se3.rotation_from_rpy(*camera.base_T_camera_rpy)
    return se3.from_rotation_translation(
        rotation, torch.tensor(camera.base_T_camera_xyz, dtype=torch.float64)).numpy()


class TrackerError(ValueError):
    """An input the tracker cannot process; the message names what is wrong."""


def _check_dtype(device: torch.device, dtype: torch.dtype) -> None:
    """Raise :class:`TrackerError` when ``device`` cannot compute in ``dtype`` (MPS: float64)."""
    try:
        ones = torch.ones(2, 2, dtype=dtype, device=device)
        ones.matmul(ones)
    except (RuntimeError, TypeError) as error:
        raise TrackerError(f'inference.dtype={str(dtype).replace("torch.", "")} is not '
                           f'supported on device {device} ({error}); use '
                           f'inference.dtype=float32 or another device') from None


@dataclass(kw_only=True)  # keyword fields: the required ones follow the sources' defaults
class Estimate(MotionSources):
    """What the tracker knows after one frame (lengths in m, angles in rad).

    Attributes:
        stamp_ns: the input stamp.
        index: number of frames processed before this one.
        odom_T_base: ``[4,4]`` float64 pose of the base frame in the odometry frame.
        odom_T_camera: ``[4,4]`` float64 pose of the camera's optical frame in ``odom``.
        previous_T_camera: ``[4,4]`` float64 motion of the camera since the previous processed
            frame (identity for the first frame).
        depth: ``[h,w]`` float32 metric depth at network resolution.
        intrinsics: :class:`Intrinsics` of ``depth``.
        scale: metres per network depth unit in use.
        scale_source: ``network``, ``camera_height``, ``camera_height_held`` (no ground in this
            frame: the last good value is kept), ``camera_height_unavailable`` (no ground seen
            yet: the network unit is used) or ``fixed``.
        quality: final photometric residual over valid pixels of the forward direction with
            the motion in use (refined or not; lower is better; NaN for the first frame).
        was_mono: the input had one channel and was replicated (out of distribution for a
            colour-trained model).
        timings_ms: per-stage wall time (``refine`` when the refinement ran).
        refine_applied: the pose refinement ran and was kept for at least one direction
            (forward, and inverse when averaged); False when off, rejected or first frame.
        refine_error_before: photometric error of the network estimate, mean over the
            directions refined (NaN when the refinement did not run).
        refine_error_after: the same with the pose in use after refinement (equals
            ``refine_error_before`` when every direction was discarded).
        refine_iterations: LM iterations run (all pyramid levels; 0 when it did not run).
        motion_translation_change_deg: angle (deg) by which the motion prior
            (``motion.model``, :mod:`tcsfm_ros.core.motion`) turned this frame's translation
            (NaN with ``free`` and for the first frame).
        motion_rotation_change_deg: angle (deg) of the rotation change the prior made.
        motion_contradiction: the prior turned the translation by more than
            ``motion.contradiction_deg`` on a step of at least ``motion.min_step_m`` (a
            large sideways or backward component of the estimate).
        motion_contradictions: such frames since the tracker (re)started.
        motion_reverse: ``nonholonomic`` is moving backwards (``motion.allow_reverse``).
        tag: what the caller passed to :meth:`Tracker.track` with this frame (None if
            nothing): with a centred window the estimate of a frame comes one call later.

    And where the motion came from, the fields of
    :class:`~tcsfm_ros.core.hybrid.MotionSources` (``rotation_source``, ``direction_source``,
    ``step_source``, ``geometry_fallback``, ``geometry_tracks``, ``geometry_inliers``,
    ``geometry_parallax_px``, ``road_pitch_deg``, ``road_region``).

    """

    stamp_ns: int
    index: int
    odom_T_base: np.ndarray
    odom_T_camera: np.ndarray
    previous_T_camera: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    scale: float
    scale_source: str
    quality: float
    was_mono: bool
    timings_ms: Dict[str, float] = field(default_factory=dict)
    refine_applied: bool = False
    refine_error_before: float = float('nan')
    refine_error_after: float = float('nan')
    refine_iterations: int = 0
    motion_translation_change_deg: float = float('nan')
    motion_rotation_change_deg: float = float('nan')
    motion_contradiction: bool = False
    motion_contradictions: int = 0
    motion_reverse: bool = False
    tag: Any = None


@dataclass
class _NetworkView:
    """A frame as the networks see it, in the tracker's window (kept until the next frame)."""

    image: torch.Tensor            # [1,3,h,w] in [0,1]
    sigma: torch.Tensor            # [1,1,h,w] sigmoid disparity (refined once estimated)
    depth: Optional[torch.Tensor]  # [1,1,h,w] network units, set once estimated
    k: torch.Tensor                # [1,3,3]
    stamp_ns: int
    intrinsics: Intrinsics
    was_mono: bool
    timings: Dict[str, float]
    image_input: Optional[np.ndarray] = None  # [H,W(,3)] uint8 (geometry, road step)
    k_input: Optional[np.ndarray] = None      # [3,3] float64 intrinsics of image_input
    tag: Any = None                           # the caller's, returned as Estimate.tag


class Tracker:
    """Streaming monocular visual odometry with the coupled depth and egomotion networks."""

    def __init__(self, config: Config, networks: Tuple[nn.Module, nn.Module], device='cpu',
                 observer: Optional[Callable[[str, Dict[str, Any]], None]] = None):
        """Hold the networks (moved to ``device`` and ``inference.dtype``, channels-last, eval).

        ``observer``, when given, is called as ``observer(stage, values)`` with the tensors
        of each stage of every frame (``'input'``: ``image`` [1,3,h,w], ``k``; ``'depth'``:
        ``sigma``, ``depth`` [1,1,h,w] in network units; ``'scale'``: ``ground``, the
        :class:`~tcsfm_ros.core.scale.GroundEstimate` of ``scale.*``, in every scale mode;
        ``'egomotion'``: ``forward``, ``inverse``
        :class:`~tcsfm_ros.core.coupling.EgomotionEstimate`). It is for inspection
        (conformance tests, debugging) and must not modify them.
        """
        self.config = config
        self.device = torch.device(device)
        self.dtype = torch.float64 if config.inference.dtype == 'float64' else torch.float32
        _check_dtype(self.device, self.dtype)
        self._observer = observer
        depth_network, egomotion_network = networks
        # channels_last: 1.3-1.5x faster depth + 4 passes on CPU (benchmarks/results.md).
        self.depth_network = depth_network.to(self.device, self.dtype,
                                              memory_format=torch.channels_last)
        self.depth_network.eval()
        self.egomotion_network = egomotion_network.to(self.device, self.dtype,
                                                      memory_format=torch.channels_last)
        self.egomotion_network.eval()
        model = config.model
        self._convention = WarpConvention(model.warp_convention.value)
        camera = config.camera
        base_R_camera = se3.rotation_from_rpy(*camera.base_T_camera_rpy)
        self.base_T_camera = base_T_camera_matrix(camera)
        self._prior = MotionPrior(config.motion, self.base_T_camera)
        # Up (base +z) seen from the camera: the expected ground normal.
        self._up = base_R_camera.T[:, 2].to(self.device, self.dtype)
        self._centred = config.egomotion.window == 'centred'
        # geometry.*: the rotation, direction and step from tracked corners and the road
        # (core/hybrid.py); None keeps the network's motion at the scale in use.
        geometry = config.geometry
        self._hybrid = None
        if geometry.mode != 'off' or geometry.step != 'network':
            self._hybrid = HybridMotion(geometry, config.scale.camera_height_m,
                                        -self._up.double().cpu().numpy())
        self._refine = None
        if config.egomotion.refine == 'photometric':
            self._refine = RefineSettings.from_config(config.egomotion)
        # inference.backend: the forwards (torch: the networks); ``forwards`` says what runs
        # what, with which threads. PFT fine-tunes the torch depth network.
        self._depth_forward, self._egomotion_forward, self.forwards = tracker_forwards(
            config.inference, config.pft.mode is not PFTMode.OFF, model, self.depth_network,
            self.egomotion_network, self.device, self.dtype)
        self._fine_tuner = None
        if config.pft.mode is not PFTMode.OFF:
            self._fine_tuner = DepthFineTuner(self.depth_network, self.egomotion_network,
                                              model, config.loss, config.pft,
                                              config.egomotion.iterations)
        self.reset()

    def reset(self):
        """Forget the frame buffer, the scale history and the trajectory."""
        self._previous: Optional[_NetworkView] = None
        self._pending: Optional[_NetworkView] = None
        self._odom_T_camera = self.base_T_camera.copy()
        self._scales = deque(maxlen=self.config.scale.filter_window)
        self._frames_seen = 0
        self._prior.reset()
        self._processed = 0
        if self._hybrid is not None:
            self._hybrid.reset()
        if getattr(self, '_fine_tuner', None) is not None:
            self._fine_tuner.reset()

    # -- stages -------------------------------------------------------------------------
    def _preprocess(self, image: np.ndarray, intrinsics: Intrinsics):
        """Return ``([1,3,h,w]`` network input, its :class:`Intrinsics`, was_mono)."""
        try:
            prepared = network_input(image, intrinsics, self.config)
        except PreprocessError as error:
            raise TrackerError(str(error)) from None
        return (to_tensor(prepared.image, self.device, self.dtype), prepared.intrinsics,
                prepared.was_mono)

    def _scale(self, depth_units: torch.Tensor, k: torch.Tensor):
        """Return ``(scale m/unit, its source, [h,w] bool ground pixels or None)``.

        The ground pixels only when the road step takes its road from them.
        """
        cfg, unit = self.config.scale, self.config.model.depth_unit_m
        ground = None
        if (cfg.mode is ScaleMode.CAMERA_HEIGHT or self._observer is not None
                or (self._hybrid is not None and self._hybrid.needs_ground)):
            # An observer sees the ground estimate in every mode (computed for it alone);
            # the road step takes its road from it.
            ground = estimate_camera_height(depth_units, k, self._up, cfg.max_ground_angle_deg,
                                            cfg.min_ground_pixels, cfg.ground_normals)
            self._observe('scale', ground=ground)
        mask = None  # the road step's ground pixels, only when it asks for them
        if ground is not None and self._hybrid is not None and self._hybrid.needs_ground:
            mask = ground.ground_mask[0, 0].cpu().numpy()
        if cfg.mode is ScaleMode.NETWORK:
            return unit, 'network', mask
        if cfg.mode is ScaleMode.FIXED:
            return cfg.fixed_scale, 'fixed', mask
        if bool(ground.valid[0]):
            self._scales.append(cfg.camera_height_m / float(ground.height[0]))
            return float(np.median(self._scales)), 'camera_height', mask
        if self._scales:
            return float(np.median(self._scales)), 'camera_height_held', mask
        return unit, 'camera_height_unavailable', mask

    def _observe(self, stage: str, **values):
        if self._observer is not None:
            self._observer(stage, values)

    def _grad_mode(self):
        """Return the autograd mode of a step: none at all unless PFT needs it.

        ``inference_mode`` skips autograd's version and view bookkeeping (about 10 % of the
        per-frame time on a CPU, benchmarks/results.md); with PFT the frames made here feed the
        fine-tuner's autograd graph, which inference tensors cannot, so it runs under
        ``no_grad`` (PFT enables gradients inside).
        """
        return torch.no_grad() if self._fine_tuner is not None else torch.inference_mode()

    # -- the public step ----------------------------------------------------------------
    def track(self, stamp_ns: int, image: np.ndarray, intrinsics: Intrinsics,
              tag: Any = None) -> Optional[Estimate]:
        """Process one frame and return the :class:`Estimate` that is ready, if any.

        Causal window (default): the estimate of this frame. Centred window
        (``egomotion.window: centred``, the paper's): the estimate of the *previous* frame,
        whose PFT window then has this frame as its second source; output is one frame late,
        and :meth:`finish` returns the last one. None when ``input.stride`` skips the frame
        or (centred) nothing is ready yet.

        Args:
            stamp_ns: capture time (ns); must increase.
            image: ``[H,W,3]`` uint8 RGB, or ``[H,W]`` mono8 (replicated to three channels).
            intrinsics: of ``image`` (undistorted pinhole).
            tag: anything the caller wants back with this frame's estimate
                (:attr:`Estimate.tag`): the tracker's window is the one place a frame waits,
                so a caller needs no map of its own to know which frame an estimate is.

        """
        with self._grad_mode():
            return self._track(stamp_ns, image, intrinsics, tag)

    def _track(self, stamp_ns, image, intrinsics, tag):
        latest = self._pending or self._previous
        if latest is not None and stamp_ns <= latest.stamp_ns:
            raise TrackerError(f'stamp {stamp_ns} ns does not increase (previous '
                               f'{latest.stamp_ns} ns): call reset() on a jump back')
        self._frames_seen += 1
        if (self._frames_seen - 1) % self.config.input.stride:
            return None
        frame = self._ingest(stamp_ns, image, intrinsics, tag)
        if not self._centred:
            return self._estimate(frame, [])
        pending, self._pending = self._pending, frame
        return None if pending is None else self._estimate(pending, [frame.image])

    def finish(self) -> Optional[Estimate]:
        """Return the estimate still held back by the centred window (None if there is none)."""
        pending, self._pending = self._pending, None
        with self._grad_mode():
            return None if pending is None else self._estimate(pending, [])

    def _ingest(self, stamp_ns, image, intrinsics, tag) -> '_NetworkView':
        timings = {}
        start = time.perf_counter()
        tensor, net_intrinsics, was_mono = self._preprocess(image, intrinsics)
        k = net_intrinsics.batch_matrix(1, self.dtype, device=self.device)
        timings['preprocess'] = 1e3 * (time.perf_counter() - start)
        self._observe('input', image=tensor, k=k)
        start = time.perf_counter()
        sigma = self._depth_forward(tensor)
        if self.config.input.flip_post_process:
            sigma = flip_post_process(sigma, self._depth_forward(torch.flip(tensor, [-1])))
        timings['depth'] = 1e3 * (time.perf_counter() - start)
        frame = _NetworkView(tensor, sigma, None, k, stamp_ns, net_intrinsics, was_mono, timings,
                             tag=tag)
        if self._hybrid is not None and self._hybrid.needs_images:
            frame.image_input = image
            frame.k_input = intrinsics.matrix(torch.float64).numpy()
        return frame

    def _estimate(self, frame: '_NetworkView', later_sources) -> Estimate:
        """Finish ``frame``: PFT on its window, scale, egomotion from the previous frame."""
        model, timings, previous = self.config.model, frame.timings, self._previous
        sigma = frame.sigma
        sources = ([previous.image] if previous is not None else []) + list(later_sources)
        if self._fine_tuner is not None and sources:
            start = time.perf_counter()
            sigma = self._fine_tuner.refine(frame.image, sources, frame.k)
            timings['pft'] = 1e3 * (time.perf_counter() - start)
        _, depth = disparity_to_depth(sigma, model.min_depth, model.max_depth)
        frame.sigma, frame.depth = sigma, depth
        self._observe('depth', sigma=sigma, depth=depth)

        start = time.perf_counter()
        scale, scale_source, ground_mask = self._scale(depth, frame.k)
        timings['scale'] = 1e3 * (time.perf_counter() - start)

        depth_m = (depth[0, 0] * scale).float().cpu().numpy()  # the Estimate's, the step's
        previous_T_camera = np.eye(4)
        quality, refined, motion, hybrid = float('nan'), {}, {}, {}
        if previous is None and self._hybrid is not None:
            self._hybrid.start(frame.image_input, frame.k_input)
            if self._hybrid.stage is not None:
                hybrid = MotionSources(geometry_fallback='first_frame').source_fields()
        if previous is not None:
            camera_T_previous, quality, refined = self._motion(frame, previous, depth, timings)
            camera_T_previous = camera_T_previous.double().cpu().numpy()
            if self._hybrid is None:
                camera_T_previous[:3, 3] *= scale
                source = 'refined_network' if refined.get('refine_applied') else 'network'
                hybrid = MotionSources(source, source, 'network').source_fields()
            else:
                start = time.perf_counter()
                camera_T_previous, fields = self._hybrid.motion(
                    frame.image_input, frame.k_input, camera_T_previous, scale, scale_source,
                    bool(refined.get('refine_applied')), depth_m,
                    frame.k[0].double().cpu().numpy(), ground_mask, timings)
                hybrid = fields.source_fields()
                timings['geometry'] = 1e3 * (time.perf_counter() - start)
            previous_T_camera = se3.inverse(torch.from_numpy(camera_T_previous)).numpy()
            # The motion prior (motion.model) acts on the final metric motion, after PFT
            # and the refinement, before the integration; free returns it unchanged.
            previous_T_camera, motion = self._prior.apply(previous_T_camera)
        self._odom_T_camera = self._odom_T_camera @ previous_T_camera
        # The window keeps the networks' view of this frame as the next one's source; the
        # caller's record leaves with the estimate (not held, with its images, one frame more).
        self._previous, tag, frame.tag = frame, frame.tag, None
        odom_T_base = self._odom_T_camera @ np.linalg.inv(self.base_T_camera)
        estimate = Estimate(
            stamp_ns=frame.stamp_ns, index=self._processed, odom_T_base=odom_T_base,
            odom_T_camera=self._odom_T_camera.copy(), previous_T_camera=previous_T_camera,
            depth=depth_m, intrinsics=frame.intrinsics,
            scale=scale, scale_source=scale_source, quality=quality,
            was_mono=frame.was_mono, timings_ms=timings, tag=tag, **refined, **motion,
            **hybrid)
        self._processed += 1
        return estimate

    def _motion(self, frame: '_NetworkView', previous: '_NetworkView', depth: torch.Tensor,
                timings):
        """Estimate ``camera_T_previous`` ``[4,4]`` (network units) from ``previous`` to ``frame``.

        The T-pass egomotion in both directions, the optional photometric refinement of each
        direction used, then the forward/inverse average. Returns ``(camera_T_previous,
        quality, refine fields of the Estimate)``; adds ``egomotion`` (and ``refine``) to
        ``timings``.
        """
        model, average = self.config.model, self.config.egomotion.average_forward_inverse
        start = time.perf_counter()
        forward, inverse = forward_inverse_egomotion(
            self._egomotion_forward, frame.image, previous.image, depth, previous.depth,
            frame.k, self.config.egomotion.iterations, model.parameterisation,
            self._convention, final_warp=self._refine is None)
        self._observe('egomotion', forward=forward, inverse=inverse)
        xi_forward, xi_inverse, refined = forward.xi, inverse.xi, {}
        if self._refine is not None:
            timings['egomotion'] = 1e3 * (time.perf_counter() - start)
            start = time.perf_counter()
            # Forward (previous into this frame) and, when averaged, inverse: one batch.
            count = 2 if average else 1
            targets, sources = [frame.image, previous.image], [previous.image, frame.image]
            result = refine_pose(
                torch.cat(targets[:count]), torch.cat(sources[:count]),
                torch.cat([depth, previous.depth][:count]), torch.cat([frame.k] * count),
                torch.cat([forward.xi, inverse.xi][:count]), model.parameterisation,
                self._convention, self._refine)
            xi_forward = result.xi[:1]
            xi_inverse = result.xi[1:] if average else xi_inverse
            quality = float(result.error_after[0])
            refined = {'refine_applied': bool(result.applied.any()),
                       'refine_error_before': float(result.error_before.mean()),
                       'refine_error_after': float(result.error_after.mean()),
                       'refine_iterations': int(result.iterations)}
            timings['refine'] = 1e3 * (time.perf_counter() - start)
        else:
            error = losses.photometric_error(frame.image, forward.warp.image)
            quality = float(losses.masked_mean(error, forward.warp.valid))
            timings['egomotion'] = 1e3 * (time.perf_counter() - start)
        ego = self.config.egomotion
        if average:
            camera_T_previous = average_forward_inverse(
                xi_forward, xi_inverse, model.parameterisation, ego.average, ego.integration)[0]
        else:
            camera_T_previous = motion_from_vector(xi_forward, model.parameterisation,
                                                   ego.integration)[0]
        return camera_T_previous, quality, refined
