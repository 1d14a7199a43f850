"""Training and validation windows from the ``data:`` section, split by sequence.

Sources: ``kitti_odometry`` (:class:`tcsfm_ros.data.kitti.KittiOdometrySequence`),
``synthetic`` (:class:`tcsfm_ros.data.synthetic.SyntheticSequence`, wrapped as a
:class:`FrameSource` by :class:`SyntheticSource`) and ``folder``
(:class:`tcsfm_ros.data.folder.ImageFolder`). Every sequence becomes a
:class:`tcsfm_ros.data.windows.WindowDataset` at the model's size; the sequences of a split are
concatenated. The sampler is a :class:`torch.utils.data.DistributedSampler` (one replica when
not distributed) that can start part-way into an epoch, so a resumed run sees the batches the
uninterrupted run would have seen.
"""

from pathlib import Path
from typing import Dict, Iterator, List, Optional

import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, DistributedSampler, Subset

from tcsfm_ros.core.config import Config, ConfigError, WarpConventionName
from tcsfm_ros.data.frames import Frame, FrameSource
from tcsfm_ros.data.windows import WindowDataset
from tcsfm_ros.training.config import DataSettings


class SyntheticSource(FrameSource):
    """A synthetic drive (seed ``seed``) as a :class:`FrameSource`, rendered at ``width x height``.

    Frames are rendered on first use and kept in memory (each DataLoader worker keeps its own
    copy); the sky has depth 0 (no measurement), as the datasets' convention.
    """

    has_poses = True
    has_depth = True

    def __init__(self, seed: int, frames: int, width: int, height: int,
                 moving_objects: int = 0, tall_vehicle_share: float = 0.0):
        from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence
        self.seed = int(seed)
        self.sequence = SyntheticSequence(self.seed, SyntheticConfig(
            frames=frames, width=width, height=height, moving_objects=moving_objects,
            tall_vehicle_share=tall_vehicle_share))
        self._cache: Dict[int, Frame] = {}

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self.sequence)

    def frame(self, index: int) -> Frame:
        """Render (or recall) frame ``index``."""
        index = self._check_index(index)
        if index not in self._cache:
            frame = self.sequence.render(index).as_frame()
            frame.name = f'synthetic{self.seed}/{frame.name}'
            self._cache[index] = frame
        return self._cache[index]

    def __repr__(self) -> str:
        """Name the seed."""
        return f'SyntheticSource(seed={self.seed}, frames={len(self)})'


class _FirstFrames(FrameSource):
    """The first ``count`` frames of another source."""

    def __init__(self, source: FrameSource, count: int):
        self.source, self.count = source, min(count, len(source))
        self.has_poses, self.has_depth = source.has_poses, source.has_depth

    def __len__(self) -> int:
        return self.count

    def frame(self, index: int) -> Frame:
        return self.source.frame(self._check_index(index))

    def __repr__(self) -> str:
        return f'{self.source!r}[:{self.count}]'


def build_source(data: DataSettings, config: Config, sequence) -> FrameSource:
    """Open one sequence of the configured source (a missing path raises ``ConfigError``)."""
    model = config.model
    try:
        if data.source == 'synthetic':
            frames = data.frames if not data.max_frames else min(data.frames, data.max_frames)
            source = SyntheticSource(int(sequence), frames, model.image_width,
                                     model.image_height, data.moving_objects,
                                     data.tall_vehicle_share)
        elif data.source == 'kitti_odometry':
            from tcsfm_ros.data.kitti import KittiOdometrySequence
            _require_root(data)
            source = KittiOdometrySequence(data.root, sequence, camera=data.camera)
        else:
            from tcsfm_ros.data.folder import ImageFolder
            _require_root(data)
            folder = Path(data.root) / str(sequence)
            source = ImageFolder(folder, folder / data.intrinsics_file)
    except (FileNotFoundError, ValueError) as error:
        if isinstance(error, ConfigError):
            raise
        raise ConfigError(f'data: sequence {sequence!r} of {data.source}: {error}') from None
    if data.max_frames and len(source) > data.max_frames:
        source = _FirstFrames(source, data.max_frames)
    return source


def _require_root(data: DataSettings) -> None:
    if not data.root:
        raise ConfigError(f'data.root: is required for the {data.source} source')
    if not Path(data.root).is_dir():
        raise ConfigError(f'data.root: {data.root!r} is not a folder')


