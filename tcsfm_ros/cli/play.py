"""``tcsfm play BAG``: publish a bag onto ROS 2 with ``/clock`` (where rosbag2 is missing).

See :mod:`tcsfm_ros.ros.play`. rclpy is imported only when the command runs.
"""

import signal
import sys
import threading


def _run(args) -> int:
    try:
        from tcsfm_ros.ros.play import play, PlayError
    except ImportError as error:
        print(f'tcsfm play: needs rclpy and the message packages ({error})', file=sys.stderr)
        return 2
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        stats = play(args.bag, rate=args.rate, loop=args.loop, clock=not args.no_clock,
                     topics=args.topics or None, qos=args.qos, delay_s=args.delay,
                     wait_for_subscribers_s=args.wait_for_subscribers, stop=stop)
    except PlayError as error:
        print(f'tcsfm play: {error}', file=sys.stderr)
        return 2
    total = sum(stats.published.values())
    print(f'published {total} messages on {len(stats.published)} topics '
          f'({stats.clock_messages} /clock) in {stats.wall_s:.1f} s')
    for topic, reason in stats.skipped_topics.items():
        print(f'skipped {topic}: {reason}')
    return 0


def add_parser(subparsers):
    """Register ``play``."""
    parser = subparsers.add_parser(
        'play', help='publish a bag onto ROS 2 with /clock (like ros2 bag play --clock)',
        description='Publish every message of a ROS 1/2 bag as serialized CDR at the recorded '
                    'timing, with /clock carrying the bag time. Reliable QoS by default, so '
                    "vo_node in 'all' mode receives every frame.")
    parser.add_argument('bag', help='ROS 1 .bag, rosbag2 folder, or .mcap/.db3 file')
    parser.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1)')
    parser.add_argument('--loop', action='store_true', help='play again at the end')
    parser.add_argument('--topics', nargs='+', help='only these topics')
    parser.add_argument('--qos', choices=('reliable', 'recorded'), default='reliable',
                        help='reliable keep-all (default) or the recorded profiles')
    parser.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    parser.add_argument('--delay', type=float, default=0.0,
                        help='seconds to wait after creating the publishers')
    parser.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                        help='wait up to S seconds until every topic has a subscriber')
    parser.set_defaults(handler=_run)
    return parser
