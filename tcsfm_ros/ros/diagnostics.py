"""``vo_node``'s counters, its throttled problem log, its sources and its ``/diagnostics``."""

from collections import deque
from dataclasses import dataclass
import re
import threading
import time
from typing import Any, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np

from tcsfm_ros.core.sources import COUNT_KEYS, counts_text, frame_sources, SOURCE_FIELDS

PROBLEM_LOG_PERIOD_S = 5.0  # one log line per kind of problem per this many seconds


#: What :class:`Counters` counts. ``failed``: the tracker raised (out of memory included) or
#: gave non-finite output; ``motion_contradictions``: frames whose motion the prior
#: (``motion.model``) turned by more than ``motion.contradiction_deg`` (the estimate
#: contradicted a ground vehicle's motion).
COUNTS = ('received', 'processed', 'dropped', 'rejected', 'failed', 'out_of_memory',
          'motion_contradictions')


@dataclass(frozen=True)
class CountsSnapshot:
    """The node's counts at one moment (:meth:`Counters.snapshot`): one consistent set."""

    received: int = 0
    processed: int = 0
    dropped: int = 0
    rejected: int = 0
    failed: int = 0
    out_of_memory: int = 0
    motion_contradictions: int = 0
    last_problem: str = ''
    median_latency_ms: float = 0.0


class Counters:
    """What the node counted since it started (frames, problems, latencies); thread-safe.

    The callback thread counts what arrives (``received``, ``dropped``, ``rejected``), the
    worker what it tracked, and the diagnostics timer reads :meth:`snapshot`: every update and
    the snapshot hold one lock.
    """

    def __init__(self):
        """Start at zero."""
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(COUNTS, 0)
        self._latencies_ms = deque(maxlen=200)
        self._last_problem = ''

    def add(self, name: str, count: int = 1) -> None:
        """Add ``count`` to the counter ``name`` (one of :data:`COUNTS`)."""
        with self._lock:
            self._counts[name] += count

    def published(self, latency_ms: float) -> None:
        """Count one published frame and its receive-to-publish latency (ms)."""
        with self._lock:
            self._counts['processed'] += 1
            self._latencies_ms.append(latency_ms)

    def problem(self, message: str) -> None:
        """Record ``message`` as the last problem."""
        with self._lock:
            self._last_problem = message

    def snapshot(self) -> CountsSnapshot:
        """Return the counts now, the last problem and the median of the last 200 latencies."""
        with self._lock:
            latency = float(np.median(self._latencies_ms)) if self._latencies_ms else 0.0
            return CountsSnapshot(**self._counts, last_problem=self._last_problem,
                                  median_latency_ms=latency)


class ProblemLog:
    """Throttle log lines per kind of problem (the message with its numbers masked).

    rclpy throttles per call site, so two different problems arriving within the period would
    share one line; this keeps one line per kind and counts what it suppressed. The callback
    thread and the worker both report: :meth:`admit` holds a lock.
    """

    def __init__(self, period_s: float = PROBLEM_LOG_PERIOD_S):
        """Log each kind at most once per ``period_s`` seconds."""
        self.period_s = period_s
        self._lock = threading.Lock()
        self._last = {}  # kind -> (monotonic time logged, suppressed since)

    def admit(self, message: str) -> Optional[int]:
        """Return None to stay silent, else how many like it were suppressed before it."""
        kind = re.sub(r'\d+(\.\d+)?', '#', message)[:160]
        now = time.monotonic()
        with self._lock:
            logged, suppressed = self._last.get(kind, (None, 0))
            if logged is not None and now - logged < self.period_s:
                self._last[kind] = (logged, suppressed + 1)
                return None
            if len(self._last) > 256:  # bounded however many kinds a stream invents
                self._last.clear()
            self._last[kind] = (now, 0)
            return suppressed

    def log(self, logger, message: str, level: str = 'warning') -> None:
        """Log ``message`` at ``level`` unless one like it was logged less than a period ago.

        The line says how many like it were suppressed since the last one.
        """
        suppressed = self.admit(message)
        if suppressed is None:
            return
        if suppressed:
            message += f' ({suppressed} more like it in the last {self.period_s:g} s)'
        getattr(logger, level)(message)


def diagnostic_level(counters: CountsSnapshot, window: tuple, restarts: int, state: str,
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


def diagnostic_values(counters: CountsSnapshot, window: tuple, now: float, restarts: int,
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
              'latency_ms_median': f'{counters.median_latency_ms:.1f}'}
    return values


class ReportPeriod:
    """The ``/diagnostics`` report of one period: problems since the last report count."""

    def __init__(self):
        """Start the first period now."""
        self._window = (time.monotonic(), 0, 0, 0, 0, 0)

    def report(self, counters: CountsSnapshot, restarts: int, state: str, last_restart: str,
               busy_since: Optional[float], stall_s: float,
               worker_died: bool) -> Tuple[bytes, str, Dict[str, str]]:
        """Return ``(level, message, values)`` for the period ending now; start the next.

        ``busy_since``: monotonic time the worker's frame in hand started (None: idle).
        """
        now = time.monotonic()
        window, self._window = self._window, (now, counters.received, counters.processed,
                                              counters.rejected, counters.failed, restarts)
        stalled_s = now - busy_since if busy_since is not None else 0.0
        level, message = diagnostic_level(counters, window, restarts, state, last_restart,
                                          stalled_s, stall_s, worker_died)
        values = diagnostic_values(counters, window, now, restarts, stalled_s)
        values.update(state=state, last_problem=counters.last_problem)
        return level, message, values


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
