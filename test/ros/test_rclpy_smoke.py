"""The ROS 2 wheels work: a message goes from a publisher to a subscriber over DDS.

``make test`` runs this inside a loopback-only network namespace with its own ROS_DOMAIN_ID;
outside such a namespace (see conftest.py) or without rclpy (no ``ros`` extra) it is skipped.
"""

import time
import uuid

import pytest

rclpy = pytest.importorskip('rclpy')
std_msgs = pytest.importorskip('std_msgs.msg')

TIMEOUT_S = 10.0


def test_string_round_trip_over_dds():
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        publisher_node = rclpy.create_node('tcsfm_smoke_publisher', context=context)
        subscriber_node = rclpy.create_node('tcsfm_smoke_subscriber', context=context)
        topic = 'tcsfm_smoke_' + uuid.uuid4().hex
        received = []
        subscriber_node.create_subscription(
            std_msgs.String, topic, lambda msg: received.append(msg.data), 10)
        publisher = publisher_node.create_publisher(std_msgs.String, topic, 10)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(publisher_node)
        executor.add_node(subscriber_node)

        payload = 'hello from tcsfm_ros'
        deadline = time.monotonic() + TIMEOUT_S
        while not received and time.monotonic() < deadline:
            publisher.publish(std_msgs.String(data=payload))
            executor.spin_once(timeout_sec=0.1)

        assert received, 'no message arrived within %.0f s' % TIMEOUT_S
        assert received[0] == payload
        executor.shutdown()
        publisher_node.destroy_node()
        subscriber_node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
