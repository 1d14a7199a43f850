"""Decode ROS ``sensor_msgs`` images to numpy arrays without cv_bridge.

Works on any object with the fields of ``sensor_msgs/msg/Image`` (``height``, ``width``,
``encoding``, ``is_bigendian``, ``step``, ``data``) or ``sensor_msgs/msg/CompressedImage``
(``format``, ``data``): rosbags messages, rclpy messages or a plain namespace.

Decoded images are one of three kinds, named by the returned encoding:

* ``'rgb8'``: ``HxWx3`` uint8, channels red, green, blue (colour sources: ``rgb8``, ``bgr8``,
  ``rgba8``, ``bgra8`` (alpha dropped), 8-bit Bayer (demosaiced with OpenCV), ``yuv422``
  (UYVY) and ``yuv422_yuy2`` (YUYV), colour JPEG/PNG);
* ``'mono8'``: ``HxW`` uint8 (``mono8``, ``8UC1``, grey JPEG/PNG);
* ``'mono16'``: ``HxW`` uint16 in native byte order (``mono16``, ``16UC1``, 16-bit grey PNG);
  big-endian data (``is_bigendian`` set) is byte-swapped.

Anything else (float images such as ``32FC1``, 16-bit Bayer, ambiguous ``8UC3``, compressed
depth) is refused with a ``ValueError`` that names the encoding.
"""

from typing import Tuple, Union

import cv2
import numpy as np

# encoding -> (bytes per pixel, channels, decoded kind)
_RAW_ENCODINGS = {
    'mono8': (1, 1, 'mono8'),
    '8UC1': (1, 1, 'mono8'),
    'mono16': (2, 1, 'mono16'),
    '16UC1': (2, 1, 'mono16'),
    'rgb8': (3, 3, 'rgb8'),
    'bgr8': (3, 3, 'rgb8'),
    'rgba8': (4, 4, 'rgb8'),
    'bgra8': (4, 4, 'rgb8'),
    'yuv422': (2, 2, 'rgb8'),
    'yuv422_yuy2': (2, 2, 'rgb8'),
}

# ROS Bayer pattern (colours of the top-left 2x2 block, row-major) -> OpenCV code. OpenCV names
# a pattern by the second row's second and third pixels, hence the apparent mismatch
# (the same table as cv_bridge).
_BAYER_TO_RGB = {
    'bayer_rggb8': cv2.COLOR_BayerBG2RGB,
    'bayer_bggr8': cv2.COLOR_BayerRG2RGB,
    'bayer_gbrg8': cv2.COLOR_BayerGR2RGB,
    'bayer_grbg8': cv2.COLOR_BayerGB2RGB,
}
for _name in _BAYER_TO_RGB:
    _RAW_ENCODINGS[_name] = (1, 1, 'rgb8')

_COLOUR_CONVERSIONS = {
    'bgr8': cv2.COLOR_BGR2RGB,
    'rgba8': cv2.COLOR_RGBA2RGB,
    'bgra8': cv2.COLOR_BGRA2RGB,
    'yuv422': cv2.COLOR_YUV2RGB_UYVY,
    'yuv422_yuy2': cv2.COLOR_YUV2RGB_YUY2,
}

IMAGE_MSGTYPE = 'sensor_msgs/msg/Image'
COMPRESSED_MSGTYPE = 'sensor_msgs/msg/CompressedImage'

SUPPORTED_ENCODINGS = tuple(sorted(_RAW_ENCODINGS))


def _as_bytes(data) -> np.ndarray:
    """View message data (bytes, bytearray, memoryview, array.array, ndarray) as uint8."""
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8) if data.dtype.itemsize == 1 \
            else np.frombuffer(data.tobytes(), np.uint8)
    return np.frombuffer(memoryview(data).cast('B'), np.uint8)


def decode_raw(height: int, width: int, encoding: str, step: int, data,
               is_bigendian: bool = False) -> Tuple[np.ndarray, str]:
    """Decode the fields of a ``sensor_msgs/msg/Image``.

    Row padding is allowed (``step >= width * bytes_per_pixel``; the padding is dropped).

    Returns:
        ``(image, kind)``: a new array (never a view of ``data``) and ``'rgb8'``, ``'mono8'``
        or ``'mono16'``.

    Raises:
        ValueError: unsupported encoding, zero size, ``step`` too small, or ``data`` shorter
            than ``step * height``; the message names the encoding and the numbers.

    """
    height, width, step = int(height), int(width), int(step)
    if encoding not in _RAW_ENCODINGS:
        hint = ''
        if encoding.startswith('bayer_') and encoding.endswith('16'):
            hint = ' (16-bit Bayer is not supported; only 8-bit Bayer is demosaiced)'
        elif encoding in ('8UC3', '8UC4'):
            hint = ' (channel order is ambiguous; publish rgb8/bgr8/rgba8/bgra8)'
        raise ValueError(f'unsupported image encoding {encoding!r}{hint}; supported: '
                         f'{", ".join(SUPPORTED_ENCODINGS)}')
    bpp, channels, kind = _RAW_ENCODINGS[encoding]
    if height <= 0 or width <= 0:
        raise ValueError(f'{encoding} image has zero size ({width}x{height})')
    if encoding in ('yuv422', 'yuv422_yuy2') and width % 2:
        raise ValueError(f'{encoding} image width must be even, got {width}')
    row_bytes = width * bpp
    if step < row_bytes:
        raise ValueError(f'{encoding} image step {step} is smaller than width x bytes per pixel '
                         f'= {width} x {bpp} = {row_bytes}')
    buffer = _as_bytes(data)
    if buffer.size < step * height:
        raise ValueError(f'{encoding} image data has {buffer.size} bytes, fewer than step x '
                         f'height = {step} x {height} = {step * height}')
    rows = buffer[:step * height].reshape(height, step)[:, :row_bytes]
    if kind == 'mono16':
        dtype = np.dtype('>u2') if is_bigendian else np.dtype('<u2')
        image = np.ascontiguousarray(rows).view(dtype).reshape(height, width)
        return image.astype(np.uint16), kind
    if encoding in _BAYER_TO_RGB:
        return cv2.cvtColor(np.ascontiguousarray(rows), _BAYER_TO_RGB[encoding]), kind
    image = np.array(rows)  # a copy, even of unpadded rows (never a view of the sample)
    if channels > 1:
        image = image.reshape(height, width, channels)
    if encoding in _COLOUR_CONVERSIONS:
        image = cv2.cvtColor(image, _COLOUR_CONVERSIONS[encoding])
    return image, kind


