"""Spinner: stopping a busy executor leaves no callback behind to fail on a destroyed handle.

Both executors vo_node can spin with (``executor``: ``events``, ``single_threaded``) are
checked; which one ``auto`` is, and the refusals, are checked below.

With a ``MultiThreadedExecutor`` spun by ``executor.spin`` in a thread, this same sequence
(messages arriving as fast as they can, then shutdown and destroy) printed "The following
exception was never retrieved: cannot use Destroyable because destruction was requested" in
about one round of three here; the node and the demo's recorder now stop as Spinner does.
"""

import gc
import threading
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402,I100 (after the importorskip)
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from tcsfm_ros.core.checkpoint import build_networks  # noqa: E402
from tcsfm_ros.core.config import Config, ModelConfig  # noqa: E402
from tcsfm_ros.ros import spinning  # noqa: E402
from tcsfm_ros.ros.spinning import make_executor, resolve_executor, Spinner  # noqa: E402
from tcsfm_ros.ros.vo_node import StartupError, VoNode  # noqa: E402

KINDS = ['single_threaded'] + (['events'] if spinning.EventsExecutor is not None else [])

ROUNDS = 10


def _busy_round(index, kind):
    context = rclpy.Context()
    rclpy.init(context=context)
    talker = rclpy.create_node(f'talker_{index}', context=context)
    listener = rclpy.create_node(f'listener_{index}', context=context)
    received = []
    listener.create_subscription(String, 'chatter', received.append, 10)
    publisher = talker.create_publisher(String, 'chatter', 10)
    spinner = Spinner(context, [listener], executor=kind).start()
    try:
        deadline = time.monotonic() + 10
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        end = time.monotonic() + 0.4
        while time.monotonic() < end:  # callbacks are running when stop() comes
            publisher.publish(String(data='x' * 100))
    finally:
        ended = spinner.stop()
        listener.destroy_node()
        talker.destroy_node()
        rclpy.try_shutdown(context=context)
    return ended, len(received)


@pytest.mark.parametrize('kind', KINDS)
def test_stopping_a_busy_spinner_leaves_no_failed_callback(capfd, kind):
    for index in range(ROUNDS):
        ended, received = _busy_round(index, kind)
        assert ended, 'the spinning thread did not end'
        assert received > 0, 'no message arrived: the round tested nothing'
    gc.collect()  # rclpy prints an unretrieved exception when its task is collected
    out, err = capfd.readouterr()
    assert 'never retrieved' not in out + err, out + err


def test_stop_before_start_and_twice_is_harmless():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('idle', context=context)
    spinner = Spinner(context, [node])
    try:
        assert spinner.stop()  # never started: nothing to join
        assert spinner.stop()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_auto_is_the_events_executor_where_rclpy_has_it(monkeypatch):
    assert resolve_executor('auto') == ('events' if spinning.EventsExecutor is not None
                                        else 'single_threaded')
    assert resolve_executor('single_threaded') == 'single_threaded'
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        executor = make_executor(context, 'single_threaded')
        assert isinstance(executor, SingleThreadedExecutor)
        executor.shutdown()
    finally:
        rclpy.shutdown(context=context)
    with pytest.raises(ValueError, match='must be one of auto, events, single_threaded'):
        resolve_executor('multi_threaded')
    monkeypatch.setattr(spinning, 'EventsExecutor', None)  # an rclpy older than Kilted
    assert resolve_executor('auto') == 'single_threaded'
    with pytest.raises(ValueError, match='Kilted'):
        resolve_executor('events')


def test_vo_node_takes_its_executor_parameter_and_refuses_an_unknown_one():
    model = ModelConfig(image_height=64, image_width=192, encoder_width=8,
                        egomotion_channels=(8,) * 7)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = VoNode(networks=build_networks(model), model_config=Config(model=model),
                      context=context,
                      parameter_overrides=[Parameter('executor', value='single_threaded')])
        try:
            assert node.executor_kind == 'single_threaded'
            assert node.get_parameter('executor').value == 'single_threaded'
        finally:
            node.stop()
            node.destroy_node()
        with pytest.raises(StartupError, match="executor: must be 'auto', 'events' or"):
            VoNode(networks=build_networks(model), model_config=Config(model=model),
                   context=context, parameter_overrides=[Parameter('executor', value='fast')])
    finally:
        rclpy.shutdown(context=context)


def test_the_worker_tracks_its_queue_then_finishes_before_it_stops():
    # vo_node's shutdown: the queued frames, then on_stop (pipeline.finish()), then exit.
    calls, release = [], threading.Event()

    def process(item):
        release.wait(10)
        calls.append(item)

    worker = spinning.FrameWorker(process, lambda item, error: calls.append(error),
                                  lambda: None, on_stop=lambda: calls.append('finish')).start()
    for item in range(3):
        worker.put(item)
    release.set()
    assert worker.stop(10) and not worker.abandoned
    assert calls == [0, 1, 2, 'finish']
    assert worker.stop(10)  # again: nothing more


def test_a_worker_still_busy_after_the_wait_is_abandoned():
    release, calls = threading.Event(), []
    worker = spinning.FrameWorker(lambda item: (release.wait(10), calls.append(item)),
                                  lambda item, error: None, lambda: None,
                                  on_stop=lambda: calls.append('finish')).start()
    worker.put(0)
    worker.put(1)
    deadline = time.monotonic() + 5
    while worker.busy_since is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not worker.stop(0.2) and worker.abandoned
    release.set()
    worker.thread.join(10)
    # The item in hand ends; the rest and on_stop are abandoned with it.
    assert calls == [0] and not worker.thread.is_alive()
