"""Dataset loaders: real KITTI excerpts, a real bag, and fixtures in each dataset's own format."""

import calendar
import math
from pathlib import Path
import sys

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.datasets import (BagSequence, ImageFolder, kitti_raw_split_dataset,
                                     KittiOdometrySequence, KittiRawCalibration, KittiRawDrive,
                                     load_eigen_split, load_intrinsics_file, project_velodyne,
                                     read_kitti_poses, resize_depth, RobotCarSequence,
                                     ScanNetScene, SplitEntry, WindowDataset)
from tcsfm_ros.data.robotcar import (CAMERA_T_OPTICAL, CameraModel, demosaic, euler_se3, mosaic,
                                     read_extrinsics)
from tcsfm_ros.data.windows import aspect_crop_box

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))
from reference import shared_dir  # noqa: E402,I100

DATA = shared_dir() / 'data'
ODOMETRY = DATA / 'kitti_odometry'
RAW = DATA / 'kitti_raw_depth'
ROBOTCAR_SDK = DATA / 'robotcar_sdk'


def _path_length(poses):
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


def _angle_deg(rotation):
    return math.degrees(math.acos(np.clip((np.trace(rotation) - 1) / 2, -1, 1)))


# --- KITTI odometry (real excerpts) ---------------------------------------------------------

