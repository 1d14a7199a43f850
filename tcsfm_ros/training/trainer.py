"""The training loop of ``tcsfm train``: :func:`train`, a few named stages glued together.

One run is: prepare the output folder, build the networks, data and optimiser
(:mod:`.build`), resume or start (:mod:`.state`), wrap the objective (DDP when distributed),
then per step: optimise (:mod:`.step`), report (scalars, panels, the progress bar), validate
and keep the best (:mod:`.validation`), checkpoint. The stage functions below read the fixed
parts of the run from :class:`_Run` and change only :class:`_Progress`.

Distributed runs: launch with ``torchrun --nproc_per_node N -m tcsfm_ros.cli.train ...``; each
process gets ``train.batch_size`` windows per step from a ``DistributedSampler`` shard, DDP
averages the gradients, and rank 0 alone logs and writes checkpoints.
"""

from dataclasses import dataclass, field
from pathlib import Path
import sys
import time
from typing import Dict, Iterator, List, Optional

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
import yaml

from tcsfm_ros.core.checkpoint import save_checkpoint
from tcsfm_ros.core.config import ConfigError, LossConfig
from tcsfm_ros.core.networks.depth import disparity_to_depth
from tcsfm_ros.training.augment import Augmented
from tcsfm_ros.training.build import (amp_dtype, build_data, build_training_networks,
                                      DataBundle, total_steps)
from tcsfm_ros.training.config import TrainingConfig
from tcsfm_ros.training.distributed import (barrier, broadcast_buffers, DistributedContext,
                                            init_distributed, shutdown)
from tcsfm_ros.training.logs import RunLogger, training_panel
from tcsfm_ros.training.optim import build_optimiser, set_learning_rates
from tcsfm_ros.training.state import load_resume, save_state, state_path
from tcsfm_ros.training.step import (compute_outputs, loss_config_at, ObjectiveModule,
                                     optimisation_step, prepare_batch, unused_parameter_names)
from tcsfm_ros.training.validation import validate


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


# --- the run's state ------------------------------------------------------------------------

@dataclass
class _Run:
    """The fixed parts of a run, built once by :func:`_build_run`; the stages read them."""

    config: TrainingConfig
    context: DistributedContext
    out: Path
    depth: nn.Module
    egomotion: nn.Module
    bundle: DataBundle
    total: int
    optimiser: torch.optim.Optimizer
    scaler: Optional[torch.amp.GradScaler]
    objective: ObjectiveModule
    model: nn.Module  # the objective, DDP-wrapped in a distributed run
    parameters: List[nn.Parameter]

    @property
    def checkpoints(self) -> Path:
        """Return the checkpoint folder ``<out>/checkpoints``."""
        return self.out / 'checkpoints'


@dataclass
class _Progress:
    """What the loop changes: the step range of this invocation, losses, best validation."""

    start_step: int
    end_step: int
    best_val: Optional[float] = None
    best_step: Optional[int] = None
    last_val: Optional[float] = None
    seconds: float = 0.0
    train_losses: List[tuple] = field(default_factory=list)
    val_losses: List[tuple] = field(default_factory=list)


@dataclass
class _Step:
    """One optimisation step's outcome (``done`` = steps done after it, 1-based)."""

    done: int
    loss: float
    grad_norm: float
    elapsed: float
    lr_factor: float
    loss_config: LossConfig
    batch: Augmented
    target_index: int
    outputs: Dict[str, object]


# --- the loop ---------------------------------------------------------------------------------

def _train(config: TrainingConfig, out: Path, resume, progress: bool, stop_at: Optional[int],
           context: DistributedContext) -> TrainResult:
    if config.train.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    _prepare_output(config, out, context)
    run, state = _build_run(config, out, resume, stop_at, context)
    reporter = _Reporter(run, state, resume, progress)
    batches = _batches(run.bundle.train_loader, run.bundle.sampler, run.bundle.steps_per_epoch,
                       config.train.batch_size, state.start_step)
    try:
        for step in range(state.start_step, state.end_step):
            result = _optimise(run, batches, step)
            state.seconds += result.elapsed
            state.train_losses.append((result.done, result.loss))
            reporter.report(result)
            _validate_and_keep_best(run, state, result, reporter)
            _checkpoint(run, state, result)
            if result.done == state.end_step:
                broadcast_buffers(run.objective, context)
                barrier(context)
    finally:
        reporter.close()
    return _result(run, state, reporter, resume)


def _prepare_output(config: TrainingConfig, out: Path, context: DistributedContext) -> None:
    """Create ``<out>/checkpoints`` and write the resolved ``config.yaml`` (rank 0)."""
    if context.is_main:
        (out / 'checkpoints').mkdir(parents=True, exist_ok=True)
        (out / 'config.yaml').write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    barrier(context)


