"""ScanNet scenes as exported by ScanNet's ``SensReader`` (``reader.py --export_*``).

Layout: ``SCENE/color/<i>.jpg`` (1296 x 968), ``SCENE/depth/<i>.png`` (uint16 millimetres,
0 invalid, 640 x 480), ``SCENE/pose/<i>.txt`` (4x4 camera-to-world, ``-inf`` rows where tracking
failed), ``SCENE/intrinsic/intrinsic_color.txt`` and ``intrinsic_depth.txt`` (4x4, K in the
top-left 3x3). ``<i>`` is the frame number.
"""

from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.frames import (DatasetFrame, FrameSource, list_images, PathLike,
                                   read_depth_png, read_rgb, require_file)

#: The structure sensor and colour camera run at 30 Hz; exports carry no timestamps.
SCANNET_NOMINAL_FPS = 30.0


def read_matrix(path: PathLike, what: str) -> np.ndarray:
    """Read a whitespace-separated 4x4 (or 3x3) matrix file as float64."""
    path = require_file(path, what)
    matrix = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if matrix.shape not in ((4, 4), (3, 3)):
        raise ValueError(f'{path}: expected a 4x4 or 3x3 matrix, got shape {matrix.shape}')
    return matrix


def _remap_maps(dst: Intrinsics, src: Intrinsics):
    """Pixel maps sampling ``src`` at the rays of ``dst``'s pixels (same centre, no rotation)."""
    u = (np.arange(dst.width) - dst.cx) / dst.fx * src.fx + src.cx
    v = (np.arange(dst.height) - dst.cy) / dst.fy * src.fy + src.cy
    map_x, map_y = np.meshgrid(u.astype(np.float32), v.astype(np.float32))
    return map_x, map_y


def register_depth(depth: np.ndarray, depth_k: Intrinsics, color_k: Intrinsics) -> np.ndarray:
    """Resample a depth image into the colour camera (nearest neighbour, 0 outside).

    The export's depth and colour cameras share the optical centre and orientation to within the
    export's own registration (``extrinsic_color`` is not applied), so each colour pixel takes
    the depth of the depth pixel nearest to its ray: ``u_d = fx_d (u - cx_c) / fx_c + cx_d``.
    """
    map_x, map_y = _remap_maps(color_k, depth_k)
    col = np.round(map_x).astype(np.int64)
    row = np.round(map_y).astype(np.int64)
    inside = (col >= 0) & (col < depth.shape[1]) & (row >= 0) & (row < depth.shape[0])
    out = np.zeros(map_x.shape, dtype=np.float32)
    out[inside] = depth[row[inside], col[inside]]
    return out


