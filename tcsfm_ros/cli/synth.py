"""``tcsfm synth``: render a procedural driving sequence to the KITTI odometry layout or a bag."""

import argparse
from pathlib import Path
import time

from tcsfm_ros.cli.arguments import positive_int


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``synth`` subcommand on ``subparsers`` (an argparse subparsers action)."""
    parser = subparsers.add_parser(
        'synth', help='render a procedural driving sequence with exact depth and poses',
        description='Render a drive through a procedural town (deterministic per seed) with a '
                    'KITTI-like camera (1.65 m high, 10 Hz), exact depth and poses. kitti: '
                    'OUT/sequences/NN/{image_2,depth_2,calib.txt,times.txt} and '
                    'OUT/poses/NN.txt (depth PNGs uint16, metres x 256, 0 = invalid). bag: a '
                    'rosbag2 folder OUT with images, camera info, ground truth and /clock.')
    parser.add_argument('--out', required=True, help='output folder (kitti: the dataset root; '
                        'bag: the bag folder to create)')
    parser.add_argument('--seed', type=int, default=0, help='town and drive seed (default 0)')
    parser.add_argument('--frames', type=positive_int, default=200,
                        help='number of frames (default 200)')
    parser.add_argument('--sequence', type=int, default=0, help='KITTI sequence number NN '
                        '(default 0)')
    parser.add_argument('--width', type=positive_int, default=640,
                        help='image width (default 640)')
    parser.add_argument('--height', type=positive_int, default=192,
                        help='image height (default 192)')
    parser.add_argument('--moving-objects', action='store_true',
                        help='add independently moving cars (2)')
    parser.add_argument('--format', choices=('kitti', 'bag'), default='kitti',
                        help='output format (default kitti)')
    parser.add_argument('--heldout', nargs='?', const='', metavar='FILE',
                        help='render the frozen held-out set of FILE (default '
                             'config/heldout_synthetic.yaml) into OUT in the KITTI layout, one '
                             'sequence per seed, as tcsfm eval --heldout-root reads it; seeds, '
                             'frames, size and moving objects then come from the file. Routes '
                             'already completely rendered with the same config hash are '
                             'kept')
    parser.set_defaults(handler=run)
    return parser


def run(args) -> int:
    """Render the sequence ``args`` describe and return the exit code."""
    from tqdm import tqdm

    from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence, write_kitti_odometry

    if args.heldout is not None:
        return _render_heldout(args)
    if args.sequence < 0 or args.sequence > 99:
        print('tcsfm synth: --sequence must be between 0 and 99')
        return 2
    if args.format == 'bag':
        try:
            from tcsfm_ros.data.bags import write_bag  # noqa: F401
        except ImportError:
            print('tcsfm synth: bag output needs tcsfm_ros.data.bags (not available yet)')
            return 2
    config = SyntheticConfig(frames=args.frames, width=args.width, height=args.height,
                             moving_objects=2 if args.moving_objects else 0)
    sequence = SyntheticSequence(args.seed, config)
    out = Path(args.out)
    start = time.perf_counter()
    with tqdm(total=args.frames, unit='frame', desc='synth') as bar:
        def progress(frame):
            bar.update(1)
            bar.set_postfix(fps=f'{bar.n / (time.perf_counter() - start):.1f}')

        if args.format == 'kitti':
            folder = write_kitti_odometry(sequence, out, args.sequence, progress=progress)
        else:
            from tcsfm_ros.data.synthetic.bag import write_synthetic_bag
            if out.exists():
                print(f'tcsfm synth: {out} exists; bag output creates a new folder')
                return 2
            write_synthetic_bag(sequence, out, progress=progress)
            folder = out
    seconds = time.perf_counter() - start
    print(f'wrote {args.frames} frames ({args.height}x{args.width}, seed {args.seed}) to '
          f'{folder} in {seconds:.1f} s ({args.frames / seconds:.1f} frames/s)')
    return 0


def _render_heldout(args) -> int:
    """Render the held-out set ``args.heldout`` names into ``args.out``; return the exit code."""
    from tqdm import tqdm

    from tcsfm_ros.evaluation.heldout import load_heldout, render_heldout

    if args.format != 'kitti':
        print('tcsfm synth: --heldout writes the KITTI layout only (drop --format bag)')
        return 2
    try:
        heldout = load_heldout(args.heldout or None)
    except (OSError, ValueError) as error:
        print(f'tcsfm synth: cannot read the held-out set: {error}')
        return 2
    start = time.perf_counter()
    total = sum(heldout.route_frames(seed) for seed in heldout.seeds)
    with tqdm(total=total, unit='frame', desc='heldout') as bar:
        folders = render_heldout(heldout, args.out, progress=lambda frame: bar.update(1))
    seconds = time.perf_counter() - start
    print(f'held-out set {heldout.config_hash()[:12]}: seeds '
          f'{", ".join(str(seed) for seed in heldout.seeds)} ({total} frames, '
          f'{heldout.height}x{heldout.width}) in {Path(args.out) / "sequences"} '
          f'({seconds:.1f} s; {len(folders)} routes)')
    return 0
