"""MAPPO (manipulation-set PPO): factored actor maths, update and learning task a."""

import itertools

import numpy as np
import pytest
import torch

from ocm_learner.algos.config import MAPPOConfig
from ocm_learner.algos.mappo import MAPPO
from ocm_learner.algos.networks import FactoredActor
from ocm_learner.train import evaluate_checkpoint, run_training


def _random_mask(gen, batch, n):
    mask = torch.rand(batch, 4, n, generator=gen) < 0.5
    mask[:, :, 0] |= ~mask.any(-1)  # every skill keeps at least one valid object
    return mask


def test_joint_log_prob_is_sum_of_head_log_probs():
    torch.manual_seed(0)
    actor = FactoredActor(12, 3)
    obs = torch.randn(6, 12)
    actions, logp = actor.act(obs)
    h = actor.torso(obs)
    ls = torch.log_softmax(actor.skill_head(h), -1)
    lo = torch.log_softmax(actor.object_head(h), -1)
    expected = ls.gather(1, actions[:, :1])[:, 0] + lo.gather(1, actions[:, 1:])[:, 0]
    torch.testing.assert_close(logp, expected)
    logp2, _ = actor.evaluate(obs, actions)
    torch.testing.assert_close(logp2, expected)


def test_masked_sampling_valid_and_conditional_log_prob():
    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(1)
    actor = FactoredActor(10, 4)
    obs = torch.randn(256, 10) * 3
    mask = _random_mask(gen, 256, 4)
    mask[:, 2] = False  # skill 2 has no valid object: must never be sampled
    actions, logp = actor.act(obs, mask)
    assert mask[torch.arange(256), actions[:, 0], actions[:, 1]].all()
    assert (actions[:, 0] != 2).all()
    logp2, ent = actor.evaluate(obs, actions, mask)
    torch.testing.assert_close(logp, logp2)
    assert torch.isfinite(ent).all()


def test_masked_entropy_is_exact():
    torch.manual_seed(2)
    gen = torch.Generator().manual_seed(2)
    actor = FactoredActor(8, 3)
    obs = torch.randn(5, 8)
    mask = _random_mask(gen, 5, 3)
    with torch.no_grad():
        _, ent = actor.evaluate(obs, torch.zeros(5, 2, dtype=torch.long), mask)
    # brute force over all valid (skill, object) pairs of the joint distribution
    for b in range(5):
        total = 0.0
        for s, o in itertools.product(range(4), range(3)):
            if mask[b, s, o]:
                lp, _ = actor.evaluate(obs[b:b + 1], torch.tensor([[s, o]]), mask[b:b + 1])
                total -= float((lp.exp() * lp).detach())
        assert float(ent[b]) == pytest.approx(total, rel=1e-4, abs=1e-5)


def test_update_reports_stats_and_moves_policy():
    from ocm_learner.algos.buffer import RolloutBuffer

    torch.manual_seed(3)
    cfg = MAPPOConfig(num_envs=2, num_steps=16, update_epochs=3, critic_epochs=2)
    learner = MAPPO(10, 3, cfg)
    buf = RolloutBuffer(16, 2, 10, 2)
    for t in range(16):
        obs = torch.randn(2, 10)
        a, lp, v = learner.act(obs)
        # reward only for skill 1 on object 0: the update must raise its probability
        r = ((a[:, 0] == 1) & (a[:, 1] == 0)).float().numpy()
        buf.add(t, obs, a, lp, v, r, np.ones(2, bool), np.zeros(2, bool), np.zeros(2))
    buf.compute(np.zeros(2), cfg.gamma, cfg.advantage, cfg.gae_lambda)
    data = buf.flat()
    before, _ = learner.actor.evaluate(data['obs'], torch.tensor([[1, 0]]).expand(32, 2))
    stats = learner.update(buf)
    after, _ = learner.actor.evaluate(data['obs'], torch.tensor([[1, 0]]).expand(32, 2))
    for key in ('policy_loss', 'value_loss', 'entropy', 'approx_kl', 'clipfrac',
                'explained_variance', 'learning_rate'):
        assert key in stats
    assert stats['clipfrac'] >= 0 and np.isfinite(stats['approx_kl'])
    assert float(after.detach().mean()) > float(before.detach().mean())


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1])
def test_mappo_learns_task_a(tmp_path, seed):
    """Within the paper's 300-episode budget the greedy policy solves task a."""
    run = run_training('a', 'mappo', 'ocm', seed, tmp_path / 'run', episodes=300,
                       progress=False)
    result = evaluate_checkpoint(run / 'checkpoints' / 'final.pt', episodes=50)
    assert result.success_rate >= 0.9, result
