"""Greedy evaluation (checkpoint choice and the learning bars of issue 12): the evaluator
that is built once and reused, and cuts episodes that loop, gives what one env per
seeded episode run to its end gives, every time."""

import numpy as np
import pytest
import torch

from ocm_learner.algos.object_centric import joint_mask, joint_to_env
from ocm_learner.algos.ocppo import BatchedGreedyEvaluator, greedy_success
from ocm_learner.envs import BatchedAbstractEnv, ManipulationEnv


class ScriptedActor:
    """A deterministic policy with the actor's interface that succeeds on some episodes
    only: among the valid joint actions it takes the one picked by a hash of the
    observation row, so episodes end in successes, failures and step limits."""

    def __init__(self, n_objects: int, salt: int):
        self.n_objects, self.salt = n_objects, salt

    def act(self, obs, mask, deterministic=True):
        assert deterministic
        valid = joint_mask(mask).numpy()
        keys = np.round(np.abs(obs.numpy()).sum(-1) * 1e3).astype(np.int64) + self.salt
        chosen = [np.flatnonzero(row)[key % row.sum()] for row, key in zip(valid, keys)]
        return torch.as_tensor(chosen)[:, None], None

    def env_actions(self, actions):
        return joint_to_env(actions.numpy()[:, 0], self.n_objects)


def reference_success(actor, task, episodes, seed):
    """The same evaluation the slow way: one env per episode, each from ``seed + k``."""
    wins = 0
    for k in range(episodes):
        env = ManipulationEnv(task, observation='tokens')
        obs, info = env.reset(seed=seed + k)
        for _ in range(env.task.max_steps):
            mask = torch.as_tensor(np.asarray(info['action_mask'], dtype=bool))[None]
            actions, _ = actor.act(torch.as_tensor(obs, dtype=torch.float32)[None], mask)
            skill, obj = actor.env_actions(actions)[0]
            obs, _, term, trunc, info = env.step(np.array([skill, obj]))
            if term or trunc:
                wins += bool(info['success'])
                break
        env.close()
    return wins / episodes


@pytest.mark.parametrize('task', ['a', 'b'])
def test_the_reused_evaluator_gives_the_per_episode_success_every_time(task):
    episodes, seed = 16, 500
    evaluator = BatchedGreedyEvaluator(task, episodes, seed)
    n = evaluator.env.n_objects
    found = []
    for salt in (1, 2):
        actor = ScriptedActor(n, salt)
        expected = reference_success(actor, task, episodes, seed)
        # Twice in a row: the second starts from the same scenes, not from the first's end.
        assert evaluator.success(actor) == expected
        assert evaluator.success(actor) == expected
        assert greedy_success(actor, task, episodes, seed) == expected
        found.append(expected)
    # The scripted policies are a real check only if some episodes succeed and some fail.
    assert all(0.0 < s < 1.0 for s in found), found


class ArmInitActor:
    """Always arm_init: the arm goes home and stays there, a loop from the first step."""

    def __init__(self, n_objects: int):
        self.n_objects = n_objects

    def act(self, obs, mask, deterministic=True):
        return torch.zeros((len(obs), 1), dtype=torch.int64), None

    def env_actions(self, actions):
        return joint_to_env(actions.numpy()[:, 0], self.n_objects)


def test_an_episode_that_loops_is_a_failure_at_once_on_tasks_that_end_on_success():
    evaluator = BatchedGreedyEvaluator('d', 20, 500)
    assert evaluator.env.task.terminate_on_success
    actor = ArmInitActor(evaluator.env.n_objects)
    assert evaluator.success(actor) == 0.0 == reference_success(actor, 'd', 20, 500)
    assert evaluator.steps_run <= 2 < evaluator.env.task.max_steps
    # Task a goes on after a match (terminate_on_success false): no cut there, a matched
    # state at the step limit is a success however the episode got there.
    evaluator = BatchedGreedyEvaluator('a', 20, 500)
    assert not evaluator.env.task.terminate_on_success
    evaluator.success(ArmInitActor(evaluator.env.n_objects))
    assert evaluator.steps_run == evaluator.env.task.max_steps


