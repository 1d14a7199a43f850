"""A plain folder of images with an intrinsics file (and optional timestamps and poses)."""

from pathlib import Path
import re
from typing import Optional

import numpy as np
import yaml

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.frames import (check_image_size, DatasetFrame, FrameSource, list_images,
                                   PathLike, read_rgb, require_file)
from tcsfm_ros.data.kitti import read_kitti_poses


def _matrix_values(value, path) -> list:
    """Flatten a K given as 9 numbers, a 3x3 nested list or a ROS ``{rows, cols, data}``."""
    if isinstance(value, dict):
        value = value.get('data')
    flat = np.asarray(value, dtype=np.float64).reshape(-1).tolist() if value is not None else []
    if len(flat) != 9:
        raise ValueError(f'{path}: a camera matrix needs 9 numbers, got {flat}')
    return flat


def load_intrinsics_file(path: PathLike, width: Optional[int] = None,
                         height: Optional[int] = None) -> Intrinsics:
    """Read pinhole intrinsics from a YAML or text file.

    Accepted forms:

    * YAML mapping with ``fx, fy, cx, cy`` (and optionally ``width, height``);
    * YAML mapping with ``K`` / ``camera_matrix`` (9 numbers, 3x3 nested, or ROS's
      ``{rows, cols, data}``) and optionally ``width``/``height`` or ``image_width``/
      ``image_height`` -- so a ROS ``camera_calibration`` file works. Non-zero
      ``distortion_coefficients`` are refused: undistort the images first;
    * text (any other suffix): ``fx fy cx cy``, ``fx fy cx cy width height`` or the 9 numbers of
      K (row-major), separated by white space or commas.

    ``width``/``height`` (the images' size) are used when the file has none; when both are
    present they must agree.
    """
    path = require_file(path, 'intrinsics file')
    file_size = None
    if path.suffix.lower() in ('.yaml', '.yml'):
        data = yaml.safe_load(path.read_text())
        if not isinstance(data, dict):
            raise ValueError(f'{path}: expected a YAML mapping')
        distortion = data.get('distortion_coefficients', data.get('D'))
        if isinstance(distortion, dict):
            distortion = distortion.get('data')
        if distortion is not None and any(float(d) != 0.0 for d in distortion):
            raise ValueError(f'{path}: distortion coefficients {distortion} are not zero; this '
                             'loader expects undistorted (rectified) images')
        w = data.get('width', data.get('image_width'))
        h = data.get('height', data.get('image_height'))
        if w is not None and h is not None:
            file_size = int(w), int(h)
        if all(k in data for k in ('fx', 'fy', 'cx', 'cy')):
            fx, fy, cx, cy = (float(data[k]) for k in ('fx', 'fy', 'cx', 'cy'))
        elif 'K' in data or 'camera_matrix' in data:
            k = _matrix_values(data.get('K', data.get('camera_matrix')), path)
            fx, fy, cx, cy = k[0], k[4], k[2], k[5]
        else:
            raise ValueError(f'{path}: needs fx, fy, cx, cy or K / camera_matrix '
                             f'(found keys {sorted(data)})')
    else:
        values = [float(v) for v in re.split(r'[\s,]+', path.read_text().strip()) if v]
        if len(values) in (4, 6):
            fx, fy, cx, cy = values[:4]
            if len(values) == 6:
                file_size = int(values[4]), int(values[5])
        elif len(values) == 9:
            fx, fy, cx, cy = values[0], values[4], values[2], values[5]
        else:
            raise ValueError(f'{path}: expected 4 (fx fy cx cy), 6 (+ width height) or 9 (K) '
                             f'numbers, got {len(values)}')
    given = (width, height) if width is not None and height is not None else None
    if file_size is not None and given is not None and file_size != given:
        raise ValueError(f'{path} is for {file_size[0]}x{file_size[1]} images but the images '
                         f'are {given[0]}x{given[1]}')
    size = file_size or given
    if size is None:
        raise ValueError(f'{path} has no width/height and no image size was given')
    return Intrinsics(fx, fy, cx, cy, size[0], size[1])


class ImageFolder(FrameSource):
    """Images of one folder, sorted by name (numbers in names compared as numbers).

    Args:
        folder: the images (png, jpg, ppm, pgm, bmp, tif); all must have the same size.
        intrinsics_file: see :func:`load_intrinsics_file`.
        timestamps_file: optional, one stamp per line (``#`` comments allowed), in
            ``timestamp_unit``; one per image. Without it, stamps are ``i / fps``.
        timestamp_unit: ``'s'`` (default, like KITTI ``times.txt``), ``'ms'``, ``'us'`` or
            ``'ns'``.
        fps: frame rate for the default stamps.
        poses_file: optional ground truth in KITTI format (12 numbers per line,
            ``world_T_camera`` row-major 3x4), one per image.

    """

    has_depth = False
    _UNITS = {'s': 1e9, 'ms': 1e6, 'us': 1e3, 'ns': 1.0}

    def __init__(self, folder: PathLike, intrinsics_file: PathLike,
                 timestamps_file: Optional[PathLike] = None, timestamp_unit: str = 's',
                 fps: float = 10.0, poses_file: Optional[PathLike] = None):
        if timestamp_unit not in self._UNITS:
            raise ValueError(f'timestamp_unit must be one of {sorted(self._UNITS)}, got '
                             f'{timestamp_unit!r}')
        if not fps > 0:
            raise ValueError(f'fps must be positive, got {fps}')
        self.folder = Path(folder)
        self.image_paths = list_images(self.folder)
        first, _ = read_rgb(self.image_paths[0])
        self.intrinsics = load_intrinsics_file(intrinsics_file, first.shape[1], first.shape[0])
        count = len(self.image_paths)
        if timestamps_file is not None:
            path = require_file(timestamps_file, 'timestamps file')
            lines = [line.split('#', 1)[0].strip() for line in path.read_text().splitlines()]
            lines = [line for line in lines if line]
            if len(lines) != count:
                raise ValueError(f'{path} has {len(lines)} timestamps but {self.folder} has '
                                 f'{count} images')
            scale = self._UNITS[timestamp_unit]
            if timestamp_unit == 'ns':
                self.stamps_ns = [int(line) for line in lines]
            else:
                self.stamps_ns = [int(round(float(line) * scale)) for line in lines]
        else:
            self.stamps_ns = [int(round(i * 1e9 / fps)) for i in range(count)]
        self.poses = None
        if poses_file is not None:
            self.poses = read_kitti_poses(poses_file)
            if len(self.poses) != count:
                raise ValueError(f'{poses_file} has {len(self.poses)} poses but {self.folder} '
                                 f'has {count} images')
        self.has_poses = self.poses is not None

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self.image_paths)

    def __repr__(self) -> str:
        """Name the folder."""
        return f'ImageFolder({str(self.folder)!r})'

    def frame(self, index: int) -> DatasetFrame:
        """Load frame ``index``."""
        index = self._check_index(index)
        image, was_mono = read_rgb(self.image_paths[index])
        check_image_size(image, self.intrinsics, str(self.image_paths[index]))
        return DatasetFrame(
            image=image, intrinsics=self.intrinsics, stamp_ns=self.stamps_ns[index],
            world_T_camera=None if self.poses is None else self.poses[index].copy(),
            depth=None, name=self.image_paths[index].stem, was_mono=was_mono)
