"""The colcon workspace installs every node where `ros2 run` looks for it."""
from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[2]
INSTALL = REPO / 'ros2_ws' / 'install'

# (package, executable) pairs users were promised.
NODES = [
    ('ocm_learner', 'reward_node'),
    ('ocm_learner', 'ocm_learn'),
    ('ocm_skills', 'skill_server'),
    ('ocm_bringup', 'ocm'),
]
PACKAGES = ['ocm_interfaces', 'ocm_learner', 'ocm_sim', 'ocm_skills', 'ocm_perception',
            'ocm_bringup']


@pytest.mark.parametrize('package', PACKAGES)
def test_package_is_in_the_ament_index(package):
    marker = INSTALL / package / 'share' / 'ament_index' / 'resource_index' / 'packages'
    assert (marker / package).is_file(), f'{package} has no ament index marker in {marker}'
    assert (INSTALL / package / 'share' / package / 'package.xml').is_file()


@pytest.mark.parametrize('package,executable', NODES)
def test_node_is_an_executable_in_lib_package(package, executable):
    path = INSTALL / package / 'lib' / package / executable
    assert path.is_file(), f'{path} missing: ros2 run {package} {executable} would fail'
    assert os.access(path, os.X_OK)


def test_ocm_run_finds_nodes_by_package_and_executable():
    from ocm_bringup.cli import find_executable

    path = find_executable('ocm_learner', 'reward_node')
    assert path == str(INSTALL / 'ocm_learner' / 'lib' / 'ocm_learner' / 'reward_node')
    with pytest.raises(SystemExit, match="no executable 'nope'.*reward_node"):
        find_executable('ocm_learner', 'nope')
    with pytest.raises(SystemExit, match="package 'no_such_pkg' not found"):
        find_executable('no_such_pkg', 'x')


def test_interfaces_build_with_result_codes_matching_the_core():
    from ocm_core.markov import Outcome
    from ocm_interfaces.action import ExecuteSkill
    from ocm_interfaces.srv import RunSkill  # noqa: F401 - importable

    for outcome in Outcome:
        name = 'NONE' if outcome == Outcome.SUCCESS else outcome.name
        assert getattr(ExecuteSkill.Result, name) == int(outcome), name


def test_cli_rejects_unknown_fields_with_a_clear_error():
    proc = subprocess.run(
        [sys.executable, '-m', 'ocm_bringup.cli', 'service', 'call', '/ocm/set_task',
         'ocm_interfaces/srv/SetTask', '{task: b, bogus: 1}'],
        capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "'bogus' is not a field of SetTask_Request" in proc.stderr
    proc = subprocess.run(
        [sys.executable, '-m', 'ocm_bringup.cli', 'service', 'call', '/x',
         'ocm_interfaces/srv/NoSuchType'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'not found' in proc.stderr
