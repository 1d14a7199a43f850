"""Two-view geometry the geometric stage needs and OpenCV does not give in this form.

The decompositions of an essential matrix with their chirality counts (OpenCV's
``recoverPose`` returns only its one pick, and the stage lets the network's motion choose
between picks it cannot tell apart), the Sampson distances and a Levenberg-Marquardt
refinement of a pose on them (OpenCV has no refinement of an essential matrix), and the
rotation-compensated track motion. Frames as :mod:`tcsfm_ros.core.geometric`:
``camera_T_previous`` (``X_cur = R X_prev + t``), normalised image coordinates ``[N,2]``
unless a name says ``_px``. numpy float64.
"""

from typing import Iterator, Tuple

import cv2
import numpy as np

from tcsfm_ros.core.geometry.rotations import rotation_vector_to_matrix


def derotated_motion_px(previous_px: np.ndarray, current_px: np.ndarray, k: np.ndarray,
                        camera_R_previous: np.ndarray) -> np.ndarray:
    """Return ``[N]`` the track motion (px) left once the rotation is taken out.

    The previous pixels are moved by the infinite homography ``K R K^-1`` of
    ``camera_R_previous`` ``[3,3]``; what remains is the parallax the translation made.
    """
    homography = k @ camera_R_previous @ np.linalg.inv(k)
    moved = cv2.perspectiveTransform(previous_px.reshape(-1, 1, 2), homography).reshape(-1, 2)
    return np.linalg.norm(current_px - moved, axis=1)


def _skew(vector: np.ndarray) -> np.ndarray:
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def sampson_px(rotation: np.ndarray, direction: np.ndarray, previous_n: np.ndarray,
               current_n: np.ndarray, focal_px: float) -> np.ndarray:
    """Return ``[N]`` the Sampson distances (px) of correspondences to ``E = [t]x R``.

    ``previous_n``, ``current_n`` ``[N,2]`` normalised image coordinates; the first-order
    distance of the pair to the epipolar geometry, times ``focal_px``.
    """
    essential = _skew(direction) @ rotation
    x1 = np.c_[previous_n, np.ones(len(previous_n))]
    x2 = np.c_[current_n, np.ones(len(current_n))]
    ex1, etx2 = x1 @ essential.T, x2 @ essential
    numerator = np.sum(x2 * ex1, axis=1)
    denominator = ex1[:, 0] ** 2 + ex1[:, 1] ** 2 + etx2[:, 0] ** 2 + etx2[:, 1] ** 2
    return focal_px * numerator / np.sqrt(np.maximum(denominator, 1e-30))


def refine_two_view(rotation: np.ndarray, direction: np.ndarray, previous_n: np.ndarray,
                    current_n: np.ndarray, focal_px: float, huber_px: float,
                    iterations: int) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``(R [3,3], unit t [3])`` refined on the inliers' Sampson distances.

    The robust estimators stop at the best minimal-sample model (with a local optimisation
    that still leaves 0.05-0.1 deg of rotation noise on 0.2 px tracks); this is
    Levenberg-Marquardt with Huber weights (``huber_px``) on five parameters: a left
    rotation increment and the direction on its sphere (two tangent steps). A step is kept
    only when the robust cost falls. OpenCV has no such refinement of an essential matrix.
    """
    def robust(residuals):
        magnitude = np.abs(residuals)
        return float(np.sum(np.where(magnitude <= huber_px, 0.5 * magnitude ** 2,
                                     huber_px * (magnitude - 0.5 * huber_px))))

    def moved(params, r0, t0):
        increment = rotation_vector_to_matrix(params[:3])
        basis = np.linalg.svd(t0.reshape(1, 3))[2][1:]  # two tangent directions of t0
        t = t0 + basis.T @ params[3:]
        return increment @ r0, t / np.linalg.norm(t)

    def residual(params, r0, t0):
        r, t = moved(params, r0, t0)
        return sampson_px(r, t, previous_n, current_n, focal_px)

    damping = 1e-3
    direction = direction / np.linalg.norm(direction)
    current = residual(np.zeros(5), rotation, direction)
    cost = robust(current)
    for _ in range(iterations):
        jacobian = np.empty((len(current), 5))
        for column in range(5):
            step = np.zeros(5)
            step[column] = 1e-7
            jacobian[:, column] = (residual(step, rotation, direction) - current) / 1e-7
        magnitude = np.abs(current)
        weights = np.where(magnitude <= huber_px, 1.0, huber_px / np.maximum(magnitude, 1e-12))
        normal = jacobian.T @ (jacobian * weights[:, None])
        gradient = jacobian.T @ (weights * current)
        improved = False
        for _ in range(5):
            delta = -np.linalg.solve(normal + damping * np.diag(np.diag(normal) + 1e-12),
                                     gradient)
            candidate_r, candidate_t = moved(delta, rotation, direction)
            candidate = sampson_px(candidate_r, candidate_t, previous_n, current_n, focal_px)
            if robust(candidate) < cost:
                rotation, direction, current = candidate_r, candidate_t, candidate
                cost, damping, improved = robust(candidate), damping * 0.3, True
                break
            damping *= 10.0
        if not improved or np.abs(delta).max() < 1e-9:
            break
    return rotation, direction


def essential_solutions(essential: np.ndarray) -> Iterator[Tuple[np.ndarray, np.ndarray]]:
    """Yield the four ``(R, t)`` decompositions of each 3x3 block of ``essential``."""
    for index in range(0, essential.shape[0], 3):
        r1, r2, t = cv2.decomposeEssentialMat(essential[index:index + 3])
        for rotation in (r1, r2):
            for sign in (1.0, -1.0):
                yield rotation, sign * t.reshape(3)


def triangulate(rotation: np.ndarray, translation: np.ndarray, previous_n: np.ndarray,
                current_n: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``(xyz [3,N]`` in the previous frame, ``[N]`` depth in the current one``)``.

    Linear triangulation (OpenCV) of ``[N,2]`` normalised correspondences seen from the
    identity and from ``[R | t]`` (``translation`` ``[3]``, its length the baseline's unit);
    non-finite where the rays are parallel.
    """
    projection0 = np.hstack([np.eye(3), np.zeros((3, 1))])
    projection1 = np.hstack([rotation, translation.reshape(3, 1)])
    points = cv2.triangulatePoints(projection0, projection1, previous_n.T, current_n.T)
    with np.errstate(divide='ignore', invalid='ignore'):
        xyz = points[:3] / points[3]
    return xyz, (rotation @ xyz + translation.reshape(3, 1))[2]


def in_front(rotation, translation, previous_n, current_n) -> np.ndarray:
    """Return ``[N]`` bool: the triangulated point lies in front of both cameras."""
    xyz, depth1 = triangulate(rotation, translation, previous_n, current_n)
    return (xyz[2] > 0) & (depth1 > 0) & np.isfinite(xyz).all(axis=0)