class ScanNetScene(FrameSource):
    """One exported ScanNet scene.

    Args:
        root: the scene folder (``.../scene0000_00``).
        resolution: ``'color'`` (default): frames at the colour resolution with
            ``intrinsic_color``, depth resampled into the colour camera with
            :func:`register_depth` (nearest neighbour, never interpolated); ``'depth'``: the
            colour image is brought to the depth camera (area-downscaled, then resampled
            bilinearly onto the depth camera's rays) and depth kept as recorded, with
            ``intrinsic_depth``.

    Frames are the colour images in frame-number order; ``depth/`` and ``pose/``, when
    present, must hold a file for every colour frame (a mismatch names both counts). Depth is
    millimetres / 1000. Poses are the exported camera-to-world matrices (ScanNet's camera axes
    are x right, y down, z forward already); a pose with non-finite entries gives ``None``.
    Stamps are nominal: frame number / 30 Hz.
    """

    def __init__(self, root: PathLike, resolution: str = 'color'):
        if resolution not in ('color', 'depth'):
            raise ValueError(f"resolution must be 'color' or 'depth', got {resolution!r}")
        self.root = Path(root)
        self.resolution = resolution
        self.color_paths = list_images(self.root / 'color', ('.jpg', '.jpeg', '.png'))
        for path in self.color_paths:
            if not path.stem.isdigit():
                raise ValueError(f'ScanNet colour frames are named by frame number, got {path}')
        self.frame_ids = [int(p.stem) for p in self.color_paths]
        self.depth_paths = self._matching('depth', '.png')
        self.pose_paths = self._matching('pose', '.txt')
        self.has_depth = self.depth_paths is not None
        self.has_poses = self.pose_paths is not None
        first, _ = read_rgb(self.color_paths[0])
        k_color = read_matrix(self.root / 'intrinsic' / 'intrinsic_color.txt',
                              'ScanNet colour intrinsics')
        self.color_intrinsics = Intrinsics.from_matrix(k_color[:3, :3], first.shape[1],
                                                       first.shape[0])
        self.depth_intrinsics = None
        if self.has_depth or resolution == 'depth':
            k_depth = read_matrix(self.root / 'intrinsic' / 'intrinsic_depth.txt',
                                  'ScanNet depth intrinsics')
            if self.has_depth:
                raw = cv2.imread(str(self.depth_paths[0]), cv2.IMREAD_UNCHANGED)
                if raw is None:
                    raise ValueError(f'could not decode {self.depth_paths[0]}')
                size = raw.shape[1], raw.shape[0]
            else:
                size = 640, 480
            self.depth_intrinsics = Intrinsics.from_matrix(k_depth[:3, :3], *size)
        self.intrinsics = (self.color_intrinsics if resolution == 'color'
                           else self.depth_intrinsics)
        self.stamps_ns = [int(round(i * 1e9 / SCANNET_NOMINAL_FPS)) for i in self.frame_ids]

    def _matching(self, sub: str, suffix: str) -> Optional[list]:
        """Return the ``sub/<id><suffix>`` files of every colour frame, or None if no folder."""
        folder = self.root / sub
        if not folder.is_dir():
            return None
        files = {int(p.stem): p for p in folder.iterdir()
                 if p.suffix == suffix and p.stem.isdigit()}
        missing = [i for i in self.frame_ids if i not in files]
        if missing or len(files) != len(self.frame_ids):
            raise ValueError(f'{folder} has {len(files)} {suffix} files but '
                             f'{self.root / "color"} has {len(self.frame_ids)} frames'
                             + (f'; first missing: {folder / f"{missing[0]}{suffix}"}'
                                if missing else ''))
        return [files[i] for i in self.frame_ids]

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self.color_paths)

    def __repr__(self) -> str:
        """Name the scene."""
        return f'ScanNetScene({str(self.root)!r})'

    def pose(self, index: int) -> Optional[np.ndarray]:
        """Return ``world_T_camera`` of frame ``index`` or ``None`` (no/invalid pose)."""
        if self.pose_paths is None:
            return None
        matrix = read_matrix(self.pose_paths[index], 'ScanNet pose')
        if matrix.shape != (4, 4):
            raise ValueError(f'{self.pose_paths[index]}: a pose is a 4x4 matrix')
        return matrix if np.isfinite(matrix).all() else None

    def frame(self, index: int) -> DatasetFrame:
        """Load frame ``index`` at the chosen resolution."""
        index = self._check_index(index)
        image, was_mono = read_rgb(self.color_paths[index])
        if image.shape[:2] != (self.color_intrinsics.height, self.color_intrinsics.width):
            raise ValueError(f'{self.color_paths[index]} is {image.shape[1]}x{image.shape[0]}, '
                             f'the first frame {self.color_intrinsics.width}x'
                             f'{self.color_intrinsics.height}')
        depth = None
        if self.depth_paths is not None:
            depth = read_depth_png(self.depth_paths[index], 1000.0)
            if depth.shape != (self.depth_intrinsics.height, self.depth_intrinsics.width):
                raise ValueError(f'{self.depth_paths[index]} is {depth.shape[1]}x'
                                 f'{depth.shape[0]}, the first depth frame '
                                 f'{self.depth_intrinsics.width}x{self.depth_intrinsics.height}')
        if self.resolution == 'color':
            if depth is not None:
                depth = register_depth(depth, self.depth_intrinsics, self.color_intrinsics)
        else:
            target = self.depth_intrinsics
            small = cv2.resize(image, (target.width, target.height), interpolation=cv2.INTER_AREA)
            small_k = self.color_intrinsics.scaled(target.width, target.height)
            map_x, map_y = _remap_maps(target, small_k)
            image = cv2.remap(small, map_x, map_y, cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return DatasetFrame(image=image, intrinsics=self.intrinsics,
                            stamp_ns=self.stamps_ns[index], world_T_camera=self.pose(index),
                            depth=depth, name=f'{self.root.name}/{self.frame_ids[index]}',
                            was_mono=was_mono)
