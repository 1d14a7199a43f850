"""Where each frame's motion came from: the Estimate's source fields, per frame and counted.

The tracker's :class:`~tcsfm_ros.core.tracker.Estimate` says, for every frame, where its
rotation, its translation direction and its step length came from (``rotation_source``,
``direction_source``, ``step_source``) and why the geometric stage was not used
(``geometry_fallback``; :mod:`tcsfm_ros.core.hybrid`, :mod:`tcsfm_ros.core.geometric`). This
module is the one place that names those fields and counts them, for ``vo_node``'s
``/diagnostics`` (:class:`tcsfm_ros.ros.diagnostics.SourceTally`), ``tcsfm replay``'s
``metrics.json`` and ``report.md`` and ``tcsfm eval``'s tables, so all three use the same
keys:

* :data:`SOURCE_FIELDS` -> :data:`COUNT_KEYS`: ``rotation_source`` is counted as
  ``rotation_sources`` (``{'geometry': 40, 'network': 2}``), and so on;
* an empty value is not counted (``geometry_fallback`` is '' when the geometry was used or is
  off; a missing record, e.g. the sources of a ``tcsfm demo`` frame, None, reads '' everywhere);
* the median inliers are over the frames whose essential matrix was estimated
  (:func:`estimated_essential`).
"""

import json
from typing import Any, Dict, Iterable, Mapping, Optional

import numpy as np

#: The per-frame source fields of an Estimate, in report order.
SOURCE_FIELDS = ('rotation_source', 'direction_source', 'step_source', 'geometry_fallback')
#: The name each field's counts go by (``/diagnostics``, ``metrics.json``, ``eval.json``).
COUNT_KEYS = {'rotation_source': 'rotation_sources', 'direction_source': 'direction_sources',
              'step_source': 'step_sources', 'geometry_fallback': 'geometry_fallbacks'}
#: Geometric fallbacks reached before an essential matrix is estimated.
_BEFORE_ESSENTIAL = ('first_frame', 'few_corners')


def frame_sources(frame: Any) -> Dict[str, str]:
    """Return ``{field: value}`` of :data:`SOURCE_FIELDS` of an Estimate-like ``frame``.

    A missing attribute (or ``frame`` None) reads as ''.
    """
    return {name: str(getattr(frame, name, '') or '') for name in SOURCE_FIELDS}


def count_values(values: Iterable[str]) -> Dict[str, int]:
    """Return ``{value: how many}`` of the non-empty ``values``, sorted by value."""
    counts: Dict[str, int] = {}
    for value in values:
        if value:
            counts[value] = counts.get(value, 0) + 1
    return dict(sorted(counts.items()))


def source_counts(frames: Iterable[Any]) -> Dict[str, Dict[str, int]]:
    """Return ``{count key: {value: frames}}`` for every field of :data:`SOURCE_FIELDS`.

    ``frames`` are :class:`~tcsfm_ros.core.hybrid.MotionSources` (an Estimate, a replay
    ``FrameRecord``'s ``sources``).
    """
    frames = list(frames)
    return {COUNT_KEYS[name]: count_values(str(getattr(f, name, '') or '') for f in frames)
            for name in SOURCE_FIELDS}


def estimated_essential(frame: Any) -> bool:
    """Return whether the geometric stage estimated an essential matrix for ``frame``.

    It did when it tracked corners (``geometry_tracks > 0``; always 0 with ``geometry.mode:
    off``), had enough of them (no ``few_corners`` fallback), was past the first frame and the
    camera was not standing (the ``standing`` source stops before the estimate). Its
    ``geometry_inliers`` are then the estimate's (0 when it found no solution).
    """
    return (int(getattr(frame, 'geometry_tracks', 0) or 0) > 0
            and getattr(frame, 'geometry_fallback', '') not in _BEFORE_ESSENTIAL
            and getattr(frame, 'rotation_source', '') != 'standing')


def median_inliers(frames: Iterable[Any]) -> Optional[float]:
    """Return the median ``geometry_inliers`` of the frames that estimated one (else None)."""
    inliers = [int(f.geometry_inliers) for f in frames if estimated_essential(f)]
    return float(np.median(inliers)) if inliers else None


def sources_summary(frames: Iterable[Any]) -> Dict[str, Any]:
    """Return :func:`source_counts` plus ``geometry_inliers_median`` and the frame count.

    ``geometry_frames`` is how many frames estimated an essential matrix
    (:func:`estimated_essential`), the frames the median is over.
    """
    frames = list(frames)
    summary: Dict[str, Any] = source_counts(frames)
    summary['geometry_inliers_median'] = median_inliers(frames)
    summary['geometry_frames'] = sum(estimated_essential(f) for f in frames)
    return summary


def counts_text(counts: Mapping[str, int]) -> str:
    """Return ``counts`` as one line of JSON (``{"geometry": 40, "network": 2}``; ``{}``)."""
    return json.dumps(dict(counts), sort_keys=True)
