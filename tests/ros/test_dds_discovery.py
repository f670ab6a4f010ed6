"""Discovery on the loopback profile finds every participant of a big graph.

Fast DDS sends its discovery announcements to the ports of participant ids 0..N-1 of each
initial peer (N = ``maxInitialPeersRange``, 4 by default). With the default, the 5th and
6th participant on a host (ids 4 and 5) announce only to ids 0-3 and never find each
other: the demo's learner (the 6th process) waited forever for the skill server (the 5th).
"""
from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros

#: Processes in the graph of the demo: runner, sim, perception, skills, reward, learner,
#: plus two for headroom.
PEERS = 8

_PEER = r"""
import os, sys, time
import rclpy
from rclpy.node import Node
rclpy.init()
node = Node(f'peer_{sys.argv[1]}')
want = {f'peer_{i}' for i in range(int(sys.argv[2]))}
deadline = time.monotonic() + float(sys.argv[3])
seen = set()
while time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
    seen = set(node.get_node_names())
    if want <= seen:
        break
print('MISSING', sorted(want - seen), flush=True)
sys.stdin.read()  # stay in the graph until every peer has looked (DDS threads keep it listed)
# No participant teardown: eight participants destroyed at once once hung one of them for
# over 30 s in CI (a Fast DDS teardown hang, not discovery, which is what this test is about).
os._exit(0)
"""


def _verdict(peer: subprocess.Popen) -> str:
    """The peer's ``MISSING [...]`` line, once it has looked, skipping any log lines."""
    output = []
    for line in peer.stdout:
        if line.startswith('MISSING'):
            return line.strip()
        output.append(line)
    return f'no verdict, the peer exited with {peer.wait()}: {"".join(output)[-500:]}'


def test_every_participant_of_an_eight_process_graph_finds_every_other(ros_env):
    peers = []
    try:
        for i in range(PEERS):  # started one after another: participant ids 0, 1, 2, ...
            peers.append(subprocess.Popen([sys.executable, '-c', _PEER, str(i), str(PEERS),
                                           '40'], env=ros_env, stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          text=True))
        verdicts = [_verdict(p) for p in peers]
        for p in peers:
            p.stdin.close()
        for p in peers:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass  # its verdict is in; the finally kills it
    finally:
        for p in peers:
            if p.poll() is None:
                p.kill()
                p.wait()
    missing = {i: verdict for i, verdict in enumerate(verdicts) if verdict != 'MISSING []'}
    assert not missing, f'participants that did not discover all others: {missing}'
