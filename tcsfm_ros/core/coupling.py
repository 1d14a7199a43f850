"""Feedback-coupled (iterative) egomotion.

Pass 1 sees ``[I_t, I_s]``; pass n > 1 sees ``[I_t * M, warp(I_s; D_t, xi^(n-1))]`` and predicts a
correction that is added to the 6-vector: ``xi^n = xi^(n-1) + f_E(...)``. Because each later pass
sees a cost map built from the current depth, the final pose depends on the depth (direct D->E
coupling) and initial pose or scale errors are corrected.

Frames: ``xi`` approximates ``log(target_T_source)``; the source is warped into the target with
``source_T_target = M(-xi)``, ``M`` the parameterisation's vector-to-matrix map (the SE(3)
exponential, or the authors' Euler map for which negation stands in for the inverse).
"""

from typing import List, NamedTuple, Optional

import numpy as np
import torch
from torch import nn

from tcsfm_ros.core.config import Parameterisation
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.warp import inverse_warp, Warp, WarpConvention


def vector_to_matrix(xi: torch.Tensor, parameterisation: Parameterisation) -> torch.Tensor:
    """Map 6-vectors ``[...,6]`` to ``[...,4,4]`` with the model's parameterisation."""
    if Parameterisation(parameterisation) is Parameterisation.SE3_EXP:
        return se3.exp(xi)
    return se3.euler_vec2mat(xi)


def source_T_target_from_vector(xi: torch.Tensor,
                                parameterisation: Parameterisation) -> torch.Tensor:
    """Return the warp transform ``[B,4,4]`` (target camera -> source camera) for ``[B,6]``."""
    return vector_to_matrix(-xi, parameterisation)


def target_T_source_from_vector(xi: torch.Tensor,
                                parameterisation: Parameterisation) -> torch.Tensor:
    """Return the relative camera motion ``[B,4,4]`` (source camera -> target camera).

    Defined as the exact inverse of the warp transform, so that integrating it reproduces the
    motion under which the network's view synthesis is photometrically consistent (for
    ``se3_exp`` this equals ``exp(xi)``).
    """
    return se3.inverse(source_T_target_from_vector(xi, parameterisation))


class EgomotionEstimate(NamedTuple):
    """Result of :func:`iterative_egomotion`.

    Attributes:
        xi: ``[B,6]`` accumulated pose vector after the last pass.
        xi_per_pass: list of ``[B,6]``, the accumulated vector after passes 1..N.
        warp: the :class:`Warp` of the source with the final ``xi`` (None if not requested).

    """

    xi: torch.Tensor
    xi_per_pass: List[torch.Tensor]
    warp: Optional[Warp]


def iterative_egomotion(network: nn.Module, target: torch.Tensor, source: torch.Tensor,
                        target_depth: torch.Tensor, k: torch.Tensor, iterations: int,
                        parameterisation: Parameterisation, convention: WarpConvention,
                        final_warp: bool = True,
                        initial_xi: Optional[torch.Tensor] = None) -> EgomotionEstimate:
    """Run ``iterations`` feedback-coupled pose passes.

    Args:
        network: egomotion network ``[B,6,H,W] -> [B,6]``.
        target: ``[B,3,H,W]`` target image in [0,1].
        source: ``[B,3,H,W]`` source image in [0,1].
        target_depth: ``[B,1,H,W]`` target depth (unit of the model's translation).
        k: ``[B,3,3]`` intrinsics at this resolution.
        iterations: number of passes N >= 1.
        parameterisation: vector-to-matrix map (see :mod:`tcsfm_ros.core.config`).
        convention: warp sampling convention of the model.
        final_warp: also warp the source with the final estimate (what the loss needs).
        initial_xi: optional ``[B,6]`` initial pose vector ``xi^0`` (same parameterisation and
            unit as the output). None (default): pass 1 sees ``[I_t, I_s]`` and ``xi^1`` is its
            output, as in training. Given: pass 1 is a feedback pass like the later ones, it
            sees ``[I_t * M, warp(I_s; D_t, xi^0)]`` and ``xi^1 = xi^0 + f_E(...)`` (an
            all-zero ``xi^0`` then matches the default up to the resampling at the identity).
            ``xi_per_pass`` holds passes 1..N only, never ``xi^0``.

    Gradients flow through all passes (nothing is detached), as in training.

    """
    if iterations < 1:
        raise ValueError(f'iterations must be >= 1, got {iterations}')
    if initial_xi is None:
        xi = network(torch.cat([target, source], dim=1))
        per_pass, feedback_passes = [xi], iterations - 1
    else:
        if initial_xi.shape != (target.shape[0], 6):
            raise ValueError(f'initial_xi must be [B,6] = [{target.shape[0]},6], got '
                             f'{list(initial_xi.shape)}')
        xi = initial_xi.to(target.dtype)
        per_pass, feedback_passes = [], iterations
    for _ in range(feedback_passes):
        warp = inverse_warp(source, target_depth,
                            source_T_target_from_vector(xi, parameterisation), k, convention)
        xi = xi + network(torch.cat([target * warp.valid, warp.image], dim=1))
        per_pass.append(xi)
    warp = None
    if final_warp:
        warp = inverse_warp(source, target_depth,
                            source_T_target_from_vector(xi, parameterisation), k, convention)
    return EgomotionEstimate(xi, per_pass, warp)


