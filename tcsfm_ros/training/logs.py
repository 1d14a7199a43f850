"""Run logs: scalars to ``metrics.jsonl`` always, TensorBoard when installed, image panels.

``metrics.jsonl`` holds one JSON object per line: ``{"step": .., "split": "train"|"val", ...}``.
TensorBoard event files go to ``<out>/tensorboard`` when the ``tensorboard`` package is
importable (``pip install tensorboard``); without it the image panels are written as PNG files
to ``<out>/images`` instead, and a warning says so.
"""

import json
from pathlib import Path
from typing import Dict, Optional
import warnings

import cv2
import numpy as np
import torch

from tcsfm_ros.core import losses
from tcsfm_ros.core.config import LossConfig, ModelConfig
from tcsfm_ros.core.coupling import source_T_target_from_vector
from tcsfm_ros.core.geometry.warp import inverse_warp, sample, WarpConvention


def tensorboard_writer_class():
    """Return ``torch.utils.tensorboard.SummaryWriter``, or None when tensorboard is missing."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter


class RunLogger:
    """Write scalars and panels of one run (create it on rank 0 only).

    Args:
        out: the run's output folder.
        tensorboard: try to write TensorBoard event files.
        resume_step: when resuming, drop logged records after this step (they are redone).

    """

    def __init__(self, out: Path, tensorboard: bool = True, resume_step: Optional[int] = None):
        self.out = Path(out)
        self.metrics_path = self.out / 'metrics.jsonl'
        if resume_step is not None and self.metrics_path.exists():
            kept = [line for line in self.metrics_path.read_text().splitlines()
                    if line.strip() and json.loads(line)['step'] <= resume_step]
            self.metrics_path.write_text(''.join(line + '\n' for line in kept))
        elif resume_step is None and self.metrics_path.exists():
            self.metrics_path.unlink()
        self._metrics = open(self.metrics_path, 'a')
        self.writer = None
        self.tensorboard_status = 'disabled (train.tensorboard: false)'
        if tensorboard:
            writer_class = tensorboard_writer_class()
            if writer_class is None:
                self.tensorboard_status = ('tensorboard is not installed: scalars in '
                                           'metrics.jsonl, panels as PNG in images/')
                warnings.warn(f'tcsfm train: {self.tensorboard_status} '
                              '(pip install tensorboard)')
            else:
                self.writer = writer_class(str(self.out / 'tensorboard'),
                                           purge_step=resume_step + 1 if resume_step else None)
                self.tensorboard_status = f'writing {self.out / "tensorboard"}'

    def scalars(self, step: int, split: str, values: Dict[str, float]) -> None:
        """Log ``values`` (name -> number) at ``step`` under ``split``."""
        record = {'step': int(step), 'split': split}
        record.update({k: float(v) for k, v in values.items()})
        self._metrics.write(json.dumps(record) + '\n')
        self._metrics.flush()
        if self.writer is not None:
            for name, value in values.items():
                self.writer.add_scalar(f'{split}/{name}', float(value), step)

    def panel(self, step: int, image: np.ndarray, name: str = 'train/panel') -> None:
        """Log an ``H x W x 3`` uint8 RGB panel."""
        if self.writer is not None:
            self.writer.add_image(name, image, step, dataformats='HWC')
        else:
            folder = self.out / 'images'
            folder.mkdir(exist_ok=True)
            cv2.imwrite(str(folder / f'{name.replace("/", "_")}_{step:07d}.png'),
                        image[:, :, ::-1])

    def close(self) -> None:
        """Flush and close the files."""
        self._metrics.close()
        if self.writer is not None:
            self.writer.close()


def _colour_map(values: np.ndarray, colormap: int = cv2.COLORMAP_MAGMA) -> np.ndarray:
    low, high = float(values.min()), float(values.max())
    scaled = (255 * (values - low) / max(high - low, 1e-9)).astype(np.uint8)
    return cv2.applyColorMap(scaled, colormap)[:, :, ::-1]


def _rgb(image: torch.Tensor) -> np.ndarray:
    return (image.clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)


def _gray(mask: torch.Tensor) -> np.ndarray:
    value = (mask[0].clamp(0, 1).cpu().numpy() * 255).astype(np.uint8)
    return np.repeat(value[:, :, None], 3, axis=2)


@torch.no_grad()
def training_panel(target: torch.Tensor, source: torch.Tensor, depth: torch.Tensor,
                   source_depth: Optional[torch.Tensor], xi: torch.Tensor, k: torch.Tensor,
                   model: ModelConfig, loss: LossConfig) -> np.ndarray:
    """Return a panel of the first sample: a 3 x 2 grid (RGB uint8).

    Rows: target | inverse depth (magma); source warped into the target | valid-pixel mask;
    identity automask (white: the reprojection beats the unwarped source) | self-discovered
    mask (white: geometrically consistent; all white without a source depth).

    Args:
        target: ``[B,3,H,W]`` target loss image.
        source: ``[B,3,H,W]`` source loss image.
        depth: ``[B,1,H,W]`` target depth (model unit).
        source_depth: ``[B,1,H,W]`` source depth, or None.
        xi: ``[B,6]`` forward estimate ``~ log(target_T_source)``.
        k: ``[B,3,3]``.
        model: the model config the objective used.
        loss: the loss config the objective used.

    """
    target, source, depth, xi, k = target[:1], source[:1], depth[:1].float(), xi[:1], k[:1]
    convention = WarpConvention(model.warp_convention.value)
    warp = inverse_warp(source, depth, source_T_target_from_vector(xi, model.parameterisation),
                        k, convention)
    error = losses.photometric_error(target, warp.image, loss.l1_weight, loss.ssim_weight)
    identity = losses.photometric_error(target, source, loss.l1_weight, loss.ssim_weight)
    automask = (error < identity).float() * warp.valid
    if source_depth is not None:
        sampled = sample(source_depth[:1].float(), warp.grid, convention)
        consistency = losses.self_discovered_mask(
            losses.geometric_consistency(warp.projected_depth, sampled.clamp_min(1e-6)))
        consistency = consistency * warp.valid
    else:
        consistency = torch.ones_like(automask)
    rows = [np.concatenate([_rgb(target[0]), _colour_map(1.0 / depth[0, 0].cpu().numpy())], 1),
            np.concatenate([_rgb(warp.image[0]), _gray(warp.valid[0])], 1),
            np.concatenate([_gray(automask[0]), _gray(consistency[0])], 1)]
    return np.ascontiguousarray(np.concatenate(rows, 0))
