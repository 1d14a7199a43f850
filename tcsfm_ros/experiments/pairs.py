"""Held-out data of the paper's experiments: segments of the rendered routes, pairs of frames.

A :class:`Segment` is a few consecutive frames of one held-out route (images, exact depth,
optical-frame poses in m); a :class:`Pair` is ``(source = frame t, target = frame t +
stride)`` at the model's resolution, the tracker's causal order.
"""

from dataclasses import dataclass
import json
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
import torch

from tcsfm_ros.core.config import ModelConfig, WarpConventionName
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.synthetic.kitti import read_calib, read_depth_png, read_poses
from tcsfm_ros.evaluation.heldout import HeldoutSet, load_heldout


PathLike = Union[str, Path]


# -- held-out data ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Segment:
    """A few consecutive frames of one held-out route.

    Attributes:
        seed: the route.
        indices: frame numbers, consecutive.
        images: per frame ``H x W x 3`` uint8 RGB.
        depths: per frame ``H x W`` float32 exact z-depth (m; the sky holds the depth cap).
        world_T_camera: ``[L,4,4]`` float64 optical-frame poses (m).
        intrinsics: the camera of ``images``.
        origin: ``'disk'`` (read from the rendered set) or ``'rendered'`` (on the fly).

    """

    seed: int
    indices: Tuple[int, ...]
    images: Tuple[np.ndarray, ...]
    depths: Tuple[np.ndarray, ...]
    world_T_camera: np.ndarray
    intrinsics: Intrinsics
    origin: str


def segment_starts(world_T_camera: np.ndarray, count: int, length: int,
                   min_step_m: float = 0.2) -> List[int]:
    """Return up to ``count`` evenly spread first frames of ``length``-frame moving segments.

    A segment qualifies when every frame step in it moves the camera at least ``min_step_m``
    (no stops: a pair without motion has no translation direction).

    Args:
        world_T_camera: ``[N,4,4]`` poses of the route (m).
        count: how many segments.
        length: frames per segment (>= 2).
        min_step_m: least camera motion (m) of every step in a segment.

    """
    steps = np.linalg.norm(np.diff(world_T_camera[:, :3, 3], axis=0), axis=1)
    moving = steps >= min_step_m
    starts = [i for i in range(len(world_T_camera) - length + 1)
              if bool(moving[i:i + length - 1].all())]
    if not starts or count < 1:
        return []
    picks = np.unique(np.round(np.linspace(0, len(starts) - 1, count)).astype(int))
    return [starts[i] for i in picks]


def _stamped(folder: Path, heldout: HeldoutSet, seed: int) -> bool:
    """Whether ``folder`` holds the complete rendered route ``seed`` of ``heldout``."""
    stamp = folder / 'heldout.json'
    if not stamp.exists():
        return False
    try:
        recorded = json.loads(stamp.read_text())
    except (OSError, ValueError):
        return False
    return (recorded == {'seed': seed, 'config_hash': heldout.config_hash()}
            and len(list((folder / 'image_2').glob('*.png'))) == heldout.frames)


