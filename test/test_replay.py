"""``tcsfm replay``: the node's pipeline over a bag, without DDS, with gaps and evaluation."""

import argparse
import json
import math
from pathlib import Path
import sys

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from tcsfm_ros.cli import replay as replay_cli
from tcsfm_ros.core.checkpoint import build_networks, load_checkpoint, save_checkpoint
from tcsfm_ros.core.config import (Config, ConfigError, EgomotionConfig, ModelConfig,
                                   Parameterisation, ScaleConfig)
from tcsfm_ros.core.geometry.rotations import matrix_to_quaternion, quaternion_to_matrix
from tcsfm_ros.core.session import SessionFrame, TRACKED, TrackingSession
from tcsfm_ros.core.tracker import base_T_camera_matrix, Tracker
from tcsfm_ros.data.bags import BagReader, BagWriter, CameraInfoData, PoseSample
from tcsfm_ros.evaluation.trajectory import read_kitti, read_tum
from tcsfm_ros.replay import (find_default_model, OUTPUT_FILES, parse_overrides,
                              replay, ReplayError, segment_lengths)

sys.path.insert(0, str(Path(__file__).resolve().parent / 'core'))
from oracle import (HEIGHT, INTRINSICS, MAX_DEPTH, MIN_DEPTH, oracle_networks,  # noqa: E402,I100
                    render_sequence, WIDTH)

from reference import shared_dir  # noqa: E402,I100

