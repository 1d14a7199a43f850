"""The training loop of ``tcsfm train``, in small pieces.

* :func:`build_training_networks`: fresh (or initialised) depth and egomotion networks.
* :func:`build_data`: training / validation loaders from the ``data:`` section.
* :class:`ObjectiveModule`: one forward = the whole self-supervised objective of a batch
  (3-frame windows, forward + inverse, the T-pass feedback-coupled egomotion with gradients
  through every pass); this is what DDP wraps, so each step is one DDP forward and backward.
* :func:`prepare_batch` / :func:`compute_outputs`: augmentation and the objective.
* :func:`optimisation_step`: backward, (AMP unscale), clip, Adam step.
* :func:`validate`: the validation loss, exact over all processes.
* :func:`train`: the loop (schedule, logging, checkpoints, resume) gluing them together.

Distributed runs: launch with ``torchrun --nproc_per_node N -m tcsfm_ros.cli.train ...``; each
process gets ``train.batch_size`` windows per step from a ``DistributedSampler`` shard, DDP
averages the gradients, and rank 0 alone logs and writes checkpoints.
"""

import contextlib
import dataclasses
from dataclasses import dataclass
import math
from pathlib import Path
import time
from typing import Dict, List, Optional

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
import yaml

from tcsfm_ros.core.checkpoint import build_networks, load_checkpoint, save_checkpoint
from tcsfm_ros.core.config import ConfigError, LossConfig
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.networks.depth import disparity_to_depth
from tcsfm_ros.core.objective import self_supervised_objective
from tcsfm_ros.training import data as training_data
from tcsfm_ros.training.augment import augment, Augmented
from tcsfm_ros.training.config import TrainingConfig
from tcsfm_ros.training.distributed import (all_reduce_sum, barrier, broadcast_buffers,
                                            DistributedContext, init_distributed, shutdown)
from tcsfm_ros.training.logs import RunLogger, training_panel
from tcsfm_ros.training.optim import build_optimiser, set_learning_rates
from tcsfm_ros.training.state import load_resume, save_state, state_path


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


@dataclass
class TrainResult:
    """What a run did (on every rank; only rank 0 wrote files).

    Attributes:
        out: the output folder.
        start_step, final_step, total_steps: the steps of this invocation and of the schedule.
        train_losses: ``(step, loss)`` of every step run here (this rank's batch).
        val_losses: ``(step, validation loss)`` of every validation.
        best_val_loss, best_step: the best validation so far (None without validation).
        seconds: wall time of the optimisation steps (validation and checkpoints excluded).
        steps_per_second: steps run here / ``seconds``.
        tensorboard: what happened to the TensorBoard logs.
        last_checkpoint, best_checkpoint: the files (None where not written).
        depth_network, egomotion_network: the trained networks (this process's copies, on
            its device, in train mode).

    """

    out: Path
    start_step: int
    final_step: int
    total_steps: int
    train_losses: List[tuple]
    val_losses: List[tuple]
    best_val_loss: Optional[float]
    best_step: Optional[int]
    seconds: float
    steps_per_second: float
    tensorboard: str
    last_checkpoint: Optional[Path]
    best_checkpoint: Optional[Path]
    depth_network: Optional[nn.Module] = None
    egomotion_network: Optional[nn.Module] = None

    def summary(self) -> str:
        """Return the one-line summary printed at the end of ``tcsfm train``."""
        first = f'{self.train_losses[0][1]:.4f}' if self.train_losses else '-'
        last = f'{self.train_losses[-1][1]:.4f}' if self.train_losses else '-'
        best = (f'best val {self.best_val_loss:.4f} at step {self.best_step}'
                if self.best_val_loss is not None else 'no validation')
        return (f'tcsfm train: steps {self.start_step} -> {self.final_step} of '
                f'{self.total_steps} in {self.seconds:.1f} s ({self.steps_per_second:.2f} '
                f'steps/s); train loss {first} -> {last}; {best}; checkpoints in '
                f'{self.out / "checkpoints"}')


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
    train_set = training_data.build_windows(data, config.core, data.train_sequences)
    val_set = training_data.build_windows(data, config.core, data.val_sequences)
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
                      0 if val_set is None else len(val_set), depth_available)


def total_steps(config: TrainingConfig, steps_per_epoch: int) -> int:
    """Return the run length: ``train.steps`` when positive, else ``train.epochs`` epochs."""
    if config.train.steps > 0:
        return config.train.steps
    return max(1, int(math.ceil(config.train.epochs * steps_per_epoch)))


