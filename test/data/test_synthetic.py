"""The procedural driving world: determinism, exact geometry, trajectory, KITTI output, warps."""

import argparse
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tcsfm_ros.cli.synth import add_parser
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.geometry.warp import inverse_warp
from tcsfm_ros.core.losses import masked_mean, photometric_error
from tcsfm_ros.data.raycast import cast
from tcsfm_ros.data.synthetic import (KITTI_00, read_calib, read_depth_png, read_poses,
                                      relative_pose, SyntheticConfig, SyntheticSequence,
                                      write_depth_png, write_kitti_odometry)

SMALL = {'width': 192, 'height': 64}


def _sequence(seed=0, frames=16, **kwargs):
    return SyntheticSequence(seed, SyntheticConfig(frames=frames, **SMALL, **kwargs))


def _image(frame):
    return torch.from_numpy(frame.image).permute(2, 0, 1).float()[None] / 255.0


def test_cast_known_answer():
    # One triangle in the plane z = 4 covering the principal point: depth 4, exact barycentrics.
    intrinsics = Intrinsics(10.0, 10.0, 4.0, 4.0, 9, 9)
    triangle = torch.tensor([[[-4.0, -4.0, 4.0], [4.0, -4.0, 4.0], [0.0, 4.0, 4.0]]],
                            dtype=torch.float64)
    hits = cast(triangle, intrinsics)
    centre = 4 * 9 + 4
    assert hits.triangle[centre] == 0 and hits.depth[centre].item() == pytest.approx(4.0)
    # The centre ray meets (0, 0, 4): barycentrics (1/4, 1/4, 1/2).
    assert hits.barycentric[centre].tolist() == pytest.approx([0.25, 0.25, 0.5])
    # A nearer copy wins; a copy behind the camera or beyond `far` is never seen.
    nearer = triangle * 0.5
    behind = triangle * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    hits = cast(torch.cat([triangle, nearer, behind]), intrinsics)
    assert hits.triangle[centre] == 1 and hits.depth[centre].item() == pytest.approx(2.0)
    assert (cast(triangle, intrinsics, far=3.0).triangle == -1).all()


def test_intrinsics_are_kitti_00_scaled():
    sequence = _sequence(frames=2)
    assert sequence.intrinsics == KITTI_00.scaled(192, 64)
    frame = sequence[0]
    assert frame.image.shape == (64, 192, 3) and frame.image.dtype == np.uint8
    assert frame.depth.shape == (64, 192) and frame.depth.dtype == np.float32
    assert frame.world_T_camera.dtype == np.float64
    assert np.array_equal(frame.world_T_camera, np.eye(4))
    assert frame.depth.max() <= sequence.config.depth_cap_m
    assert np.all(frame.depth[frame.sky] == sequence.config.depth_cap_m)
    assert 0.0 < frame.sky.mean() < 0.5 and frame.image.std() > 20


def test_deterministic_per_seed_and_towns_differ():
    a, b, c = _sequence(3, frames=8), _sequence(3, frames=8), _sequence(4, frames=8)
    frame_a, frame_b, frame_c = a[5], b[5], c[5]
    assert np.array_equal(frame_a.image, frame_b.image)
    assert np.array_equal(frame_a.depth, frame_b.depth)
    assert np.array_equal(a.world_T_camera, b.world_T_camera)
    assert not np.array_equal(frame_a.image, frame_c.image)
    assert not np.allclose(a.town.road.curvature, c.town.road.curvature)
    # Streaming gives the frames random access gives.
    streamed = list(a)
    assert len(streamed) == 8 and np.array_equal(streamed[5].image, frame_a.image)


def test_camera_is_1_65_m_above_the_road():
    sequence = _sequence(1, frames=60)
    # Look straight down the camera's y (down) axis: the centre pixel sees the road at 1.65 m.
    down = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0],
                     [0.0, 0.0, 0.0, 1.0]])  # new z = old y, new y = -old z
    intrinsics = Intrinsics(10.0, 10.0, 4.0, 4.0, 9, 9)
    for index in (0, 25, 59):
        _, depth, _, sky = sequence.render_view(sequence.town_T_camera[index] @ down,
                                                intrinsics, index)
        assert not sky[4, 4]
        assert depth[4, 4] == pytest.approx(1.65, abs=1e-3)
    # The road seen in the bottom rows of a frame (6 to 8 m ahead) lies 1.65 m from the camera,
    # as a plane fit (the ground-plane scale recovery's view of it) finds, up to the bend of
    # the height profile over that distance (grade changes by up to ~1e-3 per m: ~2 cm).
    frame = sequence[10]
    k_inverse = np.linalg.inv(sequence.intrinsics.matrix().double().numpy())
    v, u = np.mgrid[56:64, 60:132]
    rays = k_inverse @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    points = (rays * frame.depth[v.ravel(), u.ravel()]).T
    centre = points.mean(0)
    normal = np.linalg.svd(points - centre)[2][-1]
    assert abs(centre @ normal) == pytest.approx(1.65, abs=0.03)


