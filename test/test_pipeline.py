"""FramePipeline without ROS: known answers for status, twist, REP-118 depth, the camera."""

from pathlib import Path
import re
import sys
import time

import numpy as np
import pytest
import torch

import tcsfm_ros.camera.undistort as undistort_module
from tcsfm_ros.camera.undistort import Undistorter
from tcsfm_ros.core.config import (Config, EgomotionConfig, InputConfig, ModelConfig,
                                   Parameterisation, ScaleConfig)
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.tracker import base_T_camera_matrix, Tracker
from tcsfm_ros.pipeline import (depth_for_message, FramePipeline, PENDING, REJECTED, SKIPPED,
                                TRACKED, twist)

sys.path.insert(0, str(Path(__file__).resolve().parent / 'core'))
from oracle import (HEIGHT, INTRINSICS, MAX_DEPTH, MIN_DEPTH, oracle_networks,  # noqa: E402,I100
                    render_sequence, WIDTH)

PERIOD_NS = 100_000_000


def _k(intrinsics):
    i = intrinsics
    return [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]


def _p(intrinsics):
    i = intrinsics
    return [i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0]


def _set(pipeline, intrinsics):
    return pipeline.set_camera(_k(intrinsics), _p(intrinsics), [0.0] * 5, 'plumb_bob',
                               intrinsics.width, intrinsics.height)


@pytest.fixture(scope='module')
def sequence():
    return render_sequence(6)


def _pipeline(sequence, depth_resolution='network', **sections):
    images, depths, poses = sequence
    model = ModelConfig(image_height=HEIGHT, image_width=WIDTH, min_depth=MIN_DEPTH,
                        max_depth=MAX_DEPTH, parameterisation=Parameterisation.SE3_EXP)
    config = Config(model=model, egomotion=sections.pop('egomotion', EgomotionConfig(
        iterations=1)), scale=ScaleConfig(mode='network'), **sections)
    tracker = Tracker(config, oracle_networks(images, depths, poses, Parameterisation.SE3_EXP),
                      'cpu')
    pipeline = FramePipeline(tracker, depth_resolution, path_max_length=3)
    _set(pipeline, INTRINSICS)
    return pipeline


def test_twist_and_rep118_known_answers():
    previous = np.eye(4)
    current = np.eye(4)
    current[:3, :3] = se3.exp(torch.tensor([0, 0, 0, 0, 0, 0.1], dtype=torch.float64)) \
        .numpy()[:3, :3]
    current[:3, 3] = [1.0, 0.5, 0.0]
    linear, angular = twist(previous, current, 0.1)
    assert np.allclose(linear, [10.0, 5.0, 0.0]) and np.allclose(angular, [0.0, 0.0, 1.0])
    assert not np.any(twist(None, current, 0.1)[0])
    assert not np.any(twist(previous, current, 0)[1])
    depth = depth_for_message(np.array([[np.nan, -1.0, 0.0, 5.0, 49.9, 50.0, np.inf]]), 50.0)
    assert depth.dtype == np.float32
    assert np.isnan(depth[0, :3]).all() and list(depth[0, 3:5]) == pytest.approx([5.0, 49.9])
    assert np.isposinf(depth[0, 5]) and np.isnan(depth[0, 6])  # a non-finite input is invalid


def test_tracked_frames_give_pose_twist_depth_and_a_bounded_path(sequence):
    images, _, poses = sequence
    pipeline = _pipeline(sequence)
    outputs = [pipeline.push(1_000_000_000 + i * PERIOD_NS, image, 'rgb8', tag=i)
               for i, image in enumerate(images)]
    assert [o.status for o in outputs] == [TRACKED] * len(images)
    assert [o.tag for o in outputs] == list(range(len(images)))
    assert not np.any(outputs[0].linear) and not np.any(outputs[0].angular)
    # The oracle's camera motion per frame, as the base's twist over 0.1 s.
    base_T_camera = base_T_camera_matrix(pipeline.config.camera)
    step = np.linalg.inv(poses[0].numpy()) @ poses[1].numpy()
    expected = base_T_camera @ step @ np.linalg.inv(base_T_camera)
    linear, angular = twist(np.eye(4), expected, 0.1)
    assert np.abs(outputs[1].linear - linear).max() < 1e-3 and linear[0] > 9.9
    assert np.abs(outputs[1].angular - angular).max() < 1e-3 and angular[2] > 0.19
    output = outputs[-1]
    covariance = output.covariance.reshape(6, 6)
    assert np.all(np.diag(covariance) > 0) and np.isfinite(covariance).all()
    assert output.depth.dtype == np.float32 and output.depth.shape == (HEIGHT, WIDTH)
    assert output.depth_intrinsics == output.estimate.intrinsics
    raw = output.estimate.depth
    far = raw >= output.max_range_m
    assert np.isposinf(output.depth[far]).all()
    assert np.array_equal(output.depth[~far & (raw > 0)], raw[~far & (raw > 0)])
    # The one path: the pipeline's, bounded, up to and with the last frame (no per-frame copy).
    assert [stamp for stamp, _ in pipeline.path] == [o.stamp_ns for o in outputs[-3:]]
    assert pipeline.path[-1][1] is output.odom_T_base


