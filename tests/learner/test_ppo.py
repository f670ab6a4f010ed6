"""PPO: the general clipped-PPO learner over any masked categorical actor.

The PPO baseline is PPO with the flat actor over all (skill, object) pairs; manipulation-set
PPO (MAPPO) is PPO with the factored two-head actor.
"""

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from ocm_learner.algos.buffer import RolloutBuffer
from ocm_learner.algos.config import CONFIGS, describe, make_config, MAPPOConfig, PPOConfig
from ocm_learner.algos.mappo import MAPPO
from ocm_learner.algos.networks import FactoredActor, FlatActor, masked_log_softmax, sample
from ocm_learner.algos.ppo import PPO
from ocm_learner.train import evaluate_checkpoint, load_policy, make_learner, run_training


def _rollout(learner, steps=16, envs=2, obs_dim=10, rewarded=lambda a: a[:, 0] == 1,
             seed=3):
    """A one-step-episode rollout (contextual bandit) rewarding `rewarded(actions)`."""
    gen = torch.Generator().manual_seed(seed)
    buf = RolloutBuffer(steps, envs, obs_dim, learner.action_dim)
    for t in range(steps):
        obs = torch.randn(envs, obs_dim, generator=gen)
        a, lp, v = learner.act(obs)
        buf.add(t, obs, a, lp, v, rewarded(a).float().numpy(), np.ones(envs, bool),
                np.zeros(envs, bool), np.zeros(envs))
    buf.compute(np.zeros(envs), learner.config.gamma, learner.config.advantage,
                learner.config.gae_lambda)
    return buf


def _flat_weights(learner) -> list:
    return [p.detach().clone() for p in (*learner.actor.parameters(),
                                         *learner.critic.parameters())]


def test_ppo_with_the_factored_actor_updates_exactly_like_mappo():
    """Same seed, same rollout: PPO(FactoredActor) and MAPPO give bit-identical nets."""
    cfg = MAPPOConfig(num_envs=2, num_steps=16, update_epochs=3, critic_epochs=2)
    runs = []
    for build in (lambda: MAPPO(10, 3, cfg), lambda: PPO(FactoredActor(10, 3), cfg)):
        torch.manual_seed(7)
        learner = build()
        before = _flat_weights(learner)
        buf = _rollout(learner)
        stats = [learner.update(buf) for _ in range(2)]
        runs.append((before, _flat_weights(learner), stats, torch.randn(3)))
    (init_a, after_a, stats_a, rng_a), (init_b, after_b, stats_b, rng_b) = runs
    for x, y in zip(init_a + after_a, init_b + after_b, strict=True):
        assert torch.equal(x, y)
    assert stats_a == stats_b
    assert torch.equal(rng_a, rng_b)  # the same number of RNG draws
    assert any(not torch.equal(x, y) for x, y in zip(init_a, after_a))  # it did learn


def test_flat_ppo_raises_the_rewarded_pair():
    """The PPO baseline (flat actor over 4 N pairs) learns which flat index pays."""
    torch.manual_seed(0)
    cfg = PPOConfig(num_envs=4, num_steps=32, update_epochs=4, critic_epochs=2,
                    learning_rate=3e-3)
    learner = make_learner('ppo', 10, 3, cfg)
    assert isinstance(learner.actor, FlatActor)
    assert learner.action_dim == 1 and learner.mask_shape == (12,)
    obs = torch.randn(64, 10, generator=torch.Generator().manual_seed(1))
    target = torch.full((64, 1), 5)
    with torch.no_grad():
        before = learner.actor.evaluate(obs, target)[0].exp().mean()
    for k in range(6):
        learner.update(_rollout(learner, 32, 4, rewarded=lambda a: a[:, 0] == 5, seed=k))
    with torch.no_grad():
        after = learner.actor.evaluate(obs, target)[0].exp().mean()
    assert float(after) > 2 * float(before), (float(before), float(after))
    # the env gets flat indices (E,), the factored actor's env gets (E, 2)
    assert learner.env_actions(torch.tensor([[5], [7]])).tolist() == [5, 7]
    mappo = make_learner('mappo', 10, 3, MAPPOConfig())
    assert isinstance(mappo, MAPPO) and isinstance(mappo.actor, FactoredActor)
    assert mappo.env_actions(torch.tensor([[1, 2]])).tolist() == [[1, 2]]


