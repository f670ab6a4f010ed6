"""The main job end to end: train in the abstract env, run the policy over ROS in physics."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.mark.timeout(600)
def test_demo_trains_and_solves_task_a_on_the_simulated_ur5_over_ros(ros_env, tmp_path):
    proc = subprocess.run(
        [sys.executable, '-m', 'ocm_bringup.cli', 'demo', '--task', 'a',
         '--run-dir', str(tmp_path / 'runs'), '--test-episodes', '2'],
        env=ros_env, capture_output=True, text=True, timeout=580)
    out = proc.stdout
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert '[3/3] running the policy over ROS' in out
    # The policy reaches the blue cube in physics, through ExecuteSkill goals.
    assert re.search(r'move\s+blue_cube\s+ok', out), out[-3000:]
    assert 'done: 2/2 episodes solved in physics over ROS' in out, out[-3000:]
