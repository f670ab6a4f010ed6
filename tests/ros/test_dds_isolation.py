"""DDS stays on this machine: every socket our nodes bind is on 127.0.0.0/8, none on
0.0.0.0 or another interface, and no Fast DDS shared-memory segment is opened.

Each test starts real nodes with one of the environments our processes get (the shell's
after ``source scripts/env.sh``, the test harness's, the graph runner's) and reads the
node's sockets from /proc. See docs/networking.md for why the discovery range is
SYSTEM_DEFAULT and not LOCALHOST.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

from harness.processes import find_marked_processes, NodeProcess, wait_for_service, wait_until
from harness.sockets import shared_memory_files, socket_binds

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
#: What a careless shell may carry: each of these would widen discovery (the addresses
#: are loopback ones, so nothing leaves the machine even if a regression honours them).
HOSTILE_SHELL = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_LOCALHOST_ONLY': '1',
                 'ROS_STATIC_PEERS': '127.0.0.77',
                 'ROS_DISCOVERY_SERVER': '127.0.0.78:11811'}


def _env_sh_environment(base: dict[str, str]) -> dict[str, str]:
    """The environment of a bash shell that ran ``source scripts/env.sh`` on ``base``."""
    dump = 'import json, os; print(json.dumps(dict(os.environ)))'
    out = subprocess.run(['bash', '-c', f'source scripts/env.sh >/dev/null && python -c '
                          f'"{dump}"'], cwd=REPO, env=base, capture_output=True, text=True,
                         timeout=60, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _start(env: dict[str, str], log: Path, *args: str) -> NodeProcess:
    return NodeProcess([sys.executable, '-m', 'ocm_bringup.cli', 'run', *args], env, log)


def _assert_loopback_only(pid: int, what: str) -> None:
    binds = socket_binds(pid)
    assert binds, f'{what}: no sockets found; the /proc reading is broken'
    outside = [str(b) for b in binds if not b.loopback]
    assert not outside, f'{what} binds outside 127.0.0.0/8: {outside} (all: ' \
                        f'{[str(b) for b in binds]})'
    shm = shared_memory_files(pid)
    assert not shm, f'{what} opened Fast DDS shared memory: {shm}'


@pytest.fixture
def node_processes(ros_env):
    """Node processes this test starts itself; stopped and leak-checked afterwards."""
    started: list[NodeProcess] = []
    yield started
    for process in started:
        process.stop()
    token = ros_env['OCM_TEST_PROCESS']
    assert wait_until(lambda: not find_marked_processes(token), 10.0), \
        f'leaked node processes: {find_marked_processes(token)}'


def test_a_node_started_after_source_env_sh_binds_only_loopback(ros_env, ros_session,
                                                                 node_processes, tmp_path):
    """The user's path: a shell with risky DDS variables, `source scripts/env.sh`, a node."""
    from ocm_interfaces.srv import RunSkill

    env = _env_sh_environment({**os.environ, **HOSTILE_SHELL})
    # Only the test's own domain and process marker come from the harness.
    env.update({k: ros_env[k] for k in ('ROS_DOMAIN_ID', 'OCM_TEST_PROCESS', 'ROS_LOG_DIR')})
    # `ocm run` would fix a bad environment itself; start the node's script directly so
    # that this test checks what env.sh exports.
    from ocm_bringup.cli import find_executable

    script = find_executable('ocm_skills', 'skill_server')
    node = NodeProcess([sys.executable, script, '--ros-args', '-p', 'backend:=abstract'],
                       env, tmp_path / 'skill_server.log')
    node_processes.append(node)
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    answer = ros_session.call_service(RunSkill, '/ocm/run_skill',
                                      RunSkill.Request(skill='arm_init'), timeout_s=30.0)
    assert answer.success, answer.error_msg
    _assert_loopback_only(node.pid, 'skill server started after env.sh')
    for name in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER'):
        assert name not in env, f'env.sh left {name} set'


def test_env_sh_exports_the_same_settings_as_ocm_bringup_dds():
    from ocm_bringup import dds

    env = _env_sh_environment({**os.environ, **HOSTILE_SHELL, 'OCM_DDS': ''})
    expected = dds.loopback_settings()
    for name in ('RMW_IMPLEMENTATION', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        assert env[name] == expected[name], name
    for name in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        assert Path(env[name]).resolve() == Path(expected[name]).resolve(), name
    # Opted out: env.sh keeps the user's own DDS settings.
    opened = _env_sh_environment({**os.environ, **HOSTILE_SHELL, 'OCM_DDS': 'network'})
    assert opened['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert opened['ROS_STATIC_PEERS'] == '127.0.0.77'


def test_nodes_of_the_test_harness_bind_only_loopback(launch, ros_session):
    from ocm_interfaces.srv import ComputeReward

    node = launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=b')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward')
    _assert_loopback_only(node.pid, 'reward node of the harness')
    # The test process's own session too.
    _assert_loopback_only(os.getpid(), 'the pytest process (RosSession)')


def test_the_graph_runner_makes_its_nodes_loopback_only(ros_env, ros_session, tmp_path):
    """Even when started from a shell that asks for LOCALHOST (the old default)."""
    from ocm_bringup.graph import Graph, GraphConfig

    env = {**ros_env, **HOSTILE_SHELL}
    with Graph(GraphConfig(task='b', backend='abstract', log_dir=str(tmp_path)),
               env=env) as graph:
        graph.start(ros_session)
        for name, process in graph.processes.items():
            _assert_loopback_only(process.pid, f'graph node {name}')


def test_upstream_localhost_range_opens_every_interface(ros_env, node_processes, tmp_path):
    """Why the range is SYSTEM_DEFAULT: Jazzy's rmw_fastrtps adds shared memory and an
    unrestricted UDP transport to our profile when the range is LOCALHOST. If this starts
    failing, rmw_fastrtps changed and LOCALHOST may be usable again."""
    env = {**ros_env, 'OCM_DDS': 'network', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    node = _start(env, tmp_path / 'probe.log', 'ocm_learner', 'reward_node')
    node_processes.append(node)
    assert wait_until(lambda: node.alive() and shared_memory_files(node.pid), 30.0), \
        node.output()
    assert [b for b in socket_binds(node.pid) if not b.loopback], socket_binds(node.pid)
