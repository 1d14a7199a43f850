"""Training augmentation: horizontal flip (geometry-consistent) and colour jitter.

The flip mirrors everything the loss uses: the images, the ground-truth depth and the
intrinsics (``cx -> W - 1 - cx`` in pixel-centre coordinates, as
:meth:`Intrinsics.flipped_horizontally`), so a point ``(x, y, z)`` seen at column ``u`` is
seen mirrored, ``(-x, y, z)``, at column ``W - 1 - u`` of the flipped image. Colour jitter is
applied to a *copy* that only the networks see; the loss compares the original (possibly
flipped) images (DESIGN.md §1).

Every random draw comes from a ``torch.Generator`` the caller seeds, so a run is reproducible
and a resumed run draws what the uninterrupted run drew.
"""

from typing import NamedTuple, Optional

import torch

# RGB <-> YIQ; a hue shift is a rotation of the (I, Q) chroma plane.
_RGB_TO_YIQ = torch.tensor([[0.299, 0.587, 0.114],
                            [0.596, -0.274, -0.322],
                            [0.211, -0.523, 0.312]])
_YIQ_TO_RGB = torch.linalg.inv(_RGB_TO_YIQ)
_GRAY = torch.tensor([0.299, 0.587, 0.114])


class Augmented(NamedTuple):
    """An augmented batch.

    Attributes:
        images: ``[B,T,3,H,W]`` what the loss sees (flipped where drawn).
        network_images: ``[B,T,3,H,W]`` what the networks see (also jittered where drawn).
        intrinsics: ``[B,3,3]`` matching ``images``.
        depth: ``[B,1,H,W]`` ground truth matching ``images``, or None.
        flipped: ``[B]`` bool.
        jittered: ``[B]`` bool.
        poses: ``[B,T,4,4]`` ``world_T_camera`` matching ``images`` (mirrored where flipped),
            or None.

    """

    images: torch.Tensor
    network_images: torch.Tensor
    intrinsics: torch.Tensor
    depth: Optional[torch.Tensor]
    flipped: torch.Tensor
    jittered: torch.Tensor
    poses: Optional[torch.Tensor] = None


def flip_intrinsics(k: torch.Tensor, width: int) -> torch.Tensor:
    """Return ``[...,3,3]`` intrinsics of horizontally flipped images: ``cx -> W - 1 - cx``."""
    out = k.clone()
    out[..., 0, 2] = (width - 1) - k[..., 0, 2]
    return out


def mirror_poses(poses: torch.Tensor) -> torch.Tensor:
    """Return camera poses ``[...,4,4]`` of the mirrored world seen in flipped images.

    Flipping the image mirrors camera x; conjugating every pose by ``M = diag(-1, 1, 1, 1)``
    mirrors the world the same way, so relative motions become ``M T M`` (x translation and the
    rotations about y and z change sign).
    """
    mirror = torch.diag(poses.new_tensor([-1.0, 1.0, 1.0, 1.0]))
    return mirror @ poses @ mirror


def horizontal_flip(images: torch.Tensor, k: torch.Tensor, depth: Optional[torch.Tensor],
                    mask: torch.Tensor):
    """Flip the samples of a batch where ``mask`` ``[B]`` is true.

    Args:
        images: ``[B,...,H,W]`` (any number of middle dims, e.g. ``[B,T,3,H,W]``).
        k: ``[B,3,3]`` intrinsics of ``images``.
        depth: ``[B,1,H,W]`` or None.
        mask: ``[B]`` bool.

    Returns:
        ``(images, k, depth)`` with the selected samples mirrored.

    """
    width = images.shape[-1]
    view = (-1,) + (1,) * (images.dim() - 1)
    images = torch.where(mask.view(view), images.flip(-1), images)
    k = torch.where(mask.view(-1, 1, 1), flip_intrinsics(k, width), k)
    if depth is not None:
        depth = torch.where(mask.view((-1,) + (1,) * (depth.dim() - 1)), depth.flip(-1), depth)
    return images, k, depth


