"""Bag reading and writing without ROS: the shared bags, round trips, encodings and errors."""

from pathlib import Path
import re
import shutil
import sys
from types import SimpleNamespace

import cv2
from mcap.reader import make_reader
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer
from rosbags.typesys import get_typestore, Stores

from tcsfm_ros.camera.images import decode_image, to_rgb
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.bags import (BagError, BagReader, CameraFrame, CameraInfoData, PoseSample,
                                 write_bag)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))
from reference import shared_dir  # noqa: E402,I100

BAGS = shared_dir() / 'data' / 'bags'
KITTI_BAG = BAGS / 'kitti06_0-50'
KITTI_IMAGE = '/kitti/camera_gray_left/image_raw'
STORE = get_typestore(Stores.ROS2_KILTED)
T = STORE.types


# --- helpers ------------------------------------------------------------------------------

def _quat_matrix(q):
    """Rotation of a unit quaternion (x, y, z, w), written out independently of the package."""
    x, y, z, w = q
    return np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])


def _rigid(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    out = np.eye(4)
    out[:3, :3] = _quat_matrix(q)
    out[:3, 3] = rng.normal(scale=5.0, size=3)
    return out


def _header(stamp_ns, frame_id='cam'):
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=stamp_ns // 10 ** 9,
                                               nanosec=stamp_ns % 10 ** 9),
        frame_id=frame_id)


def _image_msg(stamp_ns, encoding, height, width, step, data, bigendian=0):
    return T['sensor_msgs/msg/Image'](header=_header(stamp_ns), height=height, width=width,
                                      encoding=encoding, is_bigendian=bigendian, step=step,
                                      data=np.frombuffer(bytes(data), np.uint8))


def _info_msg(stamp_ns, k, p, width, height, d=(0.0,) * 5):
    roi = T['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0, width=0,
                                                do_rectify=False)
    return T['sensor_msgs/msg/CameraInfo'](
        header=_header(stamp_ns), height=height, width=width, distortion_model='plumb_bob',
        d=np.array(d, float), k=np.array(k, float), r=np.eye(3).reshape(-1),
        p=np.array(p, float), binning_x=0, binning_y=0, roi=roi)


def _write_raw(path, messages, storage='mcap'):
    """Write ``(topic, msgtype, stamp_ns, msg)`` with the plain rosbags writer."""
    from rosbags.rosbag2 import StoragePlugin
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(path, version=8, storage_plugin=plugin) as writer:
        connections = {}
        for topic, msgtype, stamp, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=STORE)
            writer.write(connections[topic], stamp, STORE.serialize_cdr(msg, msgtype))
    return path


def _pad(rows: np.ndarray, extra: int) -> bytes:
    """Append ``extra`` junk bytes to every row of an ``H x rowbytes`` uint8 array."""
    junk = np.full((rows.shape[0], extra), 0xAB, np.uint8)
    return np.hstack([rows, junk]).tobytes()


def _read_frames(path, **kwargs):
    with BagReader(path) as reader:
        return list(reader.frames(**kwargs))


def _rosbags_transforms(path, parent, child):
    """``{stamp: matrix}`` of one TF edge, read with rosbags alone."""
    out = {}
    with AnyReader([Path(path)], default_typestore=STORE) as reader:
        for connection, _, raw in reader.messages():
            if connection.msgtype != 'tf2_msgs/msg/TFMessage':
                continue
            for tf in reader.deserialize(raw, connection.msgtype).transforms:
                if (tf.header.frame_id, tf.child_frame_id) == (parent, child):
                    r, t = tf.transform.rotation, tf.transform.translation
                    matrix = np.eye(4)
                    matrix[:3, :3] = _quat_matrix([r.x, r.y, r.z, r.w])
                    matrix[:3, 3] = [t.x, t.y, t.z]
                    out[tf.header.stamp.sec * 10 ** 9 + tf.header.stamp.nanosec] = matrix
    return out


# --- the shared bags ----------------------------------------------------------------------

