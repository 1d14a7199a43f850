"""Entry point of the ``tcsfm`` command."""

import argparse
import sys

from tcsfm_ros import __version__
from tcsfm_ros.cli import (bench, convert, demo, eval as eval_command, experiment, export,
                           overfit, play, replay, synth, train)
from tcsfm_ros.core.threads import prefer_passive_waiting


def build_parser():
    """Build the argument parser of ``tcsfm``."""
    parser = argparse.ArgumentParser(
        prog='tcsfm',
        description='Tightly-coupled self-supervised structure from motion: tools around the '
                    'visual-odometry node.')
    parser.add_argument('--version', action='version', version='%(prog)s ' + __version__)
    commands = parser.add_subparsers(dest='command')
    for module in (demo, overfit, synth, convert, train, export, replay, play, eval_command,
                   experiment, bench):
        module.add_parser(commands)
    return parser


def main(argv=None):
    """Run ``tcsfm`` with ``argv`` (the process arguments when None) and return its status.

    First of all, before a subcommand loads torch: OpenMP's pools sleep instead of spinning
    against other processes (:func:`~tcsfm_ros.core.threads.prefer_passive_waiting`; an
    ``OMP_WAIT_POLICY`` the user set wins).
    """
    prefer_passive_waiting()
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return args.handler(args)


if __name__ == '__main__':
    sys.exit(main())
