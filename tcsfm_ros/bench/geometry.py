"""The ``geometry`` section of ``tcsfm bench``: the geometric stage's cost per frame.

The stage of ``geometry.mode: essential`` with ``geometry.step: road``
(:class:`~tcsfm_ros.core.hybrid.HybridMotion`: corner tracking, the essential matrix, the road
step) on two image sizes: the real KITTI 01 frames of the test data (1241x376, grey) and a
synthetic drive rendered at 640x480 (colour). OpenCV runs on one thread (the goal is stated for
one); the prior is the exact motion (the stage's cost does not depend on where the prior comes
from). Each size runs alone and beside each competitor of the contention section (a one-thread
busy loop, a two-thread PyTorch matmul loop), which the benchmark starts before and stops
after. Per run: the median, 90th percentile and max ms per frame, and the split between the
tracking + essential matrix (``stage``) and the road step (``road``).
"""

import time
from typing import Dict, List, Optional, Tuple

import numpy as np

from tcsfm_ros.bench.contention import COMPETITOR_START_S, COMPETITORS, start_competitor

#: Frames timed per size (the first frame starts the tracks and is not timed).
FRAMES = 40
QUICK_FRAMES = 8


def _kitti_frames(data: Optional[str], count: int) -> Optional[Tuple[list, np.ndarray, list]]:
    """Return ``(grey images, K [3,3], camera_T_previous motions)`` of KITTI 01, or None."""
    from pathlib import Path

    from tcsfm_ros.data.kitti import KittiOdometrySequence
    root = Path(data or '') / 'kitti_odometry'
    if not (root / 'sequences' / '01').is_dir():
        return None
    sequence = KittiOdometrySequence(root, '01')
    frames = [sequence[i] for i in range(min(count + 1, len(sequence)))]
    poses = sequence.poses
    motions = [np.linalg.inv(np.linalg.inv(poses[i - 1]) @ poses[i])
               for i in range(1, len(frames))]
    k = frames[0].intrinsics.matrix().double().numpy()
    return [f.image for f in frames], k, motions


def _synthetic_frames(count: int, width: int, height: int) -> Tuple[list, np.ndarray, list]:
    """Return a rendered drive: ``(RGB images, K [3,3], camera_T_previous motions)``."""
    from tcsfm_ros.data.synthetic.sequence import SyntheticConfig, SyntheticSequence
    sequence = SyntheticSequence(3, SyntheticConfig(frames=count + 1, width=width,
                                                    height=height))
    frames = [sequence.render(i) for i in range(count + 1)]
    poses = [f.world_T_camera for f in frames]
    motions = [np.linalg.inv(np.linalg.inv(poses[i - 1]) @ poses[i])
               for i in range(1, len(frames))]
    k = frames[0].intrinsics.matrix().double().numpy()
    return [f.image for f in frames], k, motions


def time_stage(images: List[np.ndarray], k: np.ndarray,
               motions: List[np.ndarray]) -> Dict[str, float]:
    """Run the stage over ``images`` once; return per-frame ms (median, p90, max, split)."""
    from tcsfm_ros.core.geometric import GeometryConfig
    from tcsfm_ros.core.hybrid import HybridMotion
    hybrid = HybridMotion(GeometryConfig(mode='essential', step='road'), 1.65,
                          np.array([0.0, 1.0, 0.0]))
    hybrid.start(images[0], k)
    totals, stage_ms = [], []
    for image, motion in zip(images[1:], motions):
        timings = {}
        start = time.perf_counter()
        hybrid.motion(image, k, motion, 1.0, 'camera_height', False, None, k, None, timings)
        totals.append(1e3 * (time.perf_counter() - start))
        stage_ms.append(timings['geometry_tracking'])
    totals, stage_ms = np.array(totals), np.array(stage_ms)
    return {'frames': len(totals), 'median_ms': float(np.median(totals)),
            'p90_ms': float(np.percentile(totals, 90)), 'max_ms': float(totals.max()),
            'stage_median_ms': float(np.median(stage_ms)),
            'road_median_ms': float(np.median(totals - stage_ms))}


def geometry_section(quick: bool, data: Optional[str]) -> Dict[str, object]:
    """Return ``{size: {situation: timing}}`` for KITTI 01 (1241x376) and 640x480."""
    import cv2
    count = QUICK_FRAMES if quick else FRAMES
    previous_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    inputs = {}
    kitti = _kitti_frames(data, count)
    if kitti is not None:
        inputs['KITTI 01, 1241x376 grey'] = kitti
    inputs['synthetic, 640x480 colour'] = _synthetic_frames(count, 640, 480)
    results = {'opencv_threads': 1, 'frames': count, 'sizes': {}}
    try:
        for name, (images, k, motions) in inputs.items():
            rows = {'alone': time_stage(images, k, motions)}
            for situation in COMPETITORS:
                competitor = start_competitor(situation, 600.0)
                try:
                    time.sleep(COMPETITOR_START_S)
                    rows[situation] = time_stage(images, k, motions)
                finally:
                    competitor.terminate()
                    competitor.wait(timeout=30)
            results['sizes'][name] = rows
    finally:
        cv2.setNumThreads(previous_threads)
    return results


def geometry_tables(section: Dict[str, object]) -> List[str]:
    """Return the markdown lines of the section (one row per size and situation)."""
    lines = [f'OpenCV on {section["opencv_threads"]} thread, {section["frames"]} frames per '
             'run, `geometry.mode: essential`, `geometry.step: road`.', '',
             '| input | situation | median ms | p90 ms | max ms | tracking + essential ms '
             '| road step ms |', '|---|---|---|---|---|---|---|']
    for size, rows in section['sizes'].items():
        for situation, row in rows.items():
            lines.append(f'| {size} | {situation} | {row["median_ms"]:.1f} | '
                         f'{row["p90_ms"]:.1f} | {row["max_ms"]:.1f} | '
                         f'{row["stage_median_ms"]:.1f} | {row["road_median_ms"]:.1f} |')
    return lines + ['']
