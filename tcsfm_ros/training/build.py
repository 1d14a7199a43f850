"""What a training run is built from: the networks, the loaders, the schedule length, AMP.

* :func:`build_training_networks`: fresh (or initialised) depth and egomotion networks.
* :func:`build_data`: training / validation loaders from the ``data:`` section
  (:class:`DataBundle`, with a report of the windows and, for bags, the segments found),
  sharded over the processes.
* :func:`total_steps`: the run length; :func:`amp_dtype`: the networks' autocast dtype.
"""

from dataclasses import dataclass, field
import math
from typing import List, Optional

import torch

from tcsfm_ros.core.checkpoint import build_networks, load_checkpoint
from tcsfm_ros.core.config import ConfigError
from tcsfm_ros.training import data as training_data
from tcsfm_ros.training.config import TrainingConfig
from tcsfm_ros.training.distributed import DistributedContext


@dataclass
class DataBundle:
    """The loaders of a run."""

    train_loader: torch.utils.data.DataLoader
    sampler: training_data.ResumableSampler
    steps_per_epoch: int
    train_windows: int
    val_loader: Optional[torch.utils.data.DataLoader]
    val_windows: int
    has_depth: bool
    report: List[str] = field(default_factory=list)


def build_training_networks(config: TrainingConfig, device: torch.device):
    """Return ``(depth, egomotion)`` on ``device``, seeded by ``train.seed`` or from a checkpoint.

    With ``train.init_checkpoint`` the weights come from that file, whose model config must
    equal ``model`` (otherwise :class:`ConfigError` names ``train.init_checkpoint``).
    """
    torch.manual_seed(config.train.seed)
    depth, egomotion = build_networks(config.core.model)
    if config.train.init_checkpoint:
        checkpoint = load_checkpoint(config.train.init_checkpoint, config.train.init_preset)
        if checkpoint.config.model != config.core.model:
            raise ConfigError(
                f'train.init_checkpoint: {config.train.init_checkpoint} was trained with '
                f'model={checkpoint.config.to_dict()["model"]}, which differs from this '
                f'config\'s model={config.core.to_dict()["model"]}')
        depth.load_state_dict(checkpoint.depth_state_dict)
        egomotion.load_state_dict(checkpoint.egomotion_state_dict)
    return depth.to(device), egomotion.to(device)


def build_data(config: TrainingConfig, context: DistributedContext) -> DataBundle:
    """Build the training and validation loaders (sharded over the processes)."""
    data, train = config.data, config.train
    report: List[str] = []
    if data.source == 'bag':
        train_set, val_set, report = training_data.build_bag_windows(data, config.core)
    else:
        train_set = training_data.build_windows(data, config.core, data.train_sequences)
        val_set = training_data.build_windows(data, config.core, data.val_sequences)
    report.append(f'{len(train_set)} training windows, '
                  f'{0 if val_set is None else len(val_set)} validation windows')
    depth_available = training_data.has_depth(train_set)
    if not depth_available:
        if config.core.loss.supervised_depth_weight > 0:
            raise ConfigError(f'loss.supervised_depth_weight: the {data.source} source has no '
                              'ground-truth depth for the supervised term')
        if train.supervised_warmup_steps > 0:
            raise ConfigError(f'train.supervised_warmup_steps: the {data.source} source has no '
                              'ground-truth depth for a supervised warm-up')
    if not training_data.has_poses(train_set) and (
            config.core.loss.supervised_pose_weight > 0
            or train.supervised_warmup_pose_weight > 0):
        raise ConfigError(f'loss.supervised_pose_weight: the {data.source} source has no '
                          'ground-truth poses for the supervised pose term')
    pin = context.device.type == 'cuda'
    loader, sampler, steps_per_epoch = training_data.build_train_loader(
        train_set, train.batch_size, data.num_workers, context.rank, context.world_size,
        train.seed, pin)
    val_loader = None
    if val_set is not None:
        val_loader = training_data.build_val_loader(val_set, train.batch_size, data.num_workers,
                                                    context.rank, context.world_size, pin)
    return DataBundle(loader, sampler, steps_per_epoch, len(train_set), val_loader,
                      0 if val_set is None else len(val_set), depth_available, report)


def total_steps(config: TrainingConfig, steps_per_epoch: int) -> int:
    """Return the run length: ``train.steps`` when positive, else ``train.epochs`` epochs."""
    if config.train.steps > 0:
        return config.train.steps
    return max(1, int(math.ceil(config.train.epochs * steps_per_epoch)))


def amp_dtype(config: TrainingConfig, device: torch.device) -> Optional[torch.dtype]:
    """Return the autocast dtype of the networks (None: full precision)."""
    if not config.train.amp or device.type != 'cuda':
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
