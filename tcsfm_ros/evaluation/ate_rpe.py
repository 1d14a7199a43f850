"""evo-style absolute (ATE / APE) and relative (RPE) pose errors with full statistics.

These follow the definitions of the ``evo`` package (M. Grupp) so that figures are
comparable with ``evo_ape`` / ``evo_rpe``:

* APE: per frame, ``E_i = inv(P_i) @ Q_i`` (Q reference, P estimate after the optional
  Umeyama alignment); the translation part is ``|t_Q - t_P|``.
* RPE: per pair ``(i, j)``, ``E = inv(inv(Q_i) Q_j) @ (inv(P_i) P_j)``; pairs are chosen by a
  delta in frames or in metres of travelled path (measured on the estimate by default, as
  ``evo_rpe`` does without ``--pairs_from_reference``), consecutive (non-overlapping) by default.
* Pose inverses are the analytic SE(3) ones (``R^T``), as evo's; rotation angles use a
  small-angle-accurate ``atan2`` form.
* Statistics: ``rmse, mean, median, std`` (population), ``min, max, sse`` like evo's.

kitti-odom-eval's *mean* RPE over consecutive frames is a different figure; it lives in
:mod:`tcsfm_ros.evaluation.kitti_odometry`.
"""

from dataclasses import dataclass, field
from typing import Dict, List, Tuple

import numpy as np

from tcsfm_ros.evaluation.trajectory import align_trajectory
from tcsfm_ros.evaluation.trajectory import as_poses
from tcsfm_ros.evaluation.trajectory import rotation_angle
from tcsfm_ros.evaluation.trajectory import Sim3

#: Supported error relations: what scalar is taken of each error pose ``E``.
RELATIONS = ('translation', 'rotation_deg', 'rotation_rad', 'full')
#: Supported alignments (see :func:`tcsfm_ros.evaluation.trajectory.align_trajectory`).
ALIGNMENTS = ('none', 'se3', 'sim3', 'scale', 'sim3_scale_only')


@dataclass(frozen=True)
class ErrorStats:
    """Summary statistics of an error array, as evo reports them.

    Attributes:
        rmse: root mean square.
        mean: arithmetic mean.
        median: median.
        std: population standard deviation (``numpy.std``).
        minimum: minimum (``min`` in :meth:`as_dict`).
        maximum: maximum (``max`` in :meth:`as_dict`).
        sse: sum of squares.
        count: number of errors.
    """

    rmse: float
    mean: float
    median: float
    std: float
    minimum: float
    maximum: float
    sse: float
    count: int

    @classmethod
    def from_errors(cls, errors) -> 'ErrorStats':
        """Compute the statistics of a 1-D error array (NaN everywhere if it is empty)."""
        e = np.asarray(errors, dtype=np.float64).reshape(-1)
        if e.size == 0:
            nan = float('nan')
            return cls(nan, nan, nan, nan, nan, nan, 0.0, 0)
        sq = e * e
        return cls(float(np.sqrt(np.mean(sq))), float(np.mean(e)), float(np.median(e)),
                   float(np.std(e)), float(np.min(e)), float(np.max(e)), float(np.sum(sq)),
                   int(e.size))

    def as_dict(self) -> Dict[str, float]:
        """Return the statistics as evo's ``stats.json`` keys (plus ``count``)."""
        return {'rmse': self.rmse, 'mean': self.mean, 'median': self.median, 'std': self.std,
                'min': self.minimum, 'max': self.maximum, 'sse': self.sse, 'count': self.count}


@dataclass(frozen=True)
class PoseErrorResult:
    """Errors of one metric run.

    Attributes:
        errors: the per-frame (APE) or per-pair (RPE) errors.
        stats: their :class:`ErrorStats`.
        relation: which scalar of the error pose (one of :data:`RELATIONS`).
        alignment: the alignment used.
        transform: the fitted alignment (identity for ``none``).
        pairs: ``(K, 2)`` frame index pairs for RPE; ``(N, 2)`` ``(i, i)`` for APE.
    """

    errors: np.ndarray = field(repr=False)
    stats: ErrorStats
    relation: str
    alignment: str
    transform: Sim3 = field(repr=False)
    pairs: np.ndarray = field(repr=False)


