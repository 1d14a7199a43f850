"""The authors' pipeline end to end on real KITTI frames (``tcsfm_e2e_golden_06.json``).

The golden is the authors' own KITTI-odometry VO evaluation run from the PNGs of KITTI 06
frames 0-20 to the trajectory with the fill-B checkpoint (``shared/reference/README.md``
section 3 of the end-to-end golden). Here the same frames come from the shared KITTI 06 bag
(pixel-identical to the PNGs) through exactly what ``tcsfm replay`` runs (the bag reader, the
frame pipeline, :class:`Tracker`), with the fill-B ``best_model.pt`` loaded by the
``authors_kitti`` preset, and the tracker's observer records every stage:

* float32, 1 pass (the preset with ``egomotion.iterations=1``): network-input checksums and
  probes, depth probes, the pass-1 6-vectors against the float32 block with the golden's
  recommended tolerances, and the trajectory against the golden's float32 pass-1 vectors
  integrated with the SE(3) exponential (1e-4 m, 1e-5 rad);
* float64, 4 passes: the same and passes 2-4, the DNet scale factors and the unscaled
  trajectory against the float64 block (their code is chaotic in float32 after pass 2);
* the integrator alone on every golden trajectory's ``vec_input``.
"""

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from reference import load_json  # noqa: I100

from tcsfm_ros.core.checkpoint import load_checkpoint
from tcsfm_ros.core.config import Parameterisation
from tcsfm_ros.core.coupling import integrate_vectors
from tcsfm_ros.core.tracker import Tracker
from tcsfm_ros.data.bags import BagReader
from tcsfm_ros.evaluation.reference_weights import write_authors_checkpoint
from tcsfm_ros.evaluation.trajectory import read_kitti
from tcsfm_ros.replay import ReplaySettings
from tcsfm_ros.replay.run import run

FRAMES = 21
GOLDEN = load_json('tcsfm_e2e_golden_06.json')
TOLERANCE = GOLDEN['tolerances']['jpeg']['recommended_float32_abs_tolerance_10x_observed']
INPUT_PROBES = GOLDEN['pipeline']['probe_pixels_input_yx']
DEPTH_PROBES = GOLDEN['pipeline']['probe_pixels_depth_yx']


def _bag() -> Path:
    from reference import shared_dir
    return shared_dir() / 'data' / 'bags' / 'kitti06_0-50'


@pytest.fixture(scope='module')
def authors_checkpoint(tmp_path_factory):
    """Write the fill-B weights as the authors' best_model.pt."""
    path = tmp_path_factory.mktemp('authors') / 'best_model.pt'
    return write_authors_checkpoint(load_json('tcsfm_checkpoint_layout.json'), path)


class Run:
    """One replay of the bag's first 21 frames with the preset, every stage recorded."""

    def __init__(self, checkpoint_path, out: Path, overrides: dict):
        checkpoint = load_checkpoint(checkpoint_path, preset='authors_kitti')
        self.config = checkpoint.run_config.with_overrides(overrides)
        self.stages = {'input': [], 'depth': [], 'egomotion': [], 'scale': []}
        tracker = Tracker(self.config, checkpoint.networks('cpu'), 'cpu', observer=self._record)
        reader = BagReader(_bag())
        try:
            settings = ReplaySettings(progress=False, max_frames=FRAMES, video=False,
                                      preview_every=0, log=lambda line: None)
            self.result = run(reader, out, settings, tracker)
        finally:
            reader.close()
        self.trajectory = read_kitti(out / 'camera.kitti.txt')

    def _record(self, stage, values):
        self.stages[stage].append({name: value.detach().clone() if torch.is_tensor(value)
                                   else value for name, value in values.items()})


@pytest.fixture(scope='module')
def float32_run(authors_checkpoint, tmp_path_factory):
    """Run the preset in float32 with one egomotion pass and the network's own unit."""
    return Run(authors_checkpoint, tmp_path_factory.mktemp('f32'),
               {'scale.mode': 'network', 'egomotion.iterations': 1})


