"""Undistortion of camera images from CameraInfo-style calibration (OpenCV, no ROS).

One implementation for the node and the offline tools: with zero distortion the intrinsics are
K (P when K is zero) and images pass through; distorted images (``plumb_bob``,
``rational_polynomial``, ``equidistant``) are undistorted to the camera matrix of P (its left
3x3; K when P is zero), as image_proc's rectification would. Other models are refused.

The calibration is validated here, the one place the node and ``tcsfm replay`` build their
camera model: K, P, R and D must be finite (R is checked only: a monocular camera is
undistorted without rectification), and a distortion must invert over the image: the
undistortion maps may leave at most :data:`MAX_UNMAPPED_FRACTION` of the output without a
source pixel inside the image, and must not fold back (sources in reverse order along a row
or a column for more than :data:`MAX_FOLDED_FRACTION` of the neighbouring pixel pairs). A
refusal is a ``ValueError`` naming the problem and, for a distortion that does not invert,
the coefficient that looks wrong (a heuristic, see :func:`suspect_coefficient`).
"""

from typing import Callable, Optional, Sequence, Tuple

import cv2
import numpy as np

from tcsfm_ros.core.geometry.camera import Intrinsics

SUPPORTED_MODELS = ('plumb_bob', 'rational_polynomial', 'equidistant')

#: OpenCV's names of D's entries (plumb_bob / rational_polynomial), and the fisheye model's.
COEFFICIENT_NAMES = ('k1', 'k2', 'p1', 'p2', 'k3', 'k4', 'k5', 'k6', 's1', 's2', 's3', 's4',
                     'tau_x', 'tau_y')
FISHEYE_COEFFICIENT_NAMES = ('k1', 'k2', 'k3', 'k4')

#: Largest part of the undistorted image allowed to have no source pixel in the input image.
MAX_UNMAPPED_FRACTION = 0.2
#: Largest part of neighbouring pixel pairs allowed to sample the input in reverse order.
MAX_FOLDED_FRACTION = 0.001

Maps = Tuple[np.ndarray, np.ndarray]


def _values(name: str, values) -> list:
    """Return ``values`` as floats; ``ValueError`` if any is not finite."""
    values = [] if values is None else [float(v) for v in np.asarray(values).reshape(-1)]
    if not np.all(np.isfinite(values)):
        shown = ', '.join(f'{v:g}' for v in values[:14])
        raise ValueError(f'{name} is not finite: [{shown}]')
    return values


def undistortion_maps(source: np.ndarray, distortion: np.ndarray, distortion_model: str,
                      target: np.ndarray, size: Tuple[int, int]) -> Maps:
    """Return the float32 ``(map_x, map_y)`` ``[H,W]``: the source pixel of each output pixel.

    ``source`` is the 3x3 K of the distorted image, ``target`` the 3x3 camera matrix of the
    undistorted one, ``size`` ``(width, height)`` of both.
    """
    if distortion_model == 'equidistant':
        return cv2.fisheye.initUndistortRectifyMap(source, distortion[:4], np.eye(3), target,
                                                   size, cv2.CV_32FC1)
    return cv2.initUndistortRectifyMap(source, distortion, None, target, size, cv2.CV_32FC1)


