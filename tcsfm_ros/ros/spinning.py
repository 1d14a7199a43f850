"""Spin an rclpy executor in a background thread and stop it without leaving callbacks behind.

rclpy's ``Executor.shutdown()`` (Kilted, as in the PyPI wheels) destroys the executor's guard
condition without waiting for callbacks already running; a ``MultiThreadedExecutor``'s pool
thread that then finishes a callback fails on the destroyed guard, and rclpy prints "The
following exception was never retrieved: cannot use Destroyable because destruction was
requested" when the task is collected. :class:`Spinner` avoids it: a single-threaded executor
runs every callback in the spinning thread, and :meth:`Spinner.stop` ends that thread before
shutting the executor down, so no callback is in flight by then.

:func:`run_until_signal` is a node process's main loop (``vo_node``): the same executor in the
main thread, signals, and a shutdown that never hangs on a frame in hand. :class:`FrameWorker`
is the node's tracker thread and its queue.

Which executor (:func:`make_executor`): rclpy's ``EventsExecutor`` (``rclpy.experimental``,
ROS 2 Kilted and newer) where this rclpy has it, else ``SingleThreadedExecutor``. Both run every
callback in the one spinning thread; the events executor waits and dispatches in C++, where the
single-threaded one rebuilds its wait set in Python on every turn while holding the GIL. That
Python time is what a frame waits for between the image callback and the tracker thread
(0.37 ms of the node's 2-3 ms per frame, ``benchmarks/node.md``).
"""

from collections import deque
import os
import signal
import sys
import threading
import time
from typing import Any, Callable, Optional, Tuple

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from tcsfm_ros.ros.params import EXECUTOR_KINDS

try:  # ROS 2 Kilted and newer; a robot's older rclpy has only the Python executors
    from rclpy.experimental import EventsExecutor
except ImportError:  # pragma: no cover - depends on the installation
    EventsExecutor = None


def resolve_executor(kind: str) -> str:
    """Return the executor ``kind`` names: ``auto`` is ``events`` where rclpy has it.

    Raises ``ValueError`` for an unknown kind, or ``events`` on an rclpy without it.
    """
    if kind not in EXECUTOR_KINDS:
        raise ValueError(f'must be one of {", ".join(EXECUTOR_KINDS)}, got {kind!r}')
    if kind == 'auto':
        return 'events' if EventsExecutor is not None else 'single_threaded'
    if kind == 'events' and EventsExecutor is None:
        raise ValueError('events needs rclpy.experimental.EventsExecutor (ROS 2 Kilted or '
                         'newer); this rclpy has none: use single_threaded')
    return kind


def make_executor(context=None, kind: str = 'auto'):
    """Return a new executor of ``kind`` (:func:`resolve_executor`) on ``context``."""
    if resolve_executor(kind) == 'events':
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


