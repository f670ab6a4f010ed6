"""Shared pytest setup: import paths, torch threads, and the rclpy harness fixtures.

ROS fixtures (see tests/harness):
- ``ros_domain``: a DDS domain id held exclusively for the test.
- ``ros_env``: environment for child processes (domain, the loopback-only DDS settings of
  ``ocm_bringup.dds``, a marker that finds leaked processes).
- ``ros_session``: an ``ocm_ros.client.RosSession`` (own context, node, executor in a
  background thread) on the test's domain, torn down in order.
- ``launch``: starts ``ocm run <pkg> <exe>`` processes and always stops them; after the
  test it checks that none of them (or their children) is left.
"""
from __future__ import annotations

import os
from pathlib import Path
import sys
import uuid

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / 'ros2_ws' / 'src'
FASTDDS_PROFILE = SRC / 'ocm_bringup' / 'config' / 'fastdds_localhost.xml'

# The pure-Python cores import from the source tree when the workspace is not sourced.
for package in ('ocm_core', 'ocm_ros', 'ocm_sim', 'ocm_perception', 'ocm_skills', 'ocm_learner',
                'ocm_experiment', 'ocm_bringup'):
    path = str(SRC / package)
    if path not in sys.path:
        sys.path.append(path)

# Isolation for anything in this process that initialises rclpy: 127.0.0.1 only, whatever
# the calling shell set (tests never open DDS up, so OCM_DDS=network is dropped too).
from ocm_bringup import dds  # noqa: E402 - needs the source paths above

os.environ.pop(dds.OPT_OUT_VARIABLE, None)
dds.apply_loopback(os.environ, FASTDDS_PROFILE)
os.environ.setdefault('MPLBACKEND', 'Agg')


def pytest_configure(config: pytest.Config) -> None:
    try:
        import torch
    except ImportError:
        return
    # Two cores: one thread per process keeps parallel workers from oversubscribing.
    torch.set_num_threads(1)


@pytest.fixture
def ros_domain():
    """A ROS_DOMAIN_ID that no other test on this machine uses meanwhile."""
    from harness.domains import lease_domain

    with lease_domain() as lease:
        yield lease.domain_id


@pytest.fixture
def ros_env(ros_domain, tmp_path):
    """Environment for node processes of this test."""
    env = dds.loopback_env(os.environ, FASTDDS_PROFILE)
    env.update({
        'ROS_DOMAIN_ID': str(ros_domain),
        'OCM_TEST_PROCESS': uuid.uuid4().hex,
        'PYTHONUNBUFFERED': '1',
        'ROS_LOG_DIR': str(tmp_path / 'ros_log'),
    })
    return env


@pytest.fixture
def ros_session(ros_domain):
    """A RosSession on the test's domain; shut down after the test."""
    pytest.importorskip('rclpy')
    from ocm_ros.client import RosSession

    session = RosSession(f'test_client_{uuid.uuid4().hex[:8]}', domain_id=ros_domain)
    try:
        yield session
    finally:
        session.close()


@pytest.fixture
def launch(ros_env, tmp_path):
    """``launch(package, executable, *args)`` starts a node process for this test."""
    from harness.processes import kill_leftovers, NodeProcess
    from ocm_bringup.processes import node_command

    started: list[NodeProcess] = []

    def _launch(package: str, executable: str, *args: str) -> NodeProcess:
        log = tmp_path / f'{package}.{executable}.{len(started)}.log'
        process = NodeProcess(node_command(package, executable, *args), ros_env, log)
        started.append(process)
        return process

    yield _launch
    for process in started:
        process.stop()
    leaked = kill_leftovers(ros_env['OCM_TEST_PROCESS'], timeout_s=5.0)
    assert not leaked, f'test leaked node processes: {leaked}'