def test_kitti_camera_bag():
    with BagReader(KITTI_BAG) as reader:
        assert reader.topics() == {KITTI_IMAGE: 'sensor_msgs/msg/Image',
                                   '/kitti/camera_gray_left/camera_info':
                                       'sensor_msgs/msg/CameraInfo',
                                   '/kitti/ground_truth/pose': 'geometry_msgs/msg/PoseStamped'}
        assert not reader.truncated
        frames = list(reader.frames())
        poses = reader.poses()
    assert len(frames) == 51
    assert [f.index for f in frames] == list(range(51))
    for frame in frames:
        assert frame.image.shape == (370, 1226) and frame.image.dtype == np.uint8
        assert frame.encoding == 'mono8' and frame.source_encoding == 'mono8'
        assert frame.frame_id == 'camera_gray_left'
        assert frame.intrinsics == Intrinsics(707.0912, 707.0912, 601.8873, 183.1104, 1226, 370)
        assert frame.camera_info.distortion_model == 'plumb_bob'
        assert np.array_equal(frame.camera_info.d, np.zeros(5))
    stamps = np.array([f.stamp_ns for f in frames])
    assert stamps[0] == 1317384506 * 10 ** 9 and np.all(np.diff(stamps) > 0)
    times = np.loadtxt(shared_dir() / 'data' / 'kitti_odometry' / 'sequences' / '06' /
                       'times.txt')[:51]
    assert np.allclose((stamps - stamps[0]) * 1e-9, times - times[0], atol=1e-9)
    # Pixel-identical to the PNG frames of the same sequence.
    for i in (0, 50):
        png = cv2.imread(str(shared_dir() / 'data' / 'kitti_odometry' / 'sequences' / '06' /
                             'image_0' / f'{i:06d}.png'), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(frames[i].image, png)
    # Ground truth: T_world_camera per frame, the same stamps, matching poses/06.txt.
    assert len(poses) == 51 and [p.stamp_ns for p in poses] == stamps.tolist()
    assert all(p.frame_id == 'world' and p.child_frame_id == '' for p in poses)
    rows = np.loadtxt(shared_dir() / 'data' / 'kitti_odometry' / 'poses' / '06.txt')[:51]
    for pose, row in zip(poses, rows):
        assert np.allclose(pose.parent_T_child[:3], row.reshape(3, 4), atol=1e-6)
        assert np.array_equal(pose.parent_T_child[3], [0, 0, 0, 1])


def test_nav2_turtlebot_odometry_and_tf():
    path = BAGS / 'nav2_turtlebot.mcap'
    with AnyReader([path]) as plain:
        counts = {c.topic: c.msgcount for c in plain.connections}
    with BagReader(path) as reader:
        assert reader.topics() == {'/odom': 'nav_msgs/msg/Odometry',
                                   '/tf': 'tf2_msgs/msg/TFMessage',
                                   '/tf_static': 'tf2_msgs/msg/TFMessage',
                                   '/amcl_pose': 'geometry_msgs/msg/PoseWithCovarianceStamped'}
        with pytest.raises(BagError, match='several pose topics.*/amcl_pose.*/odom'):
            reader.poses()
        with pytest.raises(BagError, match='no Image or CompressedImage topic'):
            reader.frames()
        odom = reader.poses('/odom')
        amcl = reader.poses('/amcl_pose')
        tf_odom = reader.poses(parent='odom', child='base_link')
        tf_map = reader.poses(parent='map', child='base_link')
        inverse = reader.poses(parent='base_link', child='map')
        camera = reader.poses(parent='base_link', child='oakd_rgb_camera_optical_frame')
        with pytest.raises(BagError, match="frame 'nowhere' is not in the TF tree"):
            reader.poses(parent='map', child='nowhere')
    assert len(odom) == counts['/odom'] == 2639
    assert all(p.frame_id == 'odom' and p.child_frame_id == 'base_link' for p in odom)
    assert len(amcl) == counts['/amcl_pose'] == 135 and amcl[0].frame_id == 'map'
    # odom -> base_link through /tf: one sample per transform, equal to /odom at each stamp.
    edge = _rosbags_transforms(path, 'odom', 'base_link')
    assert [p.stamp_ns for p in tf_odom] == sorted(edge) and len(tf_odom) == 2639
    by_stamp = {p.stamp_ns: p.parent_T_child for p in odom}
    for sample in tf_odom[::50]:
        assert np.allclose(sample.parent_T_child, edge[sample.stamp_ns], atol=1e-12)
        assert np.allclose(sample.parent_T_child, by_stamp[sample.stamp_ns], atol=1e-9)
    # map -> odom -> base_link: sampled at odom->base_link stamps inside map->odom's span.
    map_odom = _rosbags_transforms(path, 'map', 'odom')
    inside = [s for s in sorted(edge) if min(map_odom) <= s <= max(map_odom)]
    assert [p.stamp_ns for p in tf_map] == inside and len(tf_map) < len(edge)
    # No stamp is shared, so map->odom is interpolated: the result lies between the values
    # composed with the bracketing map->odom transforms.
    map_stamps = np.array(sorted(map_odom))
    for sample in tf_map[::100]:
        i = int(np.searchsorted(map_stamps, sample.stamp_ns))
        before = map_odom[map_stamps[i - 1]] @ edge[sample.stamp_ns]
        after = map_odom[map_stamps[i]] @ edge[sample.stamp_ns]
        gap = np.abs(after - before).max()
        assert np.abs(sample.parent_T_child - before).max() <= gap + 1e-9
        assert np.abs(sample.parent_T_child - after).max() <= gap + 1e-9
    assert all(p.frame_id == 'map' and p.child_frame_id == 'base_link' for p in tf_map)
    for a, b in zip(tf_map[:10], inverse[:10]):
        assert np.allclose(a.parent_T_child @ b.parent_T_child, np.eye(4), atol=1e-9)
    # A static chain of the robot model: one sample, the REP-103 optical rotation.
    assert len(camera) == 1
    assert np.allclose(camera[0].parent_T_child[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]],
                       atol=1e-6)


def _tf_msg(stamp, parent, child, translation, yaw):
    transform = T['geometry_msgs/msg/TransformStamped'](
        header=_header(stamp, parent), child_frame_id=child,
        transform=T['geometry_msgs/msg/Transform'](
            translation=T['geometry_msgs/msg/Vector3'](x=translation[0], y=translation[1],
                                                       z=translation[2]),
            rotation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=np.sin(yaw / 2),
                                                       w=np.cos(yaw / 2))))
    return ('/tf_static' if stamp == 0 else '/tf', 'tf2_msgs/msg/TFMessage', max(stamp, 1),
            T['tf2_msgs/msg/TFMessage'](transforms=[transform]))


