"""Test-time pose refinement: align an estimated motion photometrically, networks frozen.

After the feedback-coupled passes (and after PFT), the 6-vector ``xi`` of each target<-source
motion is refined alone so that the view synthesis the tracker already computes
(:func:`~tcsfm_ros.core.geometry.warp.inverse_warp`, with the model's warp convention) explains
the target better. The method is Levenberg-Marquardt on SE(3):

* unknown: the warp transform ``T = source_T_target = M(-xi)`` (``M`` the model's
  parameterisation, :func:`~tcsfm_ros.core.coupling.source_T_target_from_vector`); the result
  is mapped back to the parameterisation's 6-vector (``-log T`` for ``se3_exp``, ``-euler(T)``
  for ``euler_additive``), so both parameterisations share one optimiser;
* residual per valid target pixel: ``r(T) = G_s(p_s) - G_t(p)`` on grey images (mean of the
  RGB channels, intensities in [0, 1]), ``p_s = pi(K T P_t)`` the warped position of the
  target point ``P_t = D_t K^-1 p``; the residual is the tracker's own warp
  (:func:`~tcsfm_ros.core.geometry.warp.inverse_warp`) of the grey source;
* inverse-compositional steps: a **left** perturbation of the target point,
  ``G_t(pi(K Exp(delta) P_t)) ~ G_t(p) + J delta``, ``delta = [rho, omega]`` in the target
  camera frame (translation in the depth unit, rotation in rad), matched to the warped source
  gives ``delta``, and the update is ``T <- T Exp(-delta)``;
* Jacobian, analytic and constant per level: ``J = grad G_t(p) . dpi/dP (P_t) . [I | -[P_t]x]``
  (image gradient x pinhole projection Jacobian x SE(3) generators); the same formula at any
  ``T`` (source gradient at ``p_s``, ``P_s = T P_t``) is :func:`residual_and_jacobian`
  (:func:`pose_jacobian`);
* robust weight: Huber on ``r`` (iteratively re-weighted), valid-pixel mask from the warp;
* step control: LM damping ``(H + lambda diag H) delta = -g``; a step is accepted only if the
  robust cost fell, else it is undone and ``lambda`` grows ten-fold;
* coarse to fine on an image pyramid (2x2 mean of images and depth, pixel-centre intrinsics),
  the finest level being the network resolution with the tracker's own warp.

A refinement whose final photometric error (the model's own: ``0.15 L1 + 0.85 (1-SSIM)/2``,
masked mean over valid pixels, what the tracker reports as its quality figure) is not lower
than the network estimate's is discarded per sample: the network estimate is kept.

Pure tensors, any batch size (forward and inverse directions are simply two samples), any
device (that of the inputs), float32 or float64; torch only. No autograd is used.
"""

from typing import List, NamedTuple

import torch
import torch.nn.functional as F

from tcsfm_ros.core import losses
from tcsfm_ros.core.config import EgomotionConfig, Parameterisation
from tcsfm_ros.core.coupling import source_T_target_from_vector
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.warp import inverse_warp, WarpConvention

#: LM damping is kept inside [MIN_DAMPING, MAX_DAMPING]; at the top a sample counts as stuck.
MIN_DAMPING, MAX_DAMPING = 1e-7, 1e7


class RefineSettings(NamedTuple):
    """Settings of :func:`refine_pose` (the ``egomotion.refine_*`` config fields).

    Attributes:
        iterations: LM iterations (one warp each) at most per pyramid level.
        levels: pyramid levels (1 = the network resolution only).
        huber: Huber threshold on the grey residual (intensity units, images in [0, 1]).
        damping: initial LM damping ``lambda`` (relative to ``diag H``).
        min_step: a level ends when every sample's step is below this (rad and depth units).
        l1_weight, ssim_weight: the photometric error used for the keep/discard decision.

    """

    iterations: int = 4
    levels: int = 3
    huber: float = 0.04
    damping: float = 1e-4
    min_step: float = 1e-5
    l1_weight: float = 0.15
    ssim_weight: float = 0.85

    @classmethod
    def from_config(cls, egomotion: EgomotionConfig, l1_weight: float = 0.15,
                    ssim_weight: float = 0.85) -> 'RefineSettings':
        """Build from the ``egomotion.refine_*`` fields (and the model's loss weights)."""
        return cls(egomotion.refine_iterations, egomotion.refine_levels, egomotion.refine_huber,
                   egomotion.refine_damping, egomotion.refine_min_step, l1_weight, ssim_weight)


