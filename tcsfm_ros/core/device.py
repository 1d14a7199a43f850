"""Resolve a device name (``auto|cpu|cuda|cuda:N``) the same way in every tool."""

import torch


def select_device(name: str) -> torch.device:
    """Return the torch device for ``name``; ``auto`` picks CUDA when it is available.

    Raises ``ValueError`` naming the request when CUDA is asked for but not available.
    """
    if name == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    try:
        device = torch.device(name)
    except RuntimeError as error:
        raise ValueError(f'device {name!r} is not a device name (auto, cpu, cuda, cuda:N): '
                         f'{error}') from None
    if device.type == 'cuda' and not torch.cuda.is_available():
        raise ValueError(f'device {name!r} requested but CUDA is not available')
    return device