class _BanditActor(nn.Module):
    """A state-free policy over 3 actions: the least an actor needs to give PPO."""

    obs_dim, action_dim, mask_shape = 4, 1, (3,)

    def __init__(self):
        super().__init__()
        self.logits = nn.Parameter(torch.zeros(3))

    def act(self, obs, mask=None, deterministic=False):
        logp = masked_log_softmax(self.logits.expand(len(obs), 3), mask)
        a = sample(logp, deterministic)
        return a[:, None], logp.gather(-1, a[:, None])[:, 0]

    def evaluate(self, obs, actions, mask=None):
        logp = masked_log_softmax(self.logits.expand(len(obs), 3), mask)
        return logp.gather(-1, actions)[:, 0], -(logp.exp() * logp).sum(-1)

    def env_actions(self, actions):
        return actions.numpy()[:, 0]


def test_ppo_takes_any_actor():
    torch.manual_seed(0)
    learner = PPO(_BanditActor(), PPOConfig(learning_rate=0.05, ent_coef=0.0))
    for k in range(5):
        learner.update(_rollout(learner, 16, 4, obs_dim=4, rewarded=lambda a: a[:, 0] == 2,
                                seed=k))
    probs = torch.softmax(learner.actor.logits.detach(), -1)
    assert int(probs.argmax()) == 2 and float(probs[2]) > 0.5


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


@pytest.mark.parametrize('algo,actor_type', [('mappo', FactoredActor), ('ppo', FlatActor)])
def test_load_policy_rebuilds_the_trained_actor(tmp_path, algo, actor_type):
    over = {'num_steps': 20, 'update_epochs': 1, 'critic_epochs': 1}
    run = run_training('a', algo, 'ocm', 0, tmp_path / 'run', episodes=4, overrides=over,
                       progress=False)
    actor, ckpt = load_policy(run)
    assert type(actor) is actor_type and ckpt['algo'] == algo
    saved = ckpt['learner']['actor']
    assert saved.keys() == actor.state_dict().keys()
    assert all(torch.equal(saved[k], v) for k, v in actor.state_dict().items())


@pytest.mark.parametrize('algo', sorted(CONFIGS))
def test_every_config_field_is_described(algo):
    docs = describe(CONFIGS[algo])
    assert list(docs) == [f.name for f in dataclasses.fields(CONFIGS[algo])]
    assert all(len(doc) > 10 for doc in docs.values()), docs
    with pytest.raises(ValueError, match="'activation' must be one of"):
        make_config(algo, {'activation': 'sigmoid'})


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1])
def test_ppo_learns_task_a(tmp_path, seed):
    """Within the paper's 450-episode budget for PPO the greedy policy solves task a."""
    run = run_training('a', 'ppo', 'ocm', seed, tmp_path / 'run', episodes=450, progress=False)
    result = evaluate_checkpoint(run, episodes=50)
    assert result.success_rate >= 0.9, result


@pytest.mark.parametrize('text, expected', [('1e-3', 1e-3), ('2E-4', 2e-4), ('0.002', 0.002),
                                            ('1', 1.0)])
def test_a_number_in_exponent_form_is_a_number(text, expected):
    """--set learning_rate=1e-3 was refused ("expects a number"): YAML 1.1 reads an
    exponent without a dot as a string."""
    assert make_config('ocppo', {'learning_rate': text}).learning_rate == expected


@pytest.mark.parametrize('text', ['nan', '.nan', 'inf', '-.inf', 'fast', '1e-3x'])
def test_a_learning_rate_that_is_no_finite_number_is_refused(text):
    with pytest.raises(ValueError, match='learning_rate'):
        make_config('ocppo', {'learning_rate': text})


@pytest.mark.parametrize('text', ['1' + '0' * 400, '123456789012345678e0', '1e400'])
def test_an_integer_field_refuses_a_number_too_large_with_a_value_error(text):
    """A 400-digit value escaped as OverflowError (a traceback at the learner's start,
    not exit 2); an exponent form beyond 2**53 would round."""
    with pytest.raises(ValueError, match='num_steps'):
        make_config('ocppo', {'num_steps': text})


# -- the accepted range of every field (config.BOUNDS) --------------------------------------
@pytest.mark.parametrize('algo', sorted(CONFIGS))
def test_every_default_lies_in_its_range(algo):
    from ocm_learner.algos.config import BOUNDS

    config = make_config(algo)
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if f.name in BOUNDS and value is not None:
            for item in value if isinstance(value, tuple) else (value,):
                BOUNDS[f.name].check(f.name, item)
    fields = {f.name for cls in CONFIGS.values() for f in dataclasses.fields(cls)}
    assert set(BOUNDS) <= fields, set(BOUNDS) - fields  # no bound for a field none has