def loss_config_at(step: int, config: TrainingConfig) -> LossConfig:
    """Return the loss of 0-based ``step``: the supervised warm-up weight for early steps."""
    loss = config.core.loss
    if step < config.train.supervised_warmup_steps:
        return dataclasses.replace(
            loss, supervised_depth_weight=config.train.supervised_warmup_weight,
            supervised_pose_weight=config.train.supervised_warmup_pose_weight)
    return loss


def amp_dtype(config: TrainingConfig, device: torch.device) -> Optional[torch.dtype]:
    """Return the autocast dtype of the networks (None: full precision)."""
    if not config.train.amp or device.type != 'cuda':
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


class ObjectiveModule(nn.Module):
    """Both networks and the objective: ``forward(batch tensors, loss config) -> dict``.

    Args:
        depth_network, egomotion_network: the networks (registered as ``depth`` and
            ``egomotion``).
        config: the training config (model, iterations).
        autocast: dtype the *networks* run in (their outputs are cast back to float32, so the
            warps and the losses are float32), or None.

    """

    def __init__(self, depth_network: nn.Module, egomotion_network: nn.Module,
                 config: TrainingConfig, autocast: Optional[torch.dtype] = None):
        super().__init__()
        self.depth = depth_network
        self.egomotion = egomotion_network
        self.model = config.core.model
        self.iterations = config.core.egomotion.iterations
        self.autocast = autocast

    def _call(self, network: nn.Module, x: torch.Tensor) -> torch.Tensor:
        if self.autocast is None:
            return network(x)
        with torch.autocast(x.device.type, dtype=self.autocast):
            out = network(x)
        return out.float()

    def forward(self, images: torch.Tensor, network_images: torch.Tensor, k: torch.Tensor,
                target_index: int, gt_depth: Optional[torch.Tensor],
                loss: LossConfig,
                gt_poses: Optional[List[torch.Tensor]] = None) -> Dict[str, object]:
        """Compute the objective of ``images`` ``[B,T,3,H,W]`` (target at ``target_index``).

        Returns a dict: ``total`` (scalar), ``terms`` (name -> scalar), ``xi`` (``[B,6]``
        forward estimate of the first source), ``depth`` (``[B,1,H,W]`` target depth).
        """
        views = list(range(images.shape[1]))
        views.remove(target_index)
        autocast = (torch.autocast(images.device.type, enabled=False)
                    if self.autocast is not None else contextlib.nullcontext())
        with autocast:
            out = self_supervised_objective(
                lambda x: self._call(self.depth, x), lambda x: self._call(self.egomotion, x),
                images[:, target_index], [images[:, i] for i in views], k, self.model, loss,
                self.iterations, network_target=network_images[:, target_index],
                network_sources=[network_images[:, i] for i in views],
                gt_depth_target=gt_depth, gt_target_T_sources=gt_poses)
        return {'total': out.total, 'terms': out.terms, 'xi': out.forward[0].xi,
                'depth': out.depth_target}


def unused_parameter_names(objective: ObjectiveModule) -> List[str]:
    """Return the parameters no loss reaches: the ResNet classification head (``fc``).

    The encoder keeps ``fc`` for torchvision-compatible state dicts; DDP is told to ignore it
    (it would otherwise wait for its gradient forever).
    """
    return [name for name, _ in objective.named_parameters()
            if name.startswith('depth.encoder.encoder.fc.')]


def _generator(seed: int, rank: int, step: int) -> torch.Generator:
    """Return the augmentation generator of one step (reproducible, so resume needs no state)."""
    return torch.Generator().manual_seed((seed * 1_000_003 + rank * 7_919 + step) % 2 ** 63)


def prepare_batch(batch: dict, config: TrainingConfig, device: torch.device, step: int,
                  rank: int, augmentation: bool = True) -> Augmented:
    """Move a batch to ``device`` and augment it (flip + colour jitter) when asked.

    Ground-truth depth and pose translations are converted from metres to the model's unit.
    """
    images = batch['images'].to(device, non_blocking=True)
    k = batch['intrinsics'].to(device, non_blocking=True)
    depth = batch.get('depth')
    if depth is not None:
        depth = depth.to(device, non_blocking=True) / config.core.model.depth_unit_m
    poses = batch.get('poses')
    if poses is not None:
        poses = poses.to(device=device, dtype=images.dtype).clone()
        poses[..., :3, 3] /= config.core.model.depth_unit_m
    if not augmentation:
        none = torch.zeros(images.shape[0], dtype=torch.bool, device=device)
        return Augmented(images, images, k, depth, none, none, poses)
    t = config.train
    return augment(images, k, depth, _generator(t.seed, rank, step), t.flip_probability,
                   t.jitter_probability, t.brightness, t.contrast, t.saturation, t.hue,
                   poses=poses)