def test_kitti_odometry_06_matches_the_data_readme():
    seq = KittiOdometrySequence(ODOMETRY, 6)
    assert len(seq) == 51 and seq.has_poses and not seq.has_depth
    frame = seq.frame(0)
    assert frame.image.shape == (370, 1226, 3) and frame.image.dtype == np.uint8
    assert frame.was_mono and np.array_equal(frame.image[..., 0], frame.image[..., 2])
    raw = cv2.imread(str(ODOMETRY / 'sequences/06/image_0/000000.png'), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(frame.image[..., 1], raw)
    assert frame.intrinsics == Intrinsics(707.0912, 707.0912, 601.8873, 183.1104, 1226, 370)
    assert frame.name == '06/000000'
    assert frame.stamp_ns == 0 and seq.frame(50).stamp_ns == 5_195_994_000
    np.testing.assert_allclose(frame.world_T_camera, np.eye(4), atol=1e-9)
    assert abs(_path_length(seq.poses) - 59.9) < 0.05
    assert abs(_angle_deg(seq.poses[-1][:3, :3]) - 1.3) < 0.1
    assert abs(_path_length(seq.poses) / 5.196 - 11.5) < 0.1


def test_kitti_odometry_01_intrinsics_size_and_nominal_times():
    seq = KittiOdometrySequence(ODOMETRY, '01')
    frame = seq.frame(-1)
    assert len(seq) == 51 and frame.image.shape == (376, 1241, 3) and frame.name == '01/000050'
    k = seq.intrinsics
    assert (k.fx, k.fy, k.cx, k.cy) == (718.856, 718.856, 607.1928, 185.2157)
    assert np.array_equal(seq.stamps_ns, np.round(np.arange(51) * 0.1036 * 1e9).astype(np.int64))
    assert abs(_path_length(seq.poses) - 51.8) < 0.05
    assert abs(_angle_deg(seq.poses[-1][:3, :3]) - 98) < 1.0


def _odometry_fixture(root, camera, count=3, poses=None):
    """Write a tiny odometry layout whose calib.txt is sequence 06's real one."""
    seq = root / 'sequences' / '06'
    (seq / f'image_{camera}').mkdir(parents=True)
    (seq / 'calib.txt').write_text((ODOMETRY / 'sequences/06/calib.txt').read_text())
    (seq / 'times.txt').write_text(''.join(f'{0.1 * i:.6e}\n' for i in range(count)))
    for i in range(count):
        cv2.imwrite(str(seq / f'image_{camera}' / f'{i:06d}.png'),
                    np.full((8, 12, 3), 40 * i, np.uint8))
    (root / 'poses').mkdir()
    if poses is None:
        poses = np.tile(np.eye(4), (count, 1, 1))
        poses[:, 2, 3] = np.arange(count)
    (root / 'poses' / '06.txt').write_text(
        ''.join(' '.join(f'{v:.9e}' for v in p[:3].reshape(-1)) + '\n' for p in poses))
    return poses


def test_kitti_odometry_camera_2_pose_uses_the_p2_offset(tmp_path):
    cam0 = _odometry_fixture(tmp_path, 2)
    seq = KittiOdometrySequence(tmp_path, 6, camera=2)
    fx, cx, cy = 707.0912, 601.8873, 183.1104
    p03, p13, p23 = 46.88783, 0.1178601, 6.203223e-3   # P2's last column
    offset = np.array([(p03 - cx * p23) / fx, (p13 - cy * p23) / fx, p23])
    assert abs(offset[0] - 0.0610) < 1e-4                # camera 2 sits ~6 cm left of camera 0
    frame = seq.frame(1)
    assert not frame.was_mono and frame.intrinsics.fx == fx
    np.testing.assert_allclose(frame.world_T_camera[:3, 3], cam0[1][:3, 3] - offset, atol=1e-9)
    # A point seen by camera 2 lands where camera 0 sees it, shifted by the offset.
    point_cam2 = np.array([1.0, 2.0, 10.0, 1.0])
    world = frame.world_T_camera @ point_cam2
    np.testing.assert_allclose(np.linalg.inv(cam0[1]) @ world, point_cam2 - [*offset, 0])


def test_kitti_odometry_bad_inputs_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match='image_3'):
        KittiOdometrySequence(ODOMETRY, 6, camera=3)
    with pytest.raises(ValueError, match='camera must be'):
        KittiOdometrySequence(ODOMETRY, 6, camera=5)
    _odometry_fixture(tmp_path, 0, count=3, poses=np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(ValueError, match=r'06\.txt has 2 poses but .*image_0 has 3 images'):
        KittiOdometrySequence(tmp_path, 6)
    (tmp_path / 'sequences/06/times.txt').unlink()
    with pytest.raises(FileNotFoundError, match='times.txt'):
        KittiOdometrySequence(tmp_path, 6)


def test_read_kitti_poses_rejects_wrong_width(tmp_path):
    path = tmp_path / 'bad.txt'
    path.write_text('1 0 0 0 0 1 0 0 0 0 1\n')
    with pytest.raises(ValueError, match='12 numbers'):
        read_kitti_poses(path)


# --- KITTI raw + LiDAR depth ----------------------------------------------------------------

def test_kitti_raw_drive_depth_matches_the_data_readme():
    drive = KittiRawDrive(RAW)
    assert len(drive) == 30 and drive.depth_mode == 'png' and drive.has_depth
    assert drive.intrinsics == Intrinsics(721.5377, 721.5377, 609.5593, 172.854, 1242, 375)
    fractions, lows, highs = [], [], []
    for i in range(len(drive)):
        frame = drive.frame(i)
        assert frame.image.shape == (375, 1242, 3) and not frame.was_mono
        assert frame.depth.shape == (375, 1242) and frame.depth.dtype == np.float32
        valid = frame.depth > 0
        fractions.append(valid.mean())
        lows.append(frame.depth[valid].min())
        highs.append(frame.depth[valid].max())
        assert not valid[:70].any()                       # above the LiDAR's field of view
    assert abs(np.mean(fractions) - 0.0345) < 0.0005
    assert 0.0324 < min(fractions) and max(fractions) < 0.0364
    assert round(float(min(lows)), 2) == 2.76 and round(float(max(highs)), 2) == 79.65
    assert drive.frame(3).stamp_ns == 300_000_000 and drive.frame(3).world_T_camera is None


def test_velodyne_projection_reproduces_the_depth_png_from_its_own_points():
    """Lift the shared PNG's valid pixels back to Velodyne points, project them again."""
    calib = KittiRawCalibration.load(RAW / 'calib_cam_to_cam.txt', RAW / 'calib_velo_to_cam.txt')
    depth = KittiRawDrive(RAW).depth(7)
    v, u = np.nonzero(depth)
    d = depth[v, u].astype(np.float64)
    p = calib.p_rect[2]
    rect = np.linalg.solve(p[:, :3], np.stack([u * d, v * d, d]) - p[:, 3:4])
    cam0 = calib.r_rect_00.T @ rect
    velo = np.linalg.inv(calib.velo_to_cam) @ np.vstack([cam0, np.ones(len(d))])
    assert (velo[0] > 0.5).all()
    projected = project_velodyne(velo[:3].T, calib.velo_to_image(2), 1242, 375)
    np.testing.assert_allclose(projected, depth, atol=1e-4)


def test_velodyne_projection_known_answer():
    """Velodyne x forward -> camera z; nearest wins; too-near, behind and outside points drop."""
    velo_to_cam = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
    k = np.array([[100.0, 0, 20], [0, 100, 10], [0, 0, 1]])
    velo_to_image = np.hstack([k, np.zeros((3, 1))]) @ velo_to_cam
    points = np.array([
        [10.0, 0.0, 0.0, 0.3],      # centre pixel (20, 10), depth 10
        [20.0, 0.0, 0.0, 0.9],      # same pixel, farther: loses
        [4.0, -0.2, 0.1, 0.5],      # u = 20 + 100*0.2/4 = 25, v = 10 - 100*0.1/4 = 7.5 -> 8
        [0.4, 0.0, 0.0, 0.5],       # closer than 0.5 m ahead: dropped
        [-5.0, 0.0, 0.0, 0.5],      # behind: dropped
        [1.0, -5.0, 0.0, 0.5],      # u = 520: outside
        [5.0, 0.0, -0.249, 0.5],    # v = 14.98 -> 15
    ])
    expected = np.zeros((20, 40), np.float32)
    expected[10, 20], expected[8, 25], expected[15, 20] = 10.0, 4.0, 5.0
    for order in (np.arange(len(points)), np.arange(len(points))[::-1]):
        depth = project_velodyne(points[order], velo_to_image, 40, 20)
        np.testing.assert_array_equal(depth, expected)
    assert project_velodyne(np.zeros((0, 3)), velo_to_image, 40, 20).shape == (20, 40)


def test_kitti_raw_velodyne_mode_reads_bin_scans(tmp_path):
    drive_dir = tmp_path / '2011_09_26' / '2011_09_26_drive_0001_sync'
    (drive_dir / 'image_02' / 'data').mkdir(parents=True)
    (drive_dir / 'velodyne_points' / 'data').mkdir(parents=True)
    for name in ('calib_cam_to_cam.txt', 'calib_velo_to_cam.txt'):
        (tmp_path / '2011_09_26' / name).symlink_to(RAW / name)
    cv2.imwrite(str(drive_dir / 'image_02/data/0000000005.png'), np.zeros((375, 1242, 3),
                                                                          np.uint8))
    scan = np.array([[12.0, 0.5, -0.3, 0.2], [12.1, 0.5, -0.3, 0.2]], np.float32)
    scan.tofile(drive_dir / 'velodyne_points/data/0000000005.bin')
    (drive_dir / 'image_02' / 'timestamps.txt').write_text(
        ''.join(f'2011-09-26 13:02:25.{i:09d}\n' for i in range(6)))
    drive = KittiRawDrive(drive_dir)
    assert drive.depth_mode == 'velodyne' and drive.index_of(5) == 0
    frame = drive.frame(0)
    assert frame.stamp_ns == calendar.timegm((2011, 9, 26, 13, 2, 25)) * 10**9 + 5
    assert (frame.depth > 0).sum() == 1
    calib = KittiRawCalibration.load(RAW / 'calib_cam_to_cam.txt', RAW / 'calib_velo_to_cam.txt')
    z = (calib.velo_to_image(2) @ np.array([12.0, 0.5, -0.3, 1.0]))[2]
    assert abs(frame.depth.max() - z) < 1e-4


def test_load_eigen_split_forms_and_errors(tmp_path):
    split = tmp_path / 'test_files.txt'
    split.write_text('# Eigen test split excerpt\n'
                     '2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n'
                     '2011_09_26/2011_09_26_drive_0002_sync 54 r\n\n'
                     '2011_09_28/2011_09_28_drive_0001_sync 12\n'
                     '2011_09_26/2011_09_26_drive_0009_sync/image_03/data/0000000386.png '
                     '2011_09_26/2011_09_26_drive_0009_sync/image_03/data/0000000386.png\n')
    assert load_eigen_split(split) == [
        SplitEntry('2011_09_26/2011_09_26_drive_0002_sync', 69, 2),
        SplitEntry('2011_09_26/2011_09_26_drive_0002_sync', 54, 3),
        SplitEntry('2011_09_28/2011_09_28_drive_0001_sync', 12, 2),
        SplitEntry('2011_09_26/2011_09_26_drive_0009_sync', 386, 3)]
    split.write_text('2011_09_26/2011_09_26_drive_0002_sync 69 l\n2011_09_26/x 7 up\n')
    with pytest.raises(ValueError, match=r'test_files\.txt:2'):
        load_eigen_split(split)
    with pytest.raises(FileNotFoundError, match='missing.txt'):
        load_eigen_split(tmp_path / 'missing.txt')


def test_split_dataset_over_a_raw_layout(tmp_path):
    date = tmp_path / '2011_09_26'
    drive = date / '2011_09_26_drive_0001_sync'
    drive.mkdir(parents=True)
    for name in ('calib_cam_to_cam.txt', 'calib_velo_to_cam.txt'):
        (date / name).symlink_to(RAW / name)
    (drive / 'image_02').symlink_to(RAW / 'image_02')
    (drive / 'proj_depth').symlink_to(RAW / 'proj_depth')
    entries = [SplitEntry('2011_09_26/2011_09_26_drive_0001_sync', n, 2) for n in (10, 3)]
    dataset = kitti_raw_split_dataset(tmp_path, entries, 96, 320, stride=2)
    assert len(dataset) == 2
    sample = dataset[1]
    assert sample['indices'].tolist() == [1, 3, 5] and sample['name'].endswith('0000000003')
    assert sample['depth'].shape == (1, 96, 320) and 'poses' not in sample
    with pytest.raises(ValueError, match='leaves'):
        kitti_raw_split_dataset(tmp_path, entries[:1] + [entries[0]._replace(frame=29)], 96, 320)
    single = kitti_raw_split_dataset(tmp_path, [entries[0]._replace(frame=29)], 96, 320, window=1)
    assert single[0]['images'].shape == (1, 3, 96, 320)


# --- RobotCar fixture -----------------------------------------------------------------------

def _smooth_rgb(height, width):
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rgb = np.stack([40 + 2.0 * u, 200 - 1.5 * v, 60 + u + v], axis=-1)
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8)


