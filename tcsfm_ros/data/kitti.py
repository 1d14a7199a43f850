"""KITTI odometry sequences, KITTI raw drives, Eigen split lists and LiDAR depth projection.

Layouts (as distributed by KITTI):

* odometry: ``ROOT/sequences/NN/{image_0,image_1,image_2,image_3}/NNNNNN.png``,
  ``ROOT/sequences/NN/{calib.txt,times.txt}``, ``ROOT/poses/NN.txt`` (sequences 00-10 only).
* raw: ``ROOT/DATE/calib_{cam_to_cam,velo_to_cam}.txt`` and
  ``ROOT/DATE/DATE_drive_XXXX_sync/{image_02,image_03}/{data/NNNNNNNNNN.png,timestamps.txt}``,
  ``.../velodyne_points/data/NNNNNNNNNN.bin``; depth-benchmark ground truth
  ``.../proj_depth/groundtruth/image_02/NNNNNNNNNN.png`` (uint16, metres x 256, 0 invalid).
"""

from collections import OrderedDict
from dataclasses import dataclass
import datetime
from pathlib import Path
from typing import Dict, List, NamedTuple, Optional, Sequence, Union

import numpy as np
from torch.utils.data import ConcatDataset

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.frames import (DatasetFrame, FrameSource, list_images, PathLike,
                                   read_depth_png, read_rgb, require_file)

#: KITTI raw cameras are triggered by the Velodyne at 10 Hz.
KITTI_RAW_NOMINAL_PERIOD_NS = 100_000_000


def read_calib_file(path: PathLike) -> Dict[str, np.ndarray]:
    """Parse a KITTI ``key: numbers`` calibration file into float64 arrays (1-D, as written).

    Lines whose values are not all numbers (``calib_time: 09-Jan-2012 13:57:47``) are skipped.
    """
    path = require_file(path, 'KITTI calibration file')
    out: Dict[str, np.ndarray] = {}
    for line in path.read_text().splitlines():
        if ':' not in line:
            continue
        key, values = line.split(':', 1)
        try:
            out[key.strip()] = np.array([float(v) for v in values.split()], dtype=np.float64)
        except ValueError:
            continue
    return out


def read_kitti_poses(path: PathLike) -> np.ndarray:
    """Read a KITTI pose file (12 numbers per row, row-major 3x4) as ``[N,4,4]`` float64."""
    path = require_file(path, 'KITTI pose file')
    rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if rows.shape[1] != 12:
        raise ValueError(f'{path}: each row must hold 12 numbers (a 3x4 matrix), '
                         f'got {rows.shape[1]}')
    poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    return poses


def _projection(calib: Dict[str, np.ndarray], key: str, path: PathLike) -> np.ndarray:
    """Return calibration entry ``key`` as a 3x4 matrix, naming the file when it is missing."""
    if key not in calib or calib[key].size != 12:
        raise ValueError(f'{path}: no 3x4 projection matrix {key!r} (found: {sorted(calib)})')
    return calib[key].reshape(3, 4)


def camera_offset_from_projection(p: np.ndarray) -> np.ndarray:
    """Return ``camk_T_cam0`` (4x4) of a rectified camera whose projection is ``P = K [I | t]``.

    KITTI's ``P_k`` maps a point ``X`` in rectified camera-0 coordinates to camera k's pixels,
    ``x_k ~ K (X + t)`` with ``t = K^-1 P[:, 3]``; the rectified cameras share the rotation, so
    camera k's frame is camera 0's translated by ``t``.
    """
    offset = np.eye(4)
    offset[:3, 3] = np.linalg.solve(p[:, :3], p[:, 3])
    return offset