def inversion_problem(maps: Maps, size: Tuple[int, int]) -> str:
    """Return why the undistortion ``maps`` do not invert over a ``size`` image, or ''.

    Refused: more than :data:`MAX_UNMAPPED_FRACTION` of the output pixels without a source
    inside the image, or more than :data:`MAX_FOLDED_FRACTION` of the neighbouring pairs (both
    mapped inside) whose sources go backwards (x along a row, y along a column).
    """
    map_x, map_y = maps
    width, height = size
    inside = (np.isfinite(map_x) & np.isfinite(map_y) & (map_x >= 0) & (map_x <= width - 1)
              & (map_y >= 0) & (map_y <= height - 1))
    unmapped = 1.0 - float(inside.mean())
    if unmapped > MAX_UNMAPPED_FRACTION:
        return (f'{100 * unmapped:.0f} % of the undistorted image has no source pixel in the '
                f'image (at most {100 * MAX_UNMAPPED_FRACTION:.0f} % allowed)')
    for axis, coordinate, along in ((1, map_x, 'rows'), (0, map_y, 'columns')):
        pairs = inside[:, 1:] & inside[:, :-1] if axis == 1 else inside[1:] & inside[:-1]
        backwards = (np.diff(coordinate, axis=axis) <= 0) & pairs
        folded = float(backwards.sum()) / max(int(pairs.sum()), 1)
        if folded > MAX_FOLDED_FRACTION:
            return (f'it folds back along {along} ({100 * folded:.1f} % of neighbouring pixels '
                    f'sample the image in reverse order)')
    return ''


def _corner_weights(distortion: np.ndarray, distortion_model: str, k: np.ndarray,
                    size: Tuple[int, int]) -> np.ndarray:
    """Return how far each coefficient's term moves the farthest image corner (normalised)."""
    width, height = size
    x = max(abs(k[0, 2]), abs(width - 1 - k[0, 2])) / k[0, 0]
    y = max(abs(k[1, 2]), abs(height - 1 - k[1, 2])) / k[1, 1]
    r2 = x * x + y * y
    if distortion_model == 'equidistant':
        theta2 = np.arctan(np.sqrt(r2)) ** 2
        powers = [theta2, theta2 ** 2, theta2 ** 3, theta2 ** 4]
    else:  # k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tau_x tau_y
        tangential = r2 + 2 * max(x, y) ** 2
        powers = [r2, r2 ** 2, tangential, tangential, r2 ** 3, r2, r2 ** 2, r2 ** 3, r2,
                  r2 ** 2, r2, r2 ** 2, 1.0, 1.0]
    powers = np.asarray(powers + [1.0] * max(0, distortion.size - len(powers)))
    return np.abs(distortion) * powers[:distortion.size]


def suspect_coefficient(distortion: np.ndarray, distortion_model: str, k: np.ndarray,
                        size: Tuple[int, int], inverts: Callable[[np.ndarray], bool]) -> str:
    """Return which coefficient of ``distortion`` looks wrong, and why (a heuristic).

    The first coefficient (largest corner term first) whose removal alone makes
    ``inverts(distortion without it)`` true; otherwise the one whose term moves the image
    corner most (:func:`_corner_weights`), said to be a guess.
    """
    names = FISHEYE_COEFFICIENT_NAMES if distortion_model == 'equidistant' \
        else COEFFICIENT_NAMES
    count = 4 if distortion_model == 'equidistant' else distortion.size
    weights = _corner_weights(distortion[:count], distortion_model, k, size)

    def name(index):
        label = names[index] if index < len(names) else f'D[{index}]'
        return f'{label} = {distortion[index]:g}'

    order = [int(i) for i in np.argsort(-weights, kind='stable') if distortion[i] != 0]
    for index in order:
        trial = distortion.copy()
        trial[index] = 0.0
        if inverts(trial):
            return f'{name(index)} looks wrong (without it the distortion inverts)'
    return (f'{name(order[0])} looks wrong (a guess: its term moves the image corner most; '
            'removing any one coefficient alone does not make the distortion invert)')