def build_windows(data: DataSettings, config: Config, sequences) -> Optional[Dataset]:
    """Return the concatenated windows of ``sequences`` (None when there are none)."""
    if not sequences:
        return None
    intrinsics_scaling = ('plain' if config.model.warp_convention is WarpConventionName.AUTHORS
                          else 'pixel_centre')
    parts = []
    for sequence in sequences:
        source = build_source(data, config, sequence)
        windows = WindowDataset(source, config.model.image_height, config.model.image_width,
                                window=data.window, stride=data.stride, crop=config.input.crop,
                                intrinsics_scaling=intrinsics_scaling)
        if len(windows) == 0:
            raise ConfigError(f'data: sequence {sequence!r} has {len(source)} frames, too few '
                              f'for one window of {data.window} frames at stride {data.stride}')
        parts.append(windows)
    return parts[0] if len(parts) == 1 else ConcatDataset(parts)


def _all_sources(dataset: Dataset, flag: str) -> bool:
    """Return True when every frame source under ``dataset`` has ``flag`` set."""
    if isinstance(dataset, ConcatDataset):
        return all(_all_sources(d, flag) for d in dataset.datasets)
    if isinstance(dataset, Subset):
        return _all_sources(dataset.dataset, flag)
    return bool(getattr(dataset.source, flag))


def has_poses(dataset: Dataset) -> bool:
    """Return True when the windows carry ground-truth poses."""
    return _all_sources(dataset, 'has_poses')


def has_depth(dataset: Dataset) -> bool:
    """Return True when the windows carry ground-truth depth."""
    return _all_sources(dataset, 'has_depth')


class ResumableSampler(DistributedSampler):
    """A :class:`DistributedSampler` that can skip the first samples of the current epoch."""

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int,
                 shuffle: bool = True, drop_last: bool = True):
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle,
                         seed=seed, drop_last=drop_last)
        self.start = 0

    def set_start(self, start: int) -> None:
        """Skip this replica's first ``start`` indices of the epoch set by :meth:`set_epoch`."""
        self.start = int(start)

    def __iter__(self) -> Iterator[int]:
        """Yield this replica's indices of the epoch, from ``start`` on."""
        return iter(list(super().__iter__())[self.start:])

    def __len__(self) -> int:
        """Return the number of indices left in the epoch."""
        return max(0, self.num_samples - self.start)


def build_train_loader(dataset: Dataset, batch_size: int, num_workers: int, rank: int,
                       world_size: int, seed: int, pin_memory: bool = False):
    """Return ``(loader, sampler, steps_per_epoch)``: shuffled, sharded, last partial batch dropped.

    Raises:
        ConfigError: when one process gets fewer windows than ``train.batch_size``.

    """
    sampler = ResumableSampler(dataset, world_size, rank, seed)
    steps_per_epoch = sampler.num_samples // batch_size
    if steps_per_epoch < 1:
        raise ConfigError(f'train.batch_size: {batch_size} is more than the {sampler.num_samples} '
                          f'training windows per process ({len(dataset)} windows over '
                          f'{world_size} processes)')
    loader = DataLoader(dataset, batch_size=batch_size, sampler=sampler, drop_last=True,
                        num_workers=num_workers, pin_memory=pin_memory,
                        persistent_workers=num_workers > 0, collate_fn=collate)
    return loader, sampler, steps_per_epoch


def build_val_loader(dataset: Dataset, batch_size: int, num_workers: int, rank: int,
                     world_size: int, pin_memory: bool = False) -> DataLoader:
    """Return this process's share of the validation windows (every window exactly once)."""
    share = Subset(dataset, list(range(rank, len(dataset), world_size)))
    return DataLoader(share, batch_size=batch_size, shuffle=False, drop_last=False,
                      num_workers=num_workers, pin_memory=pin_memory, collate_fn=collate)


def collate(samples: List[dict]) -> dict:
    """Stack the tensors of window samples; keep names as a list (the rest is not needed)."""
    out = {'images': torch.stack([s['images'] for s in samples]),
           'intrinsics': torch.stack([s['intrinsics'] for s in samples]),
           'target_index': samples[0]['target_index'],
           'name': [s['name'] for s in samples]}
    for key in ('depth', 'poses'):
        if key in samples[0]:
            out[key] = torch.stack([s[key] for s in samples])
    return out