def test_track_ms_is_the_wall_time_of_the_call_that_decided_the_frame(sequence):
    images, _, _ = sequence
    pipeline = _pipeline(sequence)
    for index, image in enumerate(images[:3]):
        frame = pipeline.prepare(1_000_000_000 + index * PERIOD_NS, image, tag=index)
        assert frame.track_ms is None  # not decided yet
        started = time.perf_counter()
        output = pipeline.track(frame)
        call_ms = 1e3 * (time.perf_counter() - started)
        assert output is frame and output.status == TRACKED
        # It holds the tracker's own stages (disjoint spans inside Tracker.track) and lies
        # inside the pipeline's call.
        assert sum(output.estimate.timings_ms.values()) <= output.track_ms <= call_ms
    repeated = pipeline.track(pipeline.prepare(1_000_000_000 + 2 * PERIOD_NS, images[2]))
    assert repeated.status == REJECTED and 0 < repeated.track_ms  # decided by the session
    wrong = pipeline.push(1_000_000_000, np.zeros((HEIGHT + 1, WIDTH, 3), np.uint8))
    assert wrong.status == REJECTED and wrong.track_ms is None  # never reached the session
    centred = _pipeline(sequence, egomotion=EgomotionConfig(iterations=1, window='centred'))
    pushed = [centred.prepare(1_000_000_000 + i * PERIOD_NS, images[i]) for i in range(3)]
    assert centred.track(pushed[0]).status == SKIPPED
    started = time.perf_counter()
    assert centred.track(pushed[1]) is pushed[0]
    call_ms = 1e3 * (time.perf_counter() - started)
    assert 0 < pushed[0].track_ms <= call_ms and pushed[1].track_ms is None  # held back
    centred.track(pushed[2])
    started = time.perf_counter()
    assert centred.finish() is pushed[2]
    assert 0 < pushed[2].track_ms <= 1e3 * (time.perf_counter() - started)


def test_the_camera_travels_with_the_frame(sequence):
    images, _, _ = sequence
    pipeline = _pipeline(sequence, depth_resolution='input')
    first = pipeline.prepare(1_000_000_000, images[0], 'rgb8', tag='first')
    other = INTRINSICS.scaled(WIDTH, HEIGHT)
    other = type(other)(other.fx * 1.1, other.fy * 1.1, other.cx, other.cy, WIDTH, HEIGHT)
    assert _set(pipeline, other)                  # a new camera while the frame waits
    assert not _set(pipeline, other)              # unchanged: cached
    output = pipeline.track(first)
    assert output.status == TRACKED and output.camera is first.camera
    assert output.camera.intrinsics == INTRINSICS and output.depth_intrinsics == INTRINSICS
    second = pipeline.prepare(1_000_000_000 + PERIOD_NS, images[1], 'rgb8')
    assert second.camera.intrinsics == other
    output = pipeline.track(second)
    assert output.restarted.startswith('camera changed') and output.depth_intrinsics == other
    # An unusable CameraInfo keeps the last good camera.
    with pytest.raises(ValueError, match='camera info'):
        pipeline.set_camera([0.0] * 9, [0.0] * 12, [0.0] * 5, 'plumb_bob', WIDTH, HEIGHT)
    assert pipeline.camera.intrinsics == other


