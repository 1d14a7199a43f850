"""Batched SE(3) on 4x4 homogeneous matrices, and the authors' Euler 6-vector convention.

Conventions used throughout the project:

* A transform is named ``a_T_b``: it maps a point expressed in frame ``b`` into frame ``a``
  (``p_a = a_T_b @ p_b``); composition reads left to right, ``a_T_c = a_T_b @ b_T_c``.
* A twist is a 6-vector ``xi = [t, r]`` (translation first, then rotation), translation in
  the caller's length unit (m, or network units for imported checkpoints) and rotation in rad.
* Every function accepts any number of leading batch dimensions ``[...]``, float32 or
  float64, on any device, and is differentiable.
"""

import math
from typing import Tuple

import torch


def _small_angle(dtype: torch.dtype) -> float:
    """Angle (rad) below which closed-form coefficients are replaced by Taylor series.

    The closed forms cancel catastrophically near zero (1 - cos t loses ~-log10(t^2) digits);
    the series (truncated after t^4) are accurate to < 1e-9 relative below 0.1 rad, which is
    what float32 needs, and to < 1e-18 below 1e-3 rad for float64.
    """
    return 1e-3 if dtype == torch.float64 else 0.1


def skew(v: torch.Tensor) -> torch.Tensor:
    """Return the cross-product matrix ``[v]x`` of 3-vectors ``v`` ``[...,3]`` as ``[...,3,3]``."""
    zero = torch.zeros_like(v[..., 0])
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return torch.stack([
        torch.stack([zero, -z, y], dim=-1),
        torch.stack([z, zero, -x], dim=-1),
        torch.stack([-y, x, zero], dim=-1),
    ], dim=-2)


