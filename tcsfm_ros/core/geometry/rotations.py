"""Rotation matrix <-> quaternion / rotation vector and pose <-> 4x4 matrix (numpy, float64).

The only matrix/quaternion and, on numpy arrays, matrix/rotation-vector conversions of the
package; every layer imports them from here (the differentiable torch maps of tensors are
:func:`~tcsfm_ros.core.geometry.se3.so3_exp` / :func:`~tcsfm_ros.core.geometry.se3.so3_log`).

Conventions (the ROS ``geometry_msgs/Quaternion`` and TUM order):

* A quaternion is Hamilton, ordered ``(x, y, z, w)``, shape ``[..., 4]``; it represents the
  rotation ``R`` with ``v' = q v q*``. ``q`` and ``-q`` are the same rotation:
  :func:`matrix_to_quaternion` returns the one with ``w >= 0``.
* A rotation matrix is ``[..., 3, 3]``; a pose is a 4x4 homogeneous ``a_T_b`` (maps points of
  frame ``b`` into frame ``a``, translation in the caller's length unit, usually m).
* Leading batch dimensions ``[...]`` are kept, as in kornia's ``conversions`` module.
"""

import math
from typing import Tuple

import cv2
import numpy as np


def quaternion_to_matrix(quaternion) -> np.ndarray:
    """Convert quaternions ``(x, y, z, w)`` to rotation matrices.

    Args:
        quaternion: array-like ``[..., 4]`` ordered ``x y z w``; normalised before conversion,
            so any non-zero scale is accepted.

    Returns:
        ``[..., 3, 3]`` float64 rotation matrices.

    Raises:
        ValueError: a quaternion has norm zero, or the last axis is not 4. (Non-finite input
            gives non-finite matrices.)
    """
    q = np.asarray(quaternion, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f'quaternions need a last axis of 4 (x, y, z, w), got shape {q.shape}')
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError('zero quaternion: not a rotation')
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    rot = np.empty(q.shape[:-1] + (3, 3))
    rot[..., 0, 0] = 1 - 2 * (y * y + z * z)
    rot[..., 0, 1] = 2 * (x * y - z * w)
    rot[..., 0, 2] = 2 * (x * z + y * w)
    rot[..., 1, 0] = 2 * (x * y + z * w)
    rot[..., 1, 1] = 1 - 2 * (x * x + z * z)
    rot[..., 1, 2] = 2 * (y * z - x * w)
    rot[..., 2, 0] = 2 * (x * z - y * w)
    rot[..., 2, 1] = 2 * (y * z + x * w)
    rot[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return rot


def matrix_to_quaternion(rotation) -> np.ndarray:
    """Convert rotation matrices to unit quaternions ``(x, y, z, w)`` with ``w >= 0``.

    Shepperd's method: per matrix, the largest of ``R00, R11, R22, trace`` picks the
    quaternion component that is computed from a square root (the one far from zero), so the
    divisions stay well conditioned at every angle, 180 degrees included.

    Args:
        rotation: array-like ``[..., 3, 3]`` (proper rotations; a slightly non-orthonormal
            matrix gives the normalised quaternion of its branch).

    Returns:
        ``[..., 4]`` float64 unit quaternions, ``w >= 0``.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f'rotation matrices need shape [..., 3, 3], got {r.shape}')
    # Plain floats, one matrix at a time: a published pose is one matrix, where numpy's
    # per-call cost is most of the time (5 us here against 60 us vectorised), and the
    # largest batches (a bag's TF, a long trajectory) stay in the milliseconds.
    q = np.array([_shepperd(m) for m in r.reshape(-1, 3, 3).tolist()], dtype=np.float64)
    return q.reshape(r.shape[:-2] + (4,))


def _shepperd(m) -> Tuple[float, float, float, float]:
    """Return the unit quaternion ``(x, y, z, w)``, ``w >= 0``, of one matrix ``m`` (3 rows).

    The largest of ``R00, R11, R22, trace`` (the first on a tie) picks the branch: the
    component computed from a square root, far from zero.
    """
    trace = m[0][0] + m[1][1] + m[2][2]
    k = max(range(4), key=(m[0][0], m[1][1], m[2][2], trace).__getitem__)
    if k == 3:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s,
             0.25 * s]
    else:
        i, j, n = k, (k + 1) % 3, (k + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + m[i][i] - m[j][j] - m[n][n], 0.0)) or math.nan
        q = [0.0] * 4
        q[i] = 0.25 * s
        q[j] = (m[j][i] + m[i][j]) / s
        q[n] = (m[n][i] + m[i][n]) / s
        q[3] = (m[n][j] - m[j][n]) / s
    norm = math.sqrt(sum(v * v for v in q))
    sign = -1.0 if q[3] < 0 else 1.0
    return tuple(sign * v / norm for v in q)


def slerp(q0, q1, alpha: float) -> np.ndarray:
    """Interpolate two quaternions ``(x, y, z, w)`` along the shortest arc.

    Args:
        q0: unit quaternion ``[4]`` at ``alpha = 0``.
        q1: unit quaternion ``[4]`` at ``alpha = 1`` (``-q1`` is used where it is nearer).
        alpha: the fraction of the way from ``q0`` to ``q1``, in ``[0, 1]``.

    Returns:
        ``[4]`` float64 unit quaternion (normalised linear interpolation where the two are
        less than about 3.6 degrees apart, ``dot > 0.9995``).
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + alpha * (q1 - q0)
    else:
        theta = np.arccos(min(dot, 1.0))
        q = (np.sin((1 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)
    return q / np.linalg.norm(q)


def pose_to_matrix(translation, quaternion) -> np.ndarray:
    """Build the 4x4 homogeneous matrix of a translation and a quaternion.

    Args:
        translation: array-like ``[3]`` (the caller's length unit, usually m).
        quaternion: array-like ``[4]`` ordered ``x y z w`` (normalised here).

    Returns:
        ``[4, 4]`` float64 ``[[R, t], [0, 1]]``.

    Raises:
        ValueError: zero-norm quaternion (see :func:`quaternion_to_matrix`).
    """
    out = np.eye(4)
    out[:3, :3] = quaternion_to_matrix(quaternion)
    out[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return out


def matrix_to_pose(matrix) -> Tuple[np.ndarray, np.ndarray]:
    """Split a 4x4 homogeneous matrix into its translation ``[3]`` and quaternion ``[4]``.

    Returns:
        ``(t, q)``: float64 translation and unit quaternion ``x y z w`` with ``w >= 0``.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f'a pose matrix is 4x4, got shape {m.shape}')
    return m[:3, 3].copy(), matrix_to_quaternion(m[:3, :3])


def matrix_to_rotation_vector(rotation) -> np.ndarray:
    """Return the rotation vector ``[3]`` (axis times angle, rad) of one ``[3,3]`` rotation.

    OpenCV's Rodrigues (it re-orthonormalises the matrix by SVD first, so the slightly
    non-orthonormal product of many float64 rotations maps to the nearest rotation's vector).
    """
    m = np.asarray(rotation, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f'a rotation matrix is 3x3, got shape {m.shape}')
    vector, _ = cv2.Rodrigues(m)
    return vector.reshape(3)


def rotation_vector_to_matrix(vector) -> np.ndarray:
    """Return the ``[3,3]`` float64 rotation of a rotation vector ``[3]`` (rad; OpenCV's)."""
    v = np.asarray(vector, dtype=np.float64)
    if v.size != 3:
        raise ValueError(f'a rotation vector has 3 values, got shape {v.shape}')
    matrix, _ = cv2.Rodrigues(v.reshape(3, 1))
    return matrix