def test_tf_chain_interpolates_and_drops_extrapolation(tmp_path):
    messages = [
        _tf_msg(0, 'base', 'camera', (0.0, 0.0, 2.0), 0.0),  # static
        _tf_msg(100, 'map', 'odom', (0.0, 0.0, 0.0), 0.0),
        _tf_msg(150, 'odom', 'base', (1.0, 0.0, 0.0), 0.0),
        _tf_msg(200, 'odom', 'base', (2.0, 0.0, 0.0), 0.0),
        _tf_msg(300, 'map', 'odom', (10.0, 0.0, 0.0), np.pi / 2),
        _tf_msg(350, 'odom', 'base', (3.0, 0.0, 0.0), 0.0),  # after the last map->odom: dropped
    ]
    with BagReader(_write_raw(tmp_path / 'tf', messages)) as reader:
        samples = reader.poses(parent='map', child='camera')
    assert [s.stamp_ns for s in samples] == [150, 200]
    # At 200 map->odom is halfway: translation (5, 0, 0), yaw 45 degrees.
    yaw = np.pi / 4
    map_odom = np.array([[np.cos(yaw), -np.sin(yaw), 0, 5], [np.sin(yaw), np.cos(yaw), 0, 0],
                         [0, 0, 1, 0], [0, 0, 0, 1]])
    odom_camera = np.eye(4)
    odom_camera[:3, 3] = [2.0, 0.0, 2.0]
    assert np.allclose(samples[1].parent_T_child, map_odom @ odom_camera, atol=1e-12)
    assert (samples[1].frame_id, samples[1].child_frame_id) == ('map', 'camera')


def test_tf_example_sqlite_bag():
    path = BAGS / 'tf_example'
    with AnyReader([path]) as plain:
        counts = {c.topic: c.msgcount for c in plain.connections}
    assert counts == {'/tf': 517, '/tf_static': 1}
    with BagReader(path) as reader:
        direct = reader.poses('/tf', parent='odom', child='base_footprint')
        through_static = reader.poses(parent='odom', child='base_link')
        with pytest.raises(BagError, match='no pose topic'):
            reader.poses()
    edge = _rosbags_transforms(path, 'odom', 'base_footprint')
    assert len(direct) == len(through_static) == len(edge) == 517
    for a, b in zip(direct, through_static):
        assert a.stamp_ns == b.stamp_ns
        assert np.allclose(a.parent_T_child, edge[a.stamp_ns], atol=1e-12)
        # base_footprint -> base_link is the identity in this bag.
        assert np.allclose(a.parent_T_child, b.parent_T_child, atol=1e-12)
    assert through_static[0].frame_id == 'odom' and through_static[0].child_frame_id == 'base_link'


# --- round trips --------------------------------------------------------------------------

def _synthetic_frames(encoding, count=5, height=24, width=32, seed=0):
    rng = np.random.default_rng(seed)
    intrinsics = Intrinsics(41.5, 40.25, 15.75, 11.5, width, height)
    frames = []
    for i in range(count):
        if encoding == 'rgb8':
            image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        elif encoding == 'mono8':
            image = rng.integers(0, 256, (height, width), dtype=np.uint8)
        else:
            image = rng.integers(0, 65536, (height, width), dtype=np.uint16)
        frames.append(CameraFrame(index=i, stamp_ns=1_700_000_000_123_456_789 + i * 33_333_333,
                                  image=image, encoding=encoding, frame_id='cam_optical',
                                  intrinsics=intrinsics))
    return frames


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
@pytest.mark.parametrize('encoding', ['rgb8', 'mono8', 'mono16'])
def test_round_trip(tmp_path, storage, encoding):
    frames = _synthetic_frames(encoding)
    rng = np.random.default_rng(1)
    # Poses at the frame stamps and between them (a faster ground-truth source).
    between = {frames[0].stamp_ns + 10_000_000 * k for k in range(12)}
    stamps = sorted({f.stamp_ns for f in frames} | between)
    poses = [PoseSample(s, _rigid(rng), 'world', 'cam_optical') for s in stamps]
    path = tmp_path / 'bag'
    assert write_bag(path, frames, poses, storage=storage) == len(frames)
    with BagReader(path) as reader:
        assert reader.topics() == {'/camera/image_raw': 'sensor_msgs/msg/Image',
                                   '/camera/camera_info': 'sensor_msgs/msg/CameraInfo',
                                   '/ground_truth/pose': 'geometry_msgs/msg/PoseStamped',
                                   '/clock': 'rosgraph_msgs/msg/Clock'}
        back = list(reader.frames())
        back_poses = reader.poses()
    assert len(back) == len(frames)
    for a, b in zip(frames, back):
        assert b.index == a.index and b.stamp_ns == a.stamp_ns and b.frame_id == a.frame_id
        assert b.encoding == encoding and b.image.dtype == a.image.dtype
        assert np.array_equal(b.image, a.image)
        assert b.intrinsics == a.intrinsics
        assert b.camera_info.distortion_model == 'plumb_bob'
        assert np.array_equal(b.camera_info.d, np.zeros(5))
    assert [p.stamp_ns for p in back_poses] == stamps
    for a, b in zip(poses, back_poses):
        assert np.allclose(b.parent_T_child, a.parent_T_child, atol=1e-12)
        assert b.frame_id == 'world' and b.child_frame_id == ''
    # Bag times equal header stamps; /clock ticks once per distinct stamp, in order.
    with AnyReader([path]) as plain:
        clock, bag_times = [], {}
        for connection, bag_time, raw in plain.messages():
            msg = plain.deserialize(raw, connection.msgtype)
            if connection.topic == '/clock':
                clock.append(msg.clock.sec * 10 ** 9 + msg.clock.nanosec)
                assert bag_time == clock[-1]
            else:
                header = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
                assert bag_time == header
                bag_times.setdefault(connection.topic, []).append(bag_time)
    assert clock == stamps
    assert bag_times['/camera/image_raw'] == [f.stamp_ns for f in frames]
    if storage == 'mcap':
        mcap_files = list(path.glob('*.mcap'))
        assert len(mcap_files) == 1
        with open(mcap_files[0], 'rb') as handle:
            mcap = make_reader(handle)
            summary = mcap.get_summary()
            assert mcap.get_header().profile == 'ros2'
            schemas = {s.name: s for s in summary.schemas.values()}
            for name in ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CameraInfo',
                         'geometry_msgs/msg/PoseStamped', 'rosgraph_msgs/msg/Clock'):
                assert schemas[name].encoding == 'ros2msg' and schemas[name].data
            assert b'uint32 step' in schemas['sensor_msgs/msg/Image'].data
            topics = [channel.topic for _, channel, _ in mcap.iter_messages()]
        assert len(topics) == 2 * len(frames) + len(poses) + len(stamps)


