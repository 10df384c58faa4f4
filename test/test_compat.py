"""The rclpy internals behind ``sspg_ros.ros.compat`` work, on a release they were verified on."""

from rclpy.node import Node
from sspg_ros.ros import compat
from std_msgs.msg import String


def test_rclpy_is_a_verified_release():
    version = compat.rclpy_version()
    assert compat.is_verified(version), (
        f'rclpy {version or "(unknown)"} is not among the releases sspg_ros/ros/compat.py was '
        f'verified on ({", ".join(compat.VERIFIED)}): check each internal it uses on this '
        'release (this test exercises them), then add it to VERIFIED')
    assert compat.is_verified('7.1.6') and not compat.is_verified('8.0.1')


def test_each_internal_works(probe):
    node = Node('compat_check', context=probe.context, parameter_overrides=[])
    try:
        assert compat.parameter_overrides(node) == {}
        pub = node.create_publisher(String, 'compat_topic', 10)
        sub = node.create_subscription(String, 'compat_topic', lambda _: None, 10, raw=True)
        guard = node.create_guard_condition(lambda: None)
        probe.wait_for(lambda: pub.get_subscription_count() == 1, 30, 'the reader to match')
        assert compat.take(sub) is None
        pub.publish(String(data='hello'))
        with compat.holding(sub, guard, probe.context):
            ws = compat.wait_set(probe.context, 1, 1)
            for _ in range(100):  # up to 100 x 0.1 s for the message to arrive
                compat.clear_and_add(ws, [sub], [guard])
                ws.wait(100_000_000)
                if compat.is_ready(ws, sub):
                    break
            assert compat.is_ready(ws, sub)
            data, info = compat.taker(sub)()
        assert isinstance(data, bytes) and b'hello' in data and 'received_timestamp' in info
    finally:
        node.destroy_node()