def test_trajectory_speeds_stops_turns_and_slopes():
    sequence = SyntheticSequence(2, SyntheticConfig(frames=600, **SMALL))  # planned, not rendered
    positions = sequence.world_T_camera[:, :3, 3]
    motion = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    cruising = ~sequence.stopping[:-1]
    assert cruising.mean() > 0.7
    assert motion[cruising].min() >= 0.3 and motion[cruising].max() <= 1.5
    # Stops: the camera stands still (0 m per frame) for several frames in a row.
    still = motion < 1e-9
    assert still.sum() >= 5
    assert np.all(sequence.stamps == np.arange(600) / 10.0)
    # Turns: the heading (camera z axis in the town frame) changes by more than 30 degrees.
    forward = sequence.town_T_camera[:, :3, 2]
    heading = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
    assert np.degrees(heading.max() - heading.min()) > 30.0
    # Slopes: the camera climbs or descends, pitched with the road.
    height = sequence.town_T_camera[:, 2, 3]
    assert height.max() - height.min() > 1.0
    assert np.degrees(np.abs(np.arcsin(forward[:, 2])).max()) > 1.0
    # Smooth: no jumps in heading between frames.
    assert np.degrees(np.abs(np.diff(heading)).max()) < 5.0


def _warp_error(sequence, target, source, source_T_target):
    """Mean photometric error of ``source`` warped into ``target`` over valid static pixels.

    Valid: inside the source view, not sky, not a moving object in either view, and eroded by
    the SSIM window (3 x 3) so no window reaches an excluded pixel.
    """
    k = sequence.intrinsics.batch_matrix(1)
    depth = torch.from_numpy(target.depth)[None, None]
    transform = torch.from_numpy(source_T_target).float()[None]
    warp = inverse_warp(_image(source), depth, transform, k)
    moving = inverse_warp(torch.from_numpy(source.moving).float()[None, None], depth,
                          transform, k).image
    static = torch.from_numpy(~target.sky & ~target.moving).float()[None, None]
    valid = warp.valid * static * (moving == 0).float()
    valid = -F.max_pool2d(-valid, 3, 1, 1)
    return masked_mean(photometric_error(_image(target), warp.image), valid).item()


@pytest.mark.parametrize('seed', [2, 9])
def test_exact_depth_and_pose_synthesise_the_next_frame(seed):
    sequence = _sequence(seed, frames=6, moving_objects=2)
    target, source = sequence[3], sequence[4]
    assert not sequence.stopping[3]
    exact = relative_pose(sequence, 3, 4)
    error = _warp_error(sequence, target, source, exact)
    # Measured: 0.020 (seed 2) and 0.024 (seed 9); what is left is disocclusion at edges.
    assert error < 0.035
    assert _warp_error(sequence, target, source, np.linalg.inv(exact)) > 4 * error
    assert _warp_error(sequence, target, source, np.eye(4)) > 4 * error


def test_moving_objects_are_masked_and_move():
    sequence = _sequence(2, frames=10, moving_objects=2)
    frames = [sequence[i] for i in (0, 9)]
    assert all(frame.moving.any() for frame in frames)
    assert not _sequence(2, frames=2)[0].moving.any()
    # The masked pixels are exactly the ones the static world would not explain: rendering
    # without the cars changes only pixels inside the mask.
    static = _sequence(2, frames=10)
    still = static[9]
    changed = np.any(still.image != frames[1].image, axis=2)
    assert changed.any() and not np.any(changed & ~frames[1].moving)
    assert np.array_equal(still.depth[~frames[1].moving], frames[1].depth[~frames[1].moving])