def forward_inverse_egomotion(network: nn.Module, target: torch.Tensor, source: torch.Tensor,
                              target_depth: torch.Tensor, source_depth: torch.Tensor,
                              k: torch.Tensor, iterations: int,
                              parameterisation: Parameterisation, convention: WarpConvention,
                              final_warp: bool = True):
    """Run the forward (source into target) and inverse (target into source) directions.

    Both directions are batched into one network call per pass (``[fwd; inv]`` along the batch;
    GroupNorm keeps the samples independent). The inverse direction swaps the images and uses
    the source depth. Shapes as :func:`iterative_egomotion`; returns ``(forward, inverse)``
    :class:`EgomotionEstimate` s.
    """
    batch = target.shape[0]
    both = iterative_egomotion(
        network, torch.cat([target, source]), torch.cat([source, target]),
        torch.cat([target_depth, source_depth]), torch.cat([k, k]), iterations,
        parameterisation, convention, final_warp)

    def half(part: slice) -> EgomotionEstimate:
        warp = None
        if both.warp is not None:
            warp = Warp(both.warp.image[part], both.warp.valid[part],
                        both.warp.projected_depth[part], both.warp.grid[part],
                        both.warp.convention)
        return EgomotionEstimate(both.xi[part], [x[part] for x in both.xi_per_pass], warp)

    return half(slice(0, batch)), half(slice(batch, 2 * batch))


def combine_forward_inverse(xi_forward: torch.Tensor, xi_inverse: torch.Tensor,
                            parameterisation: Parameterisation) -> torch.Tensor:
    """Average the forward and the inverted inverse estimate into one ``target_T_source``.

    Each estimate is first turned into the transform its parameterisation means (the inverse
    one inverted), then the two are averaged on SE(3): ``exp((log A + log B) / 2)``. For
    ``se3_exp`` this is exactly ``exp((xi_f - xi_i) / 2)``. (The authors average the Euler
    6-vectors directly, which is not a transform average; it differs at second order.)

    Args:
        xi_forward: ``[B,6]``, ~ log(target_T_source).
        xi_inverse: ``[B,6]``, ~ log(source_T_target).
        parameterisation: of the vectors.

    Returns:
        ``[B,4,4]`` target_T_source.

    """
    return average_forward_inverse(xi_forward, xi_inverse, parameterisation)


def motion_from_vector(xi: torch.Tensor, parameterisation: Parameterisation,
                       integration: str = 'warp') -> torch.Tensor:
    """Return the frame-to-frame motion ``target_T_source`` ``[B,4,4]`` of ``[B,6]`` vectors.

    ``integration`` (``egomotion.integration``): ``warp`` is
    :func:`target_T_source_from_vector` (the inverse of the transform the view synthesis
    warps with); ``se3_exp`` is the SE(3) exponential of the vector (``[t, r]``, translation
    ``J(r) t``), what the authors' evaluation integrates whatever the parameterisation. The
    two coincide for ``se3_exp`` models.
    """
    if integration == 'se3_exp':
        return se3.exp(xi)
    if integration != 'warp':
        raise ValueError(f"integration must be 'warp' or 'se3_exp', got {integration!r}")
    return target_T_source_from_vector(xi, parameterisation)


def average_forward_inverse(xi_forward: torch.Tensor, xi_inverse: torch.Tensor,
                            parameterisation: Parameterisation, average: str = 'se3',
                            integration: str = 'warp') -> torch.Tensor:
    """Combine the forward and the inverse estimate into one ``target_T_source`` ``[B,4,4]``.

    ``average`` (``egomotion.average``): ``se3`` maps each vector with
    :func:`motion_from_vector` (the inverse one inverted) and averages the two transforms on
    SE(3), ``exp((log A + log B) / 2)`` (with ``warp`` this is
    :func:`combine_forward_inverse`); ``vector`` averages in the 6-vector,
    ``(xi_fwd - xi_inv) / 2``, and maps the mean (the authors' evaluation).

    Args:
        xi_forward: ``[B,6]``, ~ log(target_T_source).
        xi_inverse: ``[B,6]``, ~ log(source_T_target).
        parameterisation: of the vectors.
        average: ``se3`` or ``vector``.
        integration: ``warp`` or ``se3_exp``.

    """
    if average == 'vector':
        return motion_from_vector(0.5 * (xi_forward - xi_inverse), parameterisation, integration)
    if average != 'se3':
        raise ValueError(f"average must be 'se3' or 'vector', got {average!r}")
    forward = motion_from_vector(xi_forward, parameterisation, integration)
    inverse = se3.inverse(motion_from_vector(xi_inverse, parameterisation, integration))
    return se3.exp(0.5 * (se3.log(forward) + se3.log(inverse)))


def integrate_vectors(vectors, parameterisation: Parameterisation, integration: str = 'warp',
                      start=None):
    """Integrate per-frame 6-vectors ``[N,6]`` into camera poses ``[N+1,4,4]`` (float64 numpy).

    ``pose[i+1] = pose[i] @ motion(v_i)^-1`` with ``motion`` = :func:`motion_from_vector`
    (``target_T_source``), as :class:`~tcsfm_ros.core.tracker.Tracker` integrates frame by
    frame; ``start`` (``[4,4]``, default identity) is ``pose[0]``. Translations are in the
    vectors' unit (scale them first).
    """
    poses = [np.eye(4) if start is None else np.asarray(start, dtype=np.float64)]
    vectors = torch.as_tensor(np.asarray(vectors, dtype=np.float64)).reshape(-1, 6)
    if len(vectors):
        motions = motion_from_vector(vectors, parameterisation, integration)
        for step in se3.inverse(motions).numpy():
            poses.append(poses[-1] @ step)
    return np.stack(poses)