def test_rejections_stride_and_mono16(sequence):
    images, _, _ = sequence
    pipeline = _pipeline(sequence, input=InputConfig(stride=2))
    stamp = 1_000_000_000
    wrong = pipeline.push(stamp, np.zeros((HEIGHT + 1, WIDTH, 3), np.uint8))
    assert wrong.status == REJECTED and wrong.reason.startswith('image rejected: image is')
    assert pipeline.push(stamp, images[0]).status == TRACKED
    repeated = pipeline.push(stamp, images[0])
    assert repeated.status == REJECTED and repeated.reason.startswith('frame rejected: repeated')
    assert pipeline.push(stamp + PERIOD_NS, images[1]).status == SKIPPED  # stride 2
    mono16 = (np.arange(HEIGHT * WIDTH, dtype=np.uint16).reshape(HEIGHT, WIDTH) * 7)
    frame = pipeline.prepare(stamp + 2 * PERIOD_NS, mono16, 'mono16')
    assert frame.image.dtype == np.uint8 and np.array_equal(frame.image, mono16 >> 8)


def test_centred_window_outputs_the_previous_frame_with_its_tag_and_camera(sequence):
    images, _, _ = sequence
    pipeline = _pipeline(sequence, egomotion=EgomotionConfig(iterations=1, window='centred'))
    stamps = [1_000_000_000 + i * PERIOD_NS for i in range(4)]
    pushed = [pipeline.prepare(s, images[i], tag=f'frame {i}') for i, s in enumerate(stamps)]
    first = pipeline.track(pushed[0])
    # The first frame has no later neighbour yet: nothing is decided but the frame itself.
    assert first is pushed[0] and first.status == SKIPPED
    for index in range(1, len(stamps)):
        # Each push decides the frame before it: the same record, held in the tracker's
        # window (the pipeline keeps no map of its own), with its tag and camera.
        output = pipeline.track(pushed[index])
        assert output is pushed[index - 1] and output.status == TRACKED
        assert output.stamp_ns == stamps[index - 1] and output.tag == f'frame {index - 1}'
        assert output.camera is not None and output.estimate.tag is None
        assert pushed[index].status == PENDING
    last = pipeline.finish()
    assert last is pushed[-1] and last.status == TRACKED and last.tag == 'frame 3'
    assert [stamp for stamp, _ in pipeline.path] == stamps[-3:]
    assert pipeline.finish() is None


def test_an_unusable_camera_info_is_refused_and_the_last_good_camera_stays(sequence,
                                                                           monkeypatch):
    images, _, _ = sequence
    pipeline = _pipeline(sequence)
    good = pipeline.camera
    k, p, nan = _k(INTRINSICS), _p(INTRINSICS), float('nan')
    absurd = [50.0, -80.0, 0.0, 0.0, 100.0]
    cases = [(k, p, [nan] * 5, None, 'D is not finite'),
             (k, p, [float('inf')] + [0.0] * 4, None, 'D is not finite: [inf'),
             (k, p[:5] + [nan] + p[6:], [0.0] * 5, None, 'P is not finite'),
             (k, p, [0.0] * 5, [nan] * 9, 'R is not finite'),
             ([nan] * 9, p, [0.0] * 5, None, 'K is not finite'),
             (k, p, absurd, None, 'distortion D = [50, -80, 0, 0, 100] does not invert')]
    for k_, p_, d, r, message in cases:
        with pytest.raises(ValueError, match=re.escape(message)):
            pipeline.set_camera(k_, p_, d, 'plumb_bob', WIDTH, HEIGHT, r)
        assert pipeline.camera is good
    # The same refused CameraInfo again is refused from the cache (no new maps), same words.
    built = []
    monkeypatch.setattr(undistort_module, 'Undistorter',
                        lambda *args: built.append(args) or Undistorter(*args))
    with pytest.raises(ValueError) as again:
        pipeline.set_camera(k, p, absurd, 'plumb_bob', WIDTH, HEIGHT)
    # This wide camera's corner is at r^2 = 0.8: the k3 term moves it most (the heuristic).
    assert not built and 'k3 = 100 looks wrong (a guess' in str(again.value)
    output = pipeline.push(1_000_000_000, images[0], 'rgb8')  # tracked with the kept camera
    assert output.status == TRACKED and output.camera is good
    # R is part of the camera: a new R is a new (here equally usable) camera model.
    assert pipeline.set_camera(k, p, [0.0] * 5, 'plumb_bob', WIDTH, HEIGHT, [0.0] * 9)
    assert built and pipeline.camera.intrinsics == INTRINSICS
