"""Network samples from a :class:`FrameSource`: resized frame windows with matching intrinsics."""

from typing import Dict, Optional, Sequence, Tuple

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.frames import DatasetFrame, FrameSource


def aspect_crop_box(width: int, height: int, target_width: int,
                    target_height: int) -> Tuple[int, int, int, int]:
    """Return ``(left, top, width, height)`` of the centred crop with the target aspect ratio."""
    if width * target_height > height * target_width:
        crop_w = min(width, max(1, int(round(height * target_width / target_height))))
        return (width - crop_w) // 2, 0, crop_w, height
    crop_h = min(height, max(1, int(round(width * target_height / target_width))))
    return 0, (height - crop_h) // 2, width, crop_h


def resize_image(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize an image: ``INTER_AREA`` when neither side grows, ``INTER_LINEAR`` otherwise."""
    if image.shape[1] == width and image.shape[0] == height:
        return image
    shrink = width <= image.shape[1] and height <= image.shape[0]
    return cv2.resize(image, (width, height),
                      interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def _resize_depth_axis(depth: np.ndarray, size: int, axis: int) -> np.ndarray:
    """Resize one axis of a depth map (0 = invalid) without mixing depths; see resize_depth."""
    source = depth.shape[axis]
    if size == source:
        return depth
    if size > source:
        index = np.minimum(((np.arange(size) + 0.5) * source / size).astype(np.int64), source - 1)
        return np.take(depth, index, axis=axis)
    bins = np.floor((np.arange(source) + 0.5) * size / source).astype(np.int64)
    starts = np.searchsorted(bins, np.arange(size))
    masked = np.where(depth > 0, depth, np.inf)
    out = np.minimum.reduceat(masked, starts, axis=axis)
    return np.where(np.isfinite(out), out, 0.0).astype(depth.dtype)


def resize_depth(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize a depth map (0 = invalid) so that no depth is ever interpolated or invented.

    Per axis: when it shrinks, each output pixel takes the *smallest valid* depth among the
    input pixels whose centres fall inside it (so sparse LiDAR points all survive, merged, and
    invalid pixels never dilute valid ones; at occlusion edges the foreground wins); when it
    grows, nearest-neighbour sampling of the input pixel containing the output pixel's centre.
    """
    out = _resize_depth_axis(np.asarray(depth, dtype=np.float32), height, 0)
    return _resize_depth_axis(out, width, 1)


class WindowDataset(Dataset):
    """Centred frame windows of a source, resized for the network.

    Args:
        source: the sequence.
        height: network input height.
        width: network input width.
        window: frames per sample, odd (3: ``[i - stride, i, i + stride]``; 1: single frames).
        stride: frame step inside a window (frame skipping).
        crop: centre-crop each frame to the ``width / height`` aspect ratio before resizing
            (cx, cy shift by the crop offset) instead of stretching the full frame.
        intrinsics_scaling: ``'pixel_centre'`` (default, :meth:`Intrinsics.scaled`,
            ``cx' = (cx + 0.5) s - 0.5``) or ``'plain'`` (:meth:`Intrinsics.scaled_plain`,
            ``cx' = cx s``: the authors' convention, which their checkpoints expect).
        targets: source indices of the targets to produce (e.g. the frames of a split list), in
            this order; a target whose window leaves the sequence raises ``ValueError``.
            Default: every index whose window fits, so ``len = N - 2 * stride * (window // 2)``.
        prepared: the source's frames already are network inputs (``width x height``, with
            the network's intrinsics: :class:`tcsfm_ros.data.bag_sequence.SegmentSource`, made
            by the tracker's own pre-processing); they are used as they are (``crop`` and
            ``intrinsics_scaling`` do not apply) and a frame of another size raises.

    A sample is a dict:

    * ``'images'``: ``float32 [T,3,H,W]`` RGB in [0, 1], in time order, the target at
      ``'target_index'`` (``T // 2``);
    * ``'intrinsics'``: ``float32 [3,3]`` K of the resized (and cropped) target image;
    * ``'stamps_ns'``: ``int64 [T]``; ``'indices'``: ``int64 [T]`` source frame indices;
    * ``'target_index'``: ``int``; ``'was_mono'``: ``bool`` (the target's); ``'name'``: the
      target's frame name;
    * ``'poses'`` (only when ``source.has_poses``): ``float64 [T,4,4]`` ``world_T_camera``,
      NaN for a frame without ground truth;
    * ``'depth'`` (only when ``source.has_depth``): ``float32 [1,H,W]`` metres of the target,
      0 = invalid (all 0 if the frame has none), resized with :func:`resize_depth`.
    """

    def __init__(self, source: FrameSource, height: int, width: int, window: int = 3,
                 stride: int = 1, crop: bool = False, intrinsics_scaling: str = 'pixel_centre',
                 targets: Optional[Sequence[int]] = None, prepared: bool = False):
        if window < 1 or window % 2 == 0:
            raise ValueError(f'window must be a positive odd number of frames, got {window}')
        if stride < 1:
            raise ValueError(f'stride must be >= 1, got {stride}')
        if height < 1 or width < 1:
            raise ValueError(f'height and width must be positive, got {height}x{width}')
        if intrinsics_scaling not in ('pixel_centre', 'plain'):
            raise ValueError("intrinsics_scaling must be 'pixel_centre' or 'plain', got "
                             f'{intrinsics_scaling!r}')
        self.source = source
        self.height, self.width = int(height), int(width)
        self.window, self.stride, self.crop = window, stride, crop
        self.intrinsics_scaling, self.prepared = intrinsics_scaling, prepared
        self.half = stride * (window // 2)
        count = len(source)
        if targets is None:
            self.targets = list(range(self.half, count - self.half))
        else:
            self.targets = [int(t) for t in targets]
            for target in self.targets:
                if target - self.half < 0 or target + self.half >= count:
                    raise ValueError(f'the window of target {target} (+/- {self.half} frames) '
                                     f'leaves {source!r}, which has {count} frames')

    def __len__(self) -> int:
        """Return the number of windows."""
        return len(self.targets)

    def window_indices(self, index: int) -> np.ndarray:
        """Return the source frame indices of window ``index``, in time order."""
        target = self.targets[index]
        return target + self.stride * np.arange(-(self.window // 2), self.window // 2 + 1)

    def prepare(self, frame: DatasetFrame) -> Tuple[np.ndarray, Intrinsics, Optional[np.ndarray]]:
        """Crop (optionally) and resize one frame: ``(image uint8 HxWx3, K, depth or None)``."""
        image, intrinsics, depth = frame.image, frame.intrinsics, frame.depth
        if self.prepared:
            if image.shape[:2] != (self.height, self.width):
                raise ValueError(f'{frame.name}: a prepared frame is {image.shape[1]}x'
                                 f'{image.shape[0]}, not the network size '
                                 f'{self.width}x{self.height}')
            return image, intrinsics, depth
        if self.crop:
            left, top, crop_w, crop_h = aspect_crop_box(image.shape[1], image.shape[0],
                                                        self.width, self.height)
            image = image[top:top + crop_h, left:left + crop_w]
            intrinsics = intrinsics.cropped(left, top, crop_w, crop_h)
            if depth is not None:
                depth = depth[top:top + crop_h, left:left + crop_w]
        image = resize_image(image, self.width, self.height)
        if self.intrinsics_scaling == 'plain':
            intrinsics = intrinsics.scaled_plain(self.width, self.height)
        else:
            intrinsics = intrinsics.scaled(self.width, self.height)
        if depth is not None:
            depth = resize_depth(depth, self.width, self.height)
        return image, intrinsics, depth

    def __getitem__(self, index: int) -> Dict:
        """Load and prepare window ``index`` (see the class docstring for the keys)."""
        if not 0 <= index < len(self):
            raise IndexError(f'window {index} out of range ({len(self)} windows)')
        indices = self.window_indices(index)
        centre = self.window // 2
        images, stamps, poses = [], [], []
        target_k, target_depth, target = None, None, None
        for position, frame_index in enumerate(indices):
            frame = self.source.frame(int(frame_index))
            image, intrinsics, depth = self.prepare(frame)
            images.append(image)
            stamps.append(frame.stamp_ns)
            poses.append(frame.world_T_camera if frame.world_T_camera is not None
                         else np.full((4, 4), np.nan))
            if position == centre:
                target, target_k, target_depth = frame, intrinsics, depth
        stacked = np.stack(images).astype(np.float32) / 255.0
        sample = {
            'images': torch.from_numpy(stacked).permute(0, 3, 1, 2).contiguous(),
            'intrinsics': target_k.matrix(torch.float32),
            'stamps_ns': torch.tensor(stamps, dtype=torch.int64),
            'indices': torch.from_numpy(indices.astype(np.int64)),
            'target_index': centre,
            'was_mono': bool(target.was_mono),
            'name': target.name,
        }
        if self.source.has_poses:
            sample['poses'] = torch.from_numpy(np.stack(poses).astype(np.float64))
        if self.source.has_depth:
            if target_depth is None:
                target_depth = np.zeros((self.height, self.width), np.float32)
            sample['depth'] = torch.from_numpy(np.ascontiguousarray(target_depth))[None]
        return sample