KITTI_BAG = shared_dir() / 'data' / 'bags' / 'kitti06_0-50'
TINY = ModelConfig(image_height=HEIGHT, image_width=WIDTH, encoder_width=16,
                   egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
FRAMES = 12
PERIOD_NS = 100_000_000
START_NS = 1_000_000_000


def _stamp(i):
    return START_NS + i * PERIOD_NS


def _oracle_config():
    model = ModelConfig(image_height=HEIGHT, image_width=WIDTH, min_depth=MIN_DEPTH,
                        max_depth=MAX_DEPTH, parameterisation=Parameterisation.SE3_EXP)
    return Config(model=model, egomotion=EgomotionConfig(iterations=1),
                  scale=ScaleConfig(mode='network'))


@pytest.fixture(scope='module')
def sequence():
    return render_sequence(FRAMES)


@pytest.fixture(scope='module')
def oracle_bag(sequence, tmp_path_factory):
    """Oracle frames, plus an unsupported-encoding and a corrupt image message between them."""
    images, _, poses = sequence
    path = tmp_path_factory.mktemp('bags') / 'oracle'
    image_topic, info_topic = '/camera/image_raw', '/camera/camera_info'
    with BagWriter(path) as writer:
        for i, image in enumerate(images):
            stamp = _stamp(i)
            writer.write(
                '/ground_truth/pose', 'geometry_msgs/msg/PoseStamped',
                writer.types['geometry_msgs/msg/PoseStamped'](
                    header=writer.header(stamp, 'world'), pose=writer.pose(poses[i].numpy())),
                stamp)
            writer.write_image(image_topic, stamp, 'camera_optical_frame', image, 'rgb8')
            writer.write_camera_info(info_topic, stamp, 'camera_optical_frame', INTRINSICS)
            if i == 3:  # a float image the decoder refuses
                writer.write_image(image_topic, stamp + PERIOD_NS // 3, 'camera_optical_frame',
                                   np.ones((HEIGHT, WIDTH), np.float32))
            if i == 6:  # bytes that are not a CDR Image
                writer._writer.write(writer._connections[image_topic], stamp + PERIOD_NS // 2,
                                     b'\x00\x01\x00\x00broken')
    return path


@pytest.fixture(scope='module')
def oracle_replay(sequence, oracle_bag, tmp_path_factory):
    images, depths, poses = sequence
    out = tmp_path_factory.mktemp('replay') / 'out'
    networks = oracle_networks(images, depths, poses, Parameterisation.SE3_EXP)
    return replay(oracle_bag, out, networks=networks, config=_oracle_config(),
                  gt_topic='/ground_truth/pose', device='cpu', progress=False,
                  preview_every=4)


def test_every_frame_is_a_pose_or_an_explicit_gap(oracle_replay):
    records = oracle_replay.frames
    assert len(records) == FRAMES + 2
    assert [r.index for r in records] == list(range(FRAMES + 2))
    gaps = oracle_replay.gaps
    assert len(gaps) == 2 and len(oracle_replay.tracked) == FRAMES
    assert gaps[0].index == 4 and 'unsupported image encoding' in gaps[0].reason
    assert gaps[1].index == 8 and 'deserialise' in gaps[1].reason
    # The frames after each bad message were processed.
    assert all(r.status == 'tracked' for r in records if r not in gaps)
    assert [r.stamp_ns for r in oracle_replay.tracked] == [_stamp(i) for i in range(FRAMES)]


def test_oracle_replay_is_exact_and_writes_every_file(oracle_replay):
    out = oracle_replay.out
    for name in OUTPUT_FILES:
        assert (out / name.rstrip('/')).exists(), name
    assert len(list((out / 'depth').glob('*.png'))) == 3
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['frames'] == FRAMES + 2 and metrics['tracked'] == FRAMES
    assert len(metrics['gaps']) == 2
    assert metrics['ate_m']['raw'] < 1e-4 and metrics['ate_m']['sim3'] < 1e-4
    assert metrics['ground_truth']['segment_lengths_m'] == [10.0]
    raw = metrics['evaluation']['raw']
    assert raw['num_segments'] >= 1 and raw['t_err_percent'] < 1e-2
    assert '10' in raw['per_length']
    assert metrics['timings_ms']['depth']['count'] == FRAMES
    report = (out / 'report.md').read_text()
    assert 'unsupported image encoding' in report and '| raw |' in report


def test_trajectory_files_parse_back(oracle_replay):
    out = oracle_replay.out
    poses = np.stack([r.odom_T_base for r in oracle_replay.tracked])
    kitti = read_kitti(out / 'odom_T_base.kitti.txt')
    assert kitti.shape == (FRAMES, 4, 4) and np.abs(kitti - poses).max() < 1e-6
    stamps, tum = read_tum(out / 'odom_T_base.tum.txt')
    assert np.allclose(stamps, [_stamp(i) * 1e-9 for i in range(FRAMES)], atol=1e-6)
    assert np.abs(tum[:, :3, 3] - poses[:, :3, 3]).max() < 1e-6
    camera = read_kitti(out / 'camera.kitti.txt')
    assert np.abs(camera[0] - np.eye(4)).max() < 1e-9
    # Driving forward: the camera moves along its optical axis, the base along +x.
    assert camera[-1][2, 3] > 10 and poses[-1][0, 3] > 10
    rows = (out / 'frames.csv').read_text().splitlines()
    assert rows[0].startswith('index,stamp_ns,status') and len(rows) == FRAMES + 3


def test_output_bag_reads_back(oracle_replay):
    bag = oracle_replay.out / 'bag'
    with BagReader(bag) as reader:
        topics = reader.topics()
        assert topics['/odom'] == 'nav_msgs/msg/Odometry'
        assert topics['/path'] == 'nav_msgs/msg/Path'
        assert topics['/depth/image'] == 'sensor_msgs/msg/Image'
        assert topics['/depth/camera_info'] == 'sensor_msgs/msg/CameraInfo'
        assert '/clock' in topics and '/tf' in topics
        odometry = reader.poses('/odom')
    assert len(odometry) == FRAMES
    assert [p.stamp_ns for p in odometry] == [_stamp(i) for i in range(FRAMES)]
    assert all(p.frame_id == 'odom' and p.child_frame_id == 'base_link' for p in odometry)
    expected = np.stack([r.odom_T_base for r in oracle_replay.tracked])
    # Quaternions re-orthonormalise the float32-integrated rotations (~1e-7).
    assert np.abs(np.stack([p.parent_T_child for p in odometry]) - expected).max() < 1e-6
    with AnyReader([bag]) as reader:
        depth = [reader.deserialize(raw, c.msgtype)
                 for c, _, raw in reader.messages([c for c in reader.connections
                                                   if c.topic == '/depth/image'])]
        paths = [reader.deserialize(raw, c.msgtype)
                 for c, _, raw in reader.messages([c for c in reader.connections
                                                   if c.topic == '/path'])]
    assert len(depth) == FRAMES and depth[0].encoding == '32FC1'
    assert depth[0].header.frame_id == 'camera_optical_frame'
    values = np.frombuffer(bytes(depth[0].data), np.float32).reshape(HEIGHT, WIDTH)
    assert np.isfinite(values).mean() > 0.5 and np.nanmin(values) > 0
    assert [len(p.poses) for p in paths] == list(range(1, FRAMES + 1))


def test_stamp_going_back_restarts_and_keeps_the_pose_continuous(sequence):
    images, depths, poses = sequence
    config = _oracle_config()
    session = TrackingSession(Tracker(config, oracle_networks(
        images, depths, poses, Parameterisation.SE3_EXP), 'cpu'))
    steps = [session.track(SessionFrame(stamp_ns=_stamp(i), image=images[i],
                                        intrinsics=INTRINSICS)) for i in range(6)]
    # The bag loops: stamps go back, the camera continues (frames 6.. of the drive).
    steps += [session.track(SessionFrame(stamp_ns=_stamp(i - 6), image=images[i],
                                         intrinsics=INTRINSICS)) for i in range(6, 9)]
    assert all(s.status == TRACKED for s in steps)
    assert steps[6].restarted.startswith('stamp went back') and session.restarts == 1
    assert steps[6].previous_odom_T_base is None
    assert np.abs(steps[6].odom_T_base - steps[5].odom_T_base).max() < 1e-12
    step = steps[7].odom_T_base[:3, 3] - steps[6].odom_T_base[:3, 3]
    assert 0.9 < np.linalg.norm(step) < 1.1   # tracking goes on at 1 m per frame


def test_replay_matches_the_node_conventions():
    import tcsfm_ros.replay as module
    from tcsfm_ros.core.session import LOST_QUALITY
    from tcsfm_ros.ros.params import NodeParameters
    node = NodeParameters()
    assert (node.odom_frame, node.base_frame) == (module.ODOM_FRAME, module.BASE_FRAME)
    assert node.path_max_length == module.PATH_MAX_LENGTH
    assert node.lost_quality == LOST_QUALITY


def test_pose_covariance_known_answers():
    from tcsfm_ros.core.session import (BASE_POSITION_VARIANCE, BASE_ROTATION_VARIANCE,
                                        LOST_VARIANCE, pose_covariance)
    values, lost = pose_covariance(0.0)
    diagonal = np.diag(values.reshape(6, 6))
    assert not lost and np.allclose(diagonal, [BASE_POSITION_VARIANCE] * 3
                                    + [BASE_ROTATION_VARIANCE] * 3)
    values, _ = pose_covariance(0.03)  # a tenth of the lost threshold doubles it
    assert np.allclose(np.diag(values.reshape(6, 6)), 2 * diagonal)
    for quality in (float('nan'), 0.31):
        values, lost = pose_covariance(quality)
        assert lost and np.all(np.diag(values.reshape(6, 6)) == LOST_VARIANCE)
        assert np.isfinite(values).all()


def test_config_overrides_and_default_model(tmp_path):
    overrides = parse_overrides(['egomotion.iterations=1', 'scale.mode=fixed',
                                 'camera.base_T_camera_xyz=[0.1, 0, 1.5]'])
    assert overrides == {'egomotion.iterations': 1, 'scale.mode': 'fixed',
                         'camera.base_T_camera_xyz': (0.1, 0, 1.5)}
    with pytest.raises(ReplayError, match='section'):
        parse_overrides(['iterations'])
    found = find_default_model()
    assert found is None or found.suffix == '.pt'
    assert segment_lengths(59.9) == [10.0, 20.0, 25.0, 50.0]
    assert segment_lengths(350.0) == [100.0, 200.0, 300.0]


def test_cli_replays_the_kitti_bag_end_to_end(tmp_path, capsys):
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, Config(model=TINY), *build_networks(TINY))
    parser = argparse.ArgumentParser()
    replay_cli.add_parser(parser.add_subparsers())
    out = tmp_path / 'out'
    args = parser.parse_args(['replay', str(KITTI_BAG), '--out', str(out), '--model',
                              str(checkpoint), '--gt-topic', '/kitti/ground_truth/pose',
                              '--set', 'egomotion.iterations=1', '--device', 'cpu',
                              '--quiet', '--no-video', '--preview-every', '25'])
    assert args.handler(args) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['frames'] == 51 and metrics['tracked'] == 51 and not metrics['gaps']
    assert metrics['ground_truth']['frames_evaluated'] == 51
    assert metrics['ground_truth']['segment_lengths_m'] == [10.0, 20.0, 25.0, 50.0]
    assert metrics['config']['egomotion']['iterations'] == 1
    for name in ('raw', 'scale', 'sim3'):
        assert np.isfinite(metrics['ate_m'][name])
    with BagReader(out / 'bag') as reader:
        assert len(reader.poses('/odom')) == 51
    assert read_kitti(out / 'odom_T_base.kitti.txt').shape == (51, 4, 4)
    assert (out / 'trajectory.png').stat().st_size > 1000
    assert '51/51 frames tracked' in capsys.readouterr().out
    # A second run into the same folder is refused unless told to overwrite.
    assert args.handler(args) == 2