def _robotcar_fixture(root, lut_shift=0.0):
    height, width = 48, 64
    images = root / 'run' / 'stereo' / 'centre'
    models = root / 'models'
    images.mkdir(parents=True)
    models.mkdir()
    rgb = _smooth_rgb(height, width)
    stamps = [1_400_000_000_000_000 + 66_666 * i for i in range(4)]
    for stamp in stamps:
        cv2.imwrite(str(images / f'{stamp}.png'), mosaic(rgb, 'gbrg'))
    (models / 'stereo_narrow_left.txt').write_text(
        '50.0 51.0 31.5 23.5\n0 0 1 0\n1 0 0 0\n0 1 0 0\n0 0 0 1\n')
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    np.concatenate([(u + lut_shift).reshape(-1), v.reshape(-1)]).tofile(
        models / 'stereo_narrow_left_distortion_lut.bin')
    return images, models, rgb, stamps


def test_opencv_bayer_constant_for_gbrg():
    rgb = _smooth_rgb(16, 16)
    raw = mosaic(rgb, 'gbrg')
    assert raw[0, 0] == rgb[0, 0, 1] and raw[0, 1] == rgb[0, 1, 2] and raw[1, 0] == rgb[1, 0, 0]
    good = demosaic(raw, 'gbrg').astype(int)
    wrong = cv2.cvtColor(raw, cv2.COLOR_BayerGB2RGB).astype(int)
    assert np.abs(good - rgb)[2:-2, 2:-2].max() <= 2
    assert np.abs(wrong - rgb)[2:-2, 2:-2].max() > 20


