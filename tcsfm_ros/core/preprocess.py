"""The one pre-processing of a camera image into the networks' input.

:func:`network_input` is what :class:`tcsfm_ros.core.tracker.Tracker` runs on every frame, and
what training from recordings uses, so that training and inference see the same pixels:

1. validation: ``[H,W,3]`` uint8 RGB or ``[H,W]`` / ``[H,W,1]`` mono8 (flagged ``was_mono``);
2. ``input.crop``: centre crop to the network's aspect ratio (shifting cx, cy);
3. resize to the network input with ``input.resize``: ``area`` (OpenCV ``INTER_AREA``, ours)
   or ``lanczos`` (Pillow ``LANCZOS`` on the 8-bit image, as the authors' KITTI preprocessing;
   a mono image is resized as one grey channel);
4. ``input.jpeg_quality`` > 0: a JPEG round trip through Pillow's encoder at that quality (the
   authors' KITTI frames are stored as quality-75 JPEGs before their networks see them; a mono
   image is a grey JPEG, replicated to RGB after decoding, as their loader's ``convert('RGB')``);
5. intrinsics rescaled as ``input.intrinsics_scaling`` says (``model``: plain scaling for the
   authors' warp convention, pixel-centre correct for ours).

The tensor conversion (``uint8 / 255`` in the inference dtype) is :func:`to_tensor`.
"""

import io
from typing import NamedTuple

import cv2
import numpy as np
import torch

from tcsfm_ros.core.config import Config, InputConfig, ModelConfig, WarpConventionName
from tcsfm_ros.core.geometry.camera import Intrinsics


class PreprocessError(ValueError):
    """An image or intrinsics the pre-processing cannot use; the message names the problem."""


class NetworkInput(NamedTuple):
    """Result of :func:`network_input`.

    Attributes:
        image: ``[h,w,3]`` uint8 RGB at the network's input size.
        intrinsics: :class:`Intrinsics` of ``image`` (pixels).
        was_mono: the input had one channel (replicated to three).

    """

    image: np.ndarray
    intrinsics: Intrinsics
    was_mono: bool


def plain_intrinsics_scaling(model: ModelConfig, cfg: InputConfig) -> bool:
    """Return True when K is scaled without the half-pixel shift (``input.intrinsics_scaling``)."""
    if cfg.intrinsics_scaling == 'model':
        return model.warp_convention is WarpConventionName.AUTHORS
    return cfg.intrinsics_scaling == 'plain'


def _pillow():
    try:
        from PIL import Image
    except ImportError as error:  # pillow is a dependency; a broken install says so
        raise PreprocessError(f'input.resize=lanczos / input.jpeg_quality need Pillow, which '
                              f'cannot be imported ({error}): pip install pillow') from None
    return Image


def _resize(image: np.ndarray, width: int, height: int, method: str) -> np.ndarray:
    """Resize ``[H,W]`` or ``[H,W,3]`` uint8 to ``width`` x ``height`` with ``method``."""
    if method == 'area':
        return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    pillow = _pillow()
    return np.asarray(pillow.fromarray(image).resize((width, height), pillow.LANCZOS))


def jpeg_round_trip(image: np.ndarray, quality: int) -> np.ndarray:
    """Encode ``[H,W]`` (grey) or ``[H,W,3]`` (RGB) uint8 as a JPEG with Pillow, decode it.

    Pillow's defaults otherwise (baseline, 4:2:0 chroma for colour), which is what
    ``imageio.imwrite(name.jpg)`` writes in the authors' data preparation.
    """
    pillow = _pillow()
    buffer = io.BytesIO()
    pillow.fromarray(image).save(buffer, format='JPEG', quality=int(quality))
    buffer.seek(0)
    with pillow.open(buffer) as decoded:
        return np.asarray(decoded.convert('L' if image.ndim == 2 else 'RGB'))


def network_input(image: np.ndarray, intrinsics: Intrinsics, config: Config) -> NetworkInput:
    """Pre-process one frame (see the module docstring) with ``config.model`` / ``config.input``.

    Args:
        image: ``[H,W,3]`` uint8 RGB or ``[H,W]`` / ``[H,W,1]`` uint8 mono.
        intrinsics: of ``image`` (undistorted pinhole, pixels).
        config: the tracker's config.

    Raises:
        PreprocessError: not uint8, a wrong shape, or intrinsics of another size.

    """
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise PreprocessError(f'image must be a uint8 numpy array, got '
                              f'{getattr(image, "dtype", type(image))}')
    was_mono = image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1)
    if was_mono:
        image = image.reshape(image.shape[0], image.shape[1])
    if (not was_mono and (image.ndim != 3 or image.shape[2] != 3)) \
            or image.shape[0] < 2 or image.shape[1] < 2:
        raise PreprocessError(f'image must be HxW or HxWx3 with H, W >= 2, got {image.shape}')
    height, width = image.shape[:2]
    if (intrinsics.width, intrinsics.height) != (width, height):
        raise PreprocessError(f'intrinsics are for {intrinsics.width}x{intrinsics.height} but '
                              f'the image is {width}x{height}')
    model, cfg = config.model, config.input
    if cfg.crop:
        target_aspect = model.image_width / model.image_height
        crop_w = min(width, int(round(height * target_aspect)))
        crop_h = min(height, int(round(crop_w / target_aspect)))
        left, top = (width - crop_w) // 2, (height - crop_h) // 2
        image = image[top:top + crop_h, left:left + crop_w]
        intrinsics = intrinsics.cropped(left, top, crop_w, crop_h)
    if was_mono and cfg.resize == 'area' and not cfg.jpeg_quality:
        # Replicated first, as before this module existed: identical bits for our models.
        image = np.repeat(image[:, :, None], 3, axis=2)
    resized = _resize(np.ascontiguousarray(image), model.image_width, model.image_height,
                      cfg.resize)
    if cfg.jpeg_quality:
        resized = jpeg_round_trip(resized, cfg.jpeg_quality)
    if resized.ndim == 2:
        resized = np.repeat(resized[:, :, None], 3, axis=2)
    scale = intrinsics.scaled_plain if plain_intrinsics_scaling(model, cfg) else intrinsics.scaled
    return NetworkInput(np.ascontiguousarray(resized),
                        scale(model.image_width, model.image_height), was_mono)


def to_tensor(image: np.ndarray, device, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Return ``[1,3,h,w]`` in [0,1] (``uint8 / 255``, a true division in ``dtype``), channels-last.

    Args:
        image: ``[h,w,3]`` uint8 (a :attr:`NetworkInput.image`).
        device: torch device.
        dtype: ``torch.float32`` or ``torch.float64``.

    """
    tensor = torch.from_numpy(np.ascontiguousarray(image)).to(device)
    tensor = tensor.permute(2, 0, 1)[None].to(dtype) / 255.0
    return tensor.contiguous(memory_format=torch.channels_last)
