"""The Policy owns the action encoding: flat index = skill * N + object, the mask in the
actor's shape, the env's (skill, object) action (issue 9)."""

import numpy as np
import pytest
import torch

from ocm_core import markov
from ocm_learner.algos.networks import FactoredActor, FlatActor, make_actor
from ocm_learner.envs import FlatActionWrapper, ManipulationEnv
from ocm_learner.policy import Policy
from ocm_learner.train import load_policy, run_training

OBS_DIM, N = 7 * 3 + 8, 3


def _flat_actor_preferring(index: int) -> FlatActor:
    """A flat actor whose logits are highest at `index`, then falling with the index."""
    actor = FlatActor(OBS_DIM, 4 * N)
    with torch.no_grad():
        actor.head.weight.zero_()
        actor.head.bias.copy_(-torch.arange(4 * N, dtype=torch.float32))
        actor.head.bias[index] = 100.0
    return actor


@pytest.mark.parametrize('skill,obj', [(0, 0), (1, 2), (2, 1), (3, 0), (3, 2)])
def test_a_flat_index_is_skill_times_n_plus_object(skill, obj):
    policy = Policy(_flat_actor_preferring(skill * N + obj), 'ppo')
    action = policy.act(np.zeros(OBS_DIM, np.float32), None, deterministic=True)
    assert action.dtype == np.int64 and action.tolist() == [skill, obj]
    assert [int(v) for v in markov.unflatten_actions(skill * N + obj, N)] == [skill, obj]
    assert int(markov.flatten_actions(skill, obj, N)) == skill * N + obj


def test_flat_encoding_round_trips_over_every_pair():
    index = np.arange(4 * N)
    skill, obj = markov.unflatten_actions(index, N)
    assert list(zip(skill.tolist(), obj.tolist())) == [divmod(int(i), N) for i in index]
    np.testing.assert_array_equal(markov.flatten_actions(skill, obj, N), index)


@pytest.mark.parametrize('shape', [(4, N), (4 * N,)])
def test_the_mask_is_reshaped_for_the_actor_and_obeyed(shape):
    """The preferred action (1, 2) is masked out: a masked policy takes the best allowed
    one, (0, 1) (lowest index left), from an info dict or a bare mask of either shape."""
    mask = np.zeros((4, N), bool)
    mask[0, 1] = mask[2, 2] = True
    actor = _flat_actor_preferring(1 * N + 2)
    masked = Policy(actor, 'a3c', mask_actions=True)
    obs = np.zeros(OBS_DIM, np.float32)
    for given in ({'action_mask': mask.reshape(shape)}, mask.reshape(shape)):
        assert masked.act(obs, given).tolist() == [0, 1]
        assert masked.mask(given).shape == (1, 4 * N)
    # Trained without masks: the mask is ignored, as in training.
    assert Policy(actor, 'a3c').act(obs, {'action_mask': mask}).tolist() == [1, 2]
    assert masked.act(obs, {}).tolist() == [1, 2]
    with pytest.raises(ValueError, match='does not fit the actor'):
        masked.act(obs, np.ones(4 * N + 1, bool))


def test_a_factored_policy_gets_the_mask_as_skill_by_object():
    torch.manual_seed(0)
    actor = FactoredActor(OBS_DIM, N)
    policy = Policy(actor, 'mappo', mask_actions=True)
    mask = np.zeros((4, N), bool)
    mask[3, 1] = True
    assert policy.mask(mask.reshape(-1)).shape == (1, 4, N)
    for k in range(20):
        obs = np.random.default_rng(k).normal(size=OBS_DIM).astype(np.float32)
        assert policy.act(obs, {'action_mask': mask}, deterministic=False).tolist() == [3, 1]


def test_the_algo_must_match_the_actor():
    with pytest.raises(ValueError, match='mappo needs a factored actor'):
        Policy(make_actor(False, OBS_DIM, N), 'mappo')
    with pytest.raises(ValueError, match='ppo needs a flat actor'):
        Policy(make_actor(True, OBS_DIM, N), 'ppo')


@pytest.mark.parametrize('algo', ['ppo', 'mappo'])
def test_a_trained_policy_on_the_env_equals_its_actor_on_the_encoded_env(tmp_path, algo):
    """Policy.act on ManipulationEnv = the raw actor on the env its algo trains on (the
    FlatActionWrapper for flat actors): same actions, rewards and successes, sampled
    with the same torch seed."""
    run = run_training('a', algo, 'ocm', 0, tmp_path / 'run', episodes=4,
                       overrides={'num_steps': 20, 'update_epochs': 1, 'critic_epochs': 1,
                                  'mask_actions': True}, progress=False)
    actor, ckpt = load_policy(run)
    policy = Policy.from_checkpoint(actor, ckpt)
    assert policy.mask_actions and policy.flat == (algo == 'ppo')

    def through_policy(seed):
        env = ManipulationEnv('a')
        obs, info = env.reset(seed=seed)
        out, done = [], False
        while not done:
            action = policy.act(obs, info, deterministic=False)
            obs, r, term, trunc, info = env.step(action)
            out.append((action.tolist(), r, info['success']))
            done = term or trunc
        return out

    def through_actor(seed):
        env = ManipulationEnv('a')
        env = FlatActionWrapper(env) if algo == 'ppo' else env
        obs, info = env.reset(seed=seed)
        out, done = [], False
        while not done:
            mask = torch.as_tensor(np.asarray(info['action_mask'], bool))[None]
            with torch.no_grad():
                a, _ = actor.act(torch.as_tensor(obs)[None], mask, False)
            if algo == 'ppo':
                index = int(a[0, 0])
                action = [index // env.n_objects, index % env.n_objects]
                obs, r, term, trunc, info = env.step(index)
            else:
                action = a[0].tolist()
                obs, r, term, trunc, info = env.step(a[0].numpy())
            out.append((action, r, info['success']))
            done = term or trunc
        return out

    for seed in (0, 1, 2):
        torch.manual_seed(seed)
        mine = through_policy(seed)
        torch.manual_seed(seed)
        assert mine == through_actor(seed)