class Refinement(NamedTuple):
    """Result of :func:`refine_pose` (per sample ``[B]`` unless stated).

    Attributes:
        xi: ``[B,6]`` the 6-vector in use: refined where ``applied``, else the input.
        applied: ``[B]`` bool, the refinement lowered the photometric error and is used.
        error_before: ``[B]`` photometric error of the input estimate (masked mean).
        error_after: ``[B]`` photometric error of ``xi`` (the one in use; equals
            ``error_before`` where not applied).
        error_refined: ``[B]`` photometric error the refined pose reached (kept or not).
        iterations: LM iterations run, all levels together (an int; the batch runs together).

    """

    xi: torch.Tensor
    applied: torch.Tensor
    error_before: torch.Tensor
    error_after: torch.Tensor
    error_refined: torch.Tensor
    iterations: int


class _Level(NamedTuple):
    """One pyramid level: grey images ``[B,1,h,w]``, depth, ``k`` and the IC Jacobian."""

    target: torch.Tensor
    source: torch.Tensor
    depth: torch.Tensor
    k: torch.Tensor
    jacobian: torch.Tensor     # [B,h*w,6], d G_t(pi(K Exp(delta) P_t)) / d delta at 0
    jacobian_t: torch.Tensor   # [B,6,h*w], the same, transposed and contiguous


def vector_from_source_T_target(source_T_target: torch.Tensor,
                                parameterisation: Parameterisation) -> torch.Tensor:
    """Invert :func:`~tcsfm_ros.core.coupling.source_T_target_from_vector`: ``[B,4,4]`` -> ``[B,6]``.

    ``se3_exp``: ``-log(T)``; ``euler_additive``: ``-euler_mat2vec(T)`` (unique for pitch-like
    angles below pi/2, always the case for one frame's motion).
    """
    if Parameterisation(parameterisation) is Parameterisation.SE3_EXP:
        return -se3.log(source_T_target)
    return -se3.euler_mat2vec(source_T_target)


def grey(image: torch.Tensor) -> torch.Tensor:
    """Return the mean over channels ``[B,1,H,W]`` of ``[B,C,H,W]`` intensities."""
    return image.mean(dim=1, keepdim=True)


def image_gradients(image: torch.Tensor, convention: WarpConvention) -> torch.Tensor:
    """Return central-difference gradients ``[B,2,H,W]`` (d/du, d/dv) of ``[B,1,H,W]``.

    Per unit of the warp's pixel coordinate ``u``: in the AUTHORS convention a sample at ``u``
    reads the image at ``u W/(W-1) - 1/2``, so the gradient carries the factor ``W/(W-1)``
    (and ``H/(H-1)`` in v). One-sided differences at the borders.
    """
    padded = F.pad(image, (1, 1, 1, 1), mode='replicate')
    du = 0.5 * (padded[..., 1:-1, 2:] - padded[..., 1:-1, :-2])
    dv = 0.5 * (padded[..., 2:, 1:-1] - padded[..., :-2, 1:-1])
    if WarpConvention(convention) is WarpConvention.AUTHORS:
        height, width = image.shape[-2:]
        du, dv = du * (width / (width - 1)), dv * (height / (height - 1))
    return torch.cat([du, dv], dim=1)


