"""A model of the experiments and what it predicts: depth, egomotion, pose errors, losses.

``xi`` ``[B,6]`` approximates ``log(target_T_source)`` in the model's parameterisation and depth
unit; poses are the forward direction only. See :mod:`tcsfm_ros.experiments`.
"""

from dataclasses import dataclass, replace
import math
from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np
import torch
from torch import nn

from tcsfm_ros.core import losses
from tcsfm_ros.core.checkpoint import load_checkpoint
from tcsfm_ros.core.config import Config, Parameterisation, PFTMode
from tcsfm_ros.core.coupling import (EgomotionEstimate, iterative_egomotion,
                                     source_T_target_from_vector, target_T_source_from_vector)
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.warp import inverse_warp, WarpConvention
from tcsfm_ros.core.networks.depth import disparity_to_depth
from tcsfm_ros.core.pft import DepthFineTuner
from tcsfm_ros.evaluation.scannet import rotation_error_deg, translation_angle_error_deg
from tcsfm_ros.experiments.pairs import Pair, PathLike


FORWARD, YAW = 'forward', 'yaw'   # the two pose axes of the perturbation and loss curves
#: The pose-error figures of the ablation and frame-skip tables: ``(key, caption)``.
METRICS = (('rotation_deg', 'rotation error (deg)'),
           ('translation_direction_deg', 'translation direction error (deg)'),
           ('translation_norm_error_m', 'translation norm error (m)'),
           ('photometric', 'photometric loss'))


# -- a model and what it predicts ------------------------------------------------------------

@dataclass
class Model:
    """Trained networks with the config they were trained with.

    Attributes:
        name: label in tables and plots.
        config: the checkpoint's config (model interpretation, loss, PFT settings).
        depth: depth network ``[B,3,h,w] -> [B,1,h,w]`` sigmoid disparity, eval mode.
        egomotion: egomotion network ``[B,6,h,w] -> [B,6]``, eval mode.

    """

    name: str
    config: Config
    depth: nn.Module
    egomotion: nn.Module

    @property
    def trained_iterations(self) -> int:
        """Egomotion passes the model was trained (and is deployed) with."""
        return self.config.egomotion.iterations

    @property
    def unit_m(self) -> float:
        """Metres per unit of the model's depth and translation."""
        return self.config.model.depth_unit_m


def load_model(path: PathLike, name: Optional[str] = None, device='cpu',
               preset: Optional[str] = None) -> Model:
    """Load a checkpoint (:func:`tcsfm_ros.core.checkpoint.load_checkpoint`) as a :class:`Model`.

    The default name is ``<trained iterations>-iter (step <training step>)``, or with the
    file name when the checkpoint records no step.
    """
    checkpoint = load_checkpoint(path, preset)
    depth, egomotion = checkpoint.networks(device)
    config = checkpoint.config
    if name is None:
        step = checkpoint.metadata.get('step')
        where = f'step {step}' if isinstance(step, int) else Path(path).name
        name = f'{config.egomotion.iterations}-iter ({where})'
    return Model(name, config, depth, egomotion)


def model_depth(model: Model, pair: Pair, pft: bool = False, iterations: Optional[int] = None,
                pft_epochs: Optional[int] = None) -> torch.Tensor:
    """Return the model's target depth ``[1,1,h,w]`` (model unit), optionally after PFT.

    Args:
        model: the networks.
        pair: the pair; PFT fine-tunes on ``(target, [source])``.
        pft: run per-frame parameter fine-tuning (:class:`tcsfm_ros.core.pft.DepthFineTuner`,
            a fresh copy of the trained weights, the checkpoint's PFT settings).
        iterations: egomotion passes inside the PFT objective (default: trained iterations).
        pft_epochs: override the checkpoint's PFT epochs (``average_last`` is capped to it).

    """
    cfg = model.config
    if pft:
        settings = replace(cfg.pft, mode=PFTMode.PER_FRAME)
        if pft_epochs is not None:
            settings = replace(settings, epochs=pft_epochs,
                               average_last=min(settings.average_last, pft_epochs))
        tuner = DepthFineTuner(model.depth, model.egomotion, cfg.model, cfg.loss, settings,
                               iterations or model.trained_iterations)
        sigma = tuner.refine(pair.target, [pair.source], pair.k)
    else:
        with torch.no_grad():
            sigma = model.depth(pair.target)
    _, depth = disparity_to_depth(sigma.detach(), cfg.model.min_depth, cfg.model.max_depth)
    return depth


def egomotion(model: Model, pair: Pair, depth: torch.Tensor, iterations: int,
              initial_xi: Optional[torch.Tensor] = None) -> EgomotionEstimate:
    """Run the forward feedback-coupled egomotion on ``pair`` with target ``depth`` (no grad).

    Args:
        model: the networks.
        pair: the pair.
        depth: ``[1,1,h,w]`` target depth in the model's unit (model, scaled or exact).
        iterations: passes.
        initial_xi: optional ``[1,6]`` start ``xi^0`` (see ``iterative_egomotion``).

    """
    convention = WarpConvention(model.config.model.warp_convention.value)
    with torch.no_grad():
        return iterative_egomotion(model.egomotion, pair.target, pair.source, depth, pair.k,
                                   iterations, model.config.model.parameterisation, convention,
                                   final_warp=False, initial_xi=initial_xi)


