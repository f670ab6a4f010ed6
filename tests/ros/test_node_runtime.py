"""`ocm_ros.node_runtime.run_spinning_node`: after start-up, a callback that raises is one
failed callback, logged, and the node keeps serving (the reward and perception nodes run
on it). Regression: a ValueError in a callback was reported as a bad start parameter and
the node exited with code 2 (a perception detection with a negative stamp did that)."""
from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

pytestmark = pytest.mark.ros

_NODE = r"""
from rclpy.node import Node
from std_msgs.msg import String
from ocm_ros.node_runtime import run_spinning_node


class EchoNode(Node):
    def __init__(self):
        super().__init__('echo_node')
        self.pub = self.create_publisher(String, 'echo_out', 10)
        self.create_subscription(String, 'echo_in', self.on_msg, 10)

    def on_msg(self, msg):
        if msg.data == 'boom':
            raise ValueError('a message this callback cannot take')
        self.pub.publish(String(data=msg.data))


run_spinning_node(EchoNode, 'echo_node')
"""


def _ended_output(proc) -> str:
    """The node's output for a failure message: it is ended first, so the read returns."""
    proc.kill()
    return proc.communicate(timeout=20)[0]


def test_a_callback_that_raises_leaves_a_spinning_node_serving(ros_env, ros_session):
    from std_msgs.msg import String

    proc = subprocess.Popen([sys.executable, '-c', _NODE], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        echoes = []
        node = ros_session.node
        echo_sub = node.create_subscription(String, 'echo_out',
                                            lambda m: echoes.append(m.data), 10,
                                            callback_group=ros_session.callback_group)
        pub = node.create_publisher(String, 'echo_in', 10)
        deadline = time.monotonic() + 60
        while node.count_subscribers('echo_in') == 0 or node.count_publishers('echo_out') == 0:
            assert proc.poll() is None and time.monotonic() < deadline, _ended_output(proc)
            time.sleep(0.1)
        # Both directions matched (the graph cache above can be ahead of the matching):
        # a 'boom' sent before it would be dropped and the test fail on the missing line.
        while pub.get_subscription_count() == 0 or echo_sub.get_publisher_count() == 0:
            assert proc.poll() is None and time.monotonic() < deadline, _ended_output(proc)
            time.sleep(0.05)
        pub.publish(String(data='boom'))
        for k in range(100):  # until the echo of a later message arrives
            pub.publish(String(data=f'after {k}'))
            time.sleep(0.1)
            if echoes or proc.poll() is not None:
                break
        assert proc.poll() is None, f'the node died (exit {proc.returncode}):\n' \
            f'{proc.stdout.read()}'
        assert echoes and echoes[0].startswith('after'), echoes
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    assert 'a callback raised ValueError' in out


def test_a_stop_request_waits_its_timeout_and_ends_the_wait_once_set():
    from ocm_ros.node_runtime import StopRequest

    stop = StopRequest()
    start = time.monotonic()
    assert not stop.wait(0.2) and not stop.is_set()
    assert time.monotonic() - start >= 0.2
    threading.Timer(0.1, stop.set).start()
    start = time.monotonic()
    assert stop.wait(30.0) and stop.is_set()
    assert time.monotonic() - start < 10.0  # ended by the set, not by the timeout