def test_learner_ranges_live_in_the_one_table_by_name():
    """A learner field's range is `BOUNDS[name]` (one per name, shared by the configs); a
    ``doc_field(low=, high=)`` on a learner field would be a second, unread range."""
    from ocm_core.fields import field_bound

    ranged = [(cls.__name__, f.name) for cls in CONFIGS.values()
              for f in dataclasses.fields(cls) if field_bound(f) is not None]
    assert not ranged, ranged


@pytest.mark.parametrize('key, value', [
    ('num_steps', 0), ('num_steps', 10**6), ('num_envs', 0), ('num_envs', 10**5),
    ('gamma', 1.5), ('gamma', -0.1), ('gae_lambda', 2), ('learning_rate', 0),
    ('learning_rate', -1e-3), ('clip_coef', 0), ('ent_coef', -1), ('update_epochs', 0),
    ('num_minibatches', 0), ('hidden_sizes', '[0]'), ('hidden_sizes', '[64, 100000]'),
    ('hidden_sizes', '[]'), ('hidden_sizes', str([8] * 17)), ('torch_threads', 0),
    ('total_episodes', 0), ('target_kl', 0), ('critic_learning_rate', 5),
])
def test_a_value_out_of_its_range_is_refused_with_the_range(key, value):
    algo = 'ppo' if key == 'hidden_sizes' else 'mappo'
    with pytest.raises(ValueError, match=key):
        make_config(algo, {key: value})


@pytest.mark.parametrize('text', ['[64.9]', '[true]', '[inf]', '["wide"]'])
def test_a_layer_width_is_an_integer_not_a_rounded_number(text):
    """'[64.9]' became (64,) and '[inf]' escaped as an OverflowError."""
    with pytest.raises(ValueError, match=r'hidden_sizes\[0\]'):
        make_config('ppo', {'hidden_sizes': text})
    assert make_config('ppo', {'hidden_sizes': '[32, 16.0]'}).hidden_sizes == (32, 16)


def test_more_minibatches_than_samples_is_refused_once_the_rollout_is_known():
    from ocm_learner.train import ConfigError, resolve_config

    with pytest.raises(ConfigError, match='num_minibatches'):
        resolve_config('b', 'ocppo', 'ocm', 10, {'num_minibatches': 100_000})
    config = resolve_config('b', 'ocppo', 'ocm', 10, {'num_minibatches': 8})
    assert config.num_minibatches <= config.num_envs * config.num_steps


def test_assignments_are_parsed_once_for_every_command():
    from ocm_learner.algos.config import parse_assignments

    assert parse_assignments([' gamma = 0.9', 'hidden_sizes=[8, 8]']) == \
        {'gamma': '0.9', 'hidden_sizes': '[8, 8]'}
    for bad, message in (['gamma'], 'key=value'), (['=1'], 'key=value'), \
            (['gamma=0.9', 'gamma =0.8'], 'given twice'):
        with pytest.raises(ValueError, match=message):
            parse_assignments(bad)


def test_range_edges_that_mean_something_are_accepted_and_bounds_print_in_full():
    from ocm_learner.algos.config import BOUNDS

    assert make_config('ocppo', {'eval_interval': 0}).eval_interval == 0  # 0: never
    assert make_config('mappo', {'max_grad_norm': 0}).max_grad_norm == 0  # <= 0: no clip
    assert str(2**63 - 1 - 100_000) in BOUNDS['eval_seed'].describe('eval_seed')


def test_a_checkpoint_whose_config_is_out_of_range_is_a_config_error(tmp_path):
    """A resumed run whose saved config no longer passes the bounds: ConfigError (exit 2
    with the reason), not a ValueError traceback."""
    import torch

    from ocm_learner.algos.checkpoint import load_checkpoint
    from ocm_learner.train import ConfigError, run_training

    run = run_training('b', 'mappo', 'ocm', 0, tmp_path / 'run', episodes=2, progress=False,
                       overrides={'num_steps': 8, 'num_envs': 1})
    latest = run / 'checkpoints' / 'latest.pt'
    state = load_checkpoint(latest)
    state['config']['gamma'] = 2.0
    torch.save(state, latest)
    (run / 'DONE').unlink()  # as a stopped run leaves it
    with pytest.raises(ConfigError, match='gamma'):
        run_training('b', 'mappo', 'ocm', 0, run, episodes=4, progress=False)