def test_robotcar_demosaic_undistort_crop_and_ins(tmp_path):
    images, models, rgb, stamps = _robotcar_fixture(tmp_path)
    ins = tmp_path / 'ins.csv'
    # Real SDK column order; driving north at 10 m/s while yawing 0.1 rad/s.
    rows = ['timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,'
            'velocity_north,velocity_east,velocity_down,roll,pitch,yaw']
    t0 = stamps[0] - 50_000
    for k in range(8):
        t = k * 0.05
        rows.append(f'{t0 + 50_000 * k},INS_SOLUTION_GOOD,51.7,-1.2,100,{5000 + 10 * t},'
                    f'{600},{-1.0},30U,10,0,0,0,0,{0.1 * t}')
    ins.write_text('\n'.join(rows) + '\n')
    seq = RobotCarSequence(images, models, ins_csv=ins, bonnet_rows=8)
    assert len(seq) == 4 and seq.has_poses
    assert seq.intrinsics == Intrinsics(50.0, 51.0, 31.5, 23.5, 64, 40)
    frame = seq.frame(2)
    assert frame.image.shape == (40, 64, 3) and frame.stamp_ns == stamps[2] * 1000
    assert np.abs(frame.image.astype(int) - rgb[:40].astype(int))[2:-2, 2:-2].max() <= 2
    assert frame.name == f'stereo_narrow_left/{stamps[2]}'
    np.testing.assert_allclose(seq.frame(0).world_T_camera, np.eye(4), atol=1e-12)
    for i, stamp in enumerate(stamps):
        dt = (stamp - stamps[0]) * 1e-6
        yaw0 = 0.1 * (stamps[0] - t0) * 1e-6
        yaw = 0.1 * dt
        pose = seq.frame(i).world_T_camera
        # Optical frame: forward = z, yaw about the down axis = rotation about optical y.
        c, s = math.cos(yaw), math.sin(yaw)
        np.testing.assert_allclose(pose[:3, :3], [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-9)
        north = 10 * dt
        expected = [north * math.sin(-yaw0), 0.0, north * math.cos(yaw0)]
        np.testing.assert_allclose(pose[:3, 3], expected, atol=1e-9)


def test_robotcar_lut_direction_vo_and_errors(tmp_path):
    images, models, rgb, stamps = _robotcar_fixture(tmp_path, lut_shift=3.0)
    vo = tmp_path / 'vo.csv'
    lines = ['source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw']
    previous = stamps[0] - 66_666
    for stamp in stamps:       # 1 m forward per row (vehicle x), in the SDK's chaining order
        lines.append(f'{stamp},{previous},1.0,0,0,0,0,0')
        previous = stamp
    vo.write_text('\n'.join(lines) + '\n')
    with pytest.raises(ValueError, match=r'bonnet_rows=160 must be in \[0, 48\)'):
        RobotCarSequence(images, models, vo_csv=vo)      # the stereo default is for 960 rows
    seq = RobotCarSequence(images, models, vo_csv=vo, bonnet_rows=0)
    frame = seq.frame(1)
    # Undistorted pixel (v, u) reads the distorted image at (v, u + 3).
    assert np.abs(frame.image[:, :-4].astype(int) - rgb[:, 3:-1].astype(int))[2:-2, 2:].max() <= 2
    assert (frame.image[:, -2:] == 0).all()
    np.testing.assert_allclose(frame.world_T_camera[:3, 3], [0, 0, 1.0], atol=1e-9)
    np.testing.assert_allclose(seq.frame(3).world_T_camera[:3, 3], [0, 0, 3.0], atol=1e-9)
    with pytest.raises(FileNotFoundError, match='mono_left.txt'):
        RobotCarSequence(images, models, model_name='mono_left')
    with pytest.raises(ValueError, match="missing column.*'northing'"):
        bad = tmp_path / 'ins_bad.csv'
        bad.write_text('timestamp,x\n1,2\n')
        RobotCarSequence(images, models, ins_csv=bad, bonnet_rows=0)
    (models / 'stereo_narrow_left_distortion_lut.bin').write_bytes(b'\0' * 64)
    with pytest.raises(ValueError, match='distortion_lut.bin holds 8'):
        RobotCarSequence(images, models, bonnet_rows=0)


def test_euler_matches_the_sdk_order():
    roll, pitch, yaw = 0.1, -0.2, 0.3
    rotation = euler_se3(0, 0, 0, roll, pitch, yaw)[:3, :3]
    rx = cv2.Rodrigues(np.array([roll, 0.0, 0.0]))[0]
    ry = cv2.Rodrigues(np.array([0.0, pitch, 0.0]))[0]
    rz = cv2.Rodrigues(np.array([0.0, 0.0, yaw]))[0]
    np.testing.assert_allclose(rotation, rz @ ry @ rx, atol=1e-12)


def _sdk_build_se3_transform(x, y, z, roll, pitch, yaw):
    """Return the SDK's ``transform.build_se3_transform``, written out: ``R_z R_y R_x``."""
    r_x = np.array([[1, 0, 0], [0, math.cos(roll), -math.sin(roll)],
                    [0, math.sin(roll), math.cos(roll)]])
    r_y = np.array([[math.cos(pitch), 0, math.sin(pitch)], [0, 1, 0],
                    [-math.sin(pitch), 0, math.cos(pitch)]])
    r_z = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                    [0, 0, 1]])
    out = np.eye(4)
    out[:3, :3] = r_z @ r_y @ r_x
    out[:3, 3] = (x, y, z)
    return out