def residual_and_jacobian(target: torch.Tensor, source: torch.Tensor, target_depth: torch.Tensor,
                          source_T_target: torch.Tensor, k: torch.Tensor,
                          convention: WarpConvention):
    """Linearise the grey residual ``G_s(p_s) - G_t(p)`` at ``source_T_target``, one warp.

    Args:
        target: ``[B,1,h,w]`` grey target.
        source: ``[B,1,h,w]`` grey source.
        target_depth: ``[B,1,h,w]`` target depth.
        source_T_target: ``[B,4,4]`` current warp transform.
        k: ``[B,3,3]`` intrinsics of this resolution.
        convention: the model's warp convention.

    Returns:
        ``(residual [B,N], jacobian [B,N,6], valid [B,N] bool)``, ``N = h w``; the Jacobian
        (:func:`pose_jacobian`) uses the source's central differences
        (:func:`image_gradients`) sampled with it. With ``source = target`` and the identity
        it is the inverse-compositional Jacobian of :func:`build_pyramid`.

    """
    stacked = torch.cat([source, image_gradients(source, convention)], dim=1)
    warp = inverse_warp(stacked, target_depth, source_T_target, k, convention)
    sampled = warp.image.flatten(2)
    residual = sampled[:, 0] - target.flatten(1)
    return residual, pose_jacobian(sampled[:, 1:], warp, k), warp.valid.flatten(1) > 0


def pose_jacobian(gradient: torch.Tensor, warp, k: torch.Tensor) -> torch.Tensor:
    """Return ``d G_s(p_s) / d delta`` ``[B,N,6]`` from the image gradient at the warped pixels.

    Args:
        gradient: ``[B,2,N]`` (d/du, d/dv) of the source at each target pixel's warped position
            (per unit of the warp's pixel coordinate), ``N = h w``.
        warp: the :func:`~tcsfm_ros.core.geometry.warp.inverse_warp` result at the current
            transform (its ``grid`` ``[B,h,w,2]`` and ``projected_depth`` ``[B,1,h,w]``).
        k: ``[B,3,3]`` intrinsics of this resolution.

    The perturbation is the left one, ``Exp(delta) source_T_target``, ``delta`` = [rho, omega]
    in the source camera frame: image gradient x pinhole projection Jacobian x SE(3) generators.
    """
    _, height, width, _ = warp.grid.shape
    grad_u, grad_v = gradient[:, 0], gradient[:, 1]
    # Pixel position from the grid (both conventions normalise by W-1), z from the warp.
    u = (warp.grid[..., 0].flatten(1) + 1) * (width - 1) / 2
    v = (warp.grid[..., 1].flatten(1) + 1) * (height - 1) / 2
    fx, fy = k[:, 0, 0, None], k[:, 1, 1, None]
    cx, cy = k[:, 0, 2, None], k[:, 1, 2, None]
    x, y = (u - cx) / fx, (v - cy) / fy
    inv_z = 1.0 / warp.projected_depth.flatten(1)
    gu, gv = grad_u * fx, grad_v * fy
    return torch.stack([
        gu * inv_z, gv * inv_z, -(gu * x + gv * y) * inv_z,
        -gu * x * y - gv * (1 + y * y), gu * (1 + x * x) + gv * x * y, -gu * y + gv * x,
    ], dim=-1)


def _downsample_k(k: torch.Tensor) -> torch.Tensor:
    """Return ``[B,3,3]`` intrinsics of a 2x2-mean image (pixel-centre convention)."""
    out = k.clone()
    out[:, 0, 0], out[:, 1, 1] = k[:, 0, 0] / 2, k[:, 1, 1] / 2
    out[:, 0, 2], out[:, 1, 2] = (k[:, 0, 2] + 0.5) / 2 - 0.5, (k[:, 1, 2] + 0.5) / 2 - 0.5
    return out


