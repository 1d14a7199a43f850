"""Training and validation windows from the ``data:`` section, split by sequence.

Sources: ``kitti_odometry`` (:class:`tcsfm_ros.data.kitti.KittiOdometrySequence`),
``kitti_raw`` (:class:`tcsfm_ros.data.kitti.KittiRawDrive`), ``robotcar``
(:class:`tcsfm_ros.data.robotcar.RobotCarSequence`: demosaiced, undistorted, bonnet cropped),
``synthetic`` (:class:`tcsfm_ros.data.synthetic.SyntheticSequence`, wrapped as a
:class:`FrameSource` by :class:`SyntheticSource`) and ``folder``
(:class:`tcsfm_ros.data.folder.ImageFolder`). Every sequence becomes a
:class:`tcsfm_ros.data.windows.WindowDataset` at the model's size; the sequences of a split are
concatenated. The ``bag`` source (:func:`build_bag_windows`) reads each bag once with
:func:`tcsfm_ros.data.bag_sequence.read_bag_segments`: the frames the node would track
(undistorted, ``input.stride``), turned into network inputs by the tracker's own
pre-processing (:func:`tcsfm_ros.core.preprocess.network_input`), one ``WindowDataset`` per
segment so that no window crosses a restart, a rejected frame or the held-back tail.

The sampler is a :class:`torch.utils.data.DistributedSampler` (one replica when not
distributed) that can start part-way into an epoch, so a resumed run sees the batches the
uninterrupted run would have seen.
"""

from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple

import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, DistributedSampler, Subset

from tcsfm_ros.core.config import Config, ConfigError, WarpConventionName
from tcsfm_ros.data.frames import DatasetFrame, FrameSource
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
                 moving_objects: int = 0, tall_vehicle_share: float = 0.0,
                 ranges: Optional[Dict[str, object]] = None):
        from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence
        self.seed = int(seed)
        self.sequence = SyntheticSequence(self.seed, SyntheticConfig(
            frames=frames, width=width, height=height, moving_objects=moving_objects,
            tall_vehicle_share=tall_vehicle_share, **(ranges or {})))
        self._cache: Dict[int, DatasetFrame] = {}

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self.sequence)

    def frame(self, index: int) -> DatasetFrame:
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

    def frame(self, index: int) -> DatasetFrame:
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
                                     data.tall_vehicle_share, synthetic_ranges(data))
        else:
            _require_root(data)
            source = _recorded_source(data, Path(data.root), str(sequence))
    except (FileNotFoundError, ValueError) as error:
        if isinstance(error, ConfigError):
            raise
        raise ConfigError(f'data: sequence {sequence!r} of {data.source}: {error}') from None
    if data.max_frames and len(source) > data.max_frames:
        source = _FirstFrames(source, data.max_frames)
    return source


def _recorded_source(data: DataSettings, root: Path, sequence: str) -> FrameSource:
    """Open a sequence of the kitti_odometry, kitti_raw, robotcar or folder source."""
    if data.source == 'kitti_odometry':
        from tcsfm_ros.data.kitti import KittiOdometrySequence
        return KittiOdometrySequence(root, sequence, camera=data.camera)
    if data.source == 'kitti_raw':
        from tcsfm_ros.data.kitti import KittiRawDrive
        return KittiRawDrive(root / sequence, camera=data.camera)
    if data.source == 'robotcar':
        from tcsfm_ros.data.robotcar import RobotCarSequence
        if not data.camera_models:
            raise ConfigError('data.camera_models: the robotcar source needs the RobotCar '
                              "SDK's models folder (camera intrinsics and distortion LUTs)")
        return RobotCarSequence(root / sequence, data.camera_models)
    from tcsfm_ros.data.folder import ImageFolder
    folder = root / sequence
    return ImageFolder(folder, folder / data.intrinsics_file)


def synthetic_ranges(data: DataSettings) -> Dict[str, object]:
    """Return the synthetic world's range settings of ``data`` (``SyntheticConfig`` fields)."""
    from tcsfm_ros.data.synthetic.mounting import RANGE_FIELDS
    return {name: getattr(data, name) for name in RANGE_FIELDS}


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