def test_the_only_pose_topic_is_the_ground_truth_without_gt_topic(sequence, oracle_bag, tmp_path):
    images, depths, poses = sequence
    notes = []
    result = replay(oracle_bag, tmp_path / 'out', networks=oracle_networks(
        images, depths, poses, Parameterisation.SE3_EXP), config=_oracle_config(),
        device='cpu', progress=False, preview_every=0, video=False, log=notes.append)
    assert 'ate_m' in result.metrics
    assert len(notes) == 1 and '/ground_truth/pose' in notes[0] and '--gt-topic' in notes[0]
    metrics = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert metrics['ground_truth']['source'].startswith('bag topic /ground_truth/pose')
    assert metrics['ground_truth']['frames_evaluated'] == FRAMES
    assert metrics['ate_m']['raw'] < 1e-4
    report = (tmp_path / 'out' / 'report.md').read_text()
    assert '## Accuracy' in report and '| raw |' in report
    assert 'using /ground_truth/pose' in report


def test_several_pose_topics_are_listed_and_none_is_guessed(tmp_path):
    from tcsfm_ros.replay.ground_truth import automatic_topic
    bag = tmp_path / 'two_poses'
    with BagWriter(bag) as writer:
        for topic in ('/gt/a', '/gt/b'):
            writer.write(topic, 'geometry_msgs/msg/PoseStamped',
                         writer.types['geometry_msgs/msg/PoseStamped'](
                             header=writer.header(_stamp(0), 'world'),
                             pose=writer.pose(np.eye(4))), _stamp(0))
    notes = []
    with BagReader(bag) as reader:
        topic, lines = automatic_topic(reader, '/camera/image_raw', notes.append)
    assert topic is None and lines
    assert '/gt/a' in notes[0] and '/gt/b' in notes[0] and '--gt-topic' in notes[0]


