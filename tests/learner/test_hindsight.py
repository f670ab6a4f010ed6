"""Hindsight relabelling by object identity (ocm_learner.algos.hindsight, issue 12): every
renamed stretch is a real trajectory of the task that ends in a success, and ocppo
learns from them."""

import numpy as np
import pytest
import torch

from ocm_core.task import load_task
from ocm_learner.algos import hindsight
from ocm_learner.algos.config import OCPPOConfig
from ocm_learner.algos.object_centric import env_to_joint, joint_to_env
from ocm_learner.algos.ocppo import ObjectCentricPPO
from ocm_learner.algos.onpolicy import OnPolicyRunner
from ocm_learner.envs import BatchedAbstractEnv


def record(env, choose, steps):
    """Record `steps` steps of `env` from where it is, as the runner records a rollout for
    hindsight (the state before each step, then the one after the last). `choose(t,
    mask)` gives the (E, 2) (skill, object) actions from the (E, 4, N) mask."""
    n = env.n_objects
    mask = env._shape_mask(env._mask())
    rec = {'states': [], 'actions': [], 'masks': [], 'rewards': [], 'term': [], 'trunc': []}
    for t in range(steps):
        rec['states'].append(env.state_arrays())
        chosen = choose(t, np.asarray(mask, bool))
        rec['masks'].append(np.asarray(mask, bool).copy())
        rec['actions'].append(env_to_joint(chosen[:, 0], chosen[:, 1], n))
        _, reward, term, trunc, info = env.step(chosen)
        mask = info['action_mask']
        rec['rewards'].append(reward)
        rec['term'].append(term)
        rec['trunc'].append(trunc)
    rec['states'].append(env.state_arrays())
    return {k: v if k == 'states' else np.stack(v) for k, v in rec.items()}


def random_rollout(task, n_envs=8, steps=40, seed=0):
    """A rollout of uniformly random allowed actions in the batched env."""
    env = BatchedAbstractEnv(task, n_envs, observation='tokens')
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    return record(env, lambda t, mask: np.array(
        [np.argwhere(m)[rng.integers(m.sum())] for m in mask]), steps)


def renamed_plan_rollout(task, n_envs=6, seed=0):
    """The optimal plan with its first picked object swapped, in its actions, for another
    of its class that the plan places nothing on (b: the green block for the yellow cube):
    every episode builds the target with a wrong object, which renaming makes a
    success. Returns (the recorded rollout, the env where it ended)."""
    from ocm_core.planner import optimal_plan

    plan = optimal_plan(task)
    classes = hindsight.object_classes(task)
    first = next(o for skill, o in plan if skill == 2)
    bases = {o for skill, o in plan if skill == 3}
    other = next(o for o in range(task.n_objects)
                 if classes[o] == classes[first] and o != first and o not in bases)
    q = np.arange(task.n_objects)
    q[[first, other]] = q[[other, first]]
    env = BatchedAbstractEnv(task, n_envs, observation='tokens')
    env.reset(seed=seed)

    def choose(t, mask):
        skill, obj = plan[t]
        assert mask[:, skill, q[obj]].all()
        return np.tile([skill, q[obj]], (n_envs, 1))
    rec = record(env, choose, len(plan))
    assert not rec['term'].any()   # the real task is not done
    return rec, env


def relabel(task, rec):
    return hindsight.relabel_rollout(task, 'ocm', rec['states'], rec['actions'], rec['masks'],
                                     rec['rewards'], rec['term'], rec['trunc'])


@pytest.mark.parametrize('name, play', [('b', 'random'), ('b', 'plan'), ('c', 'plan'),
                                        ('d', 'plan')])