def _bag_path(data: DataSettings, sequence) -> Path:
    """Return the bag of ``sequence``: ``'.'`` is ``data.root`` itself, else a path under it."""
    if not data.root:
        raise ConfigError('data.root: is required for the bag source (a bag or a folder of '
                          'bags)')
    name = str(sequence)
    if name in ('', '.'):
        return Path(data.root)
    return Path(name) if Path(name).is_absolute() else Path(data.root) / name


def read_bag(data: DataSettings, config: Config, sequence):
    """Read one bag of the ``bag`` source (:class:`~tcsfm_ros.data.bag_sequence.BagSegments`).

    Raises:
        ConfigError: one line naming the bag and what is wrong with it (missing, unknown or
            ambiguous topic, no CameraInfo, truncated or broken, no usable frame).

    """
    from tcsfm_ros.core.preprocess import network_input
    from tcsfm_ros.data.bag_sequence import read_bag_segments
    from tcsfm_ros.data.bags import BagError

    def prepare(image, intrinsics):
        return network_input(image, intrinsics, config)

    path = _bag_path(data, sequence)
    try:
        return read_bag_segments(path, prepare, data.image_topic, data.info_topic,
                                 config.input.stride, config.input.max_gap_s, data.max_frames)
    except BagError as error:
        raise ConfigError(f'data: bag {str(sequence)!r}: {error}') from None


def hold_back(segments: List[list], fraction: float) -> Tuple[List[list], List[list]]:
    """Split segments at the frame ``round(N * (1 - fraction))``: ``(head, tail)`` segments."""
    total = sum(len(s) for s in segments)
    cut = total - int(round(total * fraction)) if fraction > 0 else total
    head, tail, seen = [], [], 0
    for segment in segments:
        keep = max(0, min(len(segment), cut - seen))
        if keep:
            head.append(segment[:keep])
        if keep < len(segment):
            tail.append(segment[keep:])
        seen += len(segment)
    return head, tail


def _segment_windows(data: DataSettings, config: Config, segments: List[list],
                     name: str) -> Tuple[List[WindowDataset], int]:
    """Return one WindowDataset per segment long enough for a window, and the windows."""
    from tcsfm_ros.data.bag_sequence import SegmentSource
    parts = []
    for index, segment in enumerate(segments):
        windows = WindowDataset(SegmentSource(segment, f'{name}#{index}'),
                                config.model.image_height, config.model.image_width,
                                window=data.window, stride=data.stride, prepared=True)
        if len(windows):
            parts.append(windows)
    return parts, sum(len(p) for p in parts)


def build_bag_windows(data: DataSettings, config: Config
                      ) -> Tuple[Dataset, Optional[Dataset], List[str]]:
    """Return ``(train windows, validation windows or None, report lines)`` of the bag source.

    Each training bag's last ``data.val_fraction`` of frames is held back for validation,
    beside the windows of ``data.val_sequences`` (validation bags).
    """
    train_parts, val_parts, report = [], [], []
    splits = [(s, 'train') for s in data.train_sequences]
    splits += [(s, 'val') for s in data.val_sequences]
    for sequence, split in splits:
        found = read_bag(data, config, sequence)
        head, tail = found.segments, []
        if split == 'train':
            head, tail = hold_back(found.segments, data.val_fraction)
        parts, count = _segment_windows(data, config, head, found.path.name)
        line = f'{split} bag {found.summary()}; {count} {split} windows'
        (train_parts if split == 'train' else val_parts).extend(parts)
        if tail:
            held, held_count = _segment_windows(data, config, tail, found.path.name + '-tail')
            val_parts.extend(held)
            line += (f', {held_count} validation windows in the held-back tail '
                     f'({sum(len(t) for t in tail)} frames)')
        report.append(line)
    if not train_parts:
        raise ConfigError(f'data: the training bags give no window of {data.window} frames at '
                          f'stride {data.stride} ({"; ".join(report)})')
    if data.val_fraction > 0 and not val_parts:
        raise ConfigError(f'data.val_fraction: {data.val_fraction} holds back too few frames '
                          f'for one window ({"; ".join(report)})')
    return (_concat(train_parts), _concat(val_parts) if val_parts else None, report)


def _concat(parts: List[Dataset]) -> Dataset:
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
