"""The learner core imports with rclpy (and pybullet) made unimportable."""

import os
from pathlib import Path
import subprocess
import sys

_SRC = Path(__file__).resolve().parents[2] / 'ros2_ws' / 'src'
SRC = _SRC / 'ocm_learner'

BLOCKER = r"""
import sys

class Blocker:
    blocked = ('rclpy', 'pybullet', 'ocm_skills', 'ocm_sim', 'ocm_bringup')

    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in self.blocked:
            raise ImportError(f'blocked for this test: {name}')
        return None

sys.meta_path.insert(0, Blocker())
for m in list(sys.modules):
    if m.split('.')[0] in Blocker.blocked:
        del sys.modules[m]
"""


def _run(code):
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(str(_SRC / p) for p in ('ocm_learner', 'ocm_core'))
    return subprocess.run([sys.executable, '-c', BLOCKER + code], env=env,
                          capture_output=True, text=True, timeout=120)


def test_blocker_works():
    res = _run('import rclpy\n')
    assert res.returncode != 0 and 'blocked for this test' in res.stderr


def test_core_imports_without_ros():
    code = ('import ocm_learner, ocm_core.reward, ocm_learner.envs, ocm_core.task, '
            'ocm_core.markov, ocm_core.planner, ocm_core.scene, ocm_core.cell\n'
            'from ocm_learner.envs import make_env\n'
            'e = make_env("b"); e.reset(seed=0); e.step((2, 1))\n'
            'import sys\n'
            'assert "torch" not in sys.modules, "the env core must not import torch"\n'
            'print("ok")\n')
    res = _run(code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == 'ok'


def test_algos_import_without_ros():
    """Every learner module (the algorithms, train, cli) imports with ROS blocked."""
    algos = sorted(p.stem for p in (SRC / 'ocm_learner' / 'algos').glob('*.py')
                   if p.stem != '__init__')
    assert {'mappo', 'ppo', 'networks', 'onpolicy'} <= set(algos), algos
    modules = [f'ocm_learner.algos.{m}' for m in algos] + [
        'ocm_learner.train', 'ocm_learner.cli', 'ocm_learner.rollouts']
    res = _run(''.join(f'import {m}\n' for m in modules) + 'print("ok")\n')
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == 'ok'