@pytest.fixture(scope='module')
def float64_run(authors_checkpoint, tmp_path_factory):
    """Run the preset in float64 with its four passes and the network's own unit."""
    return Run(authors_checkpoint, tmp_path_factory.mktemp('f64'),
               {'scale.mode': 'network', 'inference.dtype': 'float64'})


def _golden(dtype: str) -> dict:
    return GOLDEN['variants']['jpeg_authors_exact'][dtype]


def _kitti_rows(rows) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = np.asarray(rows, dtype=np.float64).reshape(-1, 3, 4)
    return poses


def _relative(poses: np.ndarray) -> np.ndarray:
    return np.linalg.inv(poses[0]) @ poses


def _integrate(vectors, start: np.ndarray) -> np.ndarray:
    """``est[i+1] = est[i] exp(v_i)^-1``: our step from the combined vector to the pose."""
    return integrate_vectors(vectors, Parameterisation.EULER_ADDITIVE, 'se3_exp', start)


def _pose_errors(actual: np.ndarray, expected: np.ndarray):
    """Return (max translation difference m, max rotation angle rad) of relative poses."""
    actual, expected = _relative(actual), _relative(expected)
    translation = np.abs(actual[:, :3, 3] - expected[:, :3, 3]).max()
    # |R_a - R_b|_F = 2 sqrt(2) sin(angle / 2): well conditioned at small angles, unlike the
    # arccos of the trace.
    frobenius = np.linalg.norm(actual[:, :3, :3] - expected[:, :3, :3], axis=(1, 2))
    return translation, float((2 * np.arcsin(np.clip(frobenius / np.sqrt(8), 0, 1))).max())


def _check_inputs(stages, golden):
    for frame, record in enumerate(stages['input']):
        image = record['image'][0]
        expected = golden['network_input_per_frame'][frame]
        uint8 = torch.round(image * 255).to(torch.uint8)
        assert int(uint8.sum(dtype=torch.int64)) == expected['uint8_sum_all_channels'], frame
        import hashlib
        digest = hashlib.sha256(uint8.contiguous().numpy().tobytes()).hexdigest()
        assert digest == expected['uint8_sha256_CHW'], f'frame {frame}: network input differs'
        for channel in range(3):
            probes = [float(image[channel, y, x]) for y, x in INPUT_PROBES]
            np.testing.assert_allclose(probes, expected['per_channel'][channel]['probes'],
                                       rtol=0, atol=TOLERANCE['input_probes'])
    np.testing.assert_allclose(stages['input'][0]['k'][0].double().numpy(),
                               golden['intrinsics_as_used_by_network'], rtol=0, atol=1e-12)


def _check_depth(stages, golden, sigma_tol: float, depth_tol: float):
    for frame, record in enumerate(stages['depth']):
        expected = golden['depth_per_frame'][frame]
        sigma = [float(record['sigma'][0, 0, y, x]) for y, x in DEPTH_PROBES]
        depth = [float(record['depth'][0, 0, y, x]) for y, x in DEPTH_PROBES]
        np.testing.assert_allclose(sigma, expected['sigma']['probes'], rtol=0, atol=sigma_tol,
                                   err_msg=f'frame {frame} sigma')
        np.testing.assert_allclose(depth, expected['depth']['probes'], rtol=0, atol=depth_tol,
                                   err_msg=f'frame {frame} depth')


def _check_passes(stages, golden, passes, tolerance):
    pairs = golden['egomotion_per_pair']
    assert len(stages['egomotion']) == len(pairs) == FRAMES - 1
    for pair, record in zip(pairs, stages['egomotion']):
        for n in passes:
            for direction, key in (('forward', 'xi_fwd_per_pass'), ('inverse', 'xi_inv_per_pass')):
                actual = record[direction].xi_per_pass[n][0].double().numpy()
                np.testing.assert_allclose(
                    actual, pair[key][n], rtol=0, atol=tolerance(n, pair['pair_index']),
                    err_msg=f'pair {pair["pair_index"]} {direction} pass {n + 1}')


def test_float32_network_input_is_their_jpeg_frame(float32_run):
    _check_inputs(float32_run.stages, _golden('float32'))


