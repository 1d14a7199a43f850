"""Overfit both networks to one rendered pair with the full self-supervised objective.

The smallest end-to-end exercise of the method: exact depth and motion are known, the
networks start from random weights (or from a checkpoint's, ``initial_model``: the paper
starts from a pre-trained checkpoint too), and every step runs the complete loss (both
directions, the feedback-coupled egomotion with gradients through all passes). It checks that
the pieces fit together and learn; it is not a way to train a usable model.
"""

import dataclasses
from dataclasses import dataclass, field
import math
import time
from typing import List, Optional

import torch
from torch import nn

from tcsfm_ros.core.checkpoint import build_networks, load_checkpoint
from tcsfm_ros.core.config import Config, EgomotionConfig, LossConfig, ModelConfig
from tcsfm_ros.core.coupling import combine_forward_inverse
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.networks.depth import depth_to_sigma
from tcsfm_ros.core.objective import self_supervised_objective
from tcsfm_ros.data.street import StreetScene

KITTI_00 = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376)


@dataclass(frozen=True)
class OverfitSettings:
    """What to render and how to optimise (lengths in m, angles in rad)."""

    steps: int = 200
    seed: int = 0
    learning_rate: float = 3e-4  # depth; the egomotion network gets twice this (as the paper)
    motion: tuple = (0.05, 0.0, 1.0, 0.0, 0.03, 0.0)  # log(target_T_source), [t, r]
    street_half_width_m: float = 3.0
    # Replace the depth network by the rendered exact depth of both views (clipped to the
    # model's depth range), so that only the egomotion network learns: a diagnostic that
    # separates the egomotion side (network, coupling, loss) from depth learning.
    exact_depth: bool = False
    # A checkpoint of ours whose weights start both networks (its model section must equal
    # config.model); None: random weights (seeded). The pair is rendered either way.
    initial_model: Optional[str] = None
    config: Config = field(default_factory=lambda: Config(
        model=ModelConfig(image_height=64, image_width=192, encoder_width=16,
                          egomotion_channels=(16, 16, 32, 32, 64, 64, 64)),
        egomotion=EgomotionConfig(iterations=4), loss=LossConfig.paper()))


@dataclass
class OverfitStep:
    """Metrics after one step: losses, and the 4-pass pose error against the exact motion."""

    step: int
    total: float
    photometric: float
    rotation_error_rad: float
    translation_error_rel: float
    seconds: float


@dataclass
class OverfitResult:
    """The per-step history and the exact and final estimates."""

    history: List[OverfitStep]
    true_xi: List[float]
    final_xi: List[float]  # the estimate the tracker would output (see _estimate)
    final_forward_xi: List[float]  # 4-pass forward estimate ~ log(target_T_source), [6]
    final_depth: torch.Tensor  # [H,W] m
    true_depth: torch.Tensor   # [H,W] m
    target_image: torch.Tensor  # [3,H,W] in [0,1]


def pose_errors(xi: torch.Tensor, true_xi: torch.Tensor):
    """Return ``(rotation angle error (rad), translation error relative to |t|)`` of a twist.

    The translation error is taken after the best non-negative scale factor (monocular motion
    is only known up to scale), so it measures the direction and is 1 for a zero or opposite
    estimate.
    """
    estimate = se3.exp(xi.double())
    truth = se3.exp(true_xi.double())
    relative = estimate[:3, :3].T @ truth[:3, :3]
    cos_angle = ((torch.trace(relative) - 1.0) / 2.0).clamp(-1.0, 1.0)
    t, t_true = estimate[:3, 3], truth[:3, 3]
    scale = max(float(t @ t_true) / max(float(t @ t), 1e-12), 0.0)
    return math.acos(float(cos_angle)), float((scale * t - t_true).norm() / t_true.norm())


def _estimate(out, config: Config) -> torch.Tensor:
    """Return the pose estimate ``[6]`` the tracker would output for this pair.

    With ``egomotion.average_forward_inverse`` (the default) that is the SE(3) average of the
    4-pass forward and inverted inverse estimates (``(xi_f - xi_i) / 2`` for ``se3_exp``),
    otherwise the forward estimate, as a twist ``log(target_T_source)``.
    """
    forward, inverse = out.forward[0].xi.detach(), out.inverse[0].xi.detach()
    if config.egomotion.average_forward_inverse:
        return se3.log(combine_forward_inverse(forward, inverse,
                                               config.model.parameterisation))[0]
    return forward[0]


