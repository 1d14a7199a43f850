"""Print how fast the synthetic world renders (frames/s), by default at 192 x 640 on 2 threads.

Usage: ``python benchmarks/synth_speed.py [--width 640 --height 192 --threads 2 --frames 40
--seed 0 --moving-objects 2]``. Renders ``--frames`` consecutive frames of one sequence after a
warm-up frame and reports the mean rate and the rate of the fastest half of the frames (a
shared machine slows some frames down).
"""

import argparse
import time

import torch

from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence


def main(argv=None) -> int:
    """Run the benchmark and print the rates."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--width', type=int, default=640)
    parser.add_argument('--height', type=int, default=192)
    parser.add_argument('--threads', type=int, default=2)
    parser.add_argument('--frames', type=int, default=40)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--moving-objects', type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    config = SyntheticConfig(frames=args.frames + 1, width=args.width, height=args.height,
                             moving_objects=args.moving_objects)
    start = time.perf_counter()
    sequence = SyntheticSequence(args.seed, config)
    build = time.perf_counter() - start
    sequence.render(0)
    times = []
    for index in range(1, args.frames + 1):
        start = time.perf_counter()
        sequence.render(index)
        times.append(time.perf_counter() - start)
    times.sort()
    fastest = times[:max(1, len(times) // 2)]
    print(f'{args.height}x{args.width}, {args.threads} threads, {args.frames} frames '
          f'(town built in {build:.2f} s): {len(times) / sum(times):.1f} frames/s mean, '
          f'{len(fastest) / sum(fastest):.1f} frames/s over the fastest half')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
