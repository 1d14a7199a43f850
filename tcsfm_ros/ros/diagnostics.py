"""``vo_node``'s counters, its throttled problem log, its sources and its ``/diagnostics``."""

from collections import deque
import re
import threading
import time
from typing import Any, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np

from tcsfm_ros.core.sources import COUNT_KEYS, counts_text, frame_sources, SOURCE_FIELDS

PROBLEM_LOG_PERIOD_S = 5.0  # one log line per kind of problem per this many seconds


class Counters:
    """What the node counted since it started (frames, problems, latencies)."""

    def __init__(self):
        """Start at zero."""
        self.received = 0
        self.processed = 0
        self.dropped = 0
        self.rejected = 0
        self.failed = 0          # the tracker raised (out of memory included) or non-finite
        self.out_of_memory = 0
        # Frames whose motion the prior (motion.model) turned by more than
        # motion.contradiction_deg: the estimate contradicted a ground vehicle's motion.
        self.motion_contradictions = 0
        self.latencies_ms = deque(maxlen=200)
        self.last_problem = ''

    def median_latency_ms(self) -> float:
        """Return the median of the last 200 receive-to-publish latencies (ms; 0 if none)."""
        return float(np.median(self.latencies_ms)) if self.latencies_ms else 0.0


class ProblemLog:
    """Throttle log lines per kind of problem (the message with its numbers masked).

    rclpy throttles per call site, so two different problems arriving within the period would
    share one line; this keeps one line per kind and counts what it suppressed.
    """

    def __init__(self, period_s: float = PROBLEM_LOG_PERIOD_S):
        """Log each kind at most once per ``period_s`` seconds."""
        self.period_s = period_s
        self._last = {}  # kind -> (monotonic time logged, suppressed since)

    def admit(self, message: str) -> Optional[int]:
        """Return None to stay silent, else how many like it were suppressed before it."""
        kind = re.sub(r'\d+(\.\d+)?', '#', message)[:160]
        now = time.monotonic()
        logged, suppressed = self._last.get(kind, (None, 0))
        if logged is not None and now - logged < self.period_s:
            self._last[kind] = (logged, suppressed + 1)
            return None
        if len(self._last) > 256:  # bounded however many kinds a stream invents
            self._last.clear()
        self._last[kind] = (now, 0)
        return suppressed


def diagnostic_level(counters: Counters, window: tuple, restarts: int, state: str,
                     last_restart: str, stalled_s: float, stall_s: float,
                     worker_died: bool) -> Tuple[bytes, str]:
    """Return the ``(level, message)`` of a report period.

    ``window`` holds the counts at the previous report ``(time, received, processed, rejected,
    failed, restarts)``: problems since then count even if good frames followed them.
    """
    _, _, _, rejected0, failed0, restarts0 = window
    if worker_died:
        return DiagnosticStatus.ERROR, 'worker thread died'
    if stalled_s > stall_s:
        return DiagnosticStatus.ERROR, f'worker stalled: one frame for {stalled_s:.1f} s'
    if state.startswith('error'):
        return DiagnosticStatus.ERROR, f'{state}: {counters.last_problem}'
    if counters.failed > failed0:
        return DiagnosticStatus.ERROR, f'frames failed: {counters.last_problem}'
    if counters.rejected > rejected0:
        return DiagnosticStatus.WARN, f'rejecting input: {counters.last_problem}'
    if restarts > restarts0:  # a bag loop, a gap, a camera change or ~/reset
        return DiagnosticStatus.WARN, f'tracking restarted: {last_restart}'
    if state != 'tracking' or counters.dropped:
        return DiagnosticStatus.WARN, state if state != 'tracking' else 'dropping frames'
    return DiagnosticStatus.OK, 'tracking'


def diagnostic_values(counters: Counters, window: tuple, now: float, restarts: int,
                      stalled_s: float) -> dict:
    """Return the key/value pairs of a report (rates over the period since ``window[0]``)."""
    period = max(now - window[0], 1e-6)
    values = {'fps_in': f'{(counters.received - window[1]) / period:.2f}',
              'fps_out': f'{(counters.processed - window[2]) / period:.2f}',
              'received': str(counters.received), 'processed': str(counters.processed),
              'dropped': str(counters.dropped), 'rejected': str(counters.rejected),
              'failed': str(counters.failed), 'out_of_memory': str(counters.out_of_memory),
              'motion_contradictions': str(counters.motion_contradictions),
              'restarts': str(restarts), 'worker_busy_s': f'{stalled_s:.1f}',
              'latency_ms_median': f'{counters.median_latency_ms():.1f}'}
    return values


class SourceTally:
    """Running counts of a live stream's sources, and its last frame's (``vo_node``).

    :meth:`add` and :meth:`values` may be called from different threads (the node's worker
    and its diagnostics timer).
    """

    def __init__(self):
        """Start with no frame."""
        self._lock = threading.Lock()
        self._counts = {name: {} for name in SOURCE_FIELDS}
        self._last: Optional[Dict[str, str]] = None
        self._last_inliers = 0
        self._scale = (float('nan'), 'none yet')

    def add(self, estimate: Any) -> None:
        """Count one published frame's Estimate (its sources and its scale)."""
        sources = frame_sources(estimate)
        with self._lock:
            for name, value in sources.items():
                if value:
                    counts = self._counts[name]
                    counts[value] = counts.get(value, 0) + 1
            self._last = sources
            self._last_inliers = int(getattr(estimate, 'geometry_inliers', 0) or 0)
            self._scale = (float(estimate.scale), str(estimate.scale_source))

    def values(self) -> Dict[str, str]:
        """Return the ``/diagnostics`` key/values: the last frame's and the counts.

        ``scale``, ``scale_source``, ``rotation_source``, ``direction_source``,
        ``step_source``, ``geometry_fallback`` (``none`` when the geometry was used or is
        off), ``geometry_inliers`` of the last published frame (``none yet`` before the
        first); ``rotation_sources``, ``direction_sources``, ``step_sources`` and
        ``geometry_fallbacks``: the counts since start as one line of JSON.
        """
        with self._lock:
            scale, scale_source = self._scale
            last = self._last
            values = {'scale': f'{scale:.4f}', 'scale_source': scale_source}
            for name in SOURCE_FIELDS:
                values[name] = 'none yet' if last is None else last[name] or 'none'
            values['geometry_inliers'] = 'none yet' if last is None else str(self._last_inliers)
            for name in SOURCE_FIELDS:
                values[COUNT_KEYS[name]] = counts_text(self._counts[name])
        return values