class ExactDisparity(nn.Module):
    """A stand-in depth network that answers with fixed sigmoid disparities.

    Args:
        depths: ``[N,1,H,W]`` z-depth (m) of the ``N`` views the objective passes, in its
            order (target first, then the sources); clipped to ``[min_depth, max_depth]``.
        model: the depth range that maps depth to the sigmoid output.

    """

    def __init__(self, depths: torch.Tensor, model: ModelConfig):
        super().__init__()
        depths = depths.clamp(model.min_depth, model.max_depth)
        self.register_buffer('sigma', depth_to_sigma(depths, model.min_depth, model.max_depth))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Return the stored ``[N,1,H,W]`` sigmoid disparity for ``images`` ``[N,3,H,W]``."""
        if images.shape[0] != self.sigma.shape[0] or images.shape[-2:] != self.sigma.shape[-2:]:
            raise ValueError(f'ExactDisparity holds {tuple(self.sigma.shape)}, got images '
                             f'{tuple(images.shape)}')
        return self.sigma


# The causal pair of a tracker driving forward: the source (earlier view) 1 m behind the
# target, log(target_T_source) with t_z < 0 (camera z forward), yaw 0.03 rad, a little sideways.
CAUSAL_MOTION = (-0.05, 0.0, -1.0, 0.0, -0.03, 0.0)


def _initial_networks(settings: OverfitSettings):
    """Return ``(depth, egomotion)``: random (after the caller's seed) or a checkpoint's."""
    model = settings.config.model
    if settings.initial_model is None:
        return build_networks(model)
    checkpoint = load_checkpoint(settings.initial_model)
    if checkpoint.config.model != model:
        differing = [f.name for f in dataclasses.fields(model)
                     if getattr(model, f.name) != getattr(checkpoint.config.model, f.name)]
        raise ValueError(f'{settings.initial_model}: its model differs from the overfit '
                         f'settings in {", ".join(differing)}')
    return checkpoint.networks('cpu')


def overfit_pair(settings: OverfitSettings = OverfitSettings(), device='cpu',
                 progress=None) -> OverfitResult:
    """Render a pair, then run ``settings.steps`` Adam steps of the full objective.

    ``progress`` (optional) is called with each :class:`OverfitStep`.
    """
    torch.manual_seed(settings.seed)
    model = settings.config.model
    intrinsics = KITTI_00.scaled(model.image_width, model.image_height)
    scene = StreetScene(seed=settings.seed, half_width_m=settings.street_half_width_m)
    true_xi = torch.tensor(settings.motion, dtype=torch.float64)
    target, target_depth = scene.render(intrinsics, torch.eye(4, dtype=torch.float64))
    source, source_depth = scene.render(intrinsics, se3.exp(true_xi))
    target, source = target[None].to(device), source[None].to(device)
    k = intrinsics.batch_matrix(1, device=device)
    depth_network, egomotion_network = _initial_networks(settings)
    if settings.exact_depth:
        depth_network = ExactDisparity(torch.stack([target_depth, source_depth]), model)
    depth_network.to(device).train()
    egomotion_network.to(device).train()
    optimiser = torch.optim.Adam([
        {'params': depth_network.parameters(), 'lr': settings.learning_rate},
        {'params': egomotion_network.parameters(), 'lr': 2 * settings.learning_rate}],
        betas=(0.9, 0.999))
    history, start = [], time.perf_counter()
    for step in range(settings.steps + 1):
        out = self_supervised_objective(depth_network, egomotion_network, target, [source], k,
                                        model, settings.config.loss,
                                        settings.config.egomotion.iterations)
        estimate = _estimate(out, settings.config).cpu()
        rotation_error, translation_error = pose_errors(estimate, true_xi)
        record = OverfitStep(step, out.total.item(), out.terms['photometric_forward'].item(),
                             rotation_error, translation_error, time.perf_counter() - start)
        history.append(record)
        if progress is not None:
            progress(record)
        if step == settings.steps:
            break
        optimiser.zero_grad(set_to_none=True)
        out.total.backward()
        optimiser.step()
    return OverfitResult(history, true_xi.tolist(), estimate.tolist(),
                         out.forward[0].xi[0].detach().cpu().tolist(),
                         out.depth_target[0, 0].detach().cpu(), target_depth[0],
                         target[0].cpu())
