"""The pose covariance follows the residual, the motion's sources and their conditioning."""

import itertools
import math

import numpy as np
import pytest

from tcsfm_ros.core.geometric import FALLBACKS
from tcsfm_ros.core.hybrid import STEP_SOURCES
from tcsfm_ros.core.session import (BASE_POSITION_VARIANCE, BASE_ROTATION_VARIANCE,
                                    COVARIANCE_FIELDS, LOST_VARIANCE, pose_covariance)
from tcsfm_ros.core.tracker import Estimate

ROTATION_SOURCES = ('network', 'refined_network', 'geometry', 'geometry_rotation_only',
                    'standing')
QUALITY = 0.05  # a well-tracked frame's residual


def _variances(quality=QUALITY, **sources):
    """Return ``(position variance m^2, rotation variance rad^2)`` of one frame."""
    covariance, lost = pose_covariance(quality, **sources)
    diagonal = np.diag(covariance.reshape(6, 6))
    assert not lost
    assert np.all(diagonal[:3] == diagonal[0]) and np.all(diagonal[3:] == diagonal[3])
    return float(diagonal[0]), float(diagonal[3])


GEOMETRY_500 = {'rotation_source': 'geometry', 'direction_source': 'geometry',
                'step_source': 'road', 'geometry_inliers': 500, 'geometry_parallax_px': 5.0}
NETWORK = {'rotation_source': 'network', 'direction_source': 'network', 'step_source': 'network'}


def test_the_network_alone_is_the_residual_covariance_of_before():
    # geometry.mode off: every factor 1, the covariance of the residual alone (issue 7).
    for quality, growth in ((0.0, 1.0), (0.03, 2.0), (0.06, 5.0)):
        position, rotation = _variances(quality, **NETWORK)
        assert position == pytest.approx(BASE_POSITION_VARIANCE * growth)
        assert rotation == pytest.approx(BASE_ROTATION_VARIANCE * growth)
    assert _variances(**NETWORK) == _variances()  # the defaults are the network's
    refined = dict(NETWORK, rotation_source='refined_network', direction_source='refined_network')
    assert _variances(**refined) == _variances(**NETWORK)


def test_rotation_geometry_with_500_inliers_below_the_network_below_a_fallback():
    _, geometry = _variances(**GEOMETRY_500)
    _, network = _variances(**NETWORK)
    assert geometry < network
    assert geometry == pytest.approx(0.2 * network)  # REFERENCE_INLIERS / 500
    for reason in FALLBACKS:
        _, fallback = _variances(**NETWORK, geometry_fallback=reason,
                                 geometry_inliers=12, geometry_parallax_px=0.3)
        if reason == 'first_frame':  # nothing to fall back from: the network's own
            assert fallback == network
        else:
            assert fallback > network, reason
    # Fewer inliers: a larger rotation variance, past the network's at 30 inliers.
    _, few = _variances(**dict(GEOMETRY_500, geometry_inliers=30))
    assert geometry < few and few > network
    # Pure rotation: the rotation is the geometry's (its inliers), the direction the network's.
    pure = {'rotation_source': 'geometry_rotation_only', 'direction_source': 'network',
            'step_source': 'network', 'geometry_fallback': 'pure_rotation',
            'geometry_inliers': 500, 'geometry_parallax_px': 0.4}
    position, rotation = _variances(**pure)
    assert rotation == geometry
    assert position > _variances(**NETWORK)[0]  # the fallen-back direction


def test_position_follows_the_direction_conditioning_and_the_step_source():
    good, _ = _variances(**GEOMETRY_500)
    network, _ = _variances(**NETWORK)
    assert good < network
    low_parallax, _ = _variances(**dict(GEOMETRY_500, geometry_parallax_px=0.5))
    few_inliers, _ = _variances(**dict(GEOMETRY_500, geometry_inliers=40))
    assert good < low_parallax and good < few_inliers
    previous, _ = _variances(**dict(NETWORK, step_source='previous'))
    assert previous > network
    for step in ('road', 'triangulated', 'first_frame'):
        assert _variances(**dict(NETWORK, step_source=step)) == _variances(**NETWORK)


def test_standing_is_small_but_finite_and_lost_is_large():
    standing = {'rotation_source': 'standing', 'direction_source': 'standing',
                'step_source': 'standing', 'geometry_fallback': 'low_parallax',
                'geometry_inliers': 0}
    position, rotation = _variances(**standing)
    network = _variances(**NETWORK)
    assert 0 < position < network[0] and 0 < rotation < network[1]
    assert position == pytest.approx(0.01 * network[0])
    for quality in (float('nan'), float('inf'), 0.31):
        covariance, lost = pose_covariance(quality, **standing)
        assert lost and np.all(np.diag(covariance.reshape(6, 6)) == LOST_VARIANCE)


def test_every_combination_is_finite_non_zero_and_diagonal():
    largest = 0.0
    for rotation, direction, step, fallback, inliers, parallax in itertools.product(
            ROTATION_SOURCES, ROTATION_SOURCES, STEP_SOURCES, ('',) + FALLBACKS,
            (0, 1, 30, 500, 10 ** 6), (float('nan'), 0.0, -1.0, 1e-3, 2.0, 1e6)):
        covariance, lost = pose_covariance(
            0.29, rotation_source=rotation, direction_source=direction, step_source=step,
            geometry_fallback=fallback, geometry_inliers=inliers,
            geometry_parallax_px=parallax)
        matrix = covariance.reshape(6, 6)
        assert not lost and np.isfinite(covariance).all()
        assert np.all(np.diag(matrix) > 0)
        assert np.count_nonzero(matrix - np.diag(np.diag(matrix))) == 0
        largest = max(largest, float(np.diag(matrix).max()))
    assert largest < LOST_VARIANCE  # a lost frame stays the least trusted


def test_the_estimate_fields_are_the_keywords():
    # The pipeline passes these Estimate fields by name (pipeline.FramePipeline._fill).
    fields = {f.name for f in Estimate.__dataclass_fields__.values()}
    assert set(COVARIANCE_FIELDS) <= fields
    assert math.isnan(Estimate.__dataclass_fields__['geometry_parallax_px'].default)