def _align(reference, estimate, alignment: str) -> Tuple[np.ndarray, np.ndarray, Sim3]:
    reference = as_poses(reference)
    estimate = as_poses(estimate)
    if reference.shape[0] != estimate.shape[0]:
        raise ValueError(f'{reference.shape[0]} reference vs {estimate.shape[0]} estimated '
                         'poses: associate them first')
    if alignment not in ALIGNMENTS:
        raise ValueError(f'unknown alignment {alignment!r}: one of {ALIGNMENTS}')
    if alignment == 'sim3_scale_only':
        _, fit = align_trajectory(reference, estimate, 'sim3')
        transform = Sim3(np.eye(3), np.zeros(3), fit.scale)
        return reference, transform.apply_poses(estimate), transform
    estimate, transform = align_trajectory(reference, estimate, alignment)
    return reference, estimate, transform


def _relation(error_poses: np.ndarray, relation: str) -> np.ndarray:
    if relation == 'translation':
        return np.linalg.norm(error_poses[:, :3, 3], axis=1)
    if relation == 'rotation_rad':
        return rotation_angle(error_poses[:, :3, :3])
    if relation == 'rotation_deg':
        return np.degrees(rotation_angle(error_poses[:, :3, :3]))
    if relation == 'full':
        return np.linalg.norm((error_poses - np.eye(4)).reshape(-1, 16), axis=1)
    raise ValueError(f'unknown relation {relation!r}: one of {RELATIONS}')