def test_the_real_sdk_extrinsics_read_as_the_sdk_builds_them():
    paths = sorted((ROBOTCAR_SDK / 'extrinsics').glob('*.txt'))
    assert len(paths) == 11
    for path in paths:
        values = [float(v) for v in path.read_text().split()]
        np.testing.assert_allclose(read_extrinsics(path), _sdk_build_se3_transform(*values),
                                   rtol=0, atol=1e-12, err_msg=path.name)
    # The vehicle frame is the stereo camera's; the angles of a file come back out of its matrix.
    np.testing.assert_array_equal(read_extrinsics(ROBOTCAR_SDK / 'extrinsics' / 'stereo.txt'),
                                  np.eye(4))
    mono_left = read_extrinsics(ROBOTCAR_SDK / 'extrinsics' / 'mono_left.txt')
    np.testing.assert_array_equal(mono_left[:3, 3], [-0.0905, 1.6375, 0.2803])
    assert se3.rpy_from_rotation(mono_left[:3, :3]) == pytest.approx((0.2079, -0.2339, 1.2321),
                                                                     abs=1e-12)


def test_the_real_sdk_camera_models_give_their_intrinsics(tmp_path):
    # The SDK's look-up tables are not in the shared data: an empty file stands in, which the
    # model opens only to undistort (not done here).
    for name, first_line in (('stereo_narrow_left', (964.828979, 964.828979, 643.788025,
                                                     484.407990)),
                             ('mono_left', (400.0, 400.0, 500.107605, 511.461426))):
        (tmp_path / f'{name}.txt').write_bytes((ROBOTCAR_SDK / 'models' / f'{name}.txt')
                                               .read_bytes())
        (tmp_path / f'{name}_distortion_lut.bin').write_bytes(b'')
        model = CameraModel(tmp_path, name)
        assert (model.fx, model.fy, model.cx, model.cy) == first_line
        np.testing.assert_array_equal(model.camera_T_image, CAMERA_T_OPTICAL)
        intrinsics = model.intrinsics(1280, 960)
        assert (intrinsics.fx, intrinsics.cx, intrinsics.width) == (first_line[0],
                                                                    first_line[2], 1280)


# --- ScanNet fixture ------------------------------------------------------------------------

