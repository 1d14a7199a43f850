"""Spinner: stopping a busy executor leaves no callback behind to fail on a destroyed handle.

With a ``MultiThreadedExecutor`` spun by ``executor.spin`` in a thread, this same sequence
(messages arriving as fast as they can, then shutdown and destroy) printed "The following
exception was never retrieved: cannot use Destroyable because destruction was requested" in
about one round of three here; the node and the demo's recorder now stop as Spinner does.
"""

import gc
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from std_msgs.msg import String  # noqa: E402,I100 (after the importorskip)

from tcsfm_ros.ros.spinning import Spinner  # noqa: E402

ROUNDS = 10


def _busy_round(index):
    context = rclpy.Context()
    rclpy.init(context=context)
    talker = rclpy.create_node(f'talker_{index}', context=context)
    listener = rclpy.create_node(f'listener_{index}', context=context)
    received = []
    listener.create_subscription(String, 'chatter', received.append, 10)
    publisher = talker.create_publisher(String, 'chatter', 10)
    spinner = Spinner(context, [listener]).start()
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


def test_stopping_a_busy_spinner_leaves_no_failed_callback(capfd):
    for index in range(ROUNDS):
        ended, received = _busy_round(index)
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
