"""``tcsfm replay BAG --out DIR``: the node's pipeline over a bag, without DDS, plus evaluation.

A front end: the options become one :class:`tcsfm_ros.replay.ReplaySettings`. See
:mod:`tcsfm_ros.replay` for what is written and the frame conventions.
"""

from pathlib import Path
import sys

from tcsfm_ros.cli.arguments import add_overrides_option, size_torch_pools


def _run(args) -> int:
    from tcsfm_ros.core.checkpoint import CheckpointError
    from tcsfm_ros.core.config import ConfigError
    from tcsfm_ros.core.platforms import platform_overrides
    from tcsfm_ros.data.bags import BagError
    from tcsfm_ros.replay import parse_overrides, replay, ReplayError, ReplaySettings
    try:
        # --platform under --set: a key the user names wins over the preset.
        overrides = dict(platform_overrides(args.platform), **parse_overrides(args.set))
        size_torch_pools(overrides)
        settings = ReplaySettings(
            image_topic=args.image_topic, info_topic=args.info_topic, gt_poses=args.gt,
            gt_topic=args.gt_topic, gt_parent=args.gt_parent, gt_child=args.gt_child,
            gt_frame=args.gt_frame, gt_auto=not args.no_auto_gt, model=args.model,
            preset=args.preset, overrides=overrides, device=args.device,
            progress=not args.quiet, path_max_length=args.path_max_length,
            preview_every=args.preview_every, video=not args.no_video, storage=args.storage,
            overwrite=args.overwrite, max_frames=args.max_frames)
        out = args.out or str(Path('out') / 'replay' / (Path(args.bag).stem or 'bag'))
        result = replay(args.bag, out, settings)
    except (BagError, CheckpointError, ConfigError, ReplayError, OSError) as error:
        print(f'tcsfm replay: {error}', file=sys.stderr)
        return 2
    metrics = result.metrics
    print(f'{metrics["tracked"]}/{metrics["frames"]} frames tracked, '
          f'{len(metrics["gaps"])} gap(s); wrote {result.out / "report.md"}')
    if 'ate_m' in metrics:
        ate = metrics['ate_m']
        print('ATE raw {} m, Sim3-aligned {} m'.format(ate.get('raw'), ate.get('sim3')))
    return 0


def add_parser(subparsers):
    """Register ``replay``."""
    parser = subparsers.add_parser(
        'replay', help='run a ROS 1/2 bag through the tracker (no DDS) and evaluate it',
        description='Process every image of a bag exactly as vo_node does; write '
                    'trajectories (KITTI, TUM), an output bag (/odom, /path, /depth/image, '
                    '/depth/camera_info, /tf), depth previews, a trajectory plot, report.md '
                    'and metrics.json to --out.')
    parser.add_argument('bag', help='ROS 1 .bag, rosbag2 folder, or .mcap/.db3 file')
    parser.add_argument('--out', help='output folder (default: out/replay/<bag name>)')
    parser.add_argument('--image-topic', help='Image/CompressedImage topic (default: the only '
                        'one)')
    parser.add_argument('--info-topic', help='CameraInfo topic (default: next to the image)')
    truth = parser.add_mutually_exclusive_group()
    truth.add_argument('--gt', help='KITTI poses file, one row per image message')
    truth.add_argument('--gt-topic', help='PoseStamped/Odometry/TransformStamped (or TF with '
                       '--gt-parent/--gt-child) topic in the bag (default: the only '
                       'such topic of the bag, when it has exactly one; the report names it)')
    truth.add_argument('--no-auto-gt', action='store_true',
                       help="do not evaluate against the bag's only pose topic by default")
    parser.add_argument('--gt-parent', help='TF ground truth: parent frame')
    parser.add_argument('--gt-child', help='TF ground truth: child frame')
    parser.add_argument('--gt-frame', choices=('camera', 'base'), default='camera',
                        help='the ground truth is the pose of the camera optical frame '
                        '(default, KITTI) or of the base')
    parser.add_argument('--model', help='checkpoint (default: the shipped models/*.pt, when '
                        'one exists)')
    parser.add_argument('--preset', help="config preset for the authors' best_model.pt "
                        '(authors_kitti)')
    parser.add_argument('--platform', default='', help='platform preset: car | ground_robot | '
                        'handheld (the geometric stage, step source and motion prior; '
                        'tcsfm_ros/core/platforms.py); --set keys win over it')
    parser.add_argument('--device', default='auto', help='auto | cpu | cuda | cuda:N')
    add_overrides_option(parser, 'config overrides, e.g. egomotion.iterations=1 scale.mode=fixed '
                         'inference.threads=2')
    parser.add_argument('--path-max-length', type=int, default=1000,
                        help='poses kept in /path (the node default 1000)')
    parser.add_argument('--preview-every', type=int, default=5,
                        help='depth PNG every N tracked frames (0: none; default 5)')
    parser.add_argument('--no-video', action='store_true', help='do not write depth.mp4')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace earlier replay outputs in --out')
    parser.add_argument('--max-frames', type=int, default=0, metavar='N',
                        help='stop after N image messages (all outputs are written for them; '
                        'default: the whole topic)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    parser.set_defaults(handler=_run)
    return parser