class KittiOdometrySequence(FrameSource):
    """One sequence of the KITTI odometry benchmark.

    Args:
        root: the dataset root holding ``sequences/`` and (optionally) ``poses/``.
        sequence: sequence number or name (``6`` or ``'06'``).
        camera: 0/1 (gray left/right, ``image_0/1``) or 2/3 (colour left/right, ``image_2/3``).
            Its intrinsics are the left 3x3 block of ``P<camera>`` in ``calib.txt``.
        poses_file: ground-truth file; default ``root/poses/NN.txt`` when it exists (KITTI
            publishes poses for 00-10 only; without one, frames carry no pose).

    ``poses/NN.txt`` holds ``T_w_cam0``: camera 0's pose in the frame of camera 0 at frame 0.
    For camera ``k`` the pose is converted with the rectified offset from ``P_k``:
    ``world_T_camk = world_T_cam0 @ inv(camk_T_cam0)``, with the world frame left as camera 0
    at frame 0, so that all four cameras of a sequence share one world frame (camera 2's first
    pose is therefore a ~6 cm translation, not the identity). Stamps are ``times.txt`` seconds,
    rounded to nanoseconds.
    """

    has_depth = False

    def __init__(self, root: PathLike, sequence: Union[int, str], camera: int = 0,
                 poses_file: Optional[PathLike] = None):
        if camera not in (0, 1, 2, 3):
            raise ValueError(f'KITTI odometry camera must be 0, 1, 2 or 3, got {camera!r}')
        self.root = Path(root)
        self.sequence = f'{int(sequence):02d}' if str(sequence).isdigit() else str(sequence)
        self.camera = camera
        seq_dir = self.root / 'sequences' / self.sequence
        self.image_paths = list_images(seq_dir / f'image_{camera}')
        calib_path = seq_dir / 'calib.txt'
        p = _projection(read_calib_file(calib_path), f'P{camera}', calib_path)
        first, _ = read_rgb(self.image_paths[0])
        self.intrinsics = Intrinsics.from_matrix(p[:, :3], first.shape[1], first.shape[0])
        self.camk_T_cam0 = camera_offset_from_projection(p)
        times_path = require_file(seq_dir / 'times.txt', 'KITTI times file')
        times = np.loadtxt(times_path, dtype=np.float64, ndmin=1).reshape(-1)
        image_dir = seq_dir / f'image_{camera}'
        if len(times) != len(self.image_paths):
            raise ValueError(f'{times_path} has {len(times)} rows but {image_dir} has '
                             f'{len(self.image_paths)} images')
        self.stamps_ns = np.round(times * 1e9).astype(np.int64)
        if poses_file is None:
            candidate = self.root / 'poses' / f'{self.sequence}.txt'
            poses_file = candidate if candidate.is_file() else None
        self.poses: Optional[np.ndarray] = None
        if poses_file is not None:
            cam0 = read_kitti_poses(poses_file)
            if len(cam0) != len(self.image_paths):
                raise ValueError(f'{poses_file} has {len(cam0)} poses but {image_dir} has '
                                 f'{len(self.image_paths)} images')
            self.poses = cam0 @ np.linalg.inv(self.camk_T_cam0)
        self.has_poses = self.poses is not None

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self.image_paths)

    def __repr__(self) -> str:
        """Name the sequence and camera."""
        return f'KittiOdometrySequence({str(self.root)!r}, {self.sequence!r}, {self.camera})'

    def frame(self, index: int) -> DatasetFrame:
        """Load frame ``index``."""
        index = self._check_index(index)
        image, was_mono = read_rgb(self.image_paths[index])
        return DatasetFrame(
            image=image, intrinsics=self.intrinsics, stamp_ns=int(self.stamps_ns[index]),
            world_T_camera=None if self.poses is None else self.poses[index].copy(),
            depth=None, name=f'{self.sequence}/{self.image_paths[index].stem}', was_mono=was_mono)


@dataclass(frozen=True)
class KittiRawCalibration:
    """Calibration of one KITTI raw recording day.

    Attributes:
        p_rect: ``{camera: P_rect_0<camera> 3x4}`` for the cameras in the file.
        r_rect_00: rectifying rotation of camera 0, 3x3.
        velo_to_cam: ``cam0_T_velo`` (unrectified camera 0), 4x4, from ``calib_velo_to_cam``.

    """

    p_rect: Dict[int, np.ndarray]
    r_rect_00: np.ndarray
    velo_to_cam: np.ndarray

    @classmethod
    def load(cls, cam_to_cam: PathLike, velo_to_cam: Optional[PathLike]) -> 'KittiRawCalibration':
        """Read ``calib_cam_to_cam.txt`` and, if given, ``calib_velo_to_cam.txt``."""
        cam = read_calib_file(cam_to_cam)
        p_rect = {k: cam[f'P_rect_0{k}'].reshape(3, 4) for k in range(4)
                  if cam.get(f'P_rect_0{k}', np.empty(0)).size == 12}
        if 'R_rect_00' not in cam or cam['R_rect_00'].size != 9:
            raise ValueError(f'{cam_to_cam}: no R_rect_00 (3x3)')
        velo = np.full((4, 4), np.nan)
        if velo_to_cam is not None:
            values = read_calib_file(velo_to_cam)
            if values.get('R', np.empty(0)).size != 9 or values.get('T', np.empty(0)).size != 3:
                raise ValueError(f'{velo_to_cam}: needs R (9 values) and T (3 values)')
            velo = np.eye(4)
            velo[:3, :3] = values['R'].reshape(3, 3)
            velo[:3, 3] = values['T']
        return cls(p_rect, cam['R_rect_00'].reshape(3, 3), velo)

    def velo_to_image(self, camera: int) -> np.ndarray:
        """Return the 3x4 devkit chain ``P_rect_0k @ R_rect_00 @ [R|T]_velo->cam``."""
        if not np.isfinite(self.velo_to_cam).all():
            raise ValueError('no Velodyne-to-camera calibration was loaded')
        r_rect = np.eye(4)
        r_rect[:3, :3] = self.r_rect_00
        return self.p_rect[camera] @ r_rect @ self.velo_to_cam


