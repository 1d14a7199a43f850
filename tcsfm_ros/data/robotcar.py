"""Oxford RobotCar image folders: Bayer demosaic, SDK camera-model undistortion, bonnet crop, GT.

Formats follow the RobotCar dataset SDK (``robotcar-dataset-sdk/python``: ``image.py``,
``camera_model.py``, ``interpolate_poses.py``, ``transform.py``), implemented here from its
documented behaviour:

* images: ``<traversal>/stereo/{left,centre,right}/<unix_us>.png`` (Bayer **GBRG**, 8 bit) and
  ``<traversal>/mono_{left,right,rear}/<unix_us>.png`` (Bayer **RGGB**).
* camera models: ``<models>/<model>.txt`` whose first line is ``fx fy cx cy`` and whose next four
  lines are ``G_camera_image`` (4x4, image/optical frame -> camera frame x forward, y right,
  z down), and ``<models>/<model>_distortion_lut.bin``: ``2 * H * W`` float64 values, *planar*
  (the SDK reads it as ``reshape([2, N]).T``): first the distorted-image x (column) coordinate
  of every undistorted pixel in row-major order, then all the y (row) coordinates; 0-based
  with integers at pixel centres (the SDK samples with ``scipy.ndimage.map_coordinates``,
  bilinear, zero outside). The model of ``stereo/centre`` is ``stereo_narrow_left``, of
  ``stereo/left`` ``stereo_wide_left``, of ``stereo/right`` ``stereo_wide_right``, and of
  ``mono_X`` ``mono_X``.
* extrinsics (optional): ``<extrinsics>/<stereo|mono_X|ins>.txt``, one line ``x y z roll pitch
  yaw``: the sensor's pose in the vehicle frame (``vehicle_T_sensor``; the vehicle frame is the
  stereo camera's, so ``stereo.txt`` is all zeros).
* ground truth: ``gps/ins.csv`` (or ``rtk.csv``) with columns ``timestamp`` (unix us),
  ``northing, easting, down`` (m) and ``roll, pitch, yaw`` (rad) among others, each row
  ``world_T_ins`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``; ``vo/vo.csv`` with ``source_timestamp,
  destination_timestamp, x, y, z, roll, pitch, yaw``, chained like the SDK:
  ``pose(source_k) = pose(source_{k-1}) @ T(row_k)``, the chain starting at the first row's
  destination time, in the vehicle frame.

OpenCV's Bayer constants are named after the 2nd and 3rd pixel of the *second* row, so the
GBRG sensor pattern (row 0 ``G B``, row 1 ``R G``) is ``cv2.COLOR_BayerGR2RGB`` in the legacy
names, alias ``cv2.COLOR_BayerGBRG2RGB`` (OpenCV >= 4.5.3) -- *not* ``COLOR_BayerGB2RGB``,
which is the GRBG pattern. Likewise RGGB is ``COLOR_BayerBG2RGB`` (alias ``BayerRGGB2RGB``).
"""

import csv
from pathlib import Path
import re
from typing import Dict, List, Optional, Sequence

import cv2
import numpy as np
import torch

from tcsfm_ros.camera.images import mono16_to_mono8
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.frames import (DatasetFrame, FrameSource, list_images, PathLike, require_file,
                                   to_rgb8)

#: Sensor pattern name -> OpenCV conversion (see the module docstring for the naming trap).
BAYER_TO_RGB = {
    'gbrg': getattr(cv2, 'COLOR_BayerGBRG2RGB', cv2.COLOR_BayerGR2RGB),
    'rggb': getattr(cv2, 'COLOR_BayerRGGB2RGB', cv2.COLOR_BayerBG2RGB),
    'grbg': getattr(cv2, 'COLOR_BayerGRBG2RGB', cv2.COLOR_BayerGB2RGB),
    'bggr': getattr(cv2, 'COLOR_BayerBGGR2RGB', cv2.COLOR_BayerRG2RGB),
}

