"""vo_node's counters and problem log under threads: no update lost, every snapshot one moment.

The node writes :class:`~tcsfm_ros.ros.diagnostics.Counters` and
:class:`~tcsfm_ros.ros.diagnostics.ProblemLog` from its executor's callback thread and its
worker, and its diagnostics timer reads them. Here threads do the same side by side, with the
interpreter switching threads every microsecond (5 ms by default), so a snapshot or a
read-then-write that is not one locked step is interleaved. Without the locks, the snapshot
test and the problem-log test fail (measured on CPython 3.11: 20 of 20 and 18 of 20 runs). The
exact totals cannot catch a missing lock there (a one-statement ``+=`` of a dict item holds
no thread switch under the GIL) but would on an interpreter without one. No DDS: the module
imports message classes only.
"""

import sys
import threading
import time

import pytest

pytest.importorskip('diagnostic_msgs.msg')

from tcsfm_ros.ros.diagnostics import Counters, ProblemLog  # noqa: E402,I100


#: How long the threads of a test run side by side (s): a fixed time, not a fixed number of
#: calls, so that a busy machine's fewer thread switches still interleave them for as long.
RUN_S = 0.3


@pytest.fixture
def switch_often():
    """Switch threads every microsecond during the test; restore the interval after."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    yield
    sys.setswitchinterval(previous)


def _run_together(*loops):
    """Run each ``loop(stop)`` in a thread of its own, all released at once, for :data:`RUN_S`.

    A loop repeats its calls until the ``stop`` event is set, then returns how many it made;
    returns those counts.
    """
    start, stop = threading.Barrier(len(loops) + 1), threading.Event()
    made = [0] * len(loops)

    def released(index, loop):
        start.wait()
        made[index] = loop(stop)
    threads = [threading.Thread(target=released, args=item) for item in enumerate(loops)]
    for thread in threads:
        thread.start()
    start.wait()
    time.sleep(RUN_S)
    stop.set()
    for thread in threads:
        thread.join()
    return made


def _median_of_last_200(processed: int) -> float:
    """Return the median latency after ``published(1.0)``, ... ``published(processed)``."""
    if processed == 0:
        return 0.0
    return (processed + 1) / 2 if processed <= 200 else processed - 99.5


def test_counts_from_several_threads_are_exact(switch_often):
    counters = Counters()

    def receive(stop):  # the callback thread: every image, every fourth dropped twice
        calls = 0
        while not stop.is_set():
            counters.add('received')
            if calls % 4 == 0:
                counters.add('dropped', 2)
            calls += 1
        return calls

    def track(stop):  # the worker: problems and published frames
        calls = 0
        while not stop.is_set():
            counters.add('failed')
            counters.problem('frame failed')
            counters.published(1.0)
            calls += 1
        return calls

    received_a, received_b, tracked_a, tracked_b = _run_together(receive, receive, track, track)
    snapshot = counters.snapshot()
    dropped = 2 * sum((calls + 3) // 4 for calls in (received_a, received_b))
    assert (snapshot.received, snapshot.dropped) == (received_a + received_b, dropped)
    assert (snapshot.failed, snapshot.processed) == (tracked_a + tracked_b,) * 2
    assert snapshot.last_problem == 'frame failed' and snapshot.median_latency_ms == 1.0


def test_a_snapshot_is_one_moment_while_the_worker_publishes(switch_often):
    counters = Counters()
    seen = []  # (processed, median latency) of each snapshot

    def worker(stop):  # frame k's latency is k ms: a snapshot's median tells its frame count
        frames = 0
        while not stop.is_set():
            frames += 1
            counters.published(float(frames))
        return frames

    def timer(stop):  # the diagnostics timer, reading while the worker writes
        while not stop.is_set():
            snapshot = counters.snapshot()
            seen.append((snapshot.processed, snapshot.median_latency_ms))
        return len(seen)

    frames, _ = _run_together(worker, timer)
    torn = [(processed, median) for processed, median in seen
            if median != _median_of_last_200(processed)]
    assert not torn, (f'{len(torn)} of {len(seen)} snapshots mixed two moments '
                      f'(processed, median latency): {torn[:5]}')
    assert counters.snapshot().processed == frames


def test_one_line_per_kind_and_every_suppressed_one_counted(switch_often):
    problems = ProblemLog(period_s=3600.0)
    admitted = []

    def report(stop):  # the numbers differ, the kind is the same (they are masked)
        calls = 0
        while not stop.is_set():
            suppressed = problems.admit(f'frame at {calls} ns failed: tracker failed')
            if suppressed is not None:
                admitted.append(suppressed)
            calls += 1
        return calls

    calls = sum(_run_together(report, report, report, report))
    assert admitted == [0], f'{len(admitted)} lines logged for one kind within its period'
    problems.period_s = 0.0  # the period is over: the next line says what it suppressed
    assert problems.admit('frame at 1 ns failed: tracker failed') == calls - 1