def test_round_trip_odometry_and_camera_info(tmp_path):
    frames = _synthetic_frames('rgb8', count=3)
    k = np.array([[41.5, 0, 15.75], [0, 40.25, 11.5], [0, 0, 1]])
    info = CameraInfoData(k=k, p=np.hstack([k * 0.9, np.ones((3, 1))]), d=np.array(
        [-0.1, 0.02, 0.001, -0.002, 0.0, 0.1, 0.2, 0.3]), distortion_model='rational_polynomial',
        width=32, height=24)
    for frame in frames:
        frame.camera_info = info
    rng = np.random.default_rng(3)
    poses = [PoseSample(f.stamp_ns, _rigid(rng), 'odom', 'base_link') for f in frames]
    path = tmp_path / 'odom_bag'
    write_bag(path, frames, poses, gt_topic='/odom', gt_msgtype='nav_msgs/msg/Odometry',
              clock=False, storage='sqlite3')
    with BagReader(path) as reader:
        assert reader.topics()['/odom'] == 'nav_msgs/msg/Odometry'
        assert '/clock' not in reader.topics()
        back = list(reader.frames())
        back_poses = reader.poses('/odom')
    for a, b in zip(poses, back_poses):
        assert np.allclose(b.parent_T_child, a.parent_T_child, atol=1e-12)
        assert (b.frame_id, b.child_frame_id) == ('odom', 'base_link')
    for frame in back:
        assert frame.intrinsics == frames[0].intrinsics
        assert frame.camera_info.distortion_model == 'rational_polynomial'
        assert np.array_equal(frame.camera_info.d, info.d)
        assert np.array_equal(frame.camera_info.p, info.p)


def test_write_bag_refuses_bad_input(tmp_path):
    frames = _synthetic_frames('rgb8', count=2)
    frames[1].intrinsics = None
    with pytest.raises(ValueError, match='frame 1 has no intrinsics'):
        write_bag(tmp_path / 'a', frames)
    assert not (tmp_path / 'a').exists()
    frames = _synthetic_frames('rgb8', count=2)
    frames[1].stamp_ns = frames[0].stamp_ns - 1
    with pytest.raises(ValueError, match='earlier than the previous frame'):
        write_bag(tmp_path / 'b', frames)
    frames = _synthetic_frames('rgb8', count=1)
    frames[0].intrinsics = frames[0].intrinsics.scaled(16, 12)
    with pytest.raises(ValueError, match='calibration is for 16x12 but the image is 32x24'):
        write_bag(tmp_path / 'c', frames)
    (tmp_path / 'exists').mkdir()
    with pytest.raises(FileExistsError):
        write_bag(tmp_path / 'exists', _synthetic_frames('rgb8', count=1))
    with pytest.raises(ValueError, match='storage'):
        write_bag(tmp_path / 'd', _synthetic_frames('rgb8', count=1), storage='rosbag1')


# --- encodings ----------------------------------------------------------------------------