def test_tall_vehicles_are_drawn_only_when_asked():
    # share 0 is the world as before the option existed: the same vehicles, the same frames.
    cars = _sequence(4, frames=3, moving_objects=6)
    same = _sequence(4, frames=3, moving_objects=6, tall_vehicle_share=0.0)
    assert [m.size for m in cars.moving_objects] == [m.size for m in same.moving_objects]
    assert np.array_equal(cars[2].image, same[2].image)
    assert all(1.4 <= m.size[2] <= 2.2 and m.size[0] <= 5.0 for m in cars.moving_objects)
    tall = _sequence(4, frames=3, moving_objects=6, tall_vehicle_share=1.0)
    for vehicle in tall.moving_objects:
        length, width, height = vehicle.size
        assert 6.0 <= length <= 12.0 and 2.3 <= width <= 2.55 and 2.6 <= height <= 4.0
    # They are in the picture and masked as moving, like the cars.
    assert any(tall[i].moving.sum() > cars[i].moving.sum() for i in range(3))
    with pytest.raises(ValueError, match='tall_vehicle_share must be in'):
        SyntheticConfig(tall_vehicle_share=1.5)


def test_depth_png_round_trip(tmp_path):
    depth = np.array([[0.0, 1.0 / 256, 1.234567, 80.0], [255.99, 256.0, np.inf, -1.0]],
                     dtype=np.float32)
    write_depth_png(tmp_path / 'd.png', depth)
    back = read_depth_png(tmp_path / 'd.png')
    assert back.dtype == np.float32 and back.shape == depth.shape
    assert np.all(np.abs(back[0, 1:] - depth[0, 1:]) <= 0.5 / 256 + 1e-6)
    assert back[1, 0] == pytest.approx(255.99, abs=0.5 / 256)
    assert back[0, 0] == 0 and np.all(back[1, 1:] == 0)  # invalid, too far, inf, negative


def test_write_kitti_odometry(tmp_path):
    sequence = _sequence(5, frames=5)
    folder = write_kitti_odometry(sequence, tmp_path, 7)
    assert folder == tmp_path / 'sequences' / '07'
    images = sorted((folder / 'image_2').glob('*.png'))
    assert [p.name for p in images] == [f'{i:06d}.png' for i in range(5)]
    import cv2
    frame = sequence[2]
    assert np.array_equal(cv2.imread(str(images[2]))[..., ::-1], frame.image)
    depth = read_depth_png(folder / 'depth_2' / '000002.png')
    assert np.all(np.abs(depth - frame.depth) <= 0.5 / 256 + 1e-5)
    lines = (tmp_path / 'poses' / '07.txt').read_text().splitlines()
    assert len(lines) == 5 and all(len(line.split()) == 12 for line in lines)
    poses = read_poses(tmp_path / 'poses' / '07.txt')
    assert np.array_equal(poses[0], np.eye(4))
    assert np.allclose(poses, sequence.world_T_camera, atol=1e-5)
    calib = read_calib(folder / 'calib.txt')
    assert sorted(calib) == ['P0', 'P1', 'P2', 'P3']
    k = sequence.intrinsics.matrix().double().numpy()
    assert np.allclose(calib['P2'][:, :3], k, rtol=1e-6) and np.allclose(calib['P2'][:, 3], 0)
    assert np.allclose(calib['P0'], calib['P2'])
    assert calib['P1'][0, 3] == pytest.approx(-0.54 * k[0, 0], rel=1e-6)
    times = np.loadtxt(folder / 'times.txt')
    assert np.allclose(times, [0.0, 0.1, 0.2, 0.3, 0.4])


def _cli(argv):
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest='command'))
    args = parser.parse_args(argv)
    return args.handler(args)


def test_cli_kitti(tmp_path):
    assert _cli(['synth', '--out', str(tmp_path), '--frames', '3', '--width', '96',
                 '--height', '32', '--sequence', '4', '--seed', '2', '--moving-objects']) == 0
    assert len(list((tmp_path / 'sequences' / '04' / 'image_2').glob('*.png'))) == 3
    assert len(list((tmp_path / 'sequences' / '04' / 'depth_2').glob('*.png'))) == 3
    assert len((tmp_path / 'poses' / '04.txt').read_text().splitlines()) == 3


def test_cli_bag(tmp_path):
    pytest.importorskip('tcsfm_ros.data.bags')
    out = tmp_path / 'bag'
    assert _cli(['synth', '--out', str(out), '--frames', '3', '--width', '96', '--height',
                 '32', '--format', 'bag']) == 0
    assert list(out.glob('*.mcap'))
    assert _cli(['synth', '--out', str(out), '--frames', '3', '--format', 'bag']) == 2


def test_config_is_validated():
    with pytest.raises(ValueError, match='speed'):
        SyntheticConfig(speed_m_per_frame=(1.0, 0.5))
    with pytest.raises(IndexError):
        _sequence(frames=2).render(2)
    assert math.isclose(SyntheticConfig().camera_height_m, 1.65)