def _build_run(config: TrainingConfig, out: Path, resume, stop_at: Optional[int],
               context: DistributedContext):
    """Build networks, data, optimiser; resume; wrap the objective. Return ``(run, progress)``."""
    depth, egomotion = build_training_networks(config, context.device)
    bundle = build_data(config, context)
    if context.is_main:
        for line in bundle.report:
            print(f'tcsfm train: data: {line}', file=sys.stderr, flush=True)
        (out / 'data_report.txt').write_text(''.join(f'{line}\n' for line in bundle.report))
    total = total_steps(config, bundle.steps_per_epoch)
    optimiser = build_optimiser(depth, egomotion, config.train)
    dtype = amp_dtype(config, context.device)
    scaler = torch.amp.GradScaler('cuda') if dtype == torch.float16 else None
    state = _start(config, resume, stop_at, total, depth, egomotion, optimiser, scaler)
    objective = ObjectiveModule(depth, egomotion, config, dtype).to(context.device).train()
    model = objective
    if context.distributed:
        ids = [context.device.index] if context.device.type == 'cuda' else None
        DistributedDataParallel._set_params_and_buffers_to_ignore_for_model(
            objective, unused_parameter_names(objective))
        model = DistributedDataParallel(objective, device_ids=ids)
    run = _Run(config, context, out, depth, egomotion, bundle, total, optimiser, scaler,
               objective, model, list(objective.parameters()))
    return run, state


def _start(config: TrainingConfig, resume, stop_at: Optional[int], total: int,
           depth: nn.Module, egomotion: nn.Module, optimiser: torch.optim.Optimizer,
           scaler: Optional[torch.amp.GradScaler]) -> _Progress:
    """Load the resumed run's weights and state (``resume``: a ``last.pt``) or start at 0."""
    start_step, best_val, best_step = 0, None, None
    if resume is not None:
        checkpoint, saved = load_resume(resume)
        if checkpoint.config.model != config.core.model:
            raise ConfigError(f'model: differs from the model of {resume} '
                              f'({checkpoint.config.to_dict()["model"]})')
        depth.load_state_dict(checkpoint.depth_state_dict)
        egomotion.load_state_dict(checkpoint.egomotion_state_dict)
        optimiser.load_state_dict(saved['optimizer'])
        if scaler is not None and saved.get('scaler'):
            scaler.load_state_dict(saved['scaler'])
        start_step, best_val, best_step = (saved['step'], saved['best_val_loss'],
                                           saved['best_step'])
    end_step = total if stop_at is None else max(start_step, min(total, int(stop_at)))
    return _Progress(start_step, end_step, best_val, best_step)


def _optimise(run: _Run, batches: Iterator[dict], step: int) -> _Step:
    """Run 0-based ``step``: next batch, learning rates, loss, forward, backward, Adam step.

    ``elapsed`` (s) includes the batch's loading and, on CUDA, a device synchronisation.
    """
    config, context = run.config, run.context
    tic = time.perf_counter()
    raw = next(batches)
    target_index = raw['target_index']
    factor = set_learning_rates(run.optimiser, step, run.total, config.train.lr_halvings)
    loss_config = loss_config_at(step, config)
    batch = prepare_batch(raw, config, context.device, step, context.rank)
    outputs = compute_outputs(run.model, batch, target_index, loss_config)
    grad_norm = optimisation_step(outputs['total'], run.optimiser, run.scaler, run.parameters,
                                  config.train.grad_clip_norm)
    loss = float(outputs['total'].detach())
    if context.device.type == 'cuda':
        torch.cuda.synchronize(context.device)
    elapsed = time.perf_counter() - tic
    return _Step(step + 1, loss, grad_norm, elapsed, factor, loss_config, batch, target_index,
                 outputs)


def _validate_and_keep_best(run: _Run, state: _Progress, result: _Step,
                            reporter: '_Reporter') -> None:
    """Validate when due (every ``train.val_every`` steps and at the schedule's end).

    A new best validation loss writes ``checkpoints/best.pt`` (rank 0).
    """
    train, done = run.config.train, result.done
    if run.bundle.val_loader is None or not (
            (train.val_every and done % train.val_every == 0) or done == run.total):
        return
    metrics = validate(run.objective, run.bundle.val_loader, run.config, run.context)
    state.last_val = metrics['loss']
    state.val_losses.append((done, state.last_val))
    reporter.validation(done, metrics)
    if state.best_val is None or state.last_val < state.best_val:
        state.best_val, state.best_step = state.last_val, done
        if run.context.is_main:
            metadata = _metadata(run, done, {'val_loss': state.last_val,
                                             'train_loss': result.loss})
            save_checkpoint(run.checkpoints / 'best.pt', run.config.core, run.depth,
                            run.egomotion, metadata)