def test_every_raw_and_compressed_encoding(tmp_path):
    rng = np.random.default_rng(7)
    height, width = 5, 7
    rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    alpha = rng.integers(0, 256, (height, width, 1), dtype=np.uint8)
    mono = rng.integers(0, 256, (height, width), dtype=np.uint8)
    deep = rng.integers(0, 65536, (height, width), dtype=np.uint16)
    raw = {  # encoding -> (row bytes, is_bigendian, expected image)
        'mono8': (mono, 0, mono),
        'rgb8': (rgb.reshape(height, -1), 0, rgb),
        'bgr8': (rgb[:, :, ::-1].reshape(height, -1), 0, rgb),
        'rgba8': (np.concatenate([rgb, alpha], 2).reshape(height, -1), 0, rgb),
        'bgra8': (np.concatenate([rgb[:, :, ::-1], alpha], 2).reshape(height, -1), 0, rgb),
        'mono16': (deep.astype('<u2').view(np.uint8).reshape(height, -1), 0, deep),
        'mono16_be': (deep.astype('>u2').view(np.uint8).reshape(height, -1), 1, deep),
    }
    messages = []
    for n, (name, (rows, bigendian, _)) in enumerate(raw.items()):
        encoding = name.split('_')[0]
        step = rows.shape[1] + 3 + n  # padded rows
        messages.append((f'/raw/{name}', 'sensor_msgs/msg/Image', 1000 + n,
                         _image_msg(1000 + n, encoding, height, width, step, _pad(rows, 3 + n),
                                    bigendian)))
    smooth = np.zeros((32, 48, 3), np.uint8)
    smooth[..., 0] = np.linspace(0, 255, 48, dtype=np.uint8)[None]
    smooth[..., 1] = np.linspace(255, 0, 32, dtype=np.uint8)[:, None]
    smooth[..., 2] = 90
    compressed = {
        'png': (cv2.imencode('.png', rgb[:, :, ::-1])[1], rgb, 0),
        'png16': (cv2.imencode('.png', deep)[1], deep, 0),
        'pngmono': (cv2.imencode('.png', mono)[1], mono, 0),
        'jpeg': (cv2.imencode('.jpg', smooth[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])[1],
                 smooth, 4.0),
    }
    for n, (name, (data, _, _)) in enumerate(compressed.items()):
        fmt = 'jpeg' if name == 'jpeg' else 'png'
        msg = T['sensor_msgs/msg/CompressedImage'](header=_header(2000 + n), format=fmt,
                                                   data=np.asarray(data, np.uint8).reshape(-1))
        messages.append((f'/compressed/{name}', 'sensor_msgs/msg/CompressedImage', 2000 + n,
                         msg))
    path = _write_raw(tmp_path / 'encodings', messages)
    with BagReader(path) as reader:
        with pytest.raises(BagError, match='several image topics'):
            reader.frames()
        for name, (_, _, expected) in raw.items():
            (frame,) = reader.frames(image_topic=f'/raw/{name}')
            assert frame.source_encoding == name.split('_')[0]
            assert frame.image.dtype == expected.dtype and np.array_equal(frame.image, expected)
            assert frame.intrinsics is None and frame.camera_info is None
        for name, (_, expected, tolerance) in compressed.items():
            (frame,) = reader.frames(image_topic=f'/compressed/{name}')
            assert frame.image.shape == expected.shape and frame.image.dtype == expected.dtype
            error = np.abs(frame.image.astype(float) - expected.astype(float))
            assert error.mean() <= tolerance, name
    assert frame.encoding == 'rgb8'


@pytest.mark.parametrize('pattern', ['rggb', 'bggr', 'gbrg', 'grbg'])
def test_bayer_demosaic_keeps_the_colour(pattern):
    colour = {'r': 200, 'g': 120, 'b': 40}
    mosaic = np.zeros((8, 10), np.uint8)
    for (dy, dx), channel in zip([(0, 0), (0, 1), (1, 0), (1, 1)], pattern):
        mosaic[dy::2, dx::2] = colour[channel]
    msg = SimpleNamespace(height=8, width=10, encoding=f'bayer_{pattern}8', is_bigendian=0,
                          step=10, data=mosaic.tobytes())
    image, kind = decode_image('sensor_msgs/msg/Image', msg)
    assert kind == 'rgb8' and image.shape == (8, 10, 3)
    assert np.array_equal(image[2:-2, 2:-2].reshape(-1, 3)[0], [200, 120, 40])
    assert np.all(image[2:-2, 2:-2] == [200, 120, 40])


@pytest.mark.parametrize('encoding, order', [('yuv422', 'UYVY'), ('yuv422_yuy2', 'YUYV')])
def test_yuv422_orders(encoding, order):
    values = {'Y': 81, 'U': 90, 'V': 240}  # BT.601 red
    row = np.array([values[c] for c in order] * 2, np.uint8)
    msg = SimpleNamespace(height=2, width=4, encoding=encoding, is_bigendian=0, step=8,
                          data=np.tile(row, 2).tobytes())
    image, _ = decode_image('sensor_msgs/msg/Image', msg)
    assert image.shape == (2, 4, 3)
    assert np.all(image[..., 0] > 200) and np.all(image[..., 1:] < 40)


def test_to_rgb():
    mono = np.arange(12, dtype=np.uint8).reshape(3, 4)
    assert np.array_equal(to_rgb(mono), np.stack([mono] * 3, axis=2))
    deep = np.array([[0, 255, 256, 65535]], np.uint16)
    assert to_rgb(deep)[0, :, 0].tolist() == [0, 0, 1, 255]
    rgb = np.zeros((2, 2, 3), np.uint8)
    assert to_rgb(rgb) is rgb
    frame = CameraFrame(0, 0, mono, 'mono8', '', None)
    assert to_rgb(frame).shape == (3, 4, 3)
    with pytest.raises(ValueError):
        to_rgb(np.zeros((2, 2), np.float32))


def test_decode_image_names_the_problem():
    def msg(encoding, step=4, data=b'\0' * 8, width=4, height=2):
        return SimpleNamespace(height=height, width=width, encoding=encoding, is_bigendian=0,
                               step=step, data=data)
    with pytest.raises(ValueError, match="'32FC1'"):
        decode_image('sensor_msgs/msg/Image', msg('32FC1', step=16, data=b'\0' * 32))
    with pytest.raises(ValueError, match='16-bit Bayer'):
        decode_image('sensor_msgs/msg/Image', msg('bayer_rggb16', step=8, data=b'\0' * 16))
    with pytest.raises(ValueError, match='step 3 is smaller'):
        decode_image('sensor_msgs/msg/Image', msg('mono8', step=3))
    with pytest.raises(ValueError, match='fewer than step x height'):
        decode_image('sensor_msgs/msg/Image', msg('mono8', data=b'\0' * 7))
    with pytest.raises(ValueError, match='zero size'):
        decode_image('sensor_msgs/msg/Image', msg('mono8', width=0, step=0, data=b''))
    with pytest.raises(ValueError, match='could not be decoded'):
        decode_image('sensor_msgs/msg/CompressedImage',
                     SimpleNamespace(format='jpeg', data=b'not a jpeg'))