def true_xi(model: Model, pair: Pair) -> torch.Tensor:
    """Return the ``[1,6]`` float32 vector whose warp is the ground-truth motion (model unit).

    The inverse of :func:`~tcsfm_ros.core.coupling.source_T_target_from_vector`: ``xi`` with
    ``M(-xi) = source_T_target``, ``M`` the model's vector-to-matrix map.
    """
    motion = pair.target_T_source.clone()
    motion[:, :3, 3] /= model.unit_m
    source_T_target = se3.inverse(motion)
    if Parameterisation(model.config.model.parameterisation) is Parameterisation.SE3_EXP:
        vector = se3.log(source_T_target)
    else:
        vector = se3.euler_mat2vec(source_T_target)
    return (-vector).float()


def along_axis(model: Model, xi: torch.Tensor, offsets: Sequence[float],
               axis: str) -> torch.Tensor:
    """Return ``[M,6]`` copies of ``xi`` ``[1,6]`` moved by each offset along one pose axis.

    ``forward``: offsets in m of extra forward motion (``xi_z -= offset / unit``, forward
    driving has ``t_z < 0``); ``yaw``: offsets in deg added to the rotation about the camera's
    y (down) axis, ``xi_ry``. Both in the coordinates of the model's parameterisation.
    """
    moved = xi.repeat(len(offsets), 1)
    values = torch.tensor(list(offsets), dtype=xi.dtype, device=xi.device)
    if axis == FORWARD:
        moved[:, 2] -= values / model.unit_m
    elif axis == YAW:
        moved[:, 4] += torch.deg2rad(values)
    else:
        raise ValueError(f'axis must be {FORWARD!r} or {YAW!r}, got {axis!r}')
    return moved


def axis_coordinate(model: Model, xi: torch.Tensor, reference: torch.Tensor,
                    axis: str) -> float:
    """Return the offset of ``xi`` from ``reference`` (both ``[1,6]``) along ``axis``.

    The inverse of :func:`along_axis`: forward in m, yaw in deg.
    """
    difference = (xi - reference)[0]
    if axis == FORWARD:
        return float(-difference[2]) * model.unit_m
    return math.degrees(float(difference[4]))


@dataclass(frozen=True)
class PoseError:
    """Error of one relative pose against the ground truth (deg, m)."""

    rotation_deg: float
    translation_direction_deg: float
    translation_norm_error_m: float
    translation_norm_m: float
    true_translation_norm_m: float

    def as_dict(self) -> Dict[str, float]:
        """Return the fields as plain data."""
        return {key: float(value) for key, value in vars(self).items()}


def pose_error(model: Model, xi: torch.Tensor, pair: Pair) -> PoseError:
    """Return the :class:`PoseError` of ``xi`` ``[1,6]`` (``~ log(target_T_source)``)."""
    parameterisation = model.config.model.parameterisation
    estimate = target_T_source_from_vector(xi.double(), parameterisation)[0].cpu().numpy()
    truth = pair.target_T_source[0].cpu().numpy()
    t_est, t_true = estimate[:3, 3] * model.unit_m, truth[:3, 3]
    norm, true_norm = float(np.linalg.norm(t_est)), float(np.linalg.norm(t_true))
    return PoseError(float(rotation_error_deg(estimate[:3, :3], truth[:3, :3])),
                     float(translation_angle_error_deg(t_est, t_true)),
                     abs(norm - true_norm), norm, true_norm)


def photometric_losses(model: Model, pair: Pair, depth: torch.Tensor,
                       xis: torch.Tensor) -> np.ndarray:
    """Return the photometric loss of the source warped with each pose of ``xis`` ``[M,6]``.

    One warp (:func:`inverse_warp`) and one loss (:func:`losses.photometric_error` with the
    model's L1/SSIM weights, then :func:`losses.masked_mean` over the valid pixels) per pose;
    ``depth`` ``[1,1,h,w]`` in the model's unit. Returns ``[M]`` float64 (unitless).
    """
    cfg = model.config
    count = xis.shape[0]
    convention = WarpConvention(cfg.model.warp_convention.value)
    with torch.no_grad():
        warp = inverse_warp(pair.source.expand(count, -1, -1, -1),
                            depth.expand(count, -1, -1, -1),
                            source_T_target_from_vector(xis, cfg.model.parameterisation),
                            pair.k.expand(count, -1, -1), convention)
        error = losses.photometric_error(pair.target.expand(count, -1, -1, -1), warp.image,
                                         cfg.loss.l1_weight, cfg.loss.ssim_weight)
        return np.array([float(losses.masked_mean(error[i:i + 1], warp.valid[i:i + 1]))
                         for i in range(count)])


def photometric_loss(model: Model, pair: Pair, depth: torch.Tensor, xi: torch.Tensor) -> float:
    """Return the photometric loss of one pose ``xi`` ``[1,6]`` (as :func:`photometric_losses`)."""
    return float(photometric_losses(model, pair, depth, xi)[0])
