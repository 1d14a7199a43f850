"""Argument types shared by the ``tcsfm`` subcommands."""

import argparse


def positive_int(text: str) -> int:
    """Parse a positive integer argument (argparse ``type=``)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be a positive integer, got {text}')
    return value