def build_pyramid(target: torch.Tensor, source: torch.Tensor, target_depth: torch.Tensor,
                  k: torch.Tensor, levels: int, convention: WarpConvention) -> List[_Level]:
    """Return the levels, coarsest first, the last at the input resolution.

    A level is dropped when it would be smaller than 8 pixels in either direction; images and
    depth are 2x2 means (odd sizes lose their last row/column). Each level carries the
    inverse-compositional Jacobian (:func:`residual_and_jacobian` of the target onto itself).
    """
    target, source = grey(target), grey(source)
    depth = target_depth
    identity = se3.identity((target.shape[0],), target.dtype, target.device)
    pyramid = []
    for index in range(levels):
        if index:
            if min(depth.shape[-2:]) < 16:
                break
            target, source = F.avg_pool2d(target, 2), F.avg_pool2d(source, 2)
            depth, k = F.avg_pool2d(depth, 2), _downsample_k(k)
        _, jacobian, _ = residual_and_jacobian(target, target, depth, identity, k, convention)
        pyramid.append(_Level(target, source, depth, k, jacobian,
                              jacobian.transpose(1, 2).contiguous()))
    return pyramid[::-1]


def _residual(level: _Level, source_T_target: torch.Tensor, convention: WarpConvention):
    """Return the grey residual ``[B,N]`` and valid mask ``[B,N]`` at a transform (one warp)."""
    warp = inverse_warp(level.source, level.depth, source_T_target, level.k, convention)
    return warp.image.flatten(1) - level.target.flatten(1), warp.valid.flatten(1) > 0


def _robust_cost(residual, valid, huber):
    """Return the mean Huber cost ``[B]`` over valid pixels and the IRLS weights ``[B,N]``."""
    magnitude = residual.abs()
    quadratic = magnitude <= huber
    rho = torch.where(quadratic, 0.5 * residual * residual, huber * (magnitude - 0.5 * huber))
    weight = torch.where(quadratic, torch.ones_like(magnitude), huber / magnitude.clamp_min(1e-12))
    mask = valid.to(residual.dtype)
    count = mask.sum(1)
    cost = (rho * mask).sum(1) / count.clamp_min(1)
    cost = torch.where(count > 0, cost, torch.full_like(cost, float('inf')))
    return cost, weight * mask


def _normal_equations(residual, level: _Level, weight):
    """Return ``H = J^T W J`` ``[B,6,6]`` and ``g = J^T W r`` ``[B,6]`` (means over pixels)."""
    count = (weight > 0).sum(1).clamp_min(1).to(residual.dtype)[:, None]
    weighted = level.jacobian_t * weight[:, None]
    hessian = weighted @ level.jacobian / count[..., None]
    gradient = (weighted @ residual[..., None])[..., 0] / count
    return hessian, gradient


def photometric_errors(target: torch.Tensor, source: torch.Tensor, target_depth: torch.Tensor,
                       source_T_target: torch.Tensor, k: torch.Tensor,
                       convention: WarpConvention, l1_weight: float = 0.15,
                       ssim_weight: float = 0.85) -> torch.Tensor:
    """Return the per-sample photometric error ``[B]`` of the view synthesis (masked mean).

    The tracker's quality figure: ``0.15 |I'-I| + 0.85 (1-SSIM)/2`` averaged over the pixels
    the warp marks valid (NaN for a sample without any).
    """
    warp = inverse_warp(source, target_depth, source_T_target, k, convention)
    error = losses.photometric_error(target, warp.image, l1_weight, ssim_weight)
    mask = warp.valid
    return (error * mask).flatten(1).sum(1) / mask.flatten(1).sum(1)