def test_every_renamed_stretch_replays_in_the_env_and_ends_in_its_success(name, play):
    """Put the renamed first state of each stretch into a fresh env and take the renamed
    actions: the env shows the relabelled observations and masks, pays the relabelled
    rewards, and ends the last step in a success. The renaming is never the identity."""
    task = load_task(name)
    n = task.n_objects
    rec = random_rollout(task, steps=60) if play == 'random' else renamed_plan_rollout(task)[0]
    found = relabel(task, rec)
    assert found is not None, 'nothing matched a renamed target'
    if play == 'plan':   # each episode built the target with two objects swapped
        assert len(found['lengths']) == rec['rewards'].shape[1]
    row = 0
    for (e, first, last), p in zip(found['stretches'], found['renamings']):
        assert not np.array_equal(p, np.arange(n))
        assert sorted(p.tolist()) == list(range(n))
        start = rec['states'][first]
        env = BatchedAbstractEnv(task, 1, observation='tokens', autoreset=False)
        env.reset(seed=0)
        pos, quat, held = hindsight.rename_states(p[None], start['pos'][e:e + 1],
                                                  start['quat'][e:e + 1],
                                                  start['held'][e:e + 1])
        env.pos, env.quat, env.held = pos.copy(), quat.copy(), held.copy()
        env.ee, env.eeq = start['ee'][e:e + 1].copy(), start['eeq'][e:e + 1].copy()
        env.closed, env.target = start['closed'][e:e + 1].copy(), start['target'][e:e + 1]
        obs, mask = env._obs(), env._shape_mask(env._mask())
        for k in range(last - first + 1):
            np.testing.assert_allclose(obs[0], found['obs'][row], atol=1e-6)
            assert np.array_equal(mask[0], found['masks'][row])
            action = joint_to_env(np.array([found['actions'][row]]), n)
            obs, reward, term, trunc, info = env.step(action)
            mask = info['action_mask'] if 'action_mask' in info else None
            assert reward[0] == pytest.approx(found['rewards'][row], abs=1e-9)
            ends = last - first == k
            assert bool(term[0]) == ends
            if ends:
                assert bool(info['final_info']['success'][0])
            row += 1
    assert row == len(found['obs']) == found['lengths'].sum()


def test_the_renamed_stretches_hold_no_step_that_ended_an_episode():
    """A stretch is found only where the real episode went on: the renamed scene matches,
    the real one does not (it would have ended the episode), and the state after a step
    that ended an episode (by the step limit) is the next episode's, never searched."""
    task = load_task('b')
    rec = random_rollout(task, seed=1, steps=60)
    assert rec['trunc'].any()
    found = relabel(task, rec)
    assert found is not None
    for e, first, last in found['stretches']:
        assert not rec['term'][first:last + 1, e].any()
        assert not rec['trunc'][first:last + 1, e].any()


def test_an_episode_already_in_a_renamed_success_gives_nothing_in_the_next_rollout():
    """The swapped plan ends one rollout in a renamed success and the episode goes on.
    The next rollout starts in that state: a step that keeps it (arm_init) is no
    transition into a success, and relabelling it as one made the critic learn a reward
    out of a terminal state. It used to give one-step stretches paying r_final."""
    task = load_task('b')
    first, env = renamed_plan_rollout(task)
    assert relabel(task, first) is not None
    then = record(env, lambda t, mask: np.zeros((env.num_envs, 2), np.int64), 2)
    assert relabel(task, then) is None


def test_relabelling_does_not_apply_to_a_target_with_the_ee():
    assert not hindsight.applies_to(load_task('a'))
    assert all(hindsight.applies_to(load_task(t)) for t in 'bcd')
    task = load_task('a')
    assert relabel(task, random_rollout(task, steps=10)) is None


class UpdateLog:
    """The runner's logger: keeps the update rows."""

    def __init__(self):
        self.updates = []

    def episode(self, row):
        pass

    def update(self, row):
        self.updates.append(row)


@pytest.mark.parametrize('enabled', [True, False])
def test_ocppo_learns_from_relabelled_stretches_only_when_asked(enabled):
    torch.manual_seed(0)
    task = load_task('b')
    cfg = OCPPOConfig(num_envs=4, num_steps=20, hindsight=enabled, total_episodes=40)
    env = BatchedAbstractEnv(task, 4, observation='tokens')
    learner = ObjectCentricPPO(task.n_objects, cfg)
    log = UpdateLog()
    runner = OnPolicyRunner(learner, env, cfg, log, 0, 40)
    runner.reset()
    runner.run(lambda: runner.updates >= 3)
    relabelled = sum(u['hindsight_transitions'] for u in log.updates)
    if enabled:
        assert learner.task is task and relabelled > 0
    else:
        assert learner.task is None and relabelled == 0


