"""Step length from the road: the plane-induced homography at the known camera height.

The road is a plane ``n . X = h`` in the previous camera's optical frame (``n`` the unit
normal pointing down, towards the road, ``h`` the camera height in m). With the frame's
rotation ``R`` and unit direction ``t`` (``camera_T_previous``, from the geometric stage or
the network), a road pixel of the previous frame lands in the current one at

    H(s) = K (R + s t n^T / h) K^-1

for the step length ``s`` (m). :func:`road_step` finds ``s`` that makes the road pixels of
the current image look most like the previous image sampled through ``H(s)^-1``: a robust
(Huber) grey-level cost minimised by golden-section search on a bracket, on a blurred pair
first and the sharp pair second.

The normal matters as much as the height: a normal pitched by ``d`` moves the far road like a
longer or shorter step, and the step and the pitch trade against each other along a valley of
the cost that one frame cannot resolve (measured on KITTI 06: a joint search drifted between
0.3 and 2.2 deg and biased the step by 7-10 %). :func:`normal_along_travel` instead turns the
mounting's normal to be perpendicular to the direction of travel, which the essential matrix
measures to a few hundredths of a degree: a vehicle moves along its road (KITTI 06 with the
true motion: step error 0.1 % mean, 2.9 % RMS).

No library solves this 1-D plane-sweep (OpenCV's homography estimators need
correspondences; here the road's weak texture gives few), hence this module. numpy + OpenCV,
float64; pixels at the input resolution.
"""

from dataclasses import dataclass
import math
from typing import Callable, Tuple

import cv2
import numpy as np

#: The golden ratio's conjugate, the bracket shrink factor of golden-section search.
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
#: The blurred cost is sampled this far apart (m) across the bracket before the search: it has
#: more than one basin on a long bracket (the road's texture repeats).
SCAN_SPACING_M = 0.1


@dataclass
class RoadStep:
    """What :func:`road_step` found.

    Attributes:
        length_m: the step length (m; NaN unless ``valid``).
        cost: the robust mean grey-level cost at the solution (grey levels).
        cost_at_zero: the same cost for no motion (how much the road moved).
        pixels: road pixels used.
        valid: enough road, a minimum inside the bracket and a cost below the no-motion cost.
        reason: why not ``valid`` ('' when valid).

    """

    length_m: float
    cost: float
    cost_at_zero: float
    pixels: int
    valid: bool
    reason: str = ''


def golden_section(cost: Callable[[float], float], low: float, high: float,
                   tolerance: float) -> Tuple[float, float]:
    """Return ``(x, cost(x))`` minimising a unimodal ``cost`` on ``[low, high]``.

    Stops when the bracket is narrower than ``tolerance``.
    """
    a, b = float(low), float(high)
    c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    fc, fd = cost(c), cost(d)
    while b - a > tolerance:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - _GOLDEN * (b - a)
            fc = cost(c)
        else:
            a, c, fc = c, d, fd
            d = a + _GOLDEN * (b - a)
            fd = cost(d)
    return (c, fc) if fc < fd else (d, fd)


def plane_homography(k: np.ndarray, camera_R_previous: np.ndarray, translation: np.ndarray,
                     normal: np.ndarray, height_m: float) -> np.ndarray:
    """Return ``[3,3]`` mapping previous pixels on the plane ``normal . X = height_m``.

    ``translation`` ``[3]`` (m) is camera_t_previous, ``normal`` ``[3]`` the plane's unit
    normal in the previous optical frame (pointing from the camera towards the plane).
    """
    euclidean = camera_R_previous + np.outer(translation, normal) / height_m
    return k @ euclidean @ np.linalg.inv(k)