def _checkpoint(run: _Run, state: _Progress, result: _Step) -> None:
    """Write ``checkpoints/last.pt`` and its training state (rank 0) when due."""
    done = result.done
    if not (done % run.config.train.checkpoint_every == 0 or done == state.end_step):
        return
    if not run.context.is_main:
        return
    extra = {'train_loss': result.loss, 'val_loss': state.last_val,
             'best_val_loss': state.best_val, 'best_step': state.best_step}
    path = run.checkpoints / 'last.pt'
    save_checkpoint(path, run.config.core, run.depth, run.egomotion,
                    _metadata(run, done, extra))
    save_state(state_path(path), done, run.optimiser, run.scaler, state.best_val,
               state.best_step, run.config.to_dict())


class _Reporter:
    """Rank 0's outputs during the loop: scalars and panels (:class:`RunLogger`), the tqdm bar.

    Created before the first step (a fresh run's ``metrics.jsonl`` is truncated then, a
    resumed one keeps its records up to the resumed step); :meth:`close` after the last.
    """

    def __init__(self, run: _Run, state: _Progress, resume, progress: bool):
        config, context = run.config, run.context
        self.run = run
        self.end_step = state.end_step
        self.windows_per_step = config.train.batch_size * context.world_size
        self.logger = None
        if context.is_main:
            self.logger = RunLogger(run.out, config.train.tensorboard,
                                    state.start_step if resume else None)
        self.bar = None
        if context.is_main and progress:
            from tqdm import tqdm
            self.bar = tqdm(total=run.total, initial=state.start_step, unit='step',
                            desc='tcsfm train', dynamic_ncols=True)

    def report(self, result: _Step) -> None:
        """Log the step's scalars (every ``train.log_every``), its panel, advance the bar."""
        train, done = self.run.config.train, result.done
        if self.logger is not None and (done % train.log_every == 0 or done == self.end_step):
            self.logger.scalars(done, 'train', self._scalars(result))
        if self.logger is not None and train.image_every and done % train.image_every == 0:
            self.logger.panel(done, _panel(self.run.objective, result.batch,
                                           result.target_index, result.outputs,
                                           self.run.config))
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(
                loss=f'{result.loss:.4f}',
                win_s=f'{self.windows_per_step / max(result.elapsed, 1e-9):.1f}')

    def _scalars(self, result: _Step) -> Dict[str, float]:
        groups = self.run.optimiser.param_groups
        values = {'loss': result.loss, 'grad_norm': result.grad_norm,
                  'lr_depth': groups[0]['lr'], 'lr_egomotion': groups[1]['lr'],
                  'lr_factor': result.lr_factor,
                  'steps_per_second': 1.0 / max(result.elapsed, 1e-9),
                  'windows_per_second': self.windows_per_step / max(result.elapsed, 1e-9),
                  'supervised_weight': result.loss_config.supervised_depth_weight,
                  'supervised_pose_weight': result.loss_config.supervised_pose_weight}
        values.update({k: float(v.detach()) for k, v in result.outputs['terms'].items()})
        return values

    def validation(self, done: int, metrics: Dict[str, float]) -> None:
        """Log a validation's metrics."""
        if self.logger is not None:
            self.logger.scalars(done, 'val', metrics)

    def close(self) -> None:
        """Close the bar and the logs."""
        if self.bar is not None:
            self.bar.close()
        if self.logger is not None:
            self.logger.close()


def _result(run: _Run, state: _Progress, reporter: '_Reporter', resume) -> TrainResult:
    ran = state.end_step - state.start_step
    seconds = state.seconds
    return TrainResult(
        out=run.out, start_step=state.start_step, final_step=state.end_step,
        total_steps=run.total, train_losses=state.train_losses, val_losses=state.val_losses,
        best_val_loss=state.best_val, best_step=state.best_step, seconds=seconds,
        steps_per_second=ran / seconds if seconds else 0.0,
        tensorboard=(reporter.logger.tensorboard_status if reporter.logger is not None
                     else 'rank > 0'),
        last_checkpoint=run.checkpoints / 'last.pt' if ran or resume else None,
        best_checkpoint=run.checkpoints / 'best.pt' if state.best_step is not None else None,
        depth_network=run.depth, egomotion_network=run.egomotion)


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
        sigma = objective.run_network(objective.depth, batch.network_images[:1, source_index])
        objective.train(was_training)
        _, source_depth = disparity_to_depth(sigma, config.core.model.min_depth,
                                             config.core.model.max_depth)
    return training_panel(batch.images[:, target_index], batch.images[:, source_index],
                          out['depth'].detach(), source_depth, out['xi'].detach(),
                          batch.intrinsics, config.core.model, config.core.loss)


def _metadata(run: _Run, step: int, extra: Dict[str, object]) -> Dict[str, object]:
    """Return a checkpoint's metadata: step, schedule, epoch, training sections, ``extra``."""
    config = run.config
    resolved = config.to_dict()
    metadata = {'step': int(step), 'total_steps': int(run.total),
                'world_size': int(run.context.world_size),
                'epoch': step / run.bundle.steps_per_epoch,
                'training': {'train': resolved['train'], 'data': resolved['data']},
                'loss_preset': config.core.loss.preset}
    metadata.update(extra)
    return metadata