def relative_poses(poses: torch.Tensor, target_index: int) -> List[torch.Tensor]:
    """Return per source view (window order, target skipped) ``[B,4,4]`` ``target_T_source``.

    Args:
        poses: ``[B,T,4,4]`` ``world_T_camera`` of the window.
        target_index: the target view.

    """
    world_T_target = poses[:, target_index]
    return [se3.compose(se3.inverse(world_T_target), poses[:, i])
            for i in range(poses.shape[1]) if i != target_index]


def compute_outputs(objective: nn.Module, batch: Augmented, target_index: int,
                    loss: LossConfig) -> Dict[str, object]:
    """Run the objective (a :class:`ObjectiveModule`, possibly DDP-wrapped) on a batch."""
    gt = batch.depth if loss.supervised_depth_weight > 0 else None
    gt_poses = (relative_poses(batch.poses, target_index)
                if loss.supervised_pose_weight > 0 and batch.poses is not None else None)
    return objective(batch.images, batch.network_images, batch.intrinsics, target_index, gt,
                     loss, gt_poses)


def optimisation_step(total: torch.Tensor, optimiser: torch.optim.Optimizer,
                      scaler: Optional[torch.amp.GradScaler], parameters: List[nn.Parameter],
                      grad_clip_norm: float) -> float:
    """Backpropagate ``total`` and step; return the gradient norm before clipping."""
    optimiser.zero_grad(set_to_none=True)
    if scaler is not None:
        scaler.scale(total).backward()
        scaler.unscale_(optimiser)
    else:
        total.backward()
    max_norm = grad_clip_norm if grad_clip_norm > 0 else float('inf')
    norm = torch.nn.utils.clip_grad_norm_(parameters, max_norm)
    if scaler is not None:
        scaler.step(optimiser)
        scaler.update()
    else:
        optimiser.step()
    return float(norm)


@torch.no_grad()
def validate(objective: ObjectiveModule, loader, config: TrainingConfig,
             context: DistributedContext) -> Dict[str, float]:
    """Return the mean validation loss and terms over all windows of all processes.

    Networks in eval mode, no augmentation, the post-warm-up loss (so values compare across
    the run).
    """
    broadcast_buffers(objective, context)
    objective.eval()
    loss = config.core.loss
    names = _term_names(loss)
    sums = torch.zeros(len(names) + 2, dtype=torch.float64)
    for index, raw in enumerate(loader):
        if config.train.val_batches and index >= config.train.val_batches:
            break
        batch = prepare_batch(raw, config, context.device, 0, context.rank, augmentation=False)
        out = compute_outputs(objective, batch, raw['target_index'], loss)
        count = batch.images.shape[0]
        sums[0] += count
        sums[1] += float(out['total']) * count
        for i, name in enumerate(names):
            sums[2 + i] += float(out['terms'].get(name, 0.0)) * count
    sums = all_reduce_sum(sums.to(_reduce_device(context)), context).cpu()
    objective.train()
    count = max(float(sums[0]), 1.0)
    result = {'loss': float(sums[1]) / count, 'windows': float(sums[0])}
    result.update({name: float(sums[2 + i]) / count for i, name in enumerate(names)})
    return result


def _term_names(loss: LossConfig) -> List[str]:
    names = ['photometric_forward']
    for name, weight in (('photometric_inverse', loss.inverse_weight),
                         ('smoothness', loss.smoothness_weight),
                         ('geometric', loss.geometric_weight),
                         ('pose_consistency', loss.pose_consistency_weight),
                         ('supervised_depth', loss.supervised_depth_weight),
                         ('supervised_pose', loss.supervised_pose_weight)):
        if weight > 0:
            names.append(name)
    return names


def _reduce_device(context: DistributedContext) -> torch.device:
    # nccl reduces CUDA tensors only; gloo takes CPU tensors.
    return context.device if context.device.type == 'cuda' else torch.device('cpu')


def _batches(loader, sampler, steps_per_epoch: int, batch_size: int, start_step: int):
    """Yield the batches of the steps from ``start_step`` on, epoch after epoch."""
    step = start_step
    while True:
        epoch, offset = divmod(step, steps_per_epoch)
        sampler.set_epoch(epoch)
        sampler.set_start(offset * batch_size)
        for batch in loader:
            yield batch
            step += 1
            if step % steps_per_epoch == 0:
                break