def _so3_coefficients(theta_sq: torch.Tensor):
    """Return A = sin(t)/t, B = (1-cos t)/t^2, C = (t - sin t)/t^3 for t^2 = ``theta_sq``.

    The small-angle branch is evaluated on a clamped argument so that neither branch produces
    NaN gradients (``torch.where`` backpropagates through both).
    """
    small = theta_sq < _small_angle(theta_sq.dtype) ** 2
    safe_sq = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    theta = torch.sqrt(safe_sq)
    a_big = torch.sin(theta) / theta
    b_big = (1.0 - torch.cos(theta)) / safe_sq
    c_big = (theta - torch.sin(theta)) / (safe_sq * theta)
    t2 = theta_sq
    a_small = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
    b_small = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    c_small = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
    return (torch.where(small, a_small, a_big), torch.where(small, b_small, b_big),
            torch.where(small, c_small, c_big))


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula: rotation vectors ``[...,3]`` (rad) to rotations ``[...,3,3]``."""
    theta_sq = (omega * omega).sum(-1)
    a, b, _ = _so3_coefficients(theta_sq)
    k = skew(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand(k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(rotation: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``[...,3,3]`` to rotation vectors ``[...,3]`` (rad), angle in [0, pi].

    Stable at small angles (series) and near pi (axis from the symmetric part).
    """
    trace = rotation[..., 0, 0] + rotation[..., 1, 1] + rotation[..., 2, 2]
    cos_theta = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0)
    # Off-diagonal antisymmetric part = 2 sin(theta) * axis.
    vee = torch.stack([
        rotation[..., 2, 1] - rotation[..., 1, 2],
        rotation[..., 0, 2] - rotation[..., 2, 0],
        rotation[..., 1, 0] - rotation[..., 0, 1],
    ], dim=-1)
    eps = torch.finfo(rotation.dtype).eps
    near_pi = cos_theta < -0.99
    # atan2 of (sin, cos) keeps full precision at every angle, unlike acos near 0 and pi.
    sin_theta = 0.5 * vee.norm(dim=-1)
    theta = torch.atan2(sin_theta, cos_theta)
    small = theta < _small_angle(rotation.dtype)
    # theta / (2 sin theta), with its series at small angles.
    safe_sin = torch.where(small | near_pi, torch.ones_like(sin_theta), sin_theta)
    t2 = theta * theta
    factor = torch.where(small, 0.5 + t2 / 12.0 + 7.0 * t2 * t2 / 720.0,
                         theta / (2.0 * safe_sin))
    omega_regular = factor[..., None] * vee
    # Near pi: R + I = 2 cos^2 ... use the column of (R + I)/2 with the largest diagonal entry.
    sym = (rotation + rotation.transpose(-1, -2)) / 2.0
    eye = torch.eye(3, dtype=rotation.dtype, device=rotation.device)
    one_minus_cos = (1.0 - cos_theta[..., None, None]).clamp_min(eps)
    outer = (sym - cos_theta[..., None, None] * eye) / one_minus_cos
    diag = torch.diagonal(outer, dim1=-2, dim2=-1)
    index = diag.argmax(-1, keepdim=True)
    column = torch.gather(outer, -1, index[..., None, :].expand(*outer.shape[:-1], 1))[..., 0]
    axis = column / column.norm(dim=-1, keepdim=True).clamp_min(eps)
    # Pick the axis sign that agrees with the (small but informative) antisymmetric part.
    sign = torch.where((axis * vee).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(rotation.dtype)
    omega_pi = sign * axis * theta[..., None]
    return torch.where(near_pi[..., None], omega_pi, omega_regular)


def exp(xi: torch.Tensor) -> torch.Tensor:
    """SE(3) exponential: twists ``[...,6]`` = [t, r] to transforms ``[...,4,4]``.

    ``t`` is the translational part of the twist (the matrix translation is ``V @ t``), ``r``
    the rotation vector in rad.
    """
    rho, omega = xi[..., :3], xi[..., 3:]
    theta_sq = (omega * omega).sum(-1)
    a, b, c = _so3_coefficients(theta_sq)
    k = skew(omega)
    k2 = k @ k
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand(k.shape)
    rotation = eye + a[..., None, None] * k + b[..., None, None] * k2
    v = eye + b[..., None, None] * k + c[..., None, None] * k2
    translation = (v @ rho[..., None])[..., 0]
    return from_rotation_translation(rotation, translation)


def log(transform: torch.Tensor) -> torch.Tensor:
    """SE(3) logarithm: transforms ``[...,4,4]`` to twists ``[...,6]`` = [t, r]."""
    rotation = transform[..., :3, :3]
    translation = transform[..., :3, 3]
    omega = so3_log(rotation)
    theta_sq = (omega * omega).sum(-1)
    a, b, _ = _so3_coefficients(theta_sq)
    small = theta_sq < _small_angle(theta_sq.dtype) ** 2
    safe_sq = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    # V^-1 = I - K/2 + (1/theta^2) (1 - A / (2B)) K^2, with its series near zero.
    d_big = (1.0 - a / (2.0 * b)) / safe_sq
    d = torch.where(small, 1.0 / 12.0 + theta_sq / 720.0 + theta_sq * theta_sq / 30240.0, d_big)
    k = skew(omega)
    eye = torch.eye(3, dtype=transform.dtype, device=transform.device).expand(k.shape)
    v_inv = eye - 0.5 * k + d[..., None, None] * (k @ k)
    rho = (v_inv @ translation[..., None])[..., 0]
    return torch.cat([rho, omega], dim=-1)


def from_rotation_translation(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Assemble ``[...,4,4]`` from rotations ``[...,3,3]`` and translations ``[...,3]``."""
    top = torch.cat([rotation, translation[..., None]], dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def identity(batch_shape=(), dtype=torch.float32, device=None) -> torch.Tensor:
    """Return identity transforms of shape ``[*batch_shape,4,4]``."""
    return torch.eye(4, dtype=dtype, device=device).expand(*batch_shape, 4, 4).clone()


def compose(a_T_b: torch.Tensor, b_T_c: torch.Tensor) -> torch.Tensor:
    """Return ``a_T_c = a_T_b @ b_T_c`` for ``[...,4,4]`` transforms (broadcasting)."""
    return a_T_b @ b_T_c


def inverse(a_T_b: torch.Tensor) -> torch.Tensor:
    """Return ``b_T_a`` for rigid ``a_T_b`` ``[...,4,4]`` (uses R^T, exact for rotations)."""
    rotation_t = a_T_b[..., :3, :3].transpose(-1, -2)
    translation = -(rotation_t @ a_T_b[..., :3, 3:4])[..., 0]
    return from_rotation_translation(rotation_t, translation)


def transform_points(a_T_b: torch.Tensor, points_b: torch.Tensor) -> torch.Tensor:
    """Map points ``[...,N,3]`` in frame b to frame a with ``a_T_b`` ``[...,4,4]``."""
    rotation = a_T_b[..., :3, :3]
    translation = a_T_b[..., :3, 3]
    return points_b @ rotation.transpose(-1, -2) + translation[..., None, :]


def euler_vec2mat(vec: torch.Tensor) -> torch.Tensor:
    """Map 6-vectors ``[...,6]`` = [t, r] to ``[...,4,4]`` as the authors' ``pose_vec2mat``.

    ``T = [R | t]`` with ``t`` used directly (no left Jacobian) and ``R = Rx(rx) Ry(ry) Rz(rz)``
    with the standard right-handed elementary rotations. This is *not* the SE(3)
    exponential; it is the parameterisation their checkpoints were trained with
    (``euler_additive``).
    """
    angles = vec[..., 3:]
    cos, sin = torch.cos(angles), torch.sin(angles)
    one = torch.ones_like(angles[..., 0])
    zero = torch.zeros_like(one)

    def rot(rows):
        return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)

    cx, cy, cz = cos[..., 0], cos[..., 1], cos[..., 2]
    sx, sy, sz = sin[..., 0], sin[..., 1], sin[..., 2]
    rot_x = rot([[one, zero, zero], [zero, cx, -sx], [zero, sx, cx]])
    rot_y = rot([[cy, zero, sy], [zero, one, zero], [-sy, zero, cy]])
    rot_z = rot([[cz, -sz, zero], [sz, cz, zero], [zero, zero, one]])
    return from_rotation_translation(rot_x @ rot_y @ rot_z, vec[..., :3])


def rotation_from_rpy(roll: float, pitch: float, yaw: float,
                      dtype=torch.float64) -> torch.Tensor:
    """Return ``R = Rz(yaw) Ry(pitch) Rx(roll)`` ``[3,3]`` (ROS fixed-axis roll-pitch-yaw, rad)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return torch.tensor([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr]], dtype=dtype)


def rpy_from_rotation(rotation) -> Tuple[float, float, float]:
    """Invert :func:`rotation_from_rpy`: ``[3,3]`` to ``(roll, pitch, yaw)`` (rad, floats).

    ``rotation``: a numpy array or a tensor (any dtype and device), read as float64.
    ``pitch = asin(-R20)`` in ``[-pi/2, pi/2]``, ``roll = atan2(R21, R22)``, ``yaw =
    atan2(R10, R00)`` (unique away from ``|pitch| = pi/2``). Plain floats, not differentiable:
    the motion prior calls it per frame on numpy matrices, where one ``tolist`` is the cost.
    """
    r = torch.as_tensor(rotation, dtype=torch.float64).tolist()
    pitch = math.asin(max(-1.0, min(1.0, -r[2][0])))
    return math.atan2(r[2][1], r[2][2]), pitch, math.atan2(r[1][0], r[0][0])


def euler_mat2vec(transform: torch.Tensor) -> torch.Tensor:
    """Invert :func:`euler_vec2mat`: ``[...,4,4]`` to ``[...,6]`` = [t, rx, ry, rz].

    Angles from ``R = Rx Ry Rz``: ``ry = asin(R02)``, ``rx = atan2(-R12, R22)``,
    ``rz = atan2(-R01, R00)`` (unique for ``|ry| < pi/2``).
    """
    r = transform[..., :3, :3]
    ry = torch.asin(r[..., 0, 2].clamp(-1.0, 1.0))
    rx = torch.atan2(-r[..., 1, 2], r[..., 2, 2])
    rz = torch.atan2(-r[..., 0, 1], r[..., 0, 0])
    return torch.cat([transform[..., :3, 3], torch.stack([rx, ry, rz], dim=-1)], dim=-1)