def test_float32_depth_probes(float32_run):
    _check_depth(float32_run.stages, _golden('float32'), TOLERANCE['depth_sigma_probes'],
                 TOLERANCE['depth_depth_probes'])


def test_float32_first_pass(float32_run):
    per_pair = TOLERANCE['xi_pass1_per_pair']
    _check_passes(float32_run.stages, _golden('float32'), [0], lambda n, pair: per_pair[pair])


def test_float32_one_pass_trajectory_is_their_pass_1_vectors_integrated(float32_run):
    golden = _golden('float32')
    pairs = golden['egomotion_per_pair']
    vectors = []
    for pair in pairs:  # their evaluation vector: x30 translation, (fwd - inv) / 2
        forward, inverse = np.array(pair['xi_fwd_per_pass'][0]), np.array(
            pair['xi_inv_per_pass'][0])
        vector = (forward - inverse) / 2
        vector[:3] *= 30.0
        vectors.append(vector)
    expected = _integrate(vectors, np.eye(4))
    assert len(float32_run.trajectory) == FRAMES
    translation, rotation = _pose_errors(float32_run.trajectory, expected)
    assert translation < 1e-4 and rotation < 1e-5, (translation, rotation)


@pytest.mark.slow
def test_float64_inputs_depth_and_every_pass(float64_run):
    golden = _golden('float64')
    _check_inputs(float64_run.stages, golden)
    _check_depth(float64_run.stages, golden, 1e-9, 1e-9)
    _check_passes(float64_run.stages, golden, [0], lambda n, pair: 1e-9)
    _check_passes(float64_run.stages, golden, [1, 2, 3], lambda n, pair: 1e-6)


@pytest.mark.slow
def test_float64_dnet_scale_factors(float64_run):
    """Their factor is 1.65 m / median height of 30 x the target depth; ours 1.65 / height."""
    evaluation = _golden('float64')['evaluation_vectors']
    grounds = [record['ground'] for record in float64_run.stages['scale']][1:]
    assert len(grounds) == FRAMES - 1
    for pair, ground in enumerate(grounds):
        internals = evaluation['dnet_internals_per_pair'][pair]
        assert int(ground.ground_pixels[0]) == internals['ground_mask_pixels'], pair
        factor = float64_run.config.scale.camera_height_m / (30.0 * float(ground.height[0]))
        assert math.isclose(factor, evaluation['dnet_scale_factor'][pair], rel_tol=1e-6,
                            abs_tol=0), pair


@pytest.mark.slow
def test_float64_unscaled_trajectory_is_theirs(float64_run):
    expected = _kitti_rows(_golden('float64')['trajectories']['unscaled'][
        'trajectory_kitti_3x4_rows'])
    assert len(float64_run.trajectory) == len(expected) == FRAMES
    translation, rotation = _pose_errors(float64_run.trajectory, expected)
    assert translation < 1e-6 and rotation < 1e-7, (translation, rotation)


@pytest.mark.parametrize('dtype', ['float32', 'float64'])
@pytest.mark.parametrize('name', ['unscaled', 'dnet_only_not_in_their_script', 'dnet_then_gt',
                                  'gt'])
def test_integrator_on_their_vectors(name, dtype):
    """Our vector-to-motion step and composition reproduce every golden trajectory."""
    golden = _golden(dtype)
    trajectory = golden['trajectories'][name]
    expected = _kitti_rows(trajectory['trajectory_kitti_3x4_rows'])
    start = np.asarray(golden['evaluation_vectors']['gt_traj_first_pose'],
                       dtype=np.float64).reshape(4, 4)
    actual = _integrate(trajectory['vec_input'], start)
    # float64: their start is KITTI's slightly non-orthogonal first pose, inverted as
    # [R^T | -R^T t] at every step, which moves their trajectory by ~2e-8 m from the exact
    # composition (the golden's README); float32: their liegroups computes angles in float32
    # (up to ~4e-5 m).
    bound = 1e-7 if dtype == 'float64' else 1e-4
    assert np.abs(actual[:, :3, :] - expected[:, :3, :]).max() < bound
