"""The one interface every dataset loader implements: a sequence of :class:`DatasetFrame` s.

A :class:`FrameSource` is one recorded sequence (a KITTI odometry sequence, a KITTI raw drive, a
RobotCar traversal, a ScanNet scene, an image folder, a bag). It is a ``torch`` map-style
``Dataset`` whose items are :class:`DatasetFrame` s at the *native* resolution of the images
(after any fixed preprocessing the dataset needs, such as RobotCar's demosaic, undistortion and
bonnet crop); :class:`tcsfm_ros.data.windows.WindowDataset` turns a source into resized network
samples.

Conventions: images are ``H x W x 3`` ``uint8`` RGB (a gray camera is replicated to three
channels and flagged ``was_mono``); depth is ``H x W`` ``float32`` metres with 0 = no
measurement; poses are ``world_T_camera`` (maps points from the camera's optical frame, x right,
y down, z forward, into the sequence's world frame), 4x4 ``float64``, metres.
"""

import abc
from dataclasses import dataclass
from pathlib import Path
import re
from typing import Iterator, List, Optional, Sequence, Union

import cv2
import numpy as np
from torch.utils.data import Dataset

from tcsfm_ros.camera.images import mono16_to_mono8
from tcsfm_ros.core.geometry.camera import Intrinsics

PathLike = Union[str, Path]
IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.ppm', '.pgm', '.bmp', '.tif', '.tiff')


@dataclass
class DatasetFrame:
    """One image of a sequence with what the dataset knows about it.

    Attributes:
        image: ``H x W x 3`` ``uint8`` RGB. Gray images are replicated to three channels.
        intrinsics: pinhole intrinsics of ``image`` (its own width and height).
        stamp_ns: capture time in nanoseconds (the dataset's clock; only differences matter).
        world_T_camera: 4x4 ``float64`` pose of the camera's optical frame in the sequence's
            world frame (metres), or ``None`` where the dataset has no ground truth for it.
        depth: ``H x W`` ``float32`` metres registered to ``image``, 0 = invalid, or ``None``.
        name: a stable identifier of the frame (e.g. ``'06/000012'``), for logs and outputs.
        was_mono: the source image had a single channel.

    """

    image: np.ndarray
    intrinsics: Intrinsics
    stamp_ns: int
    world_T_camera: Optional[np.ndarray] = None
    depth: Optional[np.ndarray] = None
    name: str = ''
    was_mono: bool = False


class FrameSource(Dataset, abc.ABC):
    """A recorded sequence: ``len(source)`` frames, ``source.frame(i)`` (also ``source[i]``).

    Subclasses set ``has_poses`` / ``has_depth`` to say whether frames *can* carry ground-truth
    poses / depth (individual frames may still lack them), so that batched samples keep the
    same keys without loading a frame first.
    """

    has_poses: bool = False
    has_depth: bool = False

    @abc.abstractmethod
    def __len__(self) -> int:
        """Return the number of frames."""

    @abc.abstractmethod
    def frame(self, index: int) -> DatasetFrame:
        """Load frame ``index`` (0-based; negative indices count from the end)."""

    def __getitem__(self, index: int) -> DatasetFrame:
        """Return ``frame(index)``."""
        return self.frame(index)

    def __iter__(self) -> Iterator[DatasetFrame]:
        """Yield every frame in order."""
        for index in range(len(self)):
            yield self.frame(index)

    def _check_index(self, index: int) -> int:
        """Normalise a possibly negative index, raising ``IndexError`` when out of range."""
        count = len(self)
        if index < 0:
            index += count
        if not 0 <= index < count:
            raise IndexError(f'frame index {index} out of range for {count} frames of {self!r}')
        return index


def natural_key(path: PathLike):
    """Sort key that orders ``img2`` before ``img10`` (numbers compared as numbers)."""
    parts = re.split(r'(\d+)', Path(path).name)
    return [(0, int(p), '') if p.isdigit() else (1, 0, p) for p in parts]


def list_images(folder: PathLike, suffixes: Sequence[str] = IMAGE_SUFFIXES) -> List[Path]:
    """List the image files of ``folder`` in natural name order; a missing folder names itself."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f'image folder not found: {folder}')
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes]
    if not files:
        raise FileNotFoundError(f'no images ({", ".join(suffixes)}) in {folder}')
    return sorted(files, key=natural_key)


def require_file(path: PathLike, what: str) -> Path:
    """Return ``path`` as a ``Path``, raising ``FileNotFoundError`` naming it if it is absent."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'{what} not found: {path}')
    return path


def read_rgb(path: PathLike):
    """Read an image file as ``(H x W x 3 uint8 RGB, was_mono)``.

    8-bit gray images are replicated to three channels; 16-bit images are scaled to 8 bits;
    an alpha channel is dropped.
    """
    path = require_file(path, 'image')
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f'could not decode image {path}')
    return to_rgb8(image, source=str(path), bgr=True)


def to_rgb8(image: np.ndarray, source: str = 'image', bgr: bool = False):
    """Convert a gray / 3- / 4-channel 8- or 16-bit array to ``(uint8 RGB, was_mono)``."""
    if image.dtype == np.uint16:
        image = mono16_to_mono8(image)
    elif image.dtype != np.uint8:
        raise ValueError(f'{source}: unsupported pixel type {image.dtype} (need uint8/uint16)')
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return np.ascontiguousarray(np.repeat(image[:, :, None], 3, axis=2)), True
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f'{source}: unsupported image shape {image.shape}')
    image = image[:, :, :3]
    if bgr:
        image = image[:, :, ::-1]
    return np.ascontiguousarray(image), False


def read_depth_png(path: PathLike, scale: float) -> np.ndarray:
    """Read a 16-bit depth PNG as ``float32`` metres: ``value / scale``, 0 stays 0 (invalid).

    ``scale`` is 256 for the KITTI depth benchmark and 1000 (millimetres) for ScanNet.
    """
    path = require_file(path, 'depth image')
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f'could not decode depth image {path}')
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise ValueError(f'depth image {path} must be single-channel uint16, got '
                         f'{raw.dtype} {raw.shape}')
    return (raw.astype(np.float32) / np.float32(scale)).astype(np.float32)


def check_image_size(image: np.ndarray, intrinsics: Intrinsics, source: str) -> None:
    """Raise ``ValueError`` when an image's size differs from its intrinsics' size."""
    height, width = image.shape[:2]
    if (width, height) != (intrinsics.width, intrinsics.height):
        raise ValueError(f'{source}: image is {width}x{height} but its intrinsics are for '
                         f'{intrinsics.width}x{intrinsics.height}')
