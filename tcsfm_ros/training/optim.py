"""The paper's optimiser: Adam, separate depth / egomotion learning rates, step halvings."""

import math

import torch
from torch import nn

from tcsfm_ros.training.config import TrainSettings

DEPTH_GROUP, EGOMOTION_GROUP = 0, 1


def build_optimiser(depth_network: nn.Module, egomotion_network: nn.Module,
                    settings: TrainSettings) -> torch.optim.Adam:
    """Return Adam with two parameter groups: depth (``depth_lr``), egomotion (``egomotion_lr``).

    Each group remembers its base rate as ``'base_lr'``; :func:`set_learning_rates` scales it.
    """
    optimiser = torch.optim.Adam([
        {'params': list(depth_network.parameters()), 'lr': settings.depth_lr,
         'base_lr': settings.depth_lr, 'name': 'depth'},
        {'params': list(egomotion_network.parameters()), 'lr': settings.egomotion_lr,
         'base_lr': settings.egomotion_lr, 'name': 'egomotion'}],
        betas=settings.betas)
    return optimiser


def learning_rate_factor(step: int, total_steps: int, halvings: int) -> float:
    """Return the multiplier of the base learning rates at 0-based ``step`` of ``total_steps``.

    The run is cut into ``halvings + 1`` equal phases; phase ``p`` uses ``0.5 ** p`` (so with
    the paper's 4 halvings the last fifth of the run uses 1/16 of the base rates).
    """
    if halvings <= 0 or total_steps <= 0:
        return 1.0
    phase = min(halvings, int(math.floor(step * (halvings + 1) / total_steps)))
    return 0.5 ** phase


def set_learning_rates(optimiser: torch.optim.Optimizer, step: int, total_steps: int,
                       halvings: int) -> float:
    """Set every group's rate to ``base_lr * factor`` for ``step``; return the factor."""
    factor = learning_rate_factor(step, total_steps, halvings)
    for group in optimiser.param_groups:
        group['lr'] = group['base_lr'] * factor
    return factor