# --- issue 23: a refused CameraInfo in a bag, pft.average_last following pft.epochs ---------

def _calibration(d, intrinsics=INTRINSICS):
    i = intrinsics
    k = np.array([[i.fx, 0.0, i.cx], [0.0, i.fy, i.cy], [0.0, 0.0, 1.0]])
    return CameraInfoData(k=k, p=np.hstack([k, np.zeros((3, 1))]), d=np.asarray(d, float),
                          distortion_model='plumb_bob', width=i.width, height=i.height)


def _bag_with_cameras(path, images, cameras):
    """Write ``images`` with ``cameras[i]`` (a CameraInfoData, or None: none) before each."""
    with BagWriter(path) as writer:
        for i, (image, camera) in enumerate(zip(images, cameras)):
            if camera is not None:
                writer.write_camera_info('/camera/camera_info', _stamp(i),
                                         'camera_optical_frame', camera)
            writer.write_image('/camera/image_raw', _stamp(i), 'camera_optical_frame', image,
                               'rgb8')
    return path


NAN_D = [float('nan')] * 5
ABSURD_D = [50.0, -80.0, 0.0, 0.0, 100.0]


def test_a_refused_camera_info_keeps_the_previous_camera_as_the_node(sequence, tmp_path):
    images, depths, poses = sequence
    good = _calibration([0.0] * 5)
    cameras = [good] * 6 + [_calibration(NAN_D), None, _calibration(ABSURD_D), None] + [good] * 2
    bag = _bag_with_cameras(tmp_path / 'bad_info', images, cameras)
    result = replay(bag, tmp_path / 'out', networks=oracle_networks(
        images, depths, poses, Parameterisation.SE3_EXP), config=_oracle_config(),
        gt_topic=None, gt_auto=False, device='cpu', progress=False, preview_every=0,
        video=False)
    # Every frame tracked with the last good camera (the oracle's exact poses), nothing
    # restarted, and each refusal listed once with the frames it was the camera of.
    assert len(result.tracked) == FRAMES and not result.metrics['restarts']
    for record, pose in zip(result.frames, poses):
        expected = np.linalg.inv(poses[0].numpy()) @ pose.numpy()
        base_T_camera = base_T_camera_matrix(_oracle_config().camera)
        expected = base_T_camera @ expected @ np.linalg.inv(base_T_camera)
        assert np.abs(record.odom_T_base - expected).max() < 1e-4
    rejected = result.metrics['camera_info_rejected']
    assert [(r['first_index'], r['frames'], r['previous_camera_kept']) for r in rejected] == [
        (6, 2, 2), (8, 2, 2)]
    assert rejected[0]['reason'] == 'camera_info rejected: D is not finite: [nan, nan, nan, ' \
        'nan, nan]'
    assert rejected[1]['reason'].startswith('camera_info rejected: the plumb_bob distortion D '
                                            '= [50, -80, 0, 0, 100] does not invert over the '
                                            '192x64 image: ')
    assert 'looks wrong' in rejected[1]['reason']
    report = (tmp_path / 'out' / 'report.md').read_text()
    assert 'CameraInfo rejected from frame 6 on (2 frame(s); the previous camera kept for 2, ' \
        'the other 0 are gaps): camera_info rejected: D is not finite' in report
    metrics = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert metrics['camera_info_rejected'] == rejected