def decode_compressed(image_format: str, data) -> Tuple[np.ndarray, str]:
    """Decode the fields of a ``sensor_msgs/msg/CompressedImage`` (PNG or JPEG via OpenCV).

    ``image_format`` is the message's ``format`` (``'jpeg'``, ``'png'``, or image_transport's
    ``'bgr8; jpeg compressed bgr8'``); the bytes themselves decide how they are decoded.

    Returns:
        ``(image, kind)`` as :func:`decode_raw`.

    Raises:
        ValueError: compressed depth, empty data or bytes OpenCV cannot decode.

    """
    if 'compresseddepth' in image_format.lower():
        raise ValueError(f'unsupported compressed image format {image_format!r} '
                         '(compressedDepth is not decoded)')
    buffer = _as_bytes(data)
    if buffer.size == 0:
        raise ValueError(f'compressed image ({image_format!r}) has no data')
    image = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f'compressed image ({image_format!r}, {buffer.size} bytes) could not '
                         'be decoded as PNG or JPEG')
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        if image.dtype == np.uint8:
            return image, 'mono8'
        if image.dtype == np.uint16:
            return image, 'mono16'
    elif image.dtype == np.uint8 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2RGB if image.shape[2] == 3 else cv2.COLOR_BGRA2RGB
        return cv2.cvtColor(image, code), 'rgb8'
    raise ValueError(f'compressed image ({image_format!r}) decoded to an unsupported '
                     f'{image.dtype} array of shape {image.shape}')


def decode_image(msgtype: str, msg) -> Tuple[np.ndarray, str]:
    """Decode an Image or CompressedImage message.

    Args:
        msgtype: ``'sensor_msgs/msg/Image'`` or ``'sensor_msgs/msg/CompressedImage'`` (ROS 1
            names such as ``'sensor_msgs/Image'`` are accepted too).
        msg: the message object.

    Returns:
        ``(image, kind)``: ``HxWx3`` uint8 RGB (``'rgb8'``), ``HxW`` uint8 (``'mono8'``) or
        ``HxW`` uint16 (``'mono16'``).

    Raises:
        ValueError: naming the encoding problem (see :func:`decode_raw`).

    """
    name = msgtype.replace('/msg/', '/')
    if name == 'sensor_msgs/Image':
        return decode_raw(msg.height, msg.width, msg.encoding, msg.step, msg.data,
                          bool(msg.is_bigendian))
    if name == 'sensor_msgs/CompressedImage':
        return decode_compressed(msg.format, msg.data)
    raise ValueError(f'{msgtype!r} is not an image message type')


def mono16_to_mono8(image: np.ndarray) -> np.ndarray:
    """Return the high byte of a 16-bit grey image: ``uint16 [H, W]`` -> ``uint8 [H, W]``.

    Full scale 65535 maps to 255 (``>> 8``); a camera using only the low bits comes out dark.
    The one mono16 -> mono8 conversion of the package. Any shape is accepted and kept.
    """
    return (np.asarray(image) >> 8).astype(np.uint8)


def to_rgb(image: Union[np.ndarray, object]) -> np.ndarray:
    """Return an ``HxWx3`` uint8 RGB image for the network.

    Accepts a decoded array or anything with an ``image`` attribute (a ``CameraFrame``).
    ``mono8`` is replicated to three channels; ``mono16`` keeps its high byte
    (:func:`mono16_to_mono8`) and is then replicated; RGB is returned as is (not copied).
    """
    array = image.image if hasattr(image, 'image') else image
    array = np.asarray(array)
    if array.ndim == 3 and array.shape[2] == 3 and array.dtype == np.uint8:
        return array
    if array.ndim == 2 and array.dtype == np.uint8:
        return np.repeat(array[:, :, None], 3, axis=2)
    if array.ndim == 2 and array.dtype == np.uint16:
        return np.repeat(mono16_to_mono8(array)[:, :, None], 3, axis=2)
    raise ValueError(f'to_rgb expects HxWx3 uint8, HxW uint8 or HxW uint16, got {array.dtype} '
                     f'{array.shape}')