def _scannet_fixture(root, count=3):
    for sub in ('color', 'depth', 'pose', 'intrinsic'):
        (root / sub).mkdir(parents=True)
    k_color = np.array([[80.0, 0, 39.5, 0], [0, 80.0, 29.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    k_depth = np.array([[40.0, 0, 19.5, 0], [0, 40.0, 14.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.savetxt(root / 'intrinsic' / 'intrinsic_color.txt', k_color)
    np.savetxt(root / 'intrinsic' / 'intrinsic_depth.txt', k_depth)
    depth = np.zeros((30, 40), np.uint16)
    depth[:, :20] = 1500
    depth[:, 20:] = 2500
    depth[0, 0] = 0
    for i in range(count):
        colour = np.full((60, 80, 3), (30, 90, 200), np.uint8)
        cv2.imwrite(str(root / 'color' / f'{i}.jpg'), colour)
        cv2.imwrite(str(root / 'depth' / f'{i}.png'), depth)
        pose = np.eye(4)
        pose[0, 3] = 0.1 * i
        if i == 2:
            pose[:] = -np.inf
        np.savetxt(root / 'pose' / f'{i}.txt', pose)
    return depth


def test_scannet_scene(tmp_path):
    _scannet_fixture(tmp_path)
    scene = ScanNetScene(tmp_path)
    assert len(scene) == 3 and scene.has_depth and scene.has_poses
    frame = scene.frame(1)
    assert frame.image.shape == (60, 80, 3) and frame.intrinsics.fx == 80.0
    assert np.abs(frame.image.astype(int) - [200, 90, 30]).max() <= 3    # BGR file -> RGB
    assert frame.depth.shape == (60, 80)
    assert frame.depth[5, 5] == 1.5 and frame.depth[5, 60] == 2.5 and frame.depth[0, 0] == 0.0
    assert (frame.depth[:, :40] == 1.5).sum() >= 59 * 40
    assert frame.world_T_camera[0, 3] == pytest.approx(0.1)
    assert scene.frame(2).world_T_camera is None
    assert frame.stamp_ns == round(1e9 / 30)
    low = ScanNetScene(tmp_path, resolution='depth').frame(0)
    assert low.image.shape == (30, 40, 3) and low.intrinsics.fx == 40.0
    assert low.depth[3, 3] == 1.5
    samples = WindowDataset(scene, 30, 40)
    sample = samples[0]
    assert torch.isnan(sample['poses'][2]).all() and not torch.isnan(sample['poses'][:2]).any()


def test_scannet_mismatched_counts(tmp_path):
    _scannet_fixture(tmp_path)
    (tmp_path / 'pose' / '1.txt').unlink()
    with pytest.raises(ValueError, match=r'pose has 2 \.txt files but .*color has 3 frames'):
        ScanNetScene(tmp_path)


# --- image folder ---------------------------------------------------------------------------

def test_intrinsics_file_forms(tmp_path):
    expected = Intrinsics(500.0, 510.0, 319.5, 239.5, 640, 480)
    (tmp_path / 'a.txt').write_text('500 510 319.5 239.5\n')
    (tmp_path / 'b.txt').write_text('500, 510, 319.5, 239.5, 640, 480')
    (tmp_path / 'c.txt').write_text('500 0 319.5\n0 510 239.5\n0 0 1\n')
    (tmp_path / 'd.yaml').write_text('fx: 500\nfy: 510\ncx: 319.5\ncy: 239.5\n')
    (tmp_path / 'e.yaml').write_text(
        'image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n'
        '  data: [500, 0, 319.5, 0, 510, 239.5, 0, 0, 1]\ndistortion_model: plumb_bob\n'
        'distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n')
    (tmp_path / 'f.yml').write_text('K: [[500, 0, 319.5], [0, 510, 239.5], [0, 0, 1]]\n')
    for name in ('a.txt', 'b.txt', 'c.txt', 'd.yaml', 'e.yaml', 'f.yml'):
        assert load_intrinsics_file(tmp_path / name, 640, 480) == expected, name
    assert load_intrinsics_file(tmp_path / 'e.yaml') == expected
    with pytest.raises(ValueError, match='is for 640x480 images but the images are 320x240'):
        load_intrinsics_file(tmp_path / 'b.txt', 320, 240)
    (tmp_path / 'g.yaml').write_text('fx: 1\nfy: 1\ncx: 0\ncy: 0\nD: [0.1, 0, 0, 0, 0]\n')
    with pytest.raises(ValueError, match='distortion'):
        load_intrinsics_file(tmp_path / 'g.yaml', 640, 480)
    (tmp_path / 'h.txt').write_text('1 2 3\n')
    with pytest.raises(ValueError, match='got 3'):
        load_intrinsics_file(tmp_path / 'h.txt', 640, 480)


def _folder_fixture(root, count=5, size=(40, 30)):
    images = root / 'images'
    images.mkdir()
    for i in range(count):
        gray = np.full((size[1], size[0]), 10 * i, np.uint8)
        cv2.imwrite(str(images / f'frame{i * 5}.png'), gray)
    (root / 'K.txt').write_text(f'30 30 {(size[0] - 1) / 2} {(size[1] - 1) / 2}\n')
    return images


def test_image_folder_order_stamps_and_poses(tmp_path):
    images = _folder_fixture(tmp_path)
    (tmp_path / 'times.txt').write_text('# seconds\n' + ''.join(f'{0.5 * i}\n' for i in range(5)))
    folder = ImageFolder(images, tmp_path / 'K.txt', timestamps_file=tmp_path / 'times.txt')
    names = [folder.frame(i).name for i in range(5)]
    assert names == ['frame0', 'frame5', 'frame10', 'frame15', 'frame20']   # natural order
    assert [int(folder.frame(i).image[0, 0, 0]) for i in range(5)] == [0, 10, 20, 30, 40]
    assert folder.frame(3).stamp_ns == 1_500_000_000 and folder.frame(3).was_mono
    assert ImageFolder(images, tmp_path / 'K.txt', fps=20).frame(2).stamp_ns == 100_000_000
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 0, 3] = np.arange(5)
    np.savetxt(tmp_path / 'poses.txt', poses[:, :3].reshape(5, 12))
    with_poses = ImageFolder(images, tmp_path / 'K.txt', poses_file=tmp_path / 'poses.txt')
    assert with_poses.has_poses and with_poses.frame(4).world_T_camera[0, 3] == 4.0
    np.savetxt(tmp_path / 'poses.txt', poses[:4, :3].reshape(4, 12))
    with pytest.raises(ValueError, match=r'poses.txt has 4 poses but .*images has 5 images'):
        ImageFolder(images, tmp_path / 'K.txt', poses_file=tmp_path / 'poses.txt')
    (tmp_path / 'times.txt').write_text('0\n1\n')
    with pytest.raises(ValueError, match='has 2 timestamps but'):
        ImageFolder(images, tmp_path / 'K.txt', timestamps_file=tmp_path / 'times.txt')
    with pytest.raises(FileNotFoundError, match='nope.yaml'):
        ImageFolder(images, tmp_path / 'nope.yaml')
    with pytest.raises(FileNotFoundError, match='image folder not found: .*missing'):
        ImageFolder(tmp_path / 'missing', tmp_path / 'K.txt')
    with pytest.raises(IndexError):
        folder.frame(5)


# --- windows --------------------------------------------------------------------------------

def test_window_dataset_on_kitti_06():
    seq = KittiOdometrySequence(ODOMETRY, 6)
    for stride in (1, 2, 5):
        assert len(WindowDataset(seq, 192, 640, stride=stride)) == 51 - 2 * stride
    windows = WindowDataset(seq, 192, 640, stride=2)
    sample = windows[0]
    assert sample['images'].shape == (3, 3, 192, 640) and sample['images'].dtype == torch.float32
    assert 0.0 <= sample['images'].min() and sample['images'].max() <= 1.0
    assert sample['indices'].tolist() == [0, 2, 4] and sample['target_index'] == 1
    assert sample['stamps_ns'].dtype == torch.int64
    assert sample['stamps_ns'].tolist() == [int(s) for s in seq.stamps_ns[[0, 2, 4]]]
    assert sample['was_mono'] and sample['name'] == '06/000002' and 'depth' not in sample
    assert sample['poses'].dtype == torch.float64
    np.testing.assert_allclose(sample['poses'].numpy(), seq.poses[[0, 2, 4]])
    expected = seq.intrinsics.scaled(640, 192)
    k = sample['intrinsics']
    assert k.dtype == torch.float32 and k.shape == (3, 3)
    assert k[0, 0].item() == pytest.approx(707.0912 * 640 / 1226, rel=1e-6)
    assert k[0, 2].item() == pytest.approx((601.8873 + 0.5) * 640 / 1226 - 0.5, rel=1e-6)
    assert k[1, 2].item() == pytest.approx(expected.cy, rel=1e-6)
    plain = WindowDataset(seq, 192, 640, intrinsics_scaling='plain')[0]['intrinsics']
    assert plain[0, 2].item() == pytest.approx(601.8873 * 640 / 1226, rel=1e-6)
    reference = cv2.resize(seq.frame(2).image, (640, 192), interpolation=cv2.INTER_AREA)
    assert torch.equal(sample['images'][1], torch.from_numpy(reference).permute(2, 0, 1) / 255.0)
    batch = next(iter(DataLoader(windows, batch_size=2)))
    assert batch['images'].shape == (2, 3, 3, 192, 640) and batch['poses'].shape == (2, 3, 4, 4)
    with pytest.raises(ValueError, match='odd'):
        WindowDataset(seq, 192, 640, window=2)
    with pytest.raises(IndexError):
        windows[len(windows)]


def test_window_crop_shifts_the_principal_point():
    seq = KittiOdometrySequence(ODOMETRY, 6)
    sample = WindowDataset(seq, 192, 320, crop=True)[0]
    left, top, width, height = aspect_crop_box(1226, 370, 320, 192)
    assert (top, height) == (0, 370) and width == round(370 * 320 / 192) == 617
    assert left == (1226 - 617) // 2
    expected = Intrinsics(707.0912, 707.0912, 601.8873 - left, 183.1104, 617, 370).scaled(320, 192)
    k = sample['intrinsics']
    assert k[0, 2].item() == pytest.approx(expected.cx, rel=1e-6)
    assert k[1, 2].item() == pytest.approx(expected.cy, rel=1e-6)
    assert k[0, 0].item() == pytest.approx(707.0912 * 320 / 617, rel=1e-6)


@pytest.mark.parametrize('crop', [False, True])
def test_scaled_intrinsics_project_onto_the_resized_pixel(tmp_path, crop):
    """A blob drawn where a 3-D point projects natively is found where the new K projects it."""
    native = Intrinsics(300.0, 290.0, 201.3, 149.1, 400, 300)
    point = np.array([0.37, -0.21, 2.0])
    u = native.fx * point[0] / point[2] + native.cx
    v = native.fy * point[1] / point[2] + native.cy
    rows, cols = np.mgrid[0:300, 0:400].astype(np.float64)
    blob = 255 * np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * 6.0 ** 2))
    images = tmp_path / 'images'
    images.mkdir()
    for i in range(3):
        cv2.imwrite(str(images / f'{i}.png'), np.round(blob).astype(np.uint8))
    (tmp_path / 'K.yaml').write_text(f'fx: {native.fx}\nfy: {native.fy}\ncx: {native.cx}\n'
                                     f'cy: {native.cy}\nwidth: 400\nheight: 300\n')
    sample = WindowDataset(ImageFolder(images, tmp_path / 'K.yaml'), 64, 128, crop=crop)[0]
    k = sample['intrinsics'].double().numpy()
    expected = k @ point
    expected = expected[:2] / expected[2]
    image = sample['images'][1, 0].double().numpy()
    weights = np.clip(image - 0.05, 0, None)
    r, c = np.mgrid[0:64, 0:128]
    found = np.array([(weights * c).sum(), (weights * r).sum()]) / weights.sum()
    np.testing.assert_allclose(found, expected, atol=0.05)
    if crop:
        # 400 x 300 -> centre 400 x 200 (rows 50..249) -> 128 x 64.
        assert k[0, 0] == pytest.approx(native.fx * 0.32) and k[1, 1] == pytest.approx(
            native.fy * 0.32)
        assert k[1, 2] == pytest.approx((native.cy - 50 + 0.5) * 0.32 - 0.5)


def test_resize_depth_keeps_sparse_points_and_never_interpolates():
    depth = np.zeros((40, 60), np.float32)
    depth[3, 2], depth[3, 3], depth[30, 50] = 7.0, 5.0, 20.0
    small = resize_depth(depth, 30, 20)
    assert small.shape == (20, 30) and (small > 0).sum() == 2
    assert small[1, 1] == 5.0 and small[15, 25] == 20.0
    dense = np.where(np.arange(60)[None, :] < 30, 2.0, 9.0).astype(np.float32).repeat(40, 0)
    out = resize_depth(dense, 23, 17)
    assert set(np.unique(out)) <= {2.0, 9.0}
    big = resize_depth(small, 60, 40)
    assert big.shape == (40, 60) and set(np.unique(big)) == {0.0, 5.0, 20.0}
    mixed = resize_depth(depth, 90, 20)
    assert mixed.shape == (20, 90) and set(np.unique(mixed)) == {0.0, 5.0, 7.0, 20.0}


def test_window_depth_on_kitti_raw():
    drive = KittiRawDrive(RAW)
    sample = WindowDataset(drive, 192, 640)[4]
    depth = sample['depth']
    assert depth.shape == (1, 192, 640) and depth.dtype == torch.float32
    native = drive.frame(5).depth
    assert set(np.unique(depth.numpy())) <= set(np.unique(native))
    assert 0.10 < (depth > 0).float().mean().item() < 0.14
    assert depth.max().item() <= native.max()


# --- bag ------------------------------------------------------------------------------------

def test_bag_sequence_matches_the_kitti_files():
    bag = BagSequence(DATA / 'bags' / 'kitti06_0-50', gt_topic='/kitti/ground_truth/pose')
    seq = KittiOdometrySequence(ODOMETRY, 6)
    assert len(bag) == 51 and bag.has_poses
    for i in (0, 17, 50):
        a, b = bag.frame(i), seq.frame(i)
        assert np.array_equal(a.image, b.image) and a.was_mono
        assert a.intrinsics == b.intrinsics
        assert a.stamp_ns - bag.frame(0).stamp_ns == b.stamp_ns
        np.testing.assert_allclose(a.world_T_camera, b.world_T_camera, atol=1e-6)
    sample = WindowDataset(bag, 96, 320)[0]
    assert sample['images'].shape == (3, 3, 96, 320) and sample['poses'].shape == (3, 4, 4)
    assert len(BagSequence(DATA / 'bags' / 'kitti06_0-50', max_frames=5)) == 5
