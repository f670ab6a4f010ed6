"""The sb3 peers: metrics.csv logging, truncation on resume, a tiny real run."""

import csv
import json

import gymnasium as gym
import numpy as np
import pytest

from ocm_experiment import peers


class _Toy(gym.Env):
    """Episodes of 3 steps, reward 1 per step, success on the last one."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Discrete(4)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2, np.float32), 1.0, self.t == 3, False, {'success': self.t == 3}

    def action_masks(self):
        return np.array([True, False, True, True])


def _rows(path):
    return list(csv.DictReader(open(path)))


def test_episode_logger_and_truncate(tmp_path):
    p = tmp_path / 'metrics.csv'
    env = peers.EpisodeLogger(_Toy(), p)
    for _ in range(2):
        env.reset()
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(0)
            done = term or trunc
    assert env.action_masks().tolist() == [True, False, True, True]
    env.close()
    rows = _rows(p)
    assert [r['episode'] for r in rows] == ['1', '2']
    assert rows[1]['global_step'] == '6' and float(rows[1]['episode_reward']) == 3.0
    assert rows[0]['success'] == '1' and rows[0]['episode_length'] == '3'
    assert list(rows[0]) == ['episode', 'global_step', 'episode_reward', 'episode_length',
                             'success', 'wall_time']
    step, _ = peers._truncate_metrics(p, 1)
    assert step == 3 and len(_rows(p)) == 1
    env = peers.EpisodeLogger(_Toy(), p, episode=1, global_step=3)  # resumed numbering
    env.reset()
    for _ in range(3):
        env.step(0)
    env.close()
    assert [r['episode'] for r in _rows(p)] == ['1', '2'] and _rows(p)[1]['global_step'] == '6'


@pytest.mark.timeout(300)
@pytest.mark.parametrize('algo', ['sb3_ppo', 'sb3_maskppo'])
def test_tiny_peer_run_and_eval(tmp_path, algo):
    pytest.importorskip('ocm_learner.envs')
    cfg = peers.PeerConfig(algo=algo, task='b', reward='ocm', seed=0, episodes=3)
    peers.train_peer(cfg, tmp_path)
    for name in ('DONE', 'config.yaml', 'checkpoints/final.zip', 'checkpoints/latest.zip'):
        assert (tmp_path / name).exists(), name
    assert [r['episode'] for r in _rows(tmp_path / 'metrics.csv')] == ['1', '2', '3']
    res = peers.evaluate_peer(cfg, tmp_path, episodes=2, seed=5)
    assert 0.0 <= res['success_rate'] <= 1.0 and res['mean_steps'] > 0


@pytest.mark.timeout(300)
def test_peer_stop_and_resume(tmp_path):
    pytest.importorskip('ocm_learner.envs')
    cfg = peers.PeerConfig(algo='sb3_ppo', task='b', reward='ocm', seed=0, episodes=150)
    calls = {'n': 0}

    def stop():  # stop after the first rollout (2048 steps) has been checkpointed
        calls['n'] += 1
        return (tmp_path / 'checkpoints' / 'latest.json').exists()

    with pytest.raises(KeyboardInterrupt):
        peers.train_peer(cfg, tmp_path, should_stop=stop)
    assert not (tmp_path / 'DONE').exists()
    done_eps = json.loads((tmp_path / 'checkpoints' / 'latest.json').read_text())
    assert 0 < done_eps['episodes'] < 150
    peers.train_peer(cfg, tmp_path)
    eps = [int(r['episode']) for r in _rows(tmp_path / 'metrics.csv')]
    assert eps == list(range(1, 151)) and (tmp_path / 'DONE').exists()


@pytest.mark.timeout(300)
def test_peer_greedy_evaluations_during_training(tmp_path):
    pytest.importorskip('ocm_learner.envs')
    cfg = peers.PeerConfig(algo='sb3_maskppo', task='b', reward='ocm', seed=0, episodes=30,
                           eval_interval=10, eval_episodes=4, n_steps=64)
    peers.train_peer(cfg, tmp_path)
    rows = _rows(tmp_path / 'evals.csv')
    assert [int(r['episode']) for r in rows] == [10, 20, 30]
    assert all(0.0 <= float(r['greedy_success']) <= 1.0 for r in rows)
    import yaml
    assert yaml.safe_load((tmp_path / 'config.yaml').read_text())['n_steps'] == 64


@pytest.mark.timeout(300)
def test_greedy_evaluator_matches_one_by_one_evaluation(tmp_path):
    pytest.importorskip('ocm_learner.envs')
    cfg = peers.PeerConfig(algo='sb3_maskppo', task='b', reward='ocm', seed=1, episodes=5,
                           n_steps=64)
    peers.train_peer(cfg, tmp_path)
    from sb3_contrib import MaskablePPO
    model = MaskablePPO.load(tmp_path / 'checkpoints' / 'final.zip', device='cpu')
    ev = peers.GreedyEvaluator('b', 'ocm', masked=True, episodes=6, seed=40)
    batched = ev.success(model)
    assert ev.success(model) == batched  # seeded: the same episodes every time
    ev.close()
    single = peers.evaluate_peer(cfg, tmp_path, episodes=6, seed=40)['success_rate']
    assert batched == single
