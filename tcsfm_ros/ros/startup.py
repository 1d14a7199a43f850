"""vo_node's start-up, phase by phase, each logged with its time (issue 32).

:class:`StartupLog` logs one INFO line per phase: the interpreter and the imports (the
process's age when the node is made), the model load, the inference backends (exported and
compiled, or read from the backend cache, :mod:`tcsfm_ros.core.backend_cache`: what each
network's lookup found) and the first Odometry published, each with its own seconds and the
seconds since the process started (Linux: ``/proc/self/stat``, so the interpreter's start and
the imports count). The core logs through :mod:`logging` (it knows no ROS); while the backends
are built, its INFO lines (a cache entry rebuilt) go to the node's logger.
"""

from contextlib import contextmanager
import logging
import os
import time
from typing import Optional

from tcsfm_ros.core.backend_cache import LOG as CACHE_LOG
from tcsfm_ros.core.backends import cache_summary


def process_age_s() -> Optional[float]:
    """Return the seconds since this process started (None where ``/proc`` cannot say)."""
    try:
        with open('/proc/self/stat', encoding='ascii') as stream:
            fields = stream.read().rsplit(')', 1)[1].split()
        started = int(fields[19]) / os.sysconf('SC_CLK_TCK')  # field 22: starttime, in ticks
        return max(0.0, time.clock_gettime(time.CLOCK_BOOTTIME) - started)
    except (OSError, IndexError, ValueError, AttributeError):
        return None


class _ToNodeLogger(logging.Handler):
    def __init__(self, logger):
        super().__init__(logging.INFO)
        self._node_logger = logger

    def emit(self, record):
        level = 'warning' if record.levelno >= logging.WARNING else 'info'
        getattr(self._node_logger, level)(record.getMessage())


@contextmanager
def core_lines_to(logger, core_logger: logging.Logger = CACHE_LOG):
    """Send ``core_logger``'s INFO lines to ``logger`` (a node's) while the block runs."""
    handler = _ToNodeLogger(logger)
    level, propagate = core_logger.level, core_logger.propagate
    core_logger.addHandler(handler)
    core_logger.setLevel(logging.INFO)
    core_logger.propagate = False
    try:
        yield
    finally:
        core_logger.removeHandler(handler)
        core_logger.setLevel(level)
        core_logger.propagate = propagate


def describe_backends(forwards) -> str:
    """Return ``depth openvino (cache: openvino hit, 0.11 s), ...`` of a tracker's forwards."""
    parts = []
    for name, info in forwards.items():
        cache = cache_summary(info)
        cache = f'cache: {cache}, ' if cache else ''
        parts.append(f'{name} {info["backend"]} ({cache}{info.get("build_s", 0.0):.2f} s)')
    folders = {info['cache']['dir'] for info in forwards.values()
               if info.get('cache', {}).get('dir', 'off') != 'off'}
    return '; '.join(parts) + ''.join(f'; cache folder {folder}' for folder in sorted(folders))


class StartupLog:
    """Time vo_node's start-up phases and log each (see the module docstring)."""

    def __init__(self, logger):
        """Log the process's age now: the interpreter's start and the imports."""
        self._logger = logger
        self._published = False
        age = process_age_s()
        if age is not None:
            logger.info(f'start-up: interpreter and imports {age:.2f} s')

    def _line(self, text: str):
        age = process_age_s()
        self._logger.info(text + (f' ({age:.2f} s since the process started)'
                                  if age is not None else ''))

    def phase(self, name: str, call, *args, **kwargs):
        """Return ``call(*args, **kwargs)``, logging ``name`` and its time.

        A result with ``forwards`` (a tracker) adds what runs each network and what the
        backend cache found; meanwhile the cache's own lines go to the node's logger.
        """
        start = time.monotonic()
        with core_lines_to(self._logger):
            result = call(*args, **kwargs)
        detail = getattr(result, 'forwards', None)
        detail = f': {describe_backends(detail)}' if isinstance(detail, dict) else ''
        self._line(f'start-up: {name} {time.monotonic() - start:.2f} s{detail}')
        return result

    def load_model(self, params):
        """Return :func:`tcsfm_ros.ros.params.load_model`'s ``(networks, run config)``, timed."""
        from tcsfm_ros.ros.params import load_model
        return self.phase('model load', load_model, params, self._logger.warning,
                          self._logger.info)

    def published(self, output) -> None:
        """Log the first Odometry's line (with its frame's tracker time); later calls: nothing."""
        if self._published:
            return
        self._published = True
        timings = getattr(getattr(output, 'estimate', None), 'timings_ms', None) or {}
        self._line(f'start-up: first Odometry published, its frame tracked in '
                   f'{sum(timings.values()) / 1e3:.2f} s')
