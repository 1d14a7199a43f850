"""Entry point of the ``tcsfm`` command."""

import argparse

from tcsfm_ros import __version__


def build_parser():
    """Build the argument parser of ``tcsfm``."""
    parser = argparse.ArgumentParser(
        prog='tcsfm',
        description='Tightly-coupled self-supervised structure from motion: tools around the '
                    'visual-odometry node.')
    parser.add_argument('--version', action='version', version='%(prog)s ' + __version__)
    return parser


def main(argv=None):
    """Run ``tcsfm`` with ``argv`` (the process arguments when None) and return its status."""
    parser = build_parser()
    parser.parse_args(argv)
    parser.print_help()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
