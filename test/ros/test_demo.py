"""``tcsfm demo`` over real DDS: a short synthetic drive through a vo_node process, evaluated.

12 frames at 64x192 with fixed random weights of the tiny model: every frame sent must come
back as a pose, the report and metrics must be written, the metrics must be those of the
recorded trajectory against the exact synthetic poses, and the live trajectory must be the
one ``tcsfm replay`` computes from the same bag.
"""

import json

import numpy as np
import pytest

pytest.importorskip('rclpy')

from rosbags.highlevel import AnyReader  # noqa: E402,I100 (after the importorskip)
import torch  # noqa: E402

from tcsfm_ros.cli.main import main  # noqa: E402
from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint  # noqa: E402
from tcsfm_ros.core.config import Config, ModelConfig  # noqa: E402
from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence  # noqa: E402
from tcsfm_ros.demo import base_T_camera, DEMO_FILES, run_demo  # noqa: E402
from tcsfm_ros.evaluation import kitti_odometry  # noqa: E402
from tcsfm_ros.evaluation.trajectory import read_kitti  # noqa: E402
from tcsfm_ros.replay import OUTPUT_FILES, replay  # noqa: E402

FRAMES, SEED = 12, 900
MODEL = ModelConfig(image_height=64, image_width=192, encoder_width=16,
                    egomotion_channels=(16, 16, 32, 32, 64, 64, 64))


@pytest.fixture(scope='module')
def demo(tmp_path_factory):
    folder = tmp_path_factory.mktemp('demo')
    torch.manual_seed(0)
    checkpoint = folder / 'tiny.pt'
    save_checkpoint(checkpoint, Config(model=MODEL), *build_networks(MODEL),
                    metadata={'what': 'fixed random weights for the demo test'})
    out = folder / 'out'
    lines = []
    result = run_demo(out, model=checkpoint, frames=FRAMES, seed=SEED, rate=2.0,
                      device='cpu', preview_every=4, log=lines.append)
    return result, checkpoint, out, lines


@pytest.mark.slow
def test_every_frame_sent_comes_back_and_the_report_is_written(demo):
    result, _, out, lines = demo
    assert result.frames_sent == FRAMES and result.frames_received == FRAMES
    assert result.frames_tracked == FRAMES and result.node_returncode == 0
    for name in list(OUTPUT_FILES) + list(DEMO_FILES):
        assert (out / name.rstrip('/')).exists(), name
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['frames'] == FRAMES and metrics['tracked'] == FRAMES and not metrics['gaps']
    assert metrics['demo']['node_diagnostics']['processed'] == str(FRAMES)
    assert metrics['demo']['node_diagnostics']['queue_mode'] == 'all'
    assert metrics['demo']['recorded'] == {'/odom': FRAMES, '/path': FRAMES,
                                           '/depth/image': FRAMES,
                                           '/depth/camera_info': FRAMES}
    report = (out / 'report.md').read_text()
    assert f'**{FRAMES} of {FRAMES} frames tracked**' in report and '## The live run' in report
    assert len(list((out / 'depth').glob('*.png'))) == 3
    assert any('played 12 images' in line for line in lines)


@pytest.mark.slow
def test_metrics_are_the_trajectory_against_the_synthetic_ground_truth(demo):
    _, _, out, _ = demo
    metrics = json.loads((out / 'metrics.json').read_text())
    sequence = SyntheticSequence(SEED, SyntheticConfig(frames=FRAMES, width=192, height=64,
                                                       moving_objects=2))
    truth = sequence.world_T_camera
    assert metrics['ground_truth']['frames_evaluated'] == FRAMES
    steps = np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1)
    assert metrics['ground_truth']['path_length_m'] == pytest.approx(steps.sum(), rel=1e-6)
    # Recompute the Sim(3) ATE from the written trajectory and the exact poses.
    estimate = read_kitti(out / 'odom_T_base.kitti.txt')
    extrinsic = base_T_camera(Config(model=MODEL))
    gt_base = extrinsic @ (np.linalg.inv(truth[0]) @ truth) @ np.linalg.inv(extrinsic)
    estimate = np.linalg.inv(estimate[0]) @ estimate
    expected = kitti_odometry.evaluate(gt_base, estimate, '7dof',
                                       metrics['ground_truth']['segment_lengths_m'])
    assert metrics['ate_m']['sim3'] == pytest.approx(expected.ate_m, rel=1e-6)
    assert metrics['ate_m']['raw'] > 0


@pytest.mark.slow
def test_the_live_trajectory_is_the_replay_trajectory_and_the_bag_has_it(demo, tmp_path):
    _, checkpoint, out, _ = demo
    offline = replay(out / 'input_bag', tmp_path / 'replay', model=checkpoint, device='cpu',
                     progress=False, preview_every=0, video=False)
    poses = np.stack([r.odom_T_base for r in offline.tracked])
    live = read_kitti(out / 'odom_T_base.kitti.txt')
    assert live.shape == (FRAMES, 4, 4) and np.abs(live - poses).max() < 1e-5
    with AnyReader([out / 'bag']) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts['/odom'] == counts['/tf'] == counts['/depth/image'] == FRAMES
        assert counts['/camera/image_raw'] == FRAMES and counts['/clock'] == FRAMES
        odometry = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(
            [c for c in reader.connections if c.topic == '/odom'])]
    assert [o.header.frame_id for o in odometry] == ['odom'] * FRAMES
    position = odometry[-1].pose.pose.position
    assert np.allclose([position.x, position.y, position.z], live[-1, :3, 3], atol=1e-6)
    # MCAP with a schema (message definition) per channel, as the bag viewers need.
    from mcap.reader import make_reader
    with open(next((out / 'bag').glob('*.mcap')), 'rb') as handle:
        summary = make_reader(handle).get_summary()
    schemas = {s.id: s for s in summary.schemas.values()}
    for channel in summary.channels.values():
        schema = schemas[channel.schema_id]
        assert schema.encoding == 'ros2msg' and schema.data, channel.topic


def test_no_model_is_a_clear_error(tmp_path, monkeypatch, capsys):
    import tcsfm_ros.demo.run as module
    monkeypatch.setattr(module, 'find_shipped_model', lambda: None)
    assert main(['demo', '--out', str(tmp_path / 'out')]) == 2
    error = capsys.readouterr().err
    assert 'no shipped model found' in error and '--model' in error
    assert main(['demo', '--out', str(tmp_path / 'out'), '--model',
                 str(tmp_path / 'missing.pt')]) == 2
    assert 'missing.pt: no such model file' in capsys.readouterr().err