def test_a_bag_whose_first_camera_info_is_refused_has_gaps_with_the_reason(sequence, tmp_path):
    images, depths, poses = sequence
    cameras = [_calibration(ABSURD_D)] * 3 + [_calibration([0.0] * 5)] * (FRAMES - 3)
    bag = _bag_with_cameras(tmp_path / 'bad_first', images, cameras)
    result = replay(bag, tmp_path / 'out', networks=oracle_networks(
        images, depths, poses, Parameterisation.SE3_EXP), config=_oracle_config(),
        gt_auto=False, device='cpu', progress=False, preview_every=0, video=False)
    assert [r.index for r in result.gaps] == [0, 1, 2]
    for record in result.gaps:
        assert record.reason.startswith('camera_info rejected: the plumb_bob distortion D = '
                                        '[50, -80, 0, 0, 100] does not invert')
    assert [r.index for r in result.tracked] == list(range(3, FRAMES))
    (entry,) = result.metrics['camera_info_rejected']
    assert (entry['first_index'], entry['frames'], entry['previous_camera_kept']) == (0, 3, 0)


def test_pft_average_last_follows_epochs_unless_given(sequence, tmp_path, capsys):
    assert Config().pft.averaged_epochs == 5 and Config().pft.average_last == 0
    config = Config().with_overrides({'pft.mode': 'continual', 'pft.epochs': 3})
    assert config.pft.averaged_epochs == 3
    assert Config.from_dict(config.to_dict()) == config
    assert Config.from_dict({'pft': {'epochs': 2, 'average_last': None}}).pft.averaged_epochs == 2
    assert Config().with_overrides({'pft.epochs': 8, 'pft.average_last': 8}).pft \
        .averaged_epochs == 8
    with pytest.raises(ConfigError, match=r'pft.average_last: must be an integer in 1..epochs '
                       r'\(3\), or 0 for min\(5, epochs\), got 4'):
        Config().with_overrides({'pft.epochs': 3, 'pft.average_last': 4})
    # A checkpoint embeds the unset value and gives it back.
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, Config(model=TINY), *build_networks(TINY))
    assert load_checkpoint(checkpoint).config.pft.average_last == 0
    # The command of the issue runs (it stopped at 'got 5' before).
    images, _, _ = sequence
    bag = _bag_with_cameras(tmp_path / 'four', images[:4], [_calibration([0.0] * 5)] * 4)
    parser = argparse.ArgumentParser()
    replay_cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(['replay', str(bag), '--out', str(tmp_path / 'out'), '--model',
                              str(checkpoint), '--set', 'pft.mode=continual', 'pft.epochs=3',
                              'egomotion.iterations=1', '--device', 'cpu', '--quiet',
                              '--no-video', '--preview-every', '0', '--no-auto-gt'])
    assert args.handler(args) == 0, capsys.readouterr()
    metrics = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert metrics['tracked'] == 4 and metrics['config']['pft'] == {
        'mode': 'continual', 'epochs': 3, 'average_last': 0, 'learning_rate': 2e-4,
        'prior_weight': 0.1}