#: Rows of the car's bonnet cropped off the bottom by default: 160 of the 960 rows of the
#: Bumblebee XB3 stereo images (keeps 1280 x 800, the crop commonly used for self-supervised
#: depth on RobotCar); the mono cameras are not cropped by default.
DEFAULT_BONNET_ROWS = {'stereo': 160}

#: ``G_camera_image`` when a model file has none: optical (x right, y down, z forward) to the
#: RobotCar camera frame (x forward, y right, z down).
CAMERA_T_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0],
                             [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def demosaic(raw: np.ndarray, pattern: str = 'gbrg') -> np.ndarray:
    """Demosaic a single-channel Bayer image (bilinear, OpenCV) to ``uint8`` RGB."""
    if raw.ndim != 2:
        raise ValueError(f'a Bayer image has one channel, got shape {raw.shape}')
    if pattern.lower() not in BAYER_TO_RGB:
        raise ValueError(f'unknown Bayer pattern {pattern!r} (one of {sorted(BAYER_TO_RGB)})')
    rgb = cv2.cvtColor(raw, BAYER_TO_RGB[pattern.lower()])
    return to_rgb8(rgb, source='demosaiced image')[0]


def mosaic(rgb: np.ndarray, pattern: str = 'gbrg') -> np.ndarray:
    """Sample an RGB image with a Bayer pattern (the inverse of a camera's colour filter)."""
    pattern = pattern.lower()
    channel = {'r': 0, 'g': 1, 'b': 2}
    raw = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    for k, (dy, dx) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        raw[dy::2, dx::2] = rgb[dy::2, dx::2, channel[pattern[k]]]
    return raw


def euler_se3(x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Return the SDK's ``build_se3_transform`` ``[4,4]``: ``[Rz(yaw) Ry(pitch) Rx(roll) | t]``.

    The SDK's ``euler_to_so3`` is ROS's fixed-axis roll-pitch-yaw,
    :func:`tcsfm_ros.core.geometry.se3.rotation_from_rpy` (rad); ``t = (x, y, z)`` in m.
    """
    out = np.eye(4)
    out[:3, :3] = se3.rotation_from_rpy(roll, pitch, yaw).numpy()
    out[:3, 3] = (x, y, z)
    return out


def model_name_for(folder: PathLike) -> str:
    """Return the SDK camera-model name for an image folder (``stereo/centre`` ...)."""
    text = str(Path(folder).resolve()).replace('\\', '/')
    match = re.search(r'(stereo|mono_(left|right|rear))', text)
    if match is None:
        raise ValueError(f'cannot tell the RobotCar camera from {folder}: the path must contain '
                         "'stereo/<left|centre|right>' or 'mono_<left|right|rear>'; pass "
                         'model_name')
    if match.group(0) != 'stereo':
        return match.group(0)
    sensor = re.search(r'stereo/(left|centre|right)', text)
    if sensor is None:
        raise ValueError(f'{folder}: stereo images must be under stereo/<left|centre|right>')
    return {'left': 'stereo_wide_left', 'centre': 'stereo_narrow_left',
            'right': 'stereo_wide_right'}[sensor.group(1)]


class CameraModel:
    """A RobotCar SDK camera model: pinhole intrinsics of the undistorted image + LUT.

    Args:
        models_dir: folder with ``<name>.txt`` and ``<name>_distortion_lut.bin``.
        name: model name (``stereo_narrow_left`` ...).

    """

    def __init__(self, models_dir: PathLike, name: str):
        self.name = name
        path = require_file(Path(models_dir) / f'{name}.txt', 'RobotCar camera model')
        rows = [[float(v) for v in line.split()] for line in path.read_text().splitlines()
                if line.strip()]
        if len(rows[0]) != 4:
            raise ValueError(f'{path}: first line must be "fx fy cx cy", got {rows[0]}')
        self.fx, self.fy, self.cx, self.cy = rows[0]
        if len(rows) >= 5:
            self.camera_T_image = np.array(rows[1:5], dtype=np.float64)
            if self.camera_T_image.shape != (4, 4):
                raise ValueError(f'{path}: lines 2-5 must be the 4x4 G_camera_image')
        else:
            self.camera_T_image = CAMERA_T_OPTICAL.copy()
        self.lut_path = require_file(Path(models_dir) / f'{name}_distortion_lut.bin',
                                     'RobotCar distortion look-up table')
        self._maps = None

    def intrinsics(self, width: int, height: int) -> Intrinsics:
        """Return the pinhole intrinsics of the undistorted ``width`` x ``height`` image."""
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, width, height)

    def maps(self, width: int, height: int):
        """Return ``(map_x, map_y)`` float32 ``[H,W]`` for ``cv2.remap`` from the LUT."""
        if self._maps is None or self._maps[0].shape != (height, width):
            lut = np.fromfile(self.lut_path, dtype=np.float64)
            if lut.size != 2 * width * height:
                raise ValueError(f'{self.lut_path} holds {lut.size} float64 values; a '
                                 f'{width}x{height} image needs {2 * width * height} '
                                 '(the camera model does not match the images)')
            lut = lut.reshape(2, height, width).astype(np.float32)
            self._maps = (np.ascontiguousarray(lut[0]), np.ascontiguousarray(lut[1]))
        return self._maps

    def undistort(self, image: np.ndarray) -> np.ndarray:
        """Undistort an image: bilinear look-up of each undistorted pixel, 0 outside."""
        map_x, map_y = self.maps(image.shape[1], image.shape[0])
        return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)


def read_extrinsics(path: PathLike) -> np.ndarray:
    """Read an SDK extrinsics file (``x y z roll pitch yaw``) as ``vehicle_T_sensor``."""
    path = require_file(path, 'RobotCar extrinsics file')
    values = [float(v) for v in path.read_text().split()]
    if len(values) != 6:
        raise ValueError(f'{path}: expected 6 numbers (x y z roll pitch yaw), got {len(values)}')
    return euler_se3(*values)


def _read_csv(path: PathLike, what: str, columns: Sequence[str]) -> List[Dict[str, str]]:
    """Read a CSV with a header, checking that ``columns`` are present."""
    path = require_file(path, what)
    with open(path, newline='') as handle:
        reader = csv.DictReader(handle)
        fields = [f.strip() for f in (reader.fieldnames or [])]
        missing = [c for c in columns if c not in fields]
        if missing:
            raise ValueError(f'{path}: missing column(s) {missing} (header: {fields})')
        rows = [{k.strip(): v for k, v in row.items() if k is not None} for row in reader]
    if not rows:
        raise ValueError(f'{path}: no rows')
    return rows


def read_ins_poses(path: PathLike):
    """Read ``ins.csv`` / ``rtk.csv`` as ``(stamps_us int64 [N], world_T_ins [N,4,4])``."""
    rows = _read_csv(path, 'RobotCar INS file',
                     ('timestamp', 'northing', 'easting', 'down', 'roll', 'pitch', 'yaw'))
    stamps = np.array([int(r['timestamp']) for r in rows], dtype=np.int64)
    keys = ('northing', 'easting', 'down', 'roll', 'pitch', 'yaw')
    poses = np.stack([euler_se3(*(float(r[k]) for k in keys)) for r in rows])
    return stamps, poses


def read_vo_poses(path: PathLike):
    """Chain ``vo.csv`` as ``(stamps_us [N+1], origin_T_vehicle [N+1,4,4])`` (see module doc)."""
    rows = _read_csv(path, 'RobotCar VO file', ('source_timestamp', 'destination_timestamp',
                                                'x', 'y', 'z', 'roll', 'pitch', 'yaw'))
    stamps = [int(rows[0]['destination_timestamp'])]
    poses = [np.eye(4)]
    for row in rows:
        relative = euler_se3(*(float(row[k]) for k in ('x', 'y', 'z', 'roll', 'pitch', 'yaw')))
        stamps.append(int(row['source_timestamp']))
        poses.append(poses[-1] @ relative)
    return np.array(stamps, dtype=np.int64), np.stack(poses)


def interpolate_poses(stamps: np.ndarray, poses: np.ndarray,
                      queries: Sequence[int]) -> List[Optional[np.ndarray]]:
    """Interpolate poses ``[N,4,4]`` at ``stamps`` (ascending) to ``queries``.

    Translation linearly, rotation along the geodesic (``R0 Exp(f Log(R0^T R1))``, i.e. slerp);
    a query outside ``[stamps[0], stamps[-1]]`` gets ``None``.
    """
    stamps = np.asarray(stamps, dtype=np.int64)
    if np.any(np.diff(stamps) <= 0):
        raise ValueError('pose timestamps must be strictly increasing')
    out: List[Optional[np.ndarray]] = []
    for query in queries:
        if query < stamps[0] or query > stamps[-1]:
            out.append(None)
            continue
        upper = min(int(np.searchsorted(stamps, query, side='right')), len(stamps) - 1)
        lower = max(upper - 1, 0)
        span = stamps[upper] - stamps[lower]
        fraction = 0.0 if span == 0 else float(query - stamps[lower]) / float(span)
        a, b = poses[lower], poses[upper]
        delta = torch.from_numpy(a[:3, :3].T @ b[:3, :3])
        rotation = a[:3, :3] @ se3.so3_exp(fraction * se3.so3_log(delta)).numpy()
        pose = np.eye(4)
        pose[:3, :3] = rotation
        pose[:3, 3] = (1.0 - fraction) * a[:3, 3] + fraction * b[:3, 3]
        out.append(pose)
    return out


class RobotCarSequence(FrameSource):
    """One RobotCar camera folder as demosaiced, undistorted, bonnet-cropped frames.

    Args:
        folder: the image folder (``.../stereo/centre`` ...); images ``<unix_us>.png`` in
            timestamp order, ``stamp_ns = us * 1000``.
        camera_model_dir: the SDK's ``models`` folder (intrinsics + distortion LUT).
        ins_csv: ``gps/ins.csv`` (or ``rtk.csv``) for ground truth, or ``None``.
        vo_csv: ``vo/vo.csv`` for ground truth (used only when ``ins_csv`` is ``None``).
        extrinsics_dir: the SDK's ``extrinsics`` folder; without it the INS is taken to sit at
            the camera (ignoring the ~1.7 m lever arm, which biases translations under rotation).
        bonnet_rows: rows cut off the bottom (after undistortion); default
            :data:`DEFAULT_BONNET_ROWS` (160 for the stereo cameras, 0 for mono).
        undistort: apply the LUT (default); without it the intrinsics only approximate the
            raw image.
        pattern: Bayer pattern; default ``'gbrg'`` for stereo, ``'rggb'`` for mono (the SDK's).
        model_name: camera-model name; default from ``folder`` as the SDK derives it.

    Poses (``world_T_camera`` of the optical frame) are ground truth interpolated to the image
    stamps and expressed relative to the first image's camera, so frame 0 is the identity;
    images outside the ground truth's time span have no pose.
    """

    has_depth = False

    def __init__(self, folder: PathLike, camera_model_dir: PathLike,
                 ins_csv: Optional[PathLike] = None, vo_csv: Optional[PathLike] = None,
                 extrinsics_dir: Optional[PathLike] = None, bonnet_rows: Optional[int] = None,
                 undistort: bool = True, pattern: Optional[str] = None,
                 model_name: Optional[str] = None):
        self.folder = Path(folder)
        self.image_paths = list_images(self.folder, ('.png',))
        for path in self.image_paths:
            if not path.stem.isdigit():
                raise ValueError(f'RobotCar image names are unix microseconds, got {path}')
        self.image_paths.sort(key=lambda p: int(p.stem))
        self.stamps_us = np.array([int(p.stem) for p in self.image_paths], dtype=np.int64)
        self.model = CameraModel(camera_model_dir, model_name or model_name_for(self.folder))
        sensor = 'stereo' if self.model.name.startswith('stereo') else self.model.name
        self.pattern = pattern or ('gbrg' if sensor == 'stereo' else 'rggb')
        self.bonnet_rows = (DEFAULT_BONNET_ROWS.get(sensor, 0) if bonnet_rows is None
                            else int(bonnet_rows))
        self.undistort = undistort
        raw = self._read_raw(self.image_paths[0])
        height, width = raw.shape
        if undistort:
            self.model.maps(width, height)      # check the LUT against the images now
        if not 0 <= self.bonnet_rows < height:
            raise ValueError(f'bonnet_rows={self.bonnet_rows} must be in [0, {height})')
        self.intrinsics = self.model.intrinsics(width, height).cropped(
            0, 0, width, height - self.bonnet_rows)
        self.poses: Optional[List[Optional[np.ndarray]]] = None
        if ins_csv is not None or vo_csv is not None:
            self.poses = self._load_poses(ins_csv, vo_csv, extrinsics_dir, sensor)
        self.has_poses = self.poses is not None

    def _load_poses(self, ins_csv, vo_csv, extrinsics_dir, sensor):
        """Interpolate the ground truth to the image stamps, relative to the first image."""
        vehicle_T_camera = np.eye(4)
        vehicle_T_source = np.eye(4)
        if extrinsics_dir is not None:
            vehicle_T_camera = read_extrinsics(Path(extrinsics_dir) / f'{sensor}.txt')
        if ins_csv is not None:
            stamps, world_T_source = read_ins_poses(ins_csv)
            if extrinsics_dir is not None:
                vehicle_T_source = read_extrinsics(Path(extrinsics_dir) / 'ins.txt')
        else:
            stamps, world_T_source = read_vo_poses(vo_csv)
        source_T_optical = (np.linalg.inv(vehicle_T_source) @ vehicle_T_camera
                            @ self.model.camera_T_image)
        interpolated = interpolate_poses(stamps, world_T_source, self.stamps_us.tolist())
        if interpolated[0] is None:
            raise ValueError(f'the first image ({self.image_paths[0].name}) lies outside the '
                             f'ground truth time span {stamps[0]}..{stamps[-1]} us of '
                             f'{ins_csv or vo_csv}')
        origin_inv = np.linalg.inv(interpolated[0] @ source_T_optical)
        return [None if p is None else origin_inv @ p @ source_T_optical for p in interpolated]

    def _read_raw(self, path: Path) -> np.ndarray:
        """Read a raw single-channel Bayer PNG."""
        raw = cv2.imread(str(require_file(path, 'RobotCar image')), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise ValueError(f'could not decode {path}')
        if raw.ndim != 2:
            raise ValueError(f'{path}: expected a raw single-channel Bayer image, got shape '
                             f'{raw.shape} (already demosaiced?)')
        if raw.dtype == np.uint16:
            raw = mono16_to_mono8(raw)
        return raw

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self.image_paths)

    def __repr__(self) -> str:
        """Name the folder."""
        return f'RobotCarSequence({str(self.folder)!r})'

    def frame(self, index: int) -> DatasetFrame:
        """Load, demosaic, undistort and crop frame ``index``."""
        index = self._check_index(index)
        image = demosaic(self._read_raw(self.image_paths[index]), self.pattern)
        if self.undistort:
            image = self.model.undistort(image)
        image = np.ascontiguousarray(image[:image.shape[0] - self.bonnet_rows])
        pose = None if self.poses is None else self.poses[index]
        return DatasetFrame(image=image, intrinsics=self.intrinsics,
                            stamp_ns=int(self.stamps_us[index]) * 1000,
                            world_T_camera=None if pose is None else pose.copy(), depth=None,
                            name=f'{self.model.name}/{self.image_paths[index].stem}',
                            was_mono=False)
