"""The full objective learns: an overfit of fresh networks to one rendered pair."""

import pytest
import torch

from tcsfm_ros.training.overfit import overfit_pair, OverfitSettings, pose_errors


@pytest.fixture(scope='module')
def result():
    return overfit_pair(OverfitSettings(steps=200, seed=0))


@pytest.mark.slow
def test_photometric_loss_falls_by_a_third(result):
    first, last = result.history[0], result.history[-1]
    assert last.photometric <= 0.7 * first.photometric, \
        f'photometric {first.photometric:.4f} -> {last.photometric:.4f}'
    assert len(result.history) == 201


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason='known shortfall: from random weights on one pair, the '
                   'two directions of the shared egomotion network pull against each other; '
                   'reconstructing the earlier view from the later one does not converge even '
                   'for a free pose with exact depth (test_photometric_landscape.py), and it '
                   'drags the 4-pass estimate (measured: the README, tcsfm overfit)')
def test_pose_error_halves(result):
    first, last = result.history[0], result.history[-1]
    assert last.rotation_error_rad <= 0.5 * first.rotation_error_rad
    assert last.translation_error_rel <= 0.5 * first.translation_error_rel


def test_pose_errors_known_answers():
    truth = torch.tensor([0.0, 0.0, 1.0, 0.0, 0.05, 0.0], dtype=torch.float64)
    assert pose_errors(truth, truth) == pytest.approx((0.0, 0.0), abs=1e-9)
    # Scale is not observable: half the translation is still exact in direction.
    half = truth.clone()
    half[:3] *= 0.5
    assert pose_errors(half, truth)[1] == pytest.approx(0.0, abs=1e-6)
    # The opposite direction and zero motion both count as a total miss.
    opposite = truth.clone()
    opposite[:3] *= -1
    assert pose_errors(opposite, truth)[1] == pytest.approx(1.0, abs=1e-6)
    assert pose_errors(torch.zeros(6, dtype=torch.float64), truth)[1] == pytest.approx(1.0)
    assert pose_errors(torch.zeros(6, dtype=torch.float64), truth)[0] == pytest.approx(0.05)
