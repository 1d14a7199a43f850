"""Argument types shared by the ``tcsfm`` subcommands."""

import argparse


def positive_int(text: str) -> int:
    """Parse a positive integer argument (argparse ``type=``)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be a positive integer, got {text}')
    return value


def size_torch_pools(overrides) -> None:
    """Size torch's thread pools once, at the command's start, where ``--set`` names them.

    ``overrides``: the command's parsed ``--set`` (``{'inference.threads': 2, ...}``). A
    non-zero ``inference.threads`` (and ``inference.inter_op_threads``) sizes torch's
    intra-op and inter-op pools and OpenCV's (:func:`~tcsfm_ros.core.threads.apply_torch_threads`),
    as ``vo_node`` does from its parameters; absent or 0, torch's own choice stands. A tracker
    never changes them. Raises ``ConfigError`` for a value ``inference`` refuses.
    """
    threads = overrides.get('inference.threads', 0)
    if not threads:
        return
    from tcsfm_ros.core.config import InferenceConfig
    from tcsfm_ros.core.threads import apply_torch_threads, ThreadSettings
    inference = InferenceConfig(threads=threads, inter_op_threads=overrides.get(
        'inference.inter_op_threads', InferenceConfig.inter_op_threads))
    apply_torch_threads(ThreadSettings.resolve(inference.threads, inference.inter_op_threads))