def test_ground_truth_slerp_is_the_rotations_one(sequence):
    """Interpolated GT rotations: rotations.slerp, as the replay's own copy gave (1e-12)."""
    from tcsfm_ros.replay.ground_truth import interpolate

    def old_slerp(q0, q1, alpha):  # the copy ground_truth.py had
        if float(np.dot(q0, q1)) < 0:
            q1 = -q1
        dot = min(abs(float(np.dot(q0, q1))), 1.0)
        if dot > 0.9995:
            q = q0 + alpha * (q1 - q0)
        else:
            theta = math.acos(dot)
            q = (math.sin((1 - alpha) * theta) * q0 + math.sin(alpha * theta) * q1) \
                / math.sin(theta)
        return q / np.linalg.norm(q)

    rng = np.random.default_rng(3)
    samples, expected, stamps = [], [], []
    for i in range(40):
        q = rng.normal(size=4)
        pose = np.eye(4)
        pose[:3, :3] = quaternion_to_matrix(q / np.linalg.norm(q))
        pose[:3, 3] = rng.normal(size=3)
        samples.append(PoseSample(_stamp(i), pose, 'world', 'camera'))
    for i in range(39):  # near, far and opposite-hemisphere pairs; alpha in (0, 1)
        alpha = rng.uniform(0.05, 0.95)
        stamps.append(_stamp(i) + int(alpha * PERIOD_NS))
        alpha = (stamps[-1] - _stamp(i)) / PERIOD_NS
        q0, q1 = (matrix_to_quaternion(samples[j].parent_T_child[:3, :3]) for j in (i, i + 1))
        expected.append(quaternion_to_matrix(old_slerp(q0, q1, alpha)))
    for i in range(5):  # and two close orientations (the normalised-lerp branch)
        pose = samples[i].parent_T_child.copy()
        pose[:3, :3] = pose[:3, :3] @ quaternion_to_matrix(np.array([0.0, 0.0, 0.01, 1.0]))
        samples.append(PoseSample(_stamp(100 + 2 * i), samples[i].parent_T_child, 'world', 'c'))
        samples.append(PoseSample(_stamp(101 + 2 * i), pose, 'world', 'c'))
        stamps.append(_stamp(100 + 2 * i) + PERIOD_NS // 4)
        q0, q1 = (matrix_to_quaternion(s.parent_T_child[:3, :3]) for s in samples[-2:])
        expected.append(quaternion_to_matrix(old_slerp(q0, q1, 0.25)))
    for pose, rotation in zip(interpolate(samples, stamps), expected):
        assert np.abs(pose[:3, :3] - rotation).max() < 1e-12