def test_the_relabelled_data_has_gae_returns_that_end_in_the_success_reward():
    """Each stretch ends in a termination: its last return target is its last reward
    (GAE: r - V + V), and the advantages are the stretch's own, not zeros."""
    task = load_task('b')
    rec, _ = renamed_plan_rollout(task)
    cfg = OCPPOConfig(num_envs=rec['rewards'].shape[1], num_steps=rec['rewards'].shape[0])
    learner = ObjectCentricPPO(task.n_objects, cfg)
    learner.bind_env(task, 'ocm')

    class Buffer:
        env_states = rec['states']
        actions = torch.as_tensor(rec['actions'])[..., None]
        masks = torch.as_tensor(rec['masks'])
        rewards, terminated, truncated = rec['rewards'], rec['term'], rec['trunc']

    data = learner._relabelled(Buffer())
    found = relabel(task, rec)
    ends = np.cumsum(found['lengths']) - 1
    torch.testing.assert_close(data['returns'][ends],
                               torch.as_tensor(found['rewards'][ends], dtype=torch.float32))
    values = learner.critic(data['obs']).detach()
    torch.testing.assert_close(data['values'], values)
    torch.testing.assert_close(data['advantages'][ends], data['returns'][ends] - values[ends])
    assert data['advantages'].abs().min() > 0


def train_updates(vectorization: str, updates: int = 4, seed: int = 3):
    """ocppo on task b for `updates` updates with the given vectorization: (the update
    rows, the actor's weights)."""
    from ocm_learner.envs import make_vec_env
    from ocm_learner.seeding import seed_everything

    task = load_task('b')
    cfg = OCPPOConfig(num_envs=4, num_steps=20, vectorization=vectorization)
    seed_everything(seed)
    vec = make_vec_env('b', cfg.num_envs, seed, vectorization=vectorization,
                       observation='tokens')
    learner = ObjectCentricPPO(task.n_objects, cfg)
    log = UpdateLog()
    runner = OnPolicyRunner(learner, vec, cfg, log, seed, 10_000)
    runner.reset()
    runner.run(lambda: runner.updates >= updates)
    vec.close()
    return log.updates, learner.actor.state_dict()


def test_the_sync_env_relabels_as_the_batched_env_does():
    """Hindsight over the sync vector env of ManipulationEnv (what the learner node trains
    through over the ROS graph, and any backend with vectorization 'sync') relabels the
    same stretches as over the batched env: the same seed gives the same updates and the
    same weights. Before, the sync env had no raw states and trained without it."""
    batched, w_batched = train_updates('batched')
    sync, w_sync = train_updates('sync')
    found = [row['hindsight_transitions'] for row in sync]
    assert found == [row['hindsight_transitions'] for row in batched]
    assert sum(found) > 0
    for key in ('approx_kl', 'clipfrac', 'explained_variance'):
        assert [row[key] for row in sync] == [row[key] for row in batched], key
    for name, value in w_batched.items():
        torch.testing.assert_close(w_sync[name], value, rtol=0, atol=0)


def test_an_env_without_raw_states_trains_without_hindsight_and_says_so():
    """A vector env that cannot give the raw states (here gymnasium's SyncVectorEnv
    without our wrapper): the runner warns and the learner relabels nothing."""
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    from ocm_learner.envs import make_env

    task = load_task('b')
    cfg = OCPPOConfig(num_envs=1, num_steps=4, vectorization='sync')
    vec = SyncVectorEnv([lambda: make_env('b', observation='tokens')],
                        autoreset_mode=AutoresetMode.SAME_STEP)
    learner = ObjectCentricPPO(task.n_objects, cfg)
    with pytest.warns(RuntimeWarning, match='hindsight relabelling needs'):
        OnPolicyRunner(learner, vec, cfg, None, 0, 4)
    assert learner.task is None
    vec.close()


@pytest.mark.parametrize('extra', [-1, 1])
def test_states_that_do_not_fit_the_steps_are_refused(extra):
    """T steps need T + 1 states; one too many (e.g. a lost step's state not dropped)
    would relabel every later step against the state of the step before."""
    task = load_task('b')
    rec = random_rollout(task, steps=20)
    states = rec['states'][:extra] if extra < 0 else rec['states'] + rec['states'][-1:]
    with pytest.raises(ValueError, match='states for 20 steps'):
        hindsight.relabel_rollout(task, 'ocm', states, rec['actions'], rec['masks'],
                                  rec['rewards'], rec['term'], rec['trunc'])