class _RoadCost:
    """The robust grey-level cost of a step length on fixed road pixels.

    The road pixels are the *current* frame's and are sampled in the previous frame through
    ``H(s)^-1``: driving forward, the road under the current frame's bottom rows was farther
    ahead, so it stays inside the previous image (the other way round it leaves the image and
    the pixel set, and with it the cost, jumps with ``s``). A sample that still leaves the image
    costs the Huber cost of a residual of ``4 huber``, so the cost stays continuous in ``s``.
    """

    def __init__(self, previous: np.ndarray, current: np.ndarray, pixels: np.ndarray,
                 k, rotation, direction, normal, height_m, huber: float):
        self.current_values = current[pixels[:, 1], pixels[:, 0]].astype(np.float32)
        self.previous = previous
        self.points = pixels.astype(np.float32).reshape(-1, 1, 2)
        self.k, self.rotation, self.direction = k, rotation, direction
        self.normal, self.height, self.huber = normal, height_m, huber

    def __call__(self, length_m: float) -> float:
        homography = plane_homography(self.k, self.rotation, length_m * self.direction,
                                      self.normal, self.height)
        mapped = cv2.perspectiveTransform(self.points, np.linalg.inv(homography)).reshape(-1, 2)
        sampled = cv2.remap(self.previous, mapped[:, :1].astype(np.float32).reshape(-1, 1),
                            mapped[:, 1:].astype(np.float32).reshape(-1, 1), cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0).reshape(-1)
        h = self.huber
        residual = np.where(sampled >= 0.0, np.abs(sampled - self.current_values), 4.0 * h)
        cost = np.where(residual <= h, 0.5 * residual ** 2 / h, residual - 0.5 * h)
        return float(cost.mean())


def road_pixels(mask: np.ndarray, step: int) -> np.ndarray:
    """Return ``[N,2]`` int (x, y) of the ``True`` pixels of ``mask`` on a ``step`` lattice."""
    sub = np.zeros_like(mask, dtype=bool)
    sub[::step, ::step] = mask[::step, ::step]
    ys, xs = np.nonzero(sub)
    return np.stack([xs, ys], axis=1)


def normal_along_travel(normal: np.ndarray, camera_R_previous: np.ndarray,
                        direction: np.ndarray, max_correction_rad: float) -> np.ndarray:
    """Return ``[3]`` the road normal turned to be perpendicular to the direction of travel.

    A vehicle moves along its road, so the road's normal is perpendicular to the camera's
    displacement ``-R^T t`` (in the previous frame; ``camera_R_previous`` ``[3,3]``, unit
    ``direction`` ``[3]`` = camera_t_previous). The mounting's ``normal`` ``[3]`` is turned by
    the smallest rotation that makes it so, at most ``max_correction_rad`` (the camera's
    pitch on its suspension, a change of grade, a mounting a little off), else it is kept.
    """
    normal = np.asarray(normal, np.float64)
    travel = -np.asarray(camera_R_previous, np.float64).T @ np.asarray(direction, np.float64)
    length = float(np.linalg.norm(travel))
    if length <= 0.0:
        return normal
    travel = travel / length
    turned = normal - float(normal @ travel) * travel
    norm = float(np.linalg.norm(turned))
    if norm <= 1e-9:
        return normal
    turned = turned / norm
    angle = math.acos(max(-1.0, min(1.0, float(turned @ normal))))
    return turned if angle <= max_correction_rad else normal


def direction_along_road(normal: np.ndarray, camera_R_previous: np.ndarray,
                         direction: np.ndarray) -> np.ndarray:
    """Return ``[3]`` the unit direction (camera_t_previous) of a travel along the road.

    The travel ``-R^T t`` (previous frame) loses its component along the road ``normal``
    ``[3]``: a vehicle does not leave its road, and a direction a degree off in pitch would
    otherwise move the road like a change of the step length (the inverse of
    :func:`normal_along_travel`). Returned unchanged when the travel is along the normal.
    """
    rotation = np.asarray(camera_R_previous, np.float64)
    travel = -rotation.T @ np.asarray(direction, np.float64)
    level = travel - float(travel @ normal) * np.asarray(normal, np.float64)
    norm = float(np.linalg.norm(level))
    if norm <= 1e-9:
        return np.asarray(direction, np.float64)
    return -rotation @ (level / norm)


