"""vo_node's start-up log (:mod:`tcsfm_ros.ros.startup`): one line per phase, with its time."""

import logging
import re
from types import SimpleNamespace

from tcsfm_ros.core.backend_cache import LOG as CACHE_LOG
from tcsfm_ros.ros.startup import process_age_s, StartupLog


class _Logger:
    def __init__(self):
        self.lines = []

    def info(self, message):
        self.lines.append(('info', message))

    def warning(self, message):
        self.lines.append(('warning', message))


def test_each_phase_is_logged_with_its_time_and_the_cache_lines_reach_the_node():
    logger = _Logger()
    age = process_age_s()
    assert age is not None and 0.0 < age < 24 * 3600
    startup = StartupLog(logger)
    assert re.fullmatch(r'start-up: interpreter and imports [0-9.]+ s', logger.lines[0][1])
    forwards = {'depth': {'backend': 'openvino', 'build_s': 0.25,
                          'cache': {'onnx': 'not read', 'openvino': 'hit', 'dir': '/c'}},
                'egomotion': {'backend': 'openvino', 'build_s': 0.05,
                              'cache': {'onnx': 'hit', 'openvino': 'rebuilt', 'dir': '/c'}}}

    def build():
        CACHE_LOG.info('backend cache: the compiled model in /c/v1/x is truncated; rebuilding')
        return SimpleNamespace(forwards=forwards)
    tracker = startup.phase('backends', build)
    assert tracker.forwards is forwards
    assert logger.lines[1] == ('info', 'backend cache: the compiled model in /c/v1/x is '
                                       'truncated; rebuilding')
    line = logger.lines[2][1]
    assert re.match(r'start-up: backends [0-9.]+ s: depth openvino \(cache: openvino hit, '
                    r'0\.25 s\); egomotion openvino \(cache: onnx hit, openvino rebuilt, '
                    r'0\.05 s\); cache folder /c \([0-9.]+ s since the process started\)$',
                    line), line
    CACHE_LOG.info('after the phase')  # no longer the node's
    assert len(logger.lines) == 3 and CACHE_LOG.level == logging.NOTSET and CACHE_LOG.propagate
    assert startup.phase('model load', lambda: 7) == 7
    assert logger.lines[3][1].startswith('start-up: model load ')
    output = SimpleNamespace(estimate=SimpleNamespace(timings_ms={'depth': 300.0,
                                                                  'egomotion': 150.0}))
    startup.published(output)
    startup.published(output)  # once
    assert len(logger.lines) == 5
    assert logger.lines[4][1].startswith('start-up: first Odometry published, its frame '
                                         'tracked in 0.45 s (')