def colour_jitter(images: torch.Tensor, brightness: torch.Tensor, contrast: torch.Tensor,
                  saturation: torch.Tensor, hue: torch.Tensor) -> torch.Tensor:
    """Apply brightness, contrast, saturation and hue changes, in that order, then clamp.

    Args:
        images: ``[B,T,3,H,W]`` RGB in [0, 1]; all frames of a window get the same change.
        brightness: ``[B]`` factors (1 = unchanged) scaling the colour.
        contrast: ``[B]`` factors blending with the mean gray of each frame.
        saturation: ``[B]`` factors blending with each pixel's gray.
        hue: ``[B]`` shift in turns (0 = unchanged; +-0.5 = opposite hue), a rotation of the
            YIQ chroma plane.

    """
    shape = (-1, 1, 1, 1, 1)
    out = (images * brightness.view(shape)).clamp(0, 1)
    gray = torch.einsum('btchw,c->bthw', out, _GRAY.to(out)).unsqueeze(2)
    mean = gray.mean(dim=(-1, -2, -3), keepdim=True)
    out = (mean + contrast.view(shape) * (out - mean)).clamp(0, 1)
    gray = torch.einsum('btchw,c->bthw', out, _GRAY.to(out)).unsqueeze(2)
    out = (gray + saturation.view(shape) * (out - gray)).clamp(0, 1)
    angle = 2 * torch.pi * hue
    cos, sin = torch.cos(angle), torch.sin(angle)
    rotation = torch.zeros(hue.shape[0], 3, 3, dtype=out.dtype, device=out.device)
    rotation[:, 0, 0] = 1
    rotation[:, 1, 1], rotation[:, 1, 2] = cos, -sin
    rotation[:, 2, 1], rotation[:, 2, 2] = sin, cos
    matrix = _YIQ_TO_RGB.to(out) @ rotation @ _RGB_TO_YIQ.to(out)  # [B,3,3]
    out = torch.einsum('bij,btjhw->btihw', matrix, out)
    return out.clamp(0, 1)


def augment(images: torch.Tensor, k: torch.Tensor, depth: Optional[torch.Tensor],
            generator: torch.Generator, flip_probability: float = 0.5,
            jitter_probability: float = 0.5, brightness: float = 0.2, contrast: float = 0.2,
            saturation: float = 0.2, hue: float = 0.1,
            poses: Optional[torch.Tensor] = None) -> Augmented:
    """Draw and apply a flip and a colour jitter per window of ``images`` ``[B,T,3,H,W]``.

    ``poses`` (``[B,T,4,4]`` ``world_T_camera``, optional) are mirrored with the flipped
    samples (:func:`mirror_poses`).

    The draws are made on the CPU from ``generator`` in a fixed order (flip, jitter, the four
    factors), whatever the device of the tensors.
    """
    batch = images.shape[0]
    device = images.device
    flipped = torch.rand(batch, generator=generator) < flip_probability
    jittered = torch.rand(batch, generator=generator) < jitter_probability

    def factor(amount: float) -> torch.Tensor:
        drawn = 1.0 + amount * (2 * torch.rand(batch, generator=generator) - 1)
        return torch.where(jittered, drawn, torch.ones(batch))

    b, c, s = factor(brightness), factor(contrast), factor(saturation)
    h = torch.where(jittered, hue * (2 * torch.rand(batch, generator=generator) - 1),
                    torch.zeros(batch))
    flipped_d = flipped.to(device)
    images, k, depth = horizontal_flip(images, k, depth, flipped_d)
    if poses is not None:
        poses = torch.where(flipped_d.view(-1, 1, 1, 1), mirror_poses(poses), poses)
    network_images = images
    if bool(jittered.any()):
        jittered_images = colour_jitter(images, b.to(images), c.to(images), s.to(images),
                                        h.to(images))
        network_images = torch.where(jittered.to(device).view(-1, 1, 1, 1, 1), jittered_images,
                                     images)
    return Augmented(images, network_images, k, depth, flipped_d, jittered.to(device), poses)
