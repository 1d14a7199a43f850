"""Undistortion of camera images from CameraInfo-style calibration (OpenCV, no ROS).

One implementation for the node and the offline tools: with zero distortion the intrinsics are
K (P when K is zero) and images pass through; distorted images (``plumb_bob``,
``rational_polynomial``, ``equidistant``) are undistorted to the camera matrix of P (its left
3x3; K when P is zero), as image_proc's rectification would. Other models are refused.
"""

from typing import Sequence

import cv2
import numpy as np

from tcsfm_ros.core.geometry.camera import Intrinsics

SUPPORTED_MODELS = ('plumb_bob', 'rational_polynomial', 'equidistant')


class Undistorter:
    """Intrinsics of the (undistorted) output image and, if needed, the remap tables."""

    def __init__(self, k: Sequence[float], p: Sequence[float], d: Sequence[float],
                 distortion_model: str, width: int, height: int):
        """Read row-major K (9), P (12), D; raise ``ValueError`` naming what is unusable."""
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise ValueError(f'camera_info has zero size ({width}x{height})')
        k = [float(v) for v in np.asarray(k).reshape(-1)]
        p = [float(v) for v in np.asarray(p).reshape(-1)] if p is not None else []
        distortion = np.asarray(d if d is not None else [], dtype=np.float64).reshape(-1)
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
        if distortion_model == 'equidistant':
            self._maps = cv2.fisheye.initUndistortRectifyMap(
                source, distortion[:4], np.eye(3), target, self.size, cv2.CV_32FC1)
        else:
            self._maps = cv2.initUndistortRectifyMap(source, distortion, None, target,
                                                     self.size, cv2.CV_32FC1)

    def undistort(self, image: np.ndarray) -> np.ndarray:
        """Return ``image`` ``[H,W(,C)]`` undistorted to :attr:`intrinsics` (as is if D = 0)."""
        if image.shape[1] != self.size[0] or image.shape[0] != self.size[1]:
            raise ValueError(f'image is {image.shape[1]}x{image.shape[0]} but camera_info is '
                             f'{self.size[0]}x{self.size[1]}')
        if self._maps is None:
            return image
        return cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
