"""``tcsfm convert``: datasets on disk to ROS 2 bags (Image + CameraInfo + ground truth + /clock).

Topics: ``/camera/image_raw`` (rgb8, mono8 for grey cameras), ``/camera/camera_info``,
``/ground_truth/pose`` (PoseStamped of the optical frame ``camera_optical_frame`` in ``world``)
and ``/clock``.
"""

import sys


def _source(args):
    if args.dataset == 'kitti-odometry':
        from tcsfm_ros.data.kitti import KittiOdometrySequence
        return KittiOdometrySequence(args.root, args.sequence, camera=args.camera)
    if args.dataset == 'kitti-raw':
        from tcsfm_ros.data.kitti import KittiRawDrive
        return KittiRawDrive(args.drive, camera=args.camera, depth=None)
    if args.dataset == 'robotcar':
        from tcsfm_ros.data.robotcar import RobotCarSequence
        return RobotCarSequence(args.folder, args.models, ins_csv=args.ins, vo_csv=args.vo,
                                extrinsics_dir=args.extrinsics)
    from tcsfm_ros.data.folder import ImageFolder
    return ImageFolder(args.folder, args.intrinsics, timestamps_file=args.timestamps,
                       timestamp_unit=args.timestamp_unit, fps=args.fps,
                       poses_file=args.poses)


def _run(args) -> int:
    from tqdm import tqdm

    from tcsfm_ros.data.convert import source_to_bag
    try:
        source = _source(args)
    except (FileNotFoundError, ValueError) as error:
        print(f'tcsfm convert {args.dataset}: {error}', file=sys.stderr)
        return 2
    with tqdm(total=len(source), unit='frame', desc=f'{args.dataset} -> {args.out}') as bar:
        count = source_to_bag(source, args.out, storage=args.storage,
                              progress=lambda _: bar.update(1))
    print(f'wrote {count} frames to {args.out}')
    return 0


def add_parser(subparsers):
    """Register ``convert`` and its four dataset kinds."""
    parser = subparsers.add_parser('convert', help='convert a dataset to a ROS 2 bag')
    kinds = parser.add_subparsers(dest='dataset', required=True)

    def common(sub):
        sub.add_argument('--out', required=True, help='bag folder to create (must not exist)')
        sub.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
        sub.set_defaults(handler=_run)

    kitti = kinds.add_parser('kitti-odometry', help='KITTI odometry sequence')
    kitti.add_argument('root', help='dataset root holding sequences/ (and poses/)')
    kitti.add_argument('--sequence', required=True, help='e.g. 09')
    kitti.add_argument('--camera', type=int, default=2, choices=(0, 1, 2, 3))
    common(kitti)
    raw = kinds.add_parser('kitti-raw', help='KITTI raw drive (..._sync folder)')
    raw.add_argument('drive', help='the drive folder')
    raw.add_argument('--camera', type=int, default=2, choices=(0, 1, 2, 3))
    common(raw)
    robotcar = kinds.add_parser('robotcar', help='Oxford RobotCar camera folder')
    robotcar.add_argument('folder', help='e.g. .../stereo/centre')
    robotcar.add_argument('--models', required=True, help="the SDK's camera models folder")
    robotcar.add_argument('--ins', help='gps/ins.csv for ground truth')
    robotcar.add_argument('--vo', help='vo/vo.csv for ground truth (when no --ins)')
    robotcar.add_argument('--extrinsics', help="the SDK's extrinsics folder")
    common(robotcar)
    folder = kinds.add_parser('folder', help='a folder of images plus an intrinsics file')
    folder.add_argument('folder')
    folder.add_argument('--intrinsics', required=True, help='fx fy cx cy [w h], 3x3 K, or YAML')
    folder.add_argument('--timestamps', help='one stamp per image')
    folder.add_argument('--timestamp-unit', default='s', choices=('s', 'ms', 'us', 'ns'))
    folder.add_argument('--fps', type=float, default=10.0, help='stamps when none are given')
    folder.add_argument('--poses', help='KITTI-format ground truth, one row per image')
    common(folder)
    return parser