class Spinner:
    """Spin ``nodes`` in one daemon thread from :meth:`start` until :meth:`stop`.

    Args:
        context: the initialised rclpy context the nodes belong to.
        nodes: nodes whose callbacks this thread runs.
        period_s: how long one wait for work lasts, so :meth:`stop` takes at most about this
            long plus the callback running at that moment.
        executor: the executor's kind (:data:`EXECUTOR_KINDS`; ``auto``: vo_node's default).

    """

    def __init__(self, context, nodes=(), period_s: float = 0.05, executor: str = 'auto'):
        self.context = context
        self.executor = make_executor(context, executor)
        self.period_s = period_s
        for node in nodes:
            self.executor.add_node(node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='tcsfm-spinner', daemon=True)

    def start(self) -> 'Spinner':
        """Start spinning; return self."""
        self._thread.start()
        return self

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=self.period_s)
            except ExternalShutdownException:
                return

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop the thread, then shut the executor down; return whether the thread ended.

        Call it before destroying the nodes. Safe to call more than once.
        """
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        ended = not self._thread.is_alive()
        self.executor.shutdown()
        return ended


#: How long shutdown waits for the frame in hand before abandoning it.
ABANDON_AFTER_S = 5.0


def run_until_signal(name: str, make_node: Callable[[], Any],
                     startup_errors: Tuple[type, ...] = (), args=None) -> int:
    """Run the node ``make_node()`` builds until SIGINT/SIGTERM; return the exit status.

    Both signals only set a flag (rclpy's own handler would chain to SIGTERM's default action
    and kill the process); the spin loop sees it within 0.1 s. The node's ``stop()`` (if it
    has one) lets its worker track the queued frames and publish the last one (``vo_node``:
    :meth:`FrameWorker.stop`) or, after :data:`ABANDON_AFTER_S`, abandons what it still
    holds; the node is destroyed and the process exits with 0. An abandoned frame leaves the
    worker inside torch: the process then ends with ``os._exit`` (output flushed), because
    finalising the interpreter under it aborts (SIGABRT). Invalid ROS arguments or one of
    ``startup_errors`` from ``make_node`` print ``<name>: cannot start: ...`` and return 1.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:  # a parameters file that is missing or not valid YAML
        print(f'{name}: cannot start: invalid ROS arguments or parameters file: {error}',
              file=sys.stderr)
        return 1
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        node = make_node()
    except startup_errors as error:
        print(f'{name}: cannot start: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    finished = _spin(node, stop)
    if not finished:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0


def _spin(node, stop: threading.Event) -> bool:
    """Spin ``node`` in this thread until ``stop``; return whether its worker finished."""
    # The callbacks only convert and enqueue, and share the node's one mutually exclusive
    # group: one thread runs them as fast as two would. Running them in this thread also
    # means none is in flight at executor.shutdown(), which in this rclpy does not wait for
    # them (a callback finishing later fails on the destroyed guard condition and is printed).
    executor = make_executor(None, getattr(node, 'executor_kind', 'auto'))
    executor.add_node(node)
    finished = True
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        if hasattr(node, 'stop'):
            finished = node.stop(ABANDON_AFTER_S)
        if not finished:
            node.get_logger().warning(
                f'shutting down with a frame still in hand after {ABANDON_AFTER_S:g} s: '
                'abandoning it (nothing more is published)')
        node.destroy_node()
        rclpy.try_shutdown()
    return finished


class FrameWorker:
    """Process queued items in order in one daemon thread (``vo_node``'s tracker thread).

    Args:
        process: called with each item, in the worker thread.
        on_error: called with ``(item, exception)`` when ``process`` (or ``on_stop``: item
            None) raises; the worker goes on with the next item.
        on_reset: called in the worker thread, between items, after :meth:`request_reset`.
        maxlen: queue bound (None: unbounded); a full queue drops its oldest item.
        on_stop: called in the worker thread once :meth:`stop` was asked and the queue is
            empty, before the thread exits (``vo_node``: the frame a centred window still
            holds back).

    Attributes:
        queue: the items waiting, oldest first.
        thread: the worker thread.
        busy_since: monotonic time the item in hand started (None when idle).
        stopping: :meth:`stop` was called: the worker finishes the queue, then exits.
        abandoned: the worker outlived :meth:`stop`'s wait: it takes no further item and
            its owner publishes nothing more (the publishers may be gone).

    """

    def __init__(self, process: Callable[[Any], None], on_error: Callable[[Any, Exception], None],
                 on_reset: Callable[[], None], maxlen: Optional[int] = None,
                 name: str = 'vo_worker', on_stop: Optional[Callable[[], None]] = None):
        """Create the queue and the thread (not started)."""
        self.queue = deque(maxlen=maxlen)
        self.busy_since: Optional[float] = None
        self.stopping = False
        self.abandoned = False
        self._process, self._on_error, self._on_reset = process, on_error, on_reset
        self._on_stop = on_stop
        self._condition = threading.Condition()
        self._reset_requested = False
        self.thread = threading.Thread(target=self._work, name=name, daemon=True)

    def start(self) -> 'FrameWorker':
        """Start the thread; return self."""
        self.thread.start()
        return self

    def put(self, item) -> bool:
        """Queue ``item``; return whether the queue was full (its oldest item was dropped)."""
        with self._condition:
            full = self.queue.maxlen is not None and len(self.queue) == self.queue.maxlen
            self.queue.append(item)
            self._condition.notify()
        return full

    def request_reset(self) -> None:
        """Have the worker call ``on_reset`` before its next item."""
        with self._condition:
            self._reset_requested = True
            self._condition.notify()

    def _work(self):
        while True:
            with self._condition:
                while not self.queue and not self.stopping and not self._reset_requested:
                    self._condition.wait(0.5)
                if self.abandoned:
                    return
                if self._reset_requested:
                    self._reset_requested = False
                    self._on_reset()
                if not self.queue:
                    if self.stopping:
                        break
                    continue
                item = self.queue.popleft()
            self._run(self._process, item)
        if self._on_stop is not None:
            self._run(lambda _: self._on_stop(), None)

    def _run(self, call: Callable[[Any], None], item) -> None:
        self.busy_since = time.monotonic()
        try:
            call(item)
        except Exception as error:  # noqa: B902 - a bad frame must not kill the node
            self._on_error(item, error)
        finally:
            self.busy_since = None

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop the worker: it tracks what is queued, calls ``on_stop``, then exits.

        Waits up to ``timeout_s`` the first time (later calls do not wait again); returns
        whether the thread has exited. False: it is still busy and is :attr:`abandoned`.
        """
        with self._condition:
            already = self.stopping
            self.stopping = True
            self._condition.notify_all()
        if not already and self.thread.is_alive():
            self.thread.join(timeout_s)
        if self.thread.is_alive():
            self.abandoned = True
        return not self.thread.is_alive()