# --- camera info and ROS 1 ----------------------------------------------------------------

def test_camera_info_at_or_before_the_frame_and_p_when_k_is_zero(tmp_path):
    image = np.zeros((4, 6), np.uint8)
    k = [50.0, 0, 3.0, 0, 51.0, 2.0, 0, 0, 1]
    p = [60.0, 0, 2.5, 0, 0, 61.0, 1.5, 0, 0, 0, 1, 0]
    messages = [
        ('/cam/image_raw', 'sensor_msgs/msg/Image', 10, _image_msg(10, 'mono8', 4, 6, 6, image)),
        ('/cam/camera_info', 'sensor_msgs/msg/CameraInfo', 20, _info_msg(20, k, p, 6, 4)),
        ('/cam/image_raw', 'sensor_msgs/msg/Image', 20, _image_msg(20, 'mono8', 4, 6, 6, image)),
        ('/cam/image_raw', 'sensor_msgs/msg/Image', 30, _image_msg(30, 'mono8', 4, 6, 6, image)),
        ('/cam/camera_info', 'sensor_msgs/msg/CameraInfo', 40, _info_msg(40, [0] * 9, p, 6, 4)),
        ('/cam/image_raw', 'sensor_msgs/msg/Image', 40, _image_msg(40, 'mono8', 4, 6, 6, image)),
        ('/other/camera_info', 'sensor_msgs/msg/CameraInfo', 40, _info_msg(40, k, p, 6, 4)),
    ]
    frames = _read_frames(_write_raw(tmp_path / 'info', messages, storage='sqlite3'))
    assert [f.stamp_ns for f in frames] == [10, 20, 30, 40]
    assert frames[0].intrinsics is None and frames[0].camera_info is None
    assert frames[1].intrinsics == Intrinsics(50.0, 51.0, 3.0, 2.0, 6, 4)
    assert frames[2].intrinsics == frames[1].intrinsics
    assert frames[3].intrinsics == Intrinsics(60.0, 61.0, 2.5, 1.5, 6, 4)  # K zero: P


def test_ros1_bag(tmp_path):
    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    rng = np.random.default_rng(5)
    rgb = rng.integers(0, 256, (3, 4, 3), dtype=np.uint8)
    path = tmp_path / 'camera.bag'

    def header(stamp):
        return types['std_msgs/msg/Header'](seq=0, stamp=types['builtin_interfaces/msg/Time'](
            sec=stamp, nanosec=5), frame_id='/camera')

    with Writer1(path) as writer:
        image_conn = writer.add_connection('/camera/image', 'sensor_msgs/msg/Image',
                                           typestore=store)
        info_conn = writer.add_connection('/camera/camera_info', 'sensor_msgs/msg/CameraInfo',
                                          typestore=store)
        roi = types['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0,
                                                        width=0, do_rectify=False)
        info = types['sensor_msgs/msg/CameraInfo'](
            header=header(1), height=3, width=4, distortion_model='plumb_bob', D=np.zeros(5),
            K=np.zeros(9), R=np.eye(3).reshape(-1),
            P=np.array([9.0, 0, 1.5, 0, 0, 8.0, 1.0, 0, 0, 0, 1, 0]), binning_x=0, binning_y=0,
            roi=roi)
        writer.write(info_conn, 10 ** 9, store.serialize_ros1(info, 'sensor_msgs/msg/CameraInfo'))
        image = types['sensor_msgs/msg/Image'](
            header=header(1), height=3, width=4, encoding='bgr8', is_bigendian=0, step=14,
            data=np.frombuffer(_pad(rgb[:, :, ::-1].reshape(3, -1), 2), np.uint8))
        writer.write(image_conn, 10 ** 9, store.serialize_ros1(image, 'sensor_msgs/msg/Image'))
    (frame,) = _read_frames(path)
    assert frame.stamp_ns == 10 ** 9 + 5 and frame.frame_id == '/camera'
    assert np.array_equal(frame.image, rgb)
    assert frame.intrinsics == Intrinsics(9.0, 8.0, 1.5, 1.0, 4, 3)


# --- errors -------------------------------------------------------------------------------

def _stream_of(encodings, lie=None):
    image = np.arange(12, dtype=np.uint8).reshape(3, 4)
    messages = []
    for i, encoding in enumerate(encodings):
        height, width, step, data = 3, 4, 4, image.tobytes()
        if encoding == 'lie':
            encoding = 'mono8'
            height, width, step, data = lie
        messages.append(('/camera/image_raw', 'sensor_msgs/msg/Image', 100 + i,
                         _image_msg(100 + i, encoding, height, width, step, data)))
    return messages


def test_unsupported_encoding_after_good_frames(tmp_path):
    path = _write_raw(tmp_path / 'bad', _stream_of(['mono8'] * 3 + ['32FC1'] + ['mono8'] * 2))
    delivered = []
    with BagReader(path) as reader:
        with pytest.raises(BagError) as caught:
            for frame in reader.frames():
                delivered.append(frame)
    assert [f.index for f in delivered] == [0, 1, 2]
    error = caught.value
    assert error.topic == '/camera/image_raw' and error.index == 3
    message = str(error)
    assert str(path) in message and "'/camera/image_raw'" in message
    assert 'message index 3' in message and '32FC1' in message


