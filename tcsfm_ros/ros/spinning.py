"""Spin an rclpy executor in a background thread and stop it without leaving callbacks behind.

rclpy's ``Executor.shutdown()`` (Kilted, as in the PyPI wheels) destroys the executor's guard
condition without waiting for callbacks already running; a ``MultiThreadedExecutor``'s pool
thread that then finishes a callback fails on the destroyed guard, and rclpy prints "The
following exception was never retrieved: cannot use Destroyable because destruction was
requested" when the task is collected. :class:`Spinner` avoids it: a single-threaded executor
runs every callback in the spinning thread, and :meth:`Spinner.stop` ends that thread before
shutting the executor down, so no callback is in flight by then.
"""

import threading

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


class Spinner:
    """Spin ``nodes`` in one daemon thread from :meth:`start` until :meth:`stop`.

    Args:
        context: the initialised rclpy context the nodes belong to.
        nodes: nodes whose callbacks this thread runs.
        period_s: how long one wait for work lasts, so :meth:`stop` takes at most about this
            long plus the callback running at that moment.

    """

    def __init__(self, context, nodes=(), period_s: float = 0.05):
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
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