def _inverse_se3(poses: np.ndarray) -> np.ndarray:
    out = np.zeros_like(poses)
    rt = np.swapaxes(poses[:, :3, :3], 1, 2)
    out[:, :3, :3] = rt
    out[:, :3, 3] = -np.einsum('nij,nj->ni', rt, poses[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def ape(reference, estimate, alignment: str = 'sim3', relation: str = 'translation',
        align_origin: bool = False) -> PoseErrorResult:
    """Absolute pose error (ATE when ``relation='translation'``) after an alignment.

    Args:
        reference: ``(N, 4, 4)`` reference poses.
        estimate: ``(N, 4, 4)`` estimated poses of the same instants.
        alignment: ``'sim3'`` (Umeyama with scale, ``evo_ape -as``), ``'se3'`` (``-a``),
            ``'sim3_scale_only'`` (Umeyama's scale only, ``-s``), ``'scale'`` (least-squares
            scale of the positions) or ``'none'``.
        relation: one of :data:`RELATIONS`.
        align_origin: first move the estimate so that its first pose equals the reference's
            (``evo --align_origin``), before ``alignment``.

    Returns:
        A :class:`PoseErrorResult` with one error per frame.
    """
    reference = as_poses(reference)
    estimate = as_poses(estimate)
    if align_origin and estimate.shape[0]:
        estimate = reference[0] @ _inverse_se3(estimate[:1])[0] @ estimate
    reference, estimate, transform = _align(reference, estimate, alignment)
    if relation == 'translation':
        errors = np.linalg.norm(reference[:, :3, 3] - estimate[:, :3, 3], axis=1)
    else:
        errors = _relation(_inverse_se3(estimate) @ reference, relation)
    index = np.arange(reference.shape[0])
    return PoseErrorResult(errors, ErrorStats.from_errors(errors), relation, alignment,
                           transform, np.stack([index, index], axis=1))


def pairs_by_frames(num_poses: int, delta: int, all_pairs: bool = False) -> np.ndarray:
    """Return ``(K, 2)`` index pairs ``delta`` frames apart (evo's ``filter_pairs_by_index``).

    Consecutive mode (default) gives ``(0, d), (d, 2d), ...``; ``all_pairs`` gives every
    ``(i, i + d)``.
    """
    if delta < 1:
        raise ValueError(f'delta must be >= 1 frame, got {delta}')
    if all_pairs:
        first = np.arange(max(num_poses - delta, 0))
        return np.stack([first, first + delta], axis=1)
    ids = np.arange(0, num_poses, delta)
    return np.stack([ids[:-1], ids[1:]], axis=1).reshape(-1, 2)


def pairs_by_path(poses, delta: float, start_at_first: bool = True) -> np.ndarray:
    """Return consecutive index pairs about ``delta`` metres of travelled path apart.

    evo's ``filter_pairs_by_path`` in consecutive mode: walk the path, summing step lengths,
    and keep a frame whenever the sum reaches ``delta`` (the sum then restarts from 0); the
    pairs join successive kept frames.

    Args:
        poses: the poses whose path is measured.
        delta: path length in metres.
        start_at_first: keep frame 0 as the first id (evo since 1.x; the evo of early 2018,
            which made ``evo_res_stats.json``, did not, so its first pair started at the first
            frame that reached ``delta``).
    """
    if delta <= 0:
        raise ValueError(f'delta must be positive, got {delta}')
    xyz = as_poses(poses)[:, :3, 3]
    steps = np.linalg.norm(xyz[1:] - xyz[:-1], axis=1).tolist()
    ids: List[int] = [0] if start_at_first else []
    current = 0.0
    for i, step in enumerate(steps, start=1):
        current += step
        if current >= delta:
            ids.append(i)
            current = 0.0
    ids_arr = np.asarray(ids, dtype=np.int64)
    return np.stack([ids_arr[:-1], ids_arr[1:]], axis=1).reshape(-1, 2)


def rpe(reference, estimate, delta: float = 1, unit: str = 'frames',
        relation: str = 'translation', all_pairs: bool = False, alignment: str = 'none',
        pairs_from: str = 'estimate', start_at_first: bool = True) -> PoseErrorResult:
    """Relative pose error over pairs ``delta`` frames (or metres) apart.

    Args:
        reference: ``(N, 4, 4)`` reference poses.
        estimate: ``(N, 4, 4)`` estimated poses of the same instants.
        delta: pair spacing, in ``unit``.
        unit: ``'frames'`` or ``'m'`` (travelled path, see ``pairs_from``).
        relation: one of :data:`RELATIONS`.
        all_pairs: with ``'frames'``, use every ``(i, i + delta)`` instead of consecutive
            non-overlapping pairs.
        alignment: as in :func:`ape` (evo's RPE default: ``'none'``).
        pairs_from: ``'estimate'`` (evo's default) or ``'reference'``: whose path picks the
            pairs when ``unit='m'`` (the aligned estimate's, if aligned).
        start_at_first: with ``'m'``, see :func:`pairs_by_path`.

    Returns:
        A :class:`PoseErrorResult` with one error per pair.
    """
    reference, estimate, transform = _align(reference, estimate, alignment)
    if unit == 'frames':
        if int(delta) != delta:
            raise ValueError(f'a delta in frames must be an integer, got {delta}')
        pairs = pairs_by_frames(reference.shape[0], int(delta), all_pairs)
    elif unit == 'm':
        if all_pairs:
            raise ValueError('all_pairs is only supported with unit="frames"')
        if pairs_from not in ('estimate', 'reference'):
            raise ValueError(f"pairs_from must be 'estimate' or 'reference', not {pairs_from!r}")
        source = estimate if pairs_from == 'estimate' else reference
        pairs = pairs_by_path(source, float(delta), start_at_first)
    else:
        raise ValueError(f"unknown unit {unit!r}: 'frames' or 'm'")
    i, j = pairs[:, 0], pairs[:, 1]
    ref_rel = _inverse_se3(reference[i]) @ reference[j]
    est_rel = _inverse_se3(estimate[i]) @ estimate[j]
    errors = _relation(_inverse_se3(ref_rel) @ est_rel, relation)
    return PoseErrorResult(errors, ErrorStats.from_errors(errors), relation, alignment,
                           transform, pairs)