@pytest.mark.parametrize('lie, words', [
    ((3, 4, 4, b'\0' * 11), 'fewer than step x height'),
    ((3, 4, 3, b'\0' * 12), 'step 3 is smaller'),
    ((0, 4, 4, b''), 'zero size'),
])
def test_lying_image_messages(tmp_path, lie, words):
    path = _write_raw(tmp_path / 'lie', _stream_of(['mono8', 'lie', 'mono8'], lie))
    delivered = []
    with BagReader(path) as reader:
        with pytest.raises(BagError, match=f'message index 1: .*{words}'):
            for frame in reader.frames():
                delivered.append(frame)
    assert len(delivered) == 1


@pytest.mark.parametrize('layout', ['folder', 'file'])
def test_truncated_kitti_bag_recovers_leading_frames(tmp_path, layout):
    source = KITTI_BAG / 'kitti06_0-50.mcap'
    if layout == 'folder':
        path = tmp_path / 'kitti06_0-50'
        path.mkdir()
        shutil.copyfile(KITTI_BAG / 'metadata.yaml', path / 'metadata.yaml')
        target = path / 'kitti06_0-50.mcap'
    else:
        path = target = tmp_path / 'cut.mcap'
    shutil.copyfile(source, target)
    with open(target, 'r+b') as handle:
        handle.truncate(int(source.stat().st_size * 0.6))
    recovered = []
    with BagReader(path) as reader:
        assert reader.truncated
        assert KITTI_IMAGE in reader.topics()
        with pytest.raises(BagError, match='truncated') as caught:
            for frame in reader.frames():
                recovered.append(frame)
    assert 1 <= len(recovered) < 51
    assert caught.value.topic == KITTI_IMAGE and caught.value.index == len(recovered)
    assert f'message index {len(recovered)}' in str(caught.value)
    intact = _read_frames(KITTI_BAG)[:len(recovered)]
    for a, b in zip(intact, recovered):
        assert (a.index, a.stamp_ns, a.encoding) == (b.index, b.stamp_ns, b.encoding)
        assert np.array_equal(a.image, b.image)
        assert a.intrinsics == b.intrinsics


def test_unreadable_bags_name_the_path(tmp_path):
    rng = np.random.default_rng(0)
    for name in ('garbage.mcap', 'garbage.bag', 'garbage.db3', 'garbage.bin'):
        path = tmp_path / name
        path.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
        with pytest.raises(BagError, match=re.escape(str(path))):
            BagReader(path)
    magic_only = tmp_path / 'magic.mcap'
    magic_only.write_bytes(b'\x89MCAP0\r\n' + b'\x01')
    with pytest.raises(BagError, match=re.escape(str(magic_only))):
        BagReader(magic_only)
    with pytest.raises(BagError, match='no such bag'):
        BagReader(tmp_path / 'missing')
    empty = tmp_path / 'empty_folder'
    empty.mkdir()
    with pytest.raises(BagError, match='no metadata.yaml'):
        BagReader(empty)


# --- corrupt storage: stop with a clear error, keep everything before it --------------------

CORRUPT_FRAMES = 300  # about 110 frames of 32x96 rgb8 per 1 MiB MCAP chunk: three chunks
CORRUPT_INTRINSICS = Intrinsics(50.0, 50.0, 47.5, 15.5, 96, 32)


def _small_bag(path, storage):
    rng = np.random.default_rng(3)
    frames = [CameraFrame(i, 1_000_000_000 + i * 100_000_000,
                          rng.integers(0, 256, (32, 96, 3), dtype=np.uint8), 'rgb8', 'cam',
                          CORRUPT_INTRINSICS) for i in range(CORRUPT_FRAMES)]
    write_bag(path, frames, frame_id='cam', storage=storage)
    return frames


