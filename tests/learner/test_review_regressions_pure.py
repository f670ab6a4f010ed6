"""Regression tests of review fixes (commit cff9674) that need no DDS.

- Deploy reruns a seed whose episode lost a step, at most ``max_lost_in_a_row`` times in
  a row, then fails (before: it reran the seed for ever).
- The launch file for real ROS installs restarts nodes by the supervisor's rule.
  ``launch`` is not installed here, so the file cannot be imported: its syntax tree is
  checked.
"""
from __future__ import annotations

import ast
from pathlib import Path
from types import SimpleNamespace

import pytest

REPO = Path(__file__).resolve().parents[2]
LAUNCH_FILE = REPO / 'docker' / 'launch' / 'ocm_graph.launch.py'
TASK = 'b'
SMALL = {'num_steps': 16, 'num_minibatches': 2, 'update_epochs': 2, 'critic_epochs': 2,
         'num_envs': 1}


# -- deploy rerun cap ---------------------------------------------------------------------
def _losing_env_class(lose: dict[int, int], resets: list[int]):
    """EpisodeSeededEnv (abstract backend) that loses the second step of an episode the way
    `RosManipulationEnv` reports a lost step (truncated, ``info[STEP_LOST_KEY]``), for the
    first ``lose[seed]`` episodes of each seed. ``resets`` gets every reset's seed."""
    from ocm_learner.algos.onpolicy import STEP_LOST_KEY
    from ocm_learner.learner_node import EpisodeSeededEnv

    class LosingEnv(EpisodeSeededEnv):
        def reset(self, *, seed=None, options=None):
            resets.append(seed)
            if len(resets) > 20:  # the old code reran the seed for ever
                raise AssertionError(f'deploy reset {len(resets)} times: {resets}')
            self.real_steps = 0
            self.last_obs, info = super().reset(seed=seed, options=options)
            return self.last_obs, info

        def step(self, action):
            if self.real_steps == 1 and resets.count(self.episode_seed) <= \
                    lose.get(self.episode_seed, 0):
                return self.last_obs, 0.0, False, True, {
                    'action_mask': self.action_mask(), 'success': False,
                    'is_success': False, 'step': 1, STEP_LOST_KEY: 'the peer left'}
            obs, reward, terminated, truncated, info = super().step(action)
            self.real_steps += 1
            self.last_obs = obs
            return obs, reward, terminated, truncated, info

    return LosingEnv


def test_deploy_reruns_a_losing_seed_at_most_max_lost_in_a_row_times(tmp_path):
    """Seed 0 loses a step in 3 runs, then runs through: the count starts again for
    seed 1, which loses every time; after 3 reruns (max_lost_in_a_row) the 4th loss fails
    the deploy instead of running the seed again."""
    pytest.importorskip('rclpy')  # learner_node imports it (no DDS used here)
    from ocm_core.task import load_task
    from ocm_learner.learner_node import episode_seeded_vec_env, LearnerNode, LearnerNodeConfig
    from ocm_learner.train import run_training
    from ocm_ros.node_runtime import StopRequest

    run_dir = run_training(TASK, 'mappo', 'ocm', 0, tmp_path / 'run', episodes=2,
                           overrides=dict(SMALL), resume=False, progress=False,
                           make_vec_env=episode_seeded_vec_env())
    resets: list[int] = []
    env_class = _losing_env_class({0: 3, 1: 10**6}, resets)
    reports: list[dict] = []
    # The node's deploy over a real env: the node's own attributes it reads, no ROS.
    node = SimpleNamespace(
        config=LearnerNodeConfig(mode='deploy', task=TASK, seed=0, episodes=3,
                                 checkpoint=str(run_dir), max_lost_in_a_row=3),
        task=load_task(TASK), stop_requested=StopRequest(), report=reports.append,
        make_env=lambda task, reward, on_episode, observation='paper': env_class(
            task, backend='abstract', reward=reward, on_episode=on_episode,
            observation=observation))
    with pytest.raises(RuntimeError, match='episode seed 1 lost a step 4 times in a row'):
        LearnerNode.deploy(node)
    assert resets == [0, 0, 0, 0, 1, 1, 1, 1]
    assert [(r['episode'], r['seed'], bool(r.get('lost'))) for r in reports] == [
        (None, 0, True), (None, 0, True), (None, 0, True), (1, 0, False),
        (None, 1, True), (None, 1, True), (None, 1, True), (None, 1, True)]


# -- launch restarts ----------------------------------------------------------------------
def test_the_launch_file_restarts_nodes_by_the_supervisors_rule():
    """Every node of the launch file is restarted (or ends the launch) by
    `ocm_bringup.supervisor.Supervisor`, the rule of ``./ocm graph``: no ``respawn`` of
    launch's own (a fixed delay, unbounded, and a killed learner used to end the whole
    launch instead of being restarted), and no delay or count of its own."""
    tree = ast.parse(LAUNCH_FILE.read_text())
    node_calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
                  and getattr(n.func, 'id', '') == 'Node']
    assert len(node_calls) == 1
    assert not {k.arg for k in node_calls[0].keywords} & {'respawn', 'respawn_delay'}
    from_supervisor = {alias.name for n in tree.body if isinstance(n, ast.ImportFrom)
                       and n.module == 'ocm_bringup.supervisor' for alias in n.names}
    assert {'Supervisor', 'Verdict'} <= from_supervisor
    calls = {ast.unparse(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    assert {'Supervisor', 'supervisor.started', 'supervisor.exited', 'TimerAction'} <= calls
    # The restart waits the decision's delay; nothing else sets a period.
    periods = [ast.unparse(k.value) for n in ast.walk(tree) if isinstance(n, ast.Call)
               for k in n.keywords if k.arg == 'period']
    assert periods == ['decision.delay_s']
    numbers = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
               and isinstance(n.value, (int, float)) and not isinstance(n.value, bool)]
    assert numbers == [], numbers