def test_without_autoreset_an_ended_episode_stays_ended_and_no_generator_is_drawn():
    env = BatchedAbstractEnv('b', 3, observation='tokens', autoreset=False)
    env.reset(seed=7)
    generators = [r.bit_generator.state for r in env.rngs]
    # arm_init everywhere: every episode ends at the step limit.
    for _ in range(env.task.max_steps):
        _, _, term, trunc, info = env.step(np.zeros((3, 2), dtype=np.int64))
    assert (term | trunc).all() and 'final_info' in info
    ended_at = env.pos.copy(), env.steps.copy()
    env.step(np.zeros((3, 2), dtype=np.int64))
    assert np.array_equal(env.pos, ended_at[0])  # not a new scene
    assert (env.steps == ended_at[1] + 1).all()
    assert [r.bit_generator.state for r in env.rngs] == generators
    # With autoreset (the default) the same run starts new episodes.
    env = BatchedAbstractEnv('b', 3, observation='tokens')
    env.reset(seed=7)
    for _ in range(env.task.max_steps):
        env.step(np.zeros((3, 2), dtype=np.int64))
    assert (env.steps == 0).all()


class InputMutatingActor(ScriptedActor):
    """Acts, then scribbles over the observation and mask it was given."""

    def act(self, obs, mask, deterministic=True):
        chosen = super().act(obs, mask, deterministic)
        obs.mul_(0.0)
        mask.fill_(False)
        return chosen


def test_an_actor_that_writes_into_its_inputs_does_not_change_later_evaluations():
    evaluator = BatchedGreedyEvaluator('b', 16, 500)
    actor = ScriptedActor(evaluator.env.n_objects, 1)
    before = evaluator.success(actor)
    evaluator.success(InputMutatingActor(evaluator.env.n_objects, 1))
    assert evaluator.success(actor) == before > 0.0


class PlanActor:
    """Plays a fixed list of (skill, object) actions, one per step, in every episode."""

    def __init__(self, n_objects: int, plan):
        self.n_objects, self.plan, self.t = n_objects, list(plan), 0

    def act(self, obs, mask, deterministic=True):
        skill, obj = self.plan[min(self.t, len(self.plan) - 1)]
        self.t += 1
        joint = 0 if skill == 0 else 1 + (skill - 1) * self.n_objects + obj
        return torch.full((len(obs), 1), joint, dtype=torch.int64), None

    def env_actions(self, actions):
        return joint_to_env(actions.numpy()[:, 0], self.n_objects)


def test_an_evaluation_can_start_after_scripted_actions():
    """`start_after` (bench_learning_bars --start-after): with a distractor put onto task
    b's red cube first, the plain plan (pick yellow, place on red) is refused at the place,
    and the plan that first moves the distractor away succeeds in every episode. A
    scripted action that ends an episode is refused."""
    from ocm_core.task import load_task

    task = load_task('b')
    red, yellow, green, blue = (task.object_ids.index(i) for i in
                                ('red_cube', 'yellow_cube', 'green_block', 'blue_block'))
    pick, place = 2, 3
    evaluator = BatchedGreedyEvaluator('b', 8, 500)
    plain = [(pick, yellow), (place, red)]
    assert evaluator.success(PlanActor(task.n_objects, plain)) == 1.0
    evaluator.start_after([(pick, green), (place, red)])
    assert evaluator.success(PlanActor(task.n_objects, plain)) == 0.0
    unblock = [(pick, green), (place, blue), (pick, yellow), (place, red)]
    assert evaluator.success(PlanActor(task.n_objects, unblock)) == 1.0
    assert evaluator.success(PlanActor(task.n_objects, unblock)) == 1.0  # from the same start
    # A second call replaces the script (it used to add to it), and [] restores the scenes.
    evaluator.start_after([(pick, green), (place, red)])
    assert evaluator.success(PlanActor(task.n_objects, unblock)) == 1.0
    evaluator.start_after([])
    assert evaluator.success(PlanActor(task.n_objects, plain)) == 1.0
    with pytest.raises(ValueError, match='ends an episode'):
        BatchedGreedyEvaluator('b', 8, 500).start_after(plain)
