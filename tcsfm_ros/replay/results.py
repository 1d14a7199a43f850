"""What a replay writes at the end: trajectories, ``frames.csv``, the plot, metrics, report.

The one writer of these files, for :func:`tcsfm_ros.replay.replay` and ``tcsfm demo``
(:func:`write_results`).
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from tcsfm_ros.core.config import Config
from tcsfm_ros.core.hybrid import MotionSources
from tcsfm_ros.core.sources import frame_sources, SOURCE_FIELDS, sources_summary
from tcsfm_ros.evaluation import kitti_odometry
from tcsfm_ros.evaluation.jsonsafe import json_safe
from tcsfm_ros.evaluation.trajectory import write_kitti, write_tum
from tcsfm_ros.replay.ground_truth import evaluate_against_ground_truth, GroundTruth
from tcsfm_ros.replay.previews import plot_trajectories
from tcsfm_ros.replay.report import report_text
from tcsfm_ros.replay.settings import OUTPUT_FILES  # noqa: F401 - one name for the files


@dataclass
class FrameRecord:
    """One image message of a replay's (or the demo's) outputs: tracked, or a gap and why.

    Attributes:
        index: the message's index on the image topic.
        stamp_ns: its stamp.
        status: ``pending`` while the pipeline may still decide it (the centred window holds
            it back), then ``tracked`` or ``gap``.
        reason: why it is a gap ('' when tracked).
        odom_T_base: ``[4,4]`` float64 pose of the base in ``odom`` (m), tracked only.
        timings_ms: the tracker's per-stage wall times (ms).
        scale: metres per network depth unit; ``scale_source`` where it came from ('' when
            unknown).
        quality: the photometric residual (NaN when unknown).
        sources: where the motion came from (the Estimate's own
            :class:`~tcsfm_ros.core.hybrid.MotionSources`, counted by
            :mod:`tcsfm_ros.core.sources`); None for a gap, or for ``tcsfm demo``, which
            sees only what the node published.

    """

    index: int
    stamp_ns: int
    status: str = 'pending'
    reason: str = ''
    odom_T_base: Optional[np.ndarray] = None
    timings_ms: Dict[str, float] = field(default_factory=dict)
    scale: float = float('nan')
    scale_source: str = ''
    quality: float = float('nan')
    sources: Optional[MotionSources] = None


@dataclass
class ReplayResult:
    """What :func:`tcsfm_ros.replay.replay` did: per-frame records, metrics and files."""

    out: Path
    frames: List[FrameRecord]
    metrics: Dict[str, Any]
    files: List[Path]

    @property
    def tracked(self) -> List[FrameRecord]:
        """Return the tracked frames in order."""
        return [f for f in self.frames if f.status == 'tracked']

    @property
    def gaps(self) -> List[FrameRecord]:
        """Return the frames without a pose."""
        return [f for f in self.frames if f.status != 'tracked']


@dataclass
class RunInfo:
    """How the frames were produced, for ``metrics.json`` and ``report.md``.

    Attributes:
        bag: the input bag.
        topic: its image topic.
        config: the config the tracker ran.
        base_T_camera: ``[4,4]`` camera optical frame in the base (m).
        model: the checkpoint (None: injected networks).
        device: where the tracker ran.
        restarts: ``{'index', 'stamp_ns', 'reason'}`` per tracking restart.
        wall_ms: wall time per frame (ms).
        wall_s: wall time of the whole run (s).
        bag_topics: message count per topic of the output bag ``out/bag``.
        previews: depth PNGs written.
        title: the report's title.
        extra: merged into the metrics.

    """

    bag: Any
    topic: str
    config: Config
    base_T_camera: np.ndarray
    model: Any = None
    device: Any = 'cpu'
    restarts: List[Dict[str, Any]] = field(default_factory=list)
    wall_ms: Sequence[float] = ()
    wall_s: float = 0.0
    bag_topics: Dict[str, int] = field(default_factory=dict)
    previews: int = 0
    title: str = 'tcsfm replay'
    extra: Optional[Dict[str, Any]] = None


def _stats(values: Sequence[float]) -> Dict[str, float]:
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return {'mean': None, 'median': None, 'max': None, 'count': 0}
    return {'mean': float(values.mean()), 'median': float(np.median(values)),
            'max': float(values.max()), 'count': int(values.size)}


def _write_trajectories(out: Path, records: List[FrameRecord], poses: np.ndarray,
                        base_T_camera: np.ndarray) -> List[Path]:
    """Write the KITTI/TUM trajectories and ``frames.csv``; return their paths."""
    tracked = [r for r in records if r.status == 'tracked']
    stamps = np.array([r.stamp_ns for r in tracked], dtype=np.int64)
    write_kitti(out / 'odom_T_base.kitti.txt', poses)
    write_tum(out / 'odom_T_base.tum.txt', stamps * 1e-9, poses)
    camera = np.linalg.inv(base_T_camera) @ poses @ base_T_camera if tracked else poses
    write_kitti(out / 'camera.kitti.txt', camera)
    with open(out / 'frames.csv', 'w', encoding='utf-8') as handle:
        handle.write('index,stamp_ns,status,row,reason,' + ','.join(SOURCE_FIELDS)
                     + ',geometry_inliers\n')
        row = 0
        for record in records:
            position, inliers = '', ''
            if record.status == 'tracked':
                position, row = str(row), row + 1
                inliers = str(record.sources.geometry_inliers if record.sources else 0)
            reason = record.reason.replace('"', "'")
            sources = ','.join(frame_sources(record.sources).values())  # '' where unknown
            handle.write(f'{record.index},{record.stamp_ns},{record.status},{position},'
                         f'"{reason}",{sources},{inliers}\n')
    return [out / n for n in ('odom_T_base.kitti.txt', 'odom_T_base.tum.txt',
                              'camera.kitti.txt', 'frames.csv')]


def _base_metrics(out: Path, records: List[FrameRecord], info: RunInfo) -> Dict[str, Any]:
    tracked = [r for r in records if r.status == 'tracked']
    stages = sorted({k for r in tracked for k in r.timings_ms})
    timings = {stage: _stats([r.timings_ms[stage] for r in tracked if stage in r.timings_ms])
               for stage in stages}
    timings['frame_wall'] = _stats(info.wall_ms)
    config = info.config
    return {
        'bag': str(info.bag), 'image_topic': info.topic,
        'model': str(info.model) if info.model is not None else 'injected networks',
        'device': str(info.device), 'frames': len(records), 'tracked': len(tracked),
        'gaps': [{'index': r.index, 'stamp_ns': r.stamp_ns, 'reason': r.reason}
                 for r in records if r.status != 'tracked'],
        'restarts': info.restarts, 'wall_s': info.wall_s,
        'fps': len(info.wall_ms) / info.wall_s if info.wall_s > 0 else None,
        'timings_ms': timings, 'frames_convention': {
            'odom': 'base_link at the first tracked frame (REP-105)',
            'base_T_camera_xyz': list(config.camera.base_T_camera_xyz),
            'base_T_camera_rpy': list(config.camera.base_T_camera_rpy)},
        'scale_sources': {s: sum(r.scale_source == s for r in tracked)
                          for s in sorted({r.scale_source for r in tracked})},
        # rotation_sources, direction_sources, step_sources, geometry_fallbacks (counts of
        # the tracked frames), geometry_inliers_median and geometry_frames.
        **sources_summary(r.sources for r in tracked if r.sources is not None),
        'config': config.to_dict(),
        'output_bag': {'path': str(out / 'bag'), 'topics': dict(info.bag_topics)},
    }


def _evaluate(metrics: Dict[str, Any], records: List[FrameRecord], truth: GroundTruth,
              base_T_camera: np.ndarray, curves: list) -> None:
    """Add the ground truth and accuracy to ``metrics`` and the GT curves to ``curves``."""
    pairs = [(r, g) for r, g in zip(records, truth.poses)
             if r.status == 'tracked' and g is not None]
    if truth.notes:
        metrics['ground_truth_notes'] = list(truth.notes)
    if not truth.source:
        return
    metrics['ground_truth'] = {'source': truth.source, 'frame': truth.frame,
                               'frames_with_gt': sum(g is not None for g in truth.poses),
                               'frames_evaluated': len(pairs)}
    if len(pairs) < 2:
        metrics['ground_truth']['note'] = 'fewer than 2 tracked frames with ground truth'
        return
    est = np.stack([r.odom_T_base for r, _ in pairs])
    evaluation = evaluate_against_ground_truth(est, np.stack([g for _, g in pairs]),
                                               base_T_camera, truth.frame)
    metrics['ground_truth'].update({
        'first_evaluated_index': pairs[0][0].index,
        'path_length_m': evaluation['path_length_m'],
        'segment_lengths_m': evaluation['segment_lengths_m']})
    alignments = evaluation['alignments']
    metrics['evaluation'] = alignments
    metrics['ate_m'] = {name: entry.get('ate_m') for name, entry in alignments.items()}
    metrics['t_err_percent'] = {name: entry.get('t_err_percent')
                                for name, entry in alignments.items()}
    # Plot in odom: GT through the extrinsic, re-anchored at the first evaluated pose.
    anchor = est[0]
    curves.insert(0, ('ground truth', (anchor @ evaluation['gt_base'])[:, :3, 3],
                      (40, 160, 40)))
    sim3 = alignments.get('sim3', {})
    if 'scale' in sim3 and 'error' not in sim3:
        _, aligned, _ = kitti_odometry.align(evaluation['gt_base'], evaluation['estimate'],
                                             '7dof')
        curves.append(('estimate, Sim3-aligned', (anchor @ aligned)[:, :3, 3], (220, 120, 30)))


def write_results(out, records: List[FrameRecord], truth: GroundTruth,
                  info: RunInfo) -> ReplayResult:
    """Write the trajectories, ``frames.csv``, the plot, ``metrics.json`` and ``report.md``.

    ``records`` has one entry per image message (tracked with ``odom_T_base`` 4x4, metres,
    base in ``odom``, or a gap); ``truth`` the ground-truth pose per record (or None).
    """
    out = Path(out)
    tracked = [r for r in records if r.status == 'tracked']
    poses = np.stack([r.odom_T_base for r in tracked]) if tracked else np.zeros((0, 4, 4))
    files = _write_trajectories(out, records, poses, info.base_T_camera)
    metrics = _base_metrics(out, records, info)
    metrics.update(info.extra or {})
    curves = [('estimate (raw)', poses[:, :3, 3] if tracked else np.zeros((0, 3)),
               (40, 40, 220))]
    _evaluate(metrics, records, truth, info.base_T_camera, curves)
    plot_trajectories(out / 'trajectory.png', curves)
    files += [out / 'trajectory.png', out / 'bag']
    if info.previews:
        files.append(out / 'depth')
    if (out / 'depth.mp4').exists():
        files.append(out / 'depth.mp4')
    (out / 'metrics.json').write_text(json.dumps(json_safe(metrics), indent=1, allow_nan=False))
    (out / 'report.md').write_text(report_text(metrics, info.previews, info.title, out))
    files += [out / 'metrics.json', out / 'report.md']
    return ReplayResult(out, records, metrics, files)
