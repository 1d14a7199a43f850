"""Write a synthetic sequence in the KITTI odometry layout, plus KITTI-benchmark depth PNGs.

Layout under ``root``::

    sequences/NN/image_2/000000.png ...  RGB images (8-bit PNG)
    sequences/NN/depth_2/000000.png ...  depth, uint16 PNG, metres x 256, 0 = invalid
    sequences/NN/calib.txt               P0: .. P3: (3 x 4 row-major, KITTI format)
    sequences/NN/times.txt               one time stamp (s) per frame
    sequences/NN/base_T_camera.txt       12 numbers: the top 3 x 4 of base_T_camera (m)
    poses/NN.txt                         12 numbers per frame: the top 3 x 4 of world_T_camera

Poses are ``world_T_camera`` (camera optical frame to the world frame, the first camera's
optical frame, so the first row is the identity), as KITTI's ground truth. In ``calib.txt``
``P0`` and ``P2`` are both ``K [I | 0]`` of the rendering camera (the images are written as
``image_2``, KITTI's left colour camera, and ``P0`` is what odometry loaders read); ``P1`` and
``P3`` are ``K [I | (-0.54 m, 0, 0)]``, a right camera on KITTI's 0.54 m stereo baseline, which
is *not* rendered. There is no ``Tr`` (velodyne) line: the world has no LiDAR.
``base_T_camera.txt`` (not a KITTI file) is the camera's mounting: its optical frame in the
vehicle base frame (REP-103, x forward, y left, z up, on the road under the camera), so its
z is the camera height.

Depth PNGs follow the KITTI depth benchmark: ``value = round(depth_m * 256)`` (round half to
even), 0 where there is no depth; depths that do not fit (at or beyond 65535 / 256 = 255.996 m)
are written as 0. The sky holds the sequence's depth cap (80 m by default), as in memory.
"""

from pathlib import Path
from typing import Dict, Optional, Union

import cv2
import numpy as np

from tcsfm_ros.data.synthetic.sequence import SyntheticSequence

PathLike = Union[str, Path]
STEREO_BASELINE_M = 0.54
MOUNTING_FILE = 'base_T_camera.txt'


def write_depth_png(path: PathLike, depth_m: np.ndarray) -> None:
    """Write ``depth_m`` (``H x W`` float, m; non-finite or <= 0 = invalid) as a KITTI PNG."""
    depth = np.asarray(depth_m, dtype=np.float64)
    scaled = np.round(np.where(np.isfinite(depth), depth, 0.0) * 256.0)
    valid = (scaled > 0) & (scaled < 65535.5)
    encoded = np.where(valid, scaled, 0).astype(np.uint16)
    if not cv2.imwrite(str(path), encoded):
        raise OSError(f'could not write {path}')


def read_depth_png(path: PathLike) -> np.ndarray:
    """Read a KITTI depth PNG as ``H x W`` float32 metres (0 = invalid)."""
    encoded = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if encoded is None or encoded.dtype != np.uint16:
        raise ValueError(f'{path} is not a 16-bit depth PNG')
    return encoded.astype(np.float32) / 256.0


def read_poses(path: PathLike) -> np.ndarray:
    """Read a KITTI poses file as ``[N,4,4]`` float64 ``world_T_camera``."""
    rows = np.loadtxt(str(path), dtype=np.float64, ndmin=2)
    if rows.shape[1] != 12:
        raise ValueError(f'{path}: expected 12 numbers per line, got {rows.shape[1]}')
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


def read_calib(path: PathLike) -> Dict[str, np.ndarray]:
    """Read a KITTI ``calib.txt`` as ``{name: 3 x 4 matrix}``."""
    calib = {}
    for line in Path(path).read_text().splitlines():
        if ':' in line:
            name, values = line.split(':', 1)
            calib[name.strip()] = np.array(values.split(), dtype=np.float64).reshape(3, 4)
    return calib


def write_base_T_camera(folder: PathLike, base_T_camera: np.ndarray) -> Path:
    """Write ``base_T_camera`` ``[4,4]`` (m) as ``folder/base_T_camera.txt``; return the path."""
    path = Path(folder) / MOUNTING_FILE
    path.write_text(f'{_format(np.asarray(base_T_camera)[:3, :4])}\n')
    return path


def read_base_T_camera(folder: PathLike) -> Optional[np.ndarray]:
    """Read ``folder/base_T_camera.txt`` as ``[4,4]`` float64 (None when there is none)."""
    path = Path(folder) / MOUNTING_FILE
    if not path.is_file():
        return None
    values = np.array(path.read_text().split(), dtype=np.float64)
    if values.size != 12:
        raise ValueError(f'{path}: expected 12 numbers, got {values.size}')
    transform = np.eye(4)
    transform[:3, :4] = values.reshape(3, 4)
    return transform


def _format(values) -> str:
    """Format numbers as KITTI does (``%e``)."""
    return ' '.join(f'{value:e}' for value in np.asarray(values, dtype=np.float64).reshape(-1))


def write_kitti_odometry(sequence: SyntheticSequence, root: PathLike, seq_id: int = 0,
                         progress=None, depth: bool = True) -> Path:
    """Render ``sequence`` frame by frame into the KITTI odometry layout under ``root``.

    Args:
        sequence: the drive to render.
        root: the dataset folder (``sequences/`` and ``poses/`` are created in it).
        seq_id: the sequence number (``NN``, two digits as KITTI).
        progress: optional callable, called with each :class:`SyntheticFrame` once written.
        depth: also write ``depth_2`` PNGs.

    Returns:
        the sequence folder ``root/sequences/NN``.

    """
    root = Path(root)
    folder = root / 'sequences' / f'{seq_id:02d}'
    (folder / 'image_2').mkdir(parents=True, exist_ok=True)
    if depth:
        (folder / 'depth_2').mkdir(parents=True, exist_ok=True)
    (root / 'poses').mkdir(parents=True, exist_ok=True)
    k = sequence.intrinsics.matrix().double().numpy()
    left = k @ np.hstack([np.eye(3), np.zeros((3, 1))])
    right = k @ np.hstack([np.eye(3), np.array([[-STEREO_BASELINE_M], [0.0], [0.0]])])
    (folder / 'calib.txt').write_text(''.join(
        f'{name}: {_format(matrix)}\n'
        for name, matrix in (('P0', left), ('P1', right), ('P2', left), ('P3', right))))
    write_base_T_camera(folder, sequence.base_T_camera)
    (folder / 'times.txt').write_text(''.join(f'{stamp:e}\n' for stamp in sequence.stamps))
    (root / 'poses' / f'{seq_id:02d}.txt').write_text(''.join(
        f'{_format(pose[:3, :4])}\n' for pose in sequence.world_T_camera))
    for frame in sequence:
        name = f'{frame.index:06d}.png'
        if not cv2.imwrite(str(folder / 'image_2' / name), frame.image[..., ::-1]):
            raise OSError(f'could not write {folder / "image_2" / name}')
        if depth:
            write_depth_png(folder / 'depth_2' / name, frame.depth)
        if progress is not None:
            progress(frame)
    return folder