class Undistorter:
    """Intrinsics of the (undistorted) output image and, if needed, the remap tables."""

    def __init__(self, k: Sequence[float], p: Sequence[float], d: Sequence[float],
                 distortion_model: str, width: int, height: int,
                 r: Optional[Sequence[float]] = None):
        """Read row-major K (9), P (12), D, R (9, checked only); ``ValueError`` names a fault."""
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise ValueError(f'camera_info has zero size ({width}x{height})')
        k, p = _values('K', k), _values('P', p)
        distortion = np.asarray(_values('D', d), dtype=np.float64)
        _values('R', r)
        self.distorted = bool(distortion.size) and bool(np.any(distortion != 0.0))
        self.size = (width, height)
        self._maps = None
        if not self.distorted:
            self.intrinsics = Intrinsics.from_camera_info(k, p, width, height)
            return
        if distortion_model not in SUPPORTED_MODELS:
            raise ValueError(f'camera_info distortion model {distortion_model!r} is not '
                             f'supported ({", ".join(SUPPORTED_MODELS)})')
        if len(p) == 12 and any(p):
            self.intrinsics = Intrinsics.from_camera_info(p[0:3] + p[4:7] + p[8:11], None,
                                                          width, height)
        else:
            self.intrinsics = Intrinsics.from_camera_info(k, None, width, height)
        source = Intrinsics.from_camera_info(k, p, width, height).matrix().double().numpy()
        target = self.intrinsics.matrix().double().numpy()

        def maps(coefficients):
            return undistortion_maps(source, coefficients, distortion_model, target, self.size)

        self._maps = maps(distortion)
        problem = inversion_problem(self._maps, self.size)
        if problem:
            suspect = suspect_coefficient(
                distortion, distortion_model, source, self.size,
                lambda trial: not inversion_problem(maps(trial), self.size))
            shown = ', '.join(f'{v:g}' for v in distortion)
            raise ValueError(f'the {distortion_model} distortion D = [{shown}] does not invert '
                             f'over the {width}x{height} image: {problem}; {suspect}')

    def undistort(self, image: np.ndarray) -> np.ndarray:
        """Return ``image`` ``[H,W(,C)]`` undistorted to :attr:`intrinsics` (as is if D = 0)."""
        if image.shape[1] != self.size[0] or image.shape[0] != self.size[1]:
            raise ValueError(f'image is {image.shape[1]}x{image.shape[0]} but camera_info is '
                             f'{self.size[0]}x{self.size[1]}')
        if self._maps is None:
            return image
        return cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR)


def camera_key(k, p, d, distortion_model: str, width: int, height: int, r=None) -> tuple:
    """Return the cache key of a CameraInfo (K, P, D, R row-major, the model and the size)."""
    def values(array):
        # tolist(): Python floats in one call (a CameraInfo comes with every image)
        return tuple(np.asarray(array if array is not None else [], dtype=np.float64)
                     .reshape(-1).tolist())
    return (values(k), values(p), values(d), str(distortion_model), int(width), int(height),
            values(r))


class CameraCache:
    """The camera model of a stream: the node's, replay's and bag training's one rule.

    An unchanged CameraInfo keeps the cached :class:`Undistorter` (and its remap tables); an
    unusable one raises ``ValueError`` and the last good camera stays; the same refused
    CameraInfo again is refused from the cache (a broken driver repeats it at 30 Hz).
    """

    def __init__(self):
        """Start with no camera."""
        self.camera: Optional[Undistorter] = None
        self._key = None
        self._refused: Tuple[object, str] = (None, '')  # the last refused key and why

    def use(self, k, p, d, distortion_model: str, width: int, height: int, r=None) -> bool:
        """Use this CameraInfo's camera from now on; return whether it is new (see the class)."""
        key = camera_key(k, p, d, distortion_model, width, height, r)
        if key == self._key:
            return False
        if key == self._refused[0]:
            raise ValueError(self._refused[1])
        try:
            camera = Undistorter(k, p, d, distortion_model, width, height, r)
        except ValueError as error:
            self._refused = (key, str(error))
            raise
        self.camera, self._key = camera, key
        return True

    @property
    def key(self) -> Optional[tuple]:
        """Return the :func:`camera_key` of the camera in use (None before the first)."""
        return self._key

    @property
    def refused(self) -> str:
        """Return the reason the last refused CameraInfo was given ('' if none was refused)."""
        return self._refused[1]