def _panel(objective: ObjectiveModule, batch: Augmented, target_index: int,
           out: Dict[str, object], config: TrainingConfig):
    """Return the image panel of the first window of a training batch."""
    source_index = 0 if target_index != 0 else 1
    with torch.no_grad():
        was_training = objective.training
        objective.eval()
        sigma = objective._call(objective.depth, batch.network_images[:1, source_index])
        objective.train(was_training)
        _, source_depth = disparity_to_depth(sigma, config.core.model.min_depth,
                                             config.core.model.max_depth)
    return training_panel(batch.images[:, target_index], batch.images[:, source_index],
                          out['depth'].detach(), source_depth, out['xi'].detach(),
                          batch.intrinsics, config.core.model, config.core.loss)


def _metadata(config: TrainingConfig, step: int, total: int, steps_per_epoch: int,
              world_size: int, extra: Dict[str, object]) -> Dict[str, object]:
    resolved = config.to_dict()
    metadata = {'step': int(step), 'total_steps': int(total), 'world_size': int(world_size),
                'epoch': step / steps_per_epoch,
                'training': {'train': resolved['train'], 'data': resolved['data']},
                'loss_preset': config.core.loss.preset}
    metadata.update(extra)
    return metadata


def train(config: TrainingConfig, out, resume=None, device: Optional[str] = None,
          progress: bool = True, stop_at: Optional[int] = None) -> TrainResult:
    """Train the networks with ``config``, writing everything under ``out``.

    Args:
        config: the resolved training config.
        out: output folder: ``checkpoints/last.pt`` (+ ``last_state.pt``), ``checkpoints/
            best.pt``, ``config.yaml``, ``metrics.jsonl``, ``tensorboard/`` (or ``images/``).
        resume: a ``last.pt`` to continue from (its step, optimizer state and best validation
            loss); its model config must equal ``config``'s.
        device: ``'cpu'``, ``'cuda'``, ``'cuda:1'`` ...; default CUDA when available (under
            torchrun ``cuda:<LOCAL_RANK>``), else CPU.
        progress: show a tqdm bar (rank 0).
        stop_at: stop (with a checkpoint) after this step although the schedule is longer, as
            an interrupted run would; resume continues the same schedule.

    Returns:
        A :class:`TrainResult`.

    """
    context = init_distributed(device, config.train.backend)
    try:
        return _train(config, Path(out), resume, progress, stop_at, context)
    finally:
        shutdown(context)