def _lm_level(level: _Level, transform: torch.Tensor, convention: WarpConvention,
              settings: RefineSettings, damping: torch.Tensor):
    """Run at most ``settings.iterations`` LM steps on one level.

    Returns ``(transform [B,4,4], damping [B], iterations run, cost history [steps+1][B])``;
    the cost history is non-increasing per sample (a rejected step keeps the old cost).
    """
    residual, valid = _residual(level, transform, convention)
    cost, weight = _robust_cost(residual, valid, settings.huber)
    hessian, gradient = _normal_equations(residual, level, weight)
    history, iterations = [cost], 0
    eye = torch.eye(6, dtype=transform.dtype, device=transform.device)
    for _ in range(settings.iterations):
        diagonal = torch.diagonal(hessian, dim1=-2, dim2=-1)
        damped = hessian + (damping[:, None, None] * torch.diag_embed(diagonal)
                            + 1e-9 * diagonal.mean(-1).clamp_min(1e-12)[:, None, None] * eye)
        # Inverse compositional: G_t(Exp(step) P) ~ G_t + J step matches r; T <- T Exp(-step).
        step = torch.linalg.solve(damped, gradient[..., None])[..., 0]
        step = torch.nan_to_num(step, nan=0.0, posinf=0.0, neginf=0.0)
        candidate = transform @ se3.exp(-step)
        new_residual, new_valid = _residual(level, candidate, convention)
        new_cost, new_weight = _robust_cost(new_residual, new_valid, settings.huber)
        iterations += 1
        accept = new_cost < cost
        transform = torch.where(accept[:, None, None], candidate, transform)
        cost = torch.where(accept, new_cost, cost)
        new_hessian, new_gradient = _normal_equations(new_residual, level, new_weight)
        hessian = torch.where(accept[:, None, None], new_hessian, hessian)
        gradient = torch.where(accept[:, None], new_gradient, gradient)
        damping = torch.where(accept, damping / 10, damping * 10).clamp(MIN_DAMPING, MAX_DAMPING)
        history.append(cost)
        small = step.abs().amax(-1) < settings.min_step
        if bool((small | (damping >= MAX_DAMPING)).all()):
            break
    return transform, damping, iterations, history


def refine_pose(target: torch.Tensor, source: torch.Tensor, target_depth: torch.Tensor,
                k: torch.Tensor, xi: torch.Tensor, parameterisation: Parameterisation,
                convention: WarpConvention, settings: RefineSettings = RefineSettings(),
                history: list = None) -> Refinement:
    """Refine the pose 6-vectors ``xi`` photometrically (networks frozen).

    Args:
        target: ``[B,3,H,W]`` target images in [0,1].
        source: ``[B,3,H,W]`` source images in [0,1].
        target_depth: ``[B,1,H,W]`` target depth (the unit of the model's translation).
        k: ``[B,3,3]`` intrinsics at this resolution.
        xi: ``[B,6]`` network estimates, ~ log(target_T_source) in the model's
            parameterisation (warp with ``source_T_target = M(-xi)``).
        parameterisation: the model's vector-to-matrix map.
        convention: the model's warp convention (used at every level).
        settings: see :class:`RefineSettings`.
        history: optional list, receives per level ``(level shape, [cost per iteration [B]])``
            (the robust grey cost; for tests and diagnostics).

    Returns:
        a :class:`Refinement`; ``xi`` keeps the input's dtype.

    """
    convention = WarpConvention(convention)
    start = source_T_target_from_vector(xi, parameterisation).to(target.dtype)
    transform, iterations = start, 0
    damping = torch.full(xi.shape[:1], settings.damping, dtype=target.dtype,
                         device=target.device)
    for level in build_pyramid(target, source, target_depth, k, settings.levels, convention):
        transform, damping, used, costs = _lm_level(level, transform, convention, settings,
                                                    damping)
        # Each level starts with a fresh, moderate damping (its cost surface differs).
        damping = torch.full_like(damping, settings.damping)
        iterations += used
        if history is not None:
            history.append((tuple(level.depth.shape[-2:]), costs))
    # The keep/discard decision. Two calls rather than one batch of both poses: the larger
    # temporaries of a batch cost more in allocation (page faults) than they save.
    error_before, error_refined = (photometric_errors(
        target, source, target_depth, pose, k, convention, settings.l1_weight,
        settings.ssim_weight) for pose in (start, transform))
    applied = error_refined < error_before
    refined_xi = vector_from_source_T_target(transform, parameterisation).to(xi.dtype)
    out_xi = torch.where(applied[:, None], refined_xi, xi)
    error_after = torch.where(applied, error_refined, error_before)
    return Refinement(out_xi, applied, error_before, error_after, error_refined, iterations)
