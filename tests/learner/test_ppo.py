"""PPO baseline: the MAPPO learner over the flat Discrete(4 N) action."""

import pytest
import torch

from ocm_learner.algos.config import PPOConfig
from ocm_learner.algos.mappo import MAPPO
from ocm_learner.algos.networks import FlatActor
from ocm_learner.algos.ppo import PPO
from ocm_learner.train import evaluate_checkpoint, run_training


def test_ppo_shares_the_mappo_update():
    assert issubclass(PPO, MAPPO) and PPO.update is MAPPO.update
    learner = PPO(20, 3, PPOConfig())
    assert isinstance(learner.actor, FlatActor)
    assert learner.mask_shape == (12,) and learner.action_dim == 1


def test_flat_masked_sampling_is_valid():
    torch.manual_seed(0)
    actor = FlatActor(6, 12)
    obs = torch.randn(500, 6) * 3
    mask = torch.rand(500, 12) < 0.3
    mask[:, 5] = True
    a, logp = actor.act(obs, mask)
    assert mask.gather(1, a).all()
    logp2, ent = actor.evaluate(obs, a, mask)
    torch.testing.assert_close(logp, logp2)
    assert torch.isfinite(ent).all()


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1])
def test_ppo_learns_task_a(tmp_path, seed):
    """Within the paper's 450-episode budget for PPO the greedy policy solves task a."""
    run = run_training('a', 'ppo', 'ocm', seed, tmp_path / 'run', episodes=450, progress=False)
    result = evaluate_checkpoint(run, episodes=50)
    assert result.success_rate >= 0.9, result
