"""``tcsfm bench``: latency, throughput, node overhead and accuracy, written to ``benchmarks/``.

The protocol is :mod:`tcsfm_ros.bench`; this is its command line. Examples::

    tcsfm bench --data DATA_DIR                    # every section; DATA_DIR/kitti_odometry
    tcsfm bench --sections speed --device cuda     # what benchmarks/gpu.sh runs
    tcsfm bench --quick --data DATA_DIR --out /tmp/bench

``--data`` is the test-data folder that holds ``kitti_odometry/`` (the real KITTI excerpts)
and ``bags/kitti06_0-50``; the ``accuracy`` section needs it, ``contention`` replays the bag
(skipped without it), the others do not.

The processes the bench measures are started from here, where the command line and the ROS
side are known: :func:`replay_command` (one ``tcsfm replay``, the ``contention`` section) and
:func:`tcsfm_ros.ros.bench_node.run_driver` (vo_node over DDS, the ``node`` section) are
handed to :func:`tcsfm_ros.bench.run_bench`, so the bench itself knows neither.
"""

import argparse
import importlib.util
from pathlib import Path
import sys
from typing import List, Optional

from tcsfm_ros.bench import SECTIONS
from tcsfm_ros.core.threads import prefer_passive_waiting

#: Where the results go by default: ``benchmarks/`` of the checkout this package runs from.
DEFAULT_OUT = Path(__file__).resolve().parents[2] / 'benchmarks'


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``tcsfm bench`` to ``parser``."""
    parser.add_argument('--quick', action='store_true',
                        help='tiny sizes and few repetitions (a test of the machinery, not '
                             'figures to quote)')
    parser.add_argument('--sections', default=','.join(SECTIONS),
                        help=f'comma-separated subset of {",".join(SECTIONS)} (default: all)')
    parser.add_argument('--data', metavar='DIR',
                        help='test-data folder holding kitti_odometry/ (the real KITTI '
                             'excerpts; required by the accuracy section) and '
                             'bags/kitti06_0-50 (replayed by the contention section)')
    parser.add_argument('--device', default='cpu', help='cpu | cuda | cuda:N | auto')
    parser.add_argument('--threads', type=int, default=2,
                        help="the benchmark's own protocol setting: the CPU thread count every "
                             'section is measured at (torch.set_num_threads in this process, '
                             "each backend's pools, inference.threads of the replays and of "
                             'the node it starts), recorded with the results; not a config '
                             'override (the bench takes none) (default 2: this machine)')
    parser.add_argument('--model', default=None,
                        help='checkpoint for the accuracy section (default: the shipped model)')
    parser.add_argument('--out', default=str(DEFAULT_OUT),
                        help='folder for the JSON and markdown results (default: benchmarks/)')
    parser.add_argument('--name', default=None,
                        help='base name of the files (default: results, or results_quick)')
    parser.add_argument('--no-markdown', action='store_true', help='write the JSON only')


def replay_command(bag: str, out: Path, backend: str, threads: int,
                   max_frames: Optional[int]) -> List[str]:
    """Return the argv of one ``tcsfm replay`` of ``bag`` into ``out`` (the contention section).

    Quiet, no video, no automatic ground truth; ``inference.backend`` and ``inference.threads``
    set; at most ``max_frames`` frames (None: all).
    """
    command = [sys.executable, '-m', 'tcsfm_ros.cli.main', 'replay', str(bag), '--out',
               str(out), '--quiet', '--no-video', '--overwrite', '--no-auto-gt', '--set',
               f'inference.backend={backend}', f'inference.threads={threads}']
    if max_frames:
        command += ['--max-frames', str(max_frames)]
    return command


def run(args, argv) -> int:
    """Run ``tcsfm bench`` with parsed ``args`` (``argv``: its own arguments, for the record)."""
    from tcsfm_ros.bench import BenchError, BenchSettings, run_bench, write_results
    settings = BenchSettings(
        sections=tuple(s.strip() for s in args.sections.split(',') if s.strip()),
        quick=args.quick, device=args.device, threads=args.threads, model=args.model,
        data=args.data, command=' '.join(['tcsfm', 'bench'] + list(argv)))
    try:
        settings.check()
    except BenchError as error:
        print(f'tcsfm bench: {error}', file=sys.stderr)
        return 2
    node_driver = None  # the node section needs rclpy (skipped, saying so, without it)
    if importlib.util.find_spec('rclpy') is not None:
        from tcsfm_ros.ros.bench_node import run_driver as node_driver
    results = run_bench(settings, replay_command, node_driver)
    name = args.name or ('results_quick' if args.quick else 'results')
    written = write_results(results, args.out, name, markdown=not args.no_markdown)
    if not args.no_markdown:
        print(written[-1].read_text())
    print('wrote ' + ', '.join(str(p) for p in written))
    return 0


def add_parser(subparsers):
    """Register ``bench`` on the ``tcsfm`` sub-command parsers."""
    parser = subparsers.add_parser(
        'bench', help='latency, throughput, node overhead and accuracy benchmarks',
        description='Measure per-stage latency, FLOP rate against a matmul measured in the '
                    "same run, the photometric pose refinement's cost, node overhead over "
                    'ROS 2 and accuracy against baselines; write benchmarks/results.json and '
                    'results.md.')
    configure(parser)

    def handler(args):
        argv = sys.argv[2:] if len(sys.argv) > 2 and sys.argv[1] == 'bench' else []
        return run(args, argv)
    parser.set_defaults(handler=handler)
    return parser


def main(argv=None) -> int:
    """Run ``tcsfm bench`` on its own (``python -m tcsfm_ros.cli.bench``, benchmarks/gpu.sh)."""
    prefer_passive_waiting()  # before anything loads torch (OpenMP reads it once)
    parser = argparse.ArgumentParser(prog='tcsfm bench')
    configure(parser)
    argv = list(sys.argv[1:] if argv is None else argv)
    return run(parser.parse_args(argv), argv)


if __name__ == '__main__':
    sys.exit(main())