def _train(config: TrainingConfig, out: Path, resume, progress: bool, stop_at: Optional[int],
           context: DistributedContext) -> TrainResult:
    train_cfg = config.train
    if train_cfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    checkpoints = out / 'checkpoints'
    if context.is_main:
        checkpoints.mkdir(parents=True, exist_ok=True)
        (out / 'config.yaml').write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    barrier(context)

    depth, egomotion = build_training_networks(config, context.device)
    bundle = build_data(config, context)
    total = total_steps(config, bundle.steps_per_epoch)
    optimiser = build_optimiser(depth, egomotion, train_cfg)
    dtype = amp_dtype(config, context.device)
    scaler = torch.amp.GradScaler('cuda') if dtype == torch.float16 else None

    start_step, best_val, best_step = 0, None, None
    if resume is not None:
        checkpoint, state = load_resume(resume)
        if checkpoint.config.model != config.core.model:
            raise ConfigError(f'model: differs from the model of {resume} '
                              f'({checkpoint.config.to_dict()["model"]})')
        depth.load_state_dict(checkpoint.depth_state_dict)
        egomotion.load_state_dict(checkpoint.egomotion_state_dict)
        optimiser.load_state_dict(state['optimizer'])
        if scaler is not None and state.get('scaler'):
            scaler.load_state_dict(state['scaler'])
        start_step, best_val, best_step = state['step'], state['best_val_loss'], \
            state['best_step']
    end_step = total if stop_at is None else max(start_step, min(total, int(stop_at)))

    objective = ObjectiveModule(depth, egomotion, config, dtype).to(context.device).train()
    model = objective
    if context.distributed:
        ids = [context.device.index] if context.device.type == 'cuda' else None
        DistributedDataParallel._set_params_and_buffers_to_ignore_for_model(
            objective, unused_parameter_names(objective))
        model = DistributedDataParallel(objective, device_ids=ids)
    parameters = list(objective.parameters())

    logger = None
    if context.is_main:
        logger = RunLogger(out, train_cfg.tensorboard, start_step if resume else None)
    bar = None
    if context.is_main and progress:
        from tqdm import tqdm
        bar = tqdm(total=total, initial=start_step, unit='step', desc='tcsfm train',
                   dynamic_ncols=True)

    train_losses, val_losses = [], []
    seconds, last_val = 0.0, None
    target_index = None
    batches = _batches(bundle.train_loader, bundle.sampler, bundle.steps_per_epoch,
                       train_cfg.batch_size, start_step)
    windows_per_step = train_cfg.batch_size * context.world_size

    def save_last(step: int, extra: Dict[str, object]) -> None:
        if not context.is_main:
            return
        path = checkpoints / 'last.pt'
        save_checkpoint(path, config.core, depth, egomotion,
                        _metadata(config, step, total, bundle.steps_per_epoch,
                                  context.world_size, extra))
        save_state(state_path(path), step, optimiser, scaler, best_val, best_step,
                   config.to_dict())

    try:
        for step in range(start_step, end_step):
            tic = time.perf_counter()
            raw = next(batches)
            target_index = raw['target_index']
            factor = set_learning_rates(optimiser, step, total, train_cfg.lr_halvings)
            loss_cfg = loss_config_at(step, config)
            batch = prepare_batch(raw, config, context.device, step, context.rank)
            out_step = compute_outputs(model, batch, target_index, loss_cfg)
            grad_norm = optimisation_step(out_step['total'], optimiser, scaler, parameters,
                                          train_cfg.grad_clip_norm)
            loss_value = float(out_step['total'].detach())
            if context.device.type == 'cuda':
                torch.cuda.synchronize(context.device)
            elapsed = time.perf_counter() - tic
            seconds += elapsed
            done = step + 1
            train_losses.append((done, loss_value))
            if logger is not None and (done % train_cfg.log_every == 0 or done == end_step):
                values = {'loss': loss_value, 'grad_norm': grad_norm,
                          'lr_depth': optimiser.param_groups[0]['lr'],
                          'lr_egomotion': optimiser.param_groups[1]['lr'],
                          'lr_factor': factor, 'steps_per_second': 1.0 / max(elapsed, 1e-9),
                          'windows_per_second': windows_per_step / max(elapsed, 1e-9),
                          'supervised_weight': loss_cfg.supervised_depth_weight,
                          'supervised_pose_weight': loss_cfg.supervised_pose_weight}
                values.update({k: float(v.detach()) for k, v in out_step['terms'].items()})
                logger.scalars(done, 'train', values)
            if logger is not None and train_cfg.image_every and done % train_cfg.image_every == 0:
                logger.panel(done, _panel(objective, batch, target_index, out_step, config))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f'{loss_value:.4f}',
                                win_s=f'{windows_per_step / max(elapsed, 1e-9):.1f}')
            is_last = done == end_step
            if bundle.val_loader is not None and (
                    (train_cfg.val_every and done % train_cfg.val_every == 0)
                    or done == total):
                metrics = validate(objective, bundle.val_loader, config, context)
                last_val = metrics['loss']
                val_losses.append((done, last_val))
                if logger is not None:
                    logger.scalars(done, 'val', metrics)
                if best_val is None or last_val < best_val:
                    best_val, best_step = last_val, done
                    if context.is_main:
                        metadata = _metadata(config, done, total, bundle.steps_per_epoch,
                                             context.world_size,
                                             {'val_loss': last_val, 'train_loss': loss_value})
                        save_checkpoint(checkpoints / 'best.pt', config.core, depth, egomotion,
                                        metadata)
            if done % train_cfg.checkpoint_every == 0 or is_last:
                save_last(done, {'train_loss': loss_value, 'val_loss': last_val,
                                 'best_val_loss': best_val, 'best_step': best_step})
            if is_last:
                broadcast_buffers(objective, context)
                barrier(context)
    finally:
        if bar is not None:
            bar.close()
        if logger is not None:
            logger.close()
    ran = end_step - start_step
    return TrainResult(
        out=out, start_step=start_step, final_step=end_step, total_steps=total,
        train_losses=train_losses, val_losses=val_losses, best_val_loss=best_val,
        best_step=best_step, seconds=seconds, steps_per_second=ran / seconds if seconds else 0.0,
        tensorboard=logger.tensorboard_status if logger is not None else 'rank > 0',
        last_checkpoint=checkpoints / 'last.pt' if ran or resume else None,
        best_checkpoint=checkpoints / 'best.pt' if best_step is not None else None,
        depth_network=depth, egomotion_network=egomotion)