def _corrupt_second_mcap_chunk(path):
    """Overwrite the start of the second chunk's records; return that chunk's first stamp."""
    target = next(path.glob('*.mcap'))
    with open(target, 'rb') as handle:
        chunks = sorted(make_reader(handle).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3 and all(c.compression == '' for c in chunks)
    second = chunks[1]
    records = second.chunk_start_offset + 9 + 40 + len(second.compression)
    data = bytearray(target.read_bytes())
    data[records:records + 16] = b'\xff' * 16
    target.write_bytes(bytes(data))
    return second.message_start_time


def _damage_middle_sqlite_page(path, kind='leaf'):
    """Fill the first page past the middle of the file of ``kind`` with 0xff bytes.

    ``leaf``: a table b-tree leaf (page type 0x0d; messages' rows); ``overflow``: a page that
    continues a message's data and is not its last (its first 4 bytes, the number of the next
    page, become 0xffffffff). Overwriting only the data of a last overflow page would go
    unnoticed: rosbag2's sqlite3 storage keeps no checksums.
    """
    target = next(path.glob('*.db3'))
    data = bytearray(target.read_bytes())
    page = int.from_bytes(data[16:18], 'big')
    assert page >= 512
    pages = len(data) // page
    for offset in range((len(data) // 2) // page * page, len(data), page):
        following = int.from_bytes(data[offset:offset + 4], 'big')
        if (kind == 'leaf' and data[offset] == 0x0d) or (
                kind == 'overflow' and data[offset] == 0 and 0 < following <= pages):
            data[offset:offset + page] = b'\xff' * page
            target.write_bytes(bytes(data))
            return
    raise AssertionError(f'no {kind} page past the middle of {target}')


def test_corrupt_mcap_chunk_keeps_the_frames_of_the_chunks_before_it(tmp_path):
    intact = _small_bag(tmp_path / 'bag', 'mcap')
    broken_at = _corrupt_second_mcap_chunk(tmp_path / 'bag')
    before = [f for f in intact if f.stamp_ns < broken_at]
    assert 50 < len(before) < CORRUPT_FRAMES // 2
    delivered = []
    with BagReader(tmp_path / 'bag') as reader:
        with pytest.raises(BagError, match='bag unreadable after the previous message') as caught:
            for frame in reader.frames():
                delivered.append(frame)
        items = list(reader.frames_with_errors())
    assert str(tmp_path / 'bag') in str(caught.value)
    assert caught.value.index == len(before) and f'message index {len(before)}' in str(
        caught.value)
    assert [(f.index, f.stamp_ns) for f in delivered] == [(f.index, f.stamp_ns) for f in before]
    assert all(np.array_equal(a.image, b.image) for a, b in zip(delivered, before))
    assert all(f.intrinsics == CORRUPT_INTRINSICS for f in delivered)
    *frames, last = items
    assert len(frames) == len(before) and not any(hasattr(f, 'reason') for f in frames)
    assert last.fatal and last.index == len(before) and 'unreadable' in last.reason


@pytest.mark.parametrize('kind', ['leaf', 'overflow'])
def test_damaged_sqlite_page_keeps_the_messages_before_it(tmp_path, kind):
    intact = _small_bag(tmp_path / 'bag', 'sqlite3')
    _damage_middle_sqlite_page(tmp_path / 'bag', kind)
    delivered = []
    with BagReader(tmp_path / 'bag') as reader:
        # A damaged leaf fails rosbags' message count: the bag is read row by row instead.
        assert reader.truncated == (kind == 'leaf')
        with pytest.raises(BagError, match='damaged after message' if kind == 'leaf' else
                           'bag unreadable after the previous message') as caught:
            for frame in reader.frames():
                delivered.append(frame)
    assert str(tmp_path / 'bag') in str(caught.value)
    assert 'malformed' in str(caught.value)
    assert 10 < len(delivered) < CORRUPT_FRAMES
    assert caught.value.index == len(delivered)
    for a, b in zip(delivered, intact):
        assert (a.index, a.stamp_ns) == (b.index, b.stamp_ns)
        assert np.array_equal(a.image, b.image) and a.intrinsics == CORRUPT_INTRINSICS


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_replay_of_a_corrupt_bag_stops_naming_it_and_keeps_what_came_before(tmp_path, capsys,
                                                                            storage):
    import argparse
    import json
    import torch
    from tcsfm_ros.cli import replay as replay_cli
    from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
    from tcsfm_ros.core.config import Config, ModelConfig
    from tcsfm_ros.evaluation.trajectory import read_kitti
    from tcsfm_ros.replay import replay, ReplayError, ReplayStopped

    bag = tmp_path / 'bag'
    _small_bag(bag, storage)
    if storage == 'mcap':
        _corrupt_second_mcap_chunk(bag)
    else:
        _damage_middle_sqlite_page(bag)
    with BagReader(bag) as reader:
        readable = sum(not hasattr(item, 'reason') for item in reader.frames_with_errors())
    model = ModelConfig(image_height=32, image_width=96, encoder_width=8,
                        egomotion_channels=(8, 8, 16, 16, 32, 32, 32))
    torch.manual_seed(0)
    with pytest.raises(ReplayStopped) as caught:
        replay(bag, tmp_path / 'out', networks=build_networks(model), config=Config(model=model),
               overrides={'egomotion.iterations': 1, 'scale.mode': 'fixed'}, device='cpu',
               progress=False, preview_every=0, video=False)
    message = str(caught.value)
    assert str(bag) in message and f'image message {readable}' in message
    assert f'{readable} image messages before it were replayed' in message
    result = caught.value.result
    assert len(result.frames) == readable + 1 and len(result.tracked) == readable
    assert result.frames[-1].status == 'gap' and result.frames[-1].reason
    out = tmp_path / 'out'
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['tracked'] == readable and metrics['stopped']['index'] == readable
    assert read_kitti(out / 'odom_T_base.kitti.txt').shape == (readable, 4, 4)
    assert len((out / 'frames.csv').read_text().splitlines()) == readable + 2
    with BagReader(out / 'bag') as reader:
        assert len(reader.poses('/odom')) == readable
    if storage != 'mcap':
        return
    # The command line says so and exits non-zero (once: replays are slow on a busy machine).
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, Config(model=model), *build_networks(model))
    parser = argparse.ArgumentParser()
    replay_cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(['replay', str(bag), '--out', str(tmp_path / 'cli'), '--model',
                              str(checkpoint), '--set', 'egomotion.iterations=1',
                              'scale.mode=fixed', '--device', 'cpu', '--quiet', '--no-video'])
    assert issubclass(ReplayStopped, ReplayError)
    assert args.handler(args) == 2
    assert f'tcsfm replay: {bag}: reading stopped' in capsys.readouterr().err
    assert (tmp_path / 'cli' / 'metrics.json').is_file()