def read_velodyne(path: PathLike) -> np.ndarray:
    """Read a KITTI Velodyne scan (``float32`` x, y, z, reflectance per point) as ``[N,4]``."""
    path = require_file(path, 'Velodyne scan')
    data = np.fromfile(path, dtype=np.float32)
    if data.size % 4:
        raise ValueError(f'{path}: size is not a multiple of 4 float32 values')
    return data.reshape(-1, 4)


def project_velodyne(points: np.ndarray, velo_to_image: np.ndarray, width: int, height: int,
                     min_forward_m: float = 0.5, min_depth_m: float = 0.1) -> np.ndarray:
    """Project a LiDAR scan into a sparse depth image.

    Args:
        points: ``[N,3]`` or ``[N,4]`` Velodyne points (x forward, y left, z up; metres); a
            fourth column (reflectance) is ignored.
        velo_to_image: 3x4 ``P_rect_0k @ R_rect_00 @ [R|T]`` (:meth:`KittiRawCalibration.
            velo_to_image`).
        width: image width in pixels.
        height: image height in pixels.
        min_forward_m: keep points more than this far ahead of the sensor (Velodyne x).
        min_depth_m: keep points whose projective depth exceeds this.

    Returns:
        ``[height, width]`` ``float32`` depth, 0 where no point falls. The stored value is the
        projective depth (third homogeneous coordinate of ``P X``); each point goes to the pixel
        ``round(u), round(v)`` (pixel centres at integers; monodepth2's ``generate_depth_map``
        additionally subtracts 1, a MATLAB leftover this function does not copy), and where
        several points hit one pixel the nearest wins.

    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ValueError(f'points must be [N,3] or [N,4], got {points.shape}')
    points = points[points[:, 0] > min_forward_m, :3]
    homogeneous = np.concatenate([points, np.ones((len(points), 1))], axis=1)
    projected = homogeneous @ np.asarray(velo_to_image, dtype=np.float64).T
    z = projected[:, 2]
    keep = z > min_depth_m
    projected, z = projected[keep], z[keep]
    u = np.round(projected[:, 0] / z).astype(np.int64)
    v = np.round(projected[:, 1] / z).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, v[inside] * width + u[inside], z[inside])
    depth[~np.isfinite(depth)] = 0.0
    return depth.reshape(height, width).astype(np.float32)


def _parse_kitti_timestamp(text: str) -> int:
    """Parse ``2011-09-26 13:02:25.964389445`` (UTC) to integer nanoseconds since the epoch."""
    day, _, fraction = text.strip().partition('.')
    base = datetime.datetime.strptime(day, '%Y-%m-%d %H:%M:%S').replace(
        tzinfo=datetime.timezone.utc)
    nanos = int((fraction + '000000000')[:9]) if fraction else 0
    return int(base.timestamp()) * 1_000_000_000 + nanos


class KittiRawDrive(FrameSource):
    """One KITTI raw drive (``..._sync`` folder), camera 2 or 3, optional LiDAR depth.

    Args:
        drive_dir: the drive folder holding ``image_0<camera>/data/*.png``.
        camera: 2 (left colour) or 3 (right colour); 0/1 (gray) work too.
        calib_dir: folder holding ``calib_cam_to_cam.txt`` (and ``calib_velo_to_cam.txt`` for
            Velodyne depth); default: ``drive_dir`` if the file is there, else its parent (the
            date folder of the official layout).
        depth: ``'png'`` (depth-benchmark PNGs, metres x 256, 0 invalid), ``'velodyne'``
            (project ``velodyne_points/data/*.bin`` with :func:`project_velodyne`), ``'auto'``
            (``'png'`` if the PNG folder exists, else ``'velodyne'`` if the scans do, else none)
            or ``None``.
        depth_dir: folder of the depth PNGs; default
            ``drive_dir/proj_depth/groundtruth/image_0<camera>``. A frame whose PNG is missing
            (the benchmark omits the first and last frames of a drive) has ``depth=None``.
        velodyne_dir: folder of the scans; default ``drive_dir/velodyne_points/data``.

    Intrinsics are the left 3x3 block of ``P_rect_0<camera>``. Stamps come from
    ``image_0<camera>/timestamps.txt`` when it exists, otherwise frame number x 100 ms (the
    cameras are triggered at the Velodyne's nominal 10 Hz). Frames carry no pose (the OXTS
    ground truth is not read).
    """

    has_poses = False

    def __init__(self, drive_dir: PathLike, camera: int = 2, calib_dir: Optional[PathLike] = None,
                 depth: Optional[str] = 'auto', depth_dir: Optional[PathLike] = None,
                 velodyne_dir: Optional[PathLike] = None):
        if camera not in (0, 1, 2, 3):
            raise ValueError(f'KITTI raw camera must be 0-3, got {camera!r}')
        if depth not in ('auto', 'png', 'velodyne', None):
            raise ValueError(f"depth must be 'auto', 'png', 'velodyne' or None, got {depth!r}")
        self.drive_dir = Path(drive_dir)
        self.camera = camera
        image_dir = self.drive_dir / f'image_0{camera}'
        self.image_paths = list_images(image_dir / 'data')
        self.frame_numbers = [int(p.stem) if p.stem.isdigit() else i
                              for i, p in enumerate(self.image_paths)]
        if calib_dir is None:
            calib_dir = (self.drive_dir if (self.drive_dir / 'calib_cam_to_cam.txt').is_file()
                         else self.drive_dir.parent)
        calib_dir = Path(calib_dir)
        velo_calib = calib_dir / 'calib_velo_to_cam.txt'
        self.depth_dir = Path(depth_dir) if depth_dir is not None else (
            self.drive_dir / 'proj_depth' / 'groundtruth' / f'image_0{camera}')
        self.velodyne_dir = Path(velodyne_dir) if velodyne_dir is not None else (
            self.drive_dir / 'velodyne_points' / 'data')
        if depth == 'auto':
            depth = ('png' if self.depth_dir.is_dir()
                     else 'velodyne' if self.velodyne_dir.is_dir() else None)
        elif depth == 'png' and not self.depth_dir.is_dir():
            raise FileNotFoundError(f'depth PNG folder not found: {self.depth_dir}')
        elif depth == 'velodyne' and not self.velodyne_dir.is_dir():
            raise FileNotFoundError(f'Velodyne scan folder not found: {self.velodyne_dir}')
        self.depth_mode = depth
        self.has_depth = depth is not None
        self.calibration = KittiRawCalibration.load(
            calib_dir / 'calib_cam_to_cam.txt',
            require_file(velo_calib, 'KITTI Velodyne calibration')
            if depth == 'velodyne' else (velo_calib if velo_calib.is_file() else None))
        if camera not in self.calibration.p_rect:
            raise ValueError(f'{calib_dir / "calib_cam_to_cam.txt"} has no P_rect_0{camera}')
        first, _ = read_rgb(self.image_paths[0])
        self.intrinsics = Intrinsics.from_matrix(self.calibration.p_rect[camera][:, :3],
                                                 first.shape[1], first.shape[0])
        stamps_path = image_dir / 'timestamps.txt'
        if stamps_path.is_file():
            lines = [line for line in stamps_path.read_text().splitlines() if line.strip()]
            all_stamps = [_parse_kitti_timestamp(line) for line in lines]
            if len(all_stamps) <= max(self.frame_numbers):
                raise ValueError(f'{stamps_path} has {len(all_stamps)} rows but frame '
                                 f'{max(self.frame_numbers)} exists in {image_dir / "data"}')
            self.stamps_ns = np.array([all_stamps[n] for n in self.frame_numbers], np.int64)
        else:
            self.stamps_ns = np.array(self.frame_numbers, np.int64) * KITTI_RAW_NOMINAL_PERIOD_NS
        self._index = {n: i for i, n in enumerate(self.frame_numbers)}

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self.image_paths)

    def __repr__(self) -> str:
        """Name the drive and camera."""
        return f'KittiRawDrive({str(self.drive_dir)!r}, camera={self.camera})'

    def index_of(self, frame_number: int) -> int:
        """Return the index of the frame whose file is ``<frame_number>.png``."""
        if frame_number not in self._index:
            folder = self.drive_dir / f'image_0{self.camera}'
            raise KeyError(f'frame {frame_number} not in {folder}'
                           f' (frames {self.frame_numbers[0]}..{self.frame_numbers[-1]})')
        return self._index[frame_number]

    def depth(self, index: int) -> Optional[np.ndarray]:
        """Return the LiDAR depth of frame ``index`` (metres, 0 invalid) or ``None``."""
        index = self._check_index(index)
        stem = self.image_paths[index].stem
        if self.depth_mode == 'png':
            path = self.depth_dir / f'{stem}.png'
            return read_depth_png(path, 256.0) if path.is_file() else None
        if self.depth_mode == 'velodyne':
            scan = read_velodyne(self.velodyne_dir / f'{stem}.bin')
            return project_velodyne(scan, self.calibration.velo_to_image(self.camera),
                                    self.intrinsics.width, self.intrinsics.height)
        return None

    def frame(self, index: int) -> DatasetFrame:
        """Load frame ``index`` with its depth (when a depth source is configured)."""
        index = self._check_index(index)
        image, was_mono = read_rgb(self.image_paths[index])
        depth = self.depth(index)
        if depth is not None and depth.shape != image.shape[:2]:
            raise ValueError(f'depth of {self.image_paths[index]} is {depth.shape[::-1]} '
                             f'(W x H), the image {image.shape[1::-1]}')
        name = f'{self.drive_dir.name}/image_0{self.camera}/{self.image_paths[index].stem}'
        return DatasetFrame(
            image=image, intrinsics=self.intrinsics, stamp_ns=int(self.stamps_ns[index]),
            world_T_camera=None, depth=depth, name=name, was_mono=was_mono)


class SplitEntry(NamedTuple):
    """One line of a KITTI raw split: drive (``DATE/DATE_drive_XXXX_sync``), frame, camera."""

    drive: str
    frame: int
    camera: int


_SIDES = {'l': 2, 'r': 3, '2': 2, '3': 3}


def load_eigen_split(path: PathLike) -> List[SplitEntry]:
    """Read a KITTI raw split list (Eigen / Zhou / benchmark splits as the user supplies them).

    Accepted line forms (blank lines and ``#`` comments are skipped):

    * ``2011_09_26/2011_09_26_drive_0002_sync 0000000069 l`` (monodepth2 style; side ``l``/``r``
      or ``2``/``3``; a missing side means ``l``);
    * ``2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png`` (image path, as in
      Eigen's original lists; ``image_02``/``image_03`` gives the camera; an optional second
      path on the line, the right image, is ignored).
    """
    path = require_file(path, 'split file')
    entries = []
    for number, raw in enumerate(path.read_text().splitlines(), start=1):
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        try:
            if '/image_0' in tokens[0]:
                drive, _, rest = tokens[0].partition('/image_0')
                camera = int(rest[0])
                frame = int(Path(rest).stem)
            else:
                drive = tokens[0].rstrip('/')
                frame = int(tokens[1])
                camera = _SIDES[tokens[2].lower()] if len(tokens) > 2 else 2
                if len(tokens) > 3:
                    raise ValueError('too many fields')
        except (IndexError, KeyError, ValueError) as error:
            raise ValueError(f'{path}:{number}: cannot parse split line {raw!r} ({error}); '
                             "expected 'DATE/DRIVE FRAME [l|r]' or an image path") from None
        entries.append(SplitEntry(drive, frame, camera))
    return entries


def kitti_raw_split_dataset(root: PathLike, entries: Sequence[SplitEntry], height: int,
                            width: int, window: int = 3, stride: int = 1,
                            depth: Optional[str] = 'auto', **window_kwargs) -> ConcatDataset:
    """Build the window samples of a split: one :class:`WindowDataset` per (drive, camera).

    ``root`` is the KITTI raw root (``root/DATE/DRIVE``, calibration in ``root/DATE``). Every
    entry becomes the target of one window, in the order of ``entries`` within each drive;
    an entry whose window would leave its drive raises ``ValueError`` (use ``window=1`` for
    single-frame depth evaluation). ``window_kwargs`` go to :class:`WindowDataset`.
    """
    from tcsfm_ros.data.windows import WindowDataset

    groups: 'OrderedDict[tuple, List[int]]' = OrderedDict()
    for entry in entries:
        groups.setdefault((entry.drive, entry.camera), []).append(entry.frame)
    datasets = []
    for (drive, camera), frames in groups.items():
        source = KittiRawDrive(Path(root) / drive, camera=camera, depth=depth)
        targets = [source.index_of(frame) for frame in frames]
        datasets.append(WindowDataset(source, height, width, window=window, stride=stride,
                                      targets=targets, **window_kwargs))
    return ConcatDataset(datasets)