def heldout_segments(frames: int = 40, segment_length: int = 5,
                     heldout: Optional[HeldoutSet] = None, root: Optional[PathLike] = None,
                     min_step_m: float = 0.2) -> List[Segment]:
    """Return ``frames // segment_length`` segments spread over the held-out routes.

    Segments go round-robin over the seeds and are spread evenly along each route
    (:func:`segment_starts`). A route is read from ``root/sequences/<seed>/`` when its
    ``heldout.json`` stamp matches the set's config hash and all its frames are there
    (:func:`tcsfm_ros.evaluation.heldout.render_heldout`); otherwise only the needed frames
    are rendered on the fly (never written anywhere).

    Args:
        frames: frames to use in total (>= ``segment_length``).
        segment_length: frames per segment (largest stride + 1).
        heldout: the set (default: :func:`load_heldout`).
        root: the rendered set's folder, or None to always render.
        min_step_m: see :func:`segment_starts`.

    """
    if segment_length < 2 or frames < segment_length:
        raise ValueError(f'need segment_length >= 2 and frames >= segment_length, got '
                         f'{segment_length} and {frames}')
    heldout = heldout or load_heldout()
    count, seeds = frames // segment_length, list(heldout.seeds)
    per_seed = [count // len(seeds) + (i < count % len(seeds)) for i in range(len(seeds))]
    segments = []
    for seed, wanted in zip(seeds, per_seed):
        if wanted == 0:
            continue
        folder = Path(root) / 'sequences' / f'{seed:02d}' if root is not None else None
        if folder is not None and _stamped(folder, heldout, seed):
            poses = read_poses(Path(root) / 'poses' / f'{seed:02d}.txt')
            p0 = read_calib(folder / 'calib.txt')['P0']
            intrinsics = Intrinsics(p0[0, 0], p0[1, 1], p0[0, 2], p0[1, 2], heldout.width,
                                    heldout.height)
            for start in segment_starts(poses, wanted, segment_length, min_step_m):
                indices = tuple(range(start, start + segment_length))
                images = tuple(read_rgb(folder / 'image_2' / f'{i:06d}.png') for i in indices)
                depths = tuple(read_depth_png(folder / 'depth_2' / f'{i:06d}.png')
                               for i in indices)
                segments.append(Segment(seed, indices, images, depths, poses[list(indices)],
                                        intrinsics, 'disk'))
        else:
            sequence = heldout.sequence(seed)
            poses = sequence.world_T_camera
            for start in segment_starts(poses, wanted, segment_length, min_step_m):
                rendered = [sequence.render(i) for i in range(start, start + segment_length)]
                segments.append(Segment(
                    seed, tuple(f.index for f in rendered), tuple(f.image for f in rendered),
                    tuple(f.depth for f in rendered), np.stack([f.world_T_camera
                                                                for f in rendered]),
                    sequence.intrinsics, 'rendered'))
    return segments


def read_rgb(path: Path) -> np.ndarray:
    """Read an 8-bit PNG as ``H x W x 3`` RGB."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise OSError(f'cannot read {path}')
    return np.ascontiguousarray(image[..., ::-1])


@dataclass(frozen=True)
class Pair:
    """One image pair at network resolution, with exact depth and motion.

    Attributes:
        seed, source_index, target_index: where it comes from (target = source + stride).
        target, source: ``[1,3,h,w]`` float32 images in [0, 1].
        target_depth: ``[1,1,h,w]`` float32 exact target z-depth (m).
        k: ``[1,3,3]`` float32 intrinsics at ``h x w``.
        target_T_source: ``[1,4,4]`` float64 ground-truth relative motion (m).

    """

    seed: int
    source_index: int
    target_index: int
    target: torch.Tensor
    source: torch.Tensor
    target_depth: torch.Tensor
    k: torch.Tensor
    target_T_source: torch.Tensor

    @property
    def stride(self) -> int:
        """Frames between source and target."""
        return self.target_index - self.source_index

    def describe(self) -> Dict[str, int]:
        """Return where the pair comes from as plain data."""
        return {'seed': self.seed, 'source': self.source_index, 'target': self.target_index}


def make_pairs(segments: Sequence[Segment], model: ModelConfig, stride: int = 1,
               device='cpu') -> List[Pair]:
    """Return every ``(t, t + stride)`` pair of every segment, resized to the model's input.

    Images are resized with area interpolation and the depth with nearest neighbour when the
    segment's size differs from the model's; the intrinsics are rescaled as the tracker does
    (pixel-centre correct, or the authors' plain scaling for their convention).
    """
    if stride < 1:
        raise ValueError(f'stride must be >= 1, got {stride}')
    size = (model.image_width, model.image_height)
    plain = model.warp_convention is WarpConventionName.AUTHORS
    pairs = []
    for segment in segments:
        intrinsics = segment.intrinsics
        if (intrinsics.width, intrinsics.height) != size:
            intrinsics = (intrinsics.scaled_plain if plain else intrinsics.scaled)(*size)
        k = intrinsics.batch_matrix(1, device=device)

        def image(i):
            picture = segment.images[i]
            if picture.shape[1::-1] != size:
                picture = cv2.resize(picture, size, interpolation=cv2.INTER_AREA)
            tensor = torch.from_numpy(np.ascontiguousarray(picture)).to(device)
            return tensor.permute(2, 0, 1)[None].float() / 255.0

        def depth(i):
            values = segment.depths[i]
            if values.shape[::-1] != size:
                values = cv2.resize(values, size, interpolation=cv2.INTER_NEAREST)
            return torch.from_numpy(np.ascontiguousarray(values, np.float32))[None, None].to(
                device)

        for s in range(len(segment.indices) - stride):
            t = s + stride
            target_T_source = np.linalg.inv(segment.world_T_camera[t]) @ \
                segment.world_T_camera[s]
            pairs.append(Pair(segment.seed, segment.indices[s], segment.indices[t], image(t),
                              image(s), depth(t), k,
                              torch.from_numpy(target_T_source)[None].to(device)))
    return pairs


def spread(items: Sequence, count: int) -> List:
    """Return ``count`` items evenly spread over ``items`` (all of them if fewer)."""
    if count >= len(items):
        return list(items)
    picks = np.unique(np.round(np.linspace(0, len(items) - 1, count)).astype(int))
    return [items[i] for i in picks]