def road_step(previous_grey: np.ndarray, current_grey: np.ndarray, road_mask: np.ndarray,
              k: np.ndarray, camera_R_previous: np.ndarray, direction: np.ndarray,
              normal: np.ndarray, height_m: float, bracket_m: Tuple[float, float],
              min_pixels: int = 300, lattice_px: int = 0, huber: float = 8.0) -> RoadStep:
    """Return the :class:`RoadStep` between two undistorted grey frames (module docstring).

    Golden-section search of the step on a blurred pair (a wide basin) around the best of
    samples :data:`SCAN_SPACING_M` apart across ``bracket_m``, then on the sharp pair around that
    minimum.

    Args:
        previous_grey: ``[H,W]`` uint8 the previous frame at the input resolution.
        current_grey: ``[H,W]`` uint8 the current frame.
        road_mask: ``[H,W]`` bool, the road pixels of the current frame.
        k: ``[3,3]`` intrinsics (px).
        camera_R_previous: ``[3,3]`` the frame's rotation.
        direction: ``[3]`` its unit translation direction (camera_t_previous).
        normal: ``[3]`` unit road normal in the previous optical frame, pointing down to the
            road (the mounting's, through :func:`normal_along_travel`).
        height_m: the camera's height above the road (m).
        bracket_m: ``(low, high)`` the step lengths searched (m).
        min_pixels: fewer road pixels than this: not valid.
        lattice_px: road pixels are taken on a lattice of this spacing; 0: one that grows
            with the image (1 up to 629 px wide, 2 up to 1049, 3 for KITTI's 1241), so the
            cost has about the same number of pixels at every size.
        huber: the Huber threshold of the cost (grey levels).

    """
    height, width = previous_grey.shape
    lattice_px = lattice_px or max(1, int(round(width / 420.0)))
    pixels = road_pixels(road_mask, lattice_px)
    if len(pixels):
        margin = (pixels[:, 0] > 1) & (pixels[:, 0] < width - 2) & (pixels[:, 1] < height - 2)
        pixels = pixels[margin]
    if len(pixels) < min_pixels:
        return RoadStep(float('nan'), float('nan'), float('nan'), len(pixels), False,
                        'too little road')
    direction = np.asarray(direction, np.float64)
    direction = direction / max(np.linalg.norm(direction), 1e-12)
    low, high = float(bracket_m[0]), float(bracket_m[1])
    tolerance = 0.01 * max(high, 1e-3)
    length = 0.0
    for sigma in (2.0, 1.0):
        previous = cv2.GaussianBlur(previous_grey, (0, 0), sigma).astype(np.float32)
        current = cv2.GaussianBlur(current_grey, (0, 0), sigma).astype(np.float32)
        cost = _RoadCost(previous, current, pixels, k, camera_R_previous, direction,
                         np.asarray(normal, np.float64), height_m, huber)
        if sigma == 2.0:  # golden-section search in the basin of the scan's best sample
            count = max(3, int(math.ceil((high - low) / SCAN_SPACING_M)) + 1)
            samples = np.linspace(low, high, count)
            best = int(np.argmin([cost(float(value)) for value in samples]))
            low = float(samples[max(best - 1, 0)])
            high = float(samples[min(best + 1, count - 1)])
        length, cost_value = golden_section(cost, low, high, tolerance)
        span = 10.0 * tolerance
        low = max(float(bracket_m[0]), length - span)
        high = min(float(bracket_m[1]), length + span)
        tolerance *= 0.1
    zero_cost = cost(0.0)
    edge = 0.005 * (bracket_m[1] - bracket_m[0])
    at_edge = length >= bracket_m[1] - edge or (length <= bracket_m[0] + edge
                                                and bracket_m[0] > 0)
    valid = bool(np.isfinite(cost_value) and cost_value < zero_cost and not at_edge)
    reason = '' if valid else ("minimum at the bracket's edge" if at_edge
                               else 'no better than standing still')
    return RoadStep(length if valid else float('nan'), cost_value, zero_cost, len(pixels),
                    valid, reason)
