"""Scripted optimal plans solve every shipped task in the abstract env."""

import pytest

from ocm_core.markov import MOVE, PICK, PLACE
from ocm_core.planner import optimal_plan
from ocm_core.task import load_task, task_from_dict, tasks_dir
from ocm_learner.envs import make_env
from ocm_learner.rollouts import plan_return, random_policy_return, run_plan


@pytest.mark.parametrize('name,length', [('b', 2), ('c', 6), ('d', 6)])
def test_plans_solve_terminating_tasks(name, length):
    env = make_env(name)
    plan = optimal_plan(env.task)
    assert len(plan) == length
    for seed in range(20):
        out = run_plan(env, plan, seed=seed)
        assert out['success'] and out['length'] == length, seed
        assert all(i['outcome'] == 0 for i in out['infos'])
        assert out['infos'][-1]['base_reward'] == env.task.r_final


def test_task_d_plan_order_is_bottom_up():
    task = load_task('d')
    i = task.index
    assert optimal_plan(task) == [(PICK, i('red_cube')), (PLACE, i('blue_cube')),
                                  (PICK, i('yellow_cube')), (PLACE, i('red_cube')),
                                  (PICK, i('green_cube')), (PLACE, i('yellow_cube'))]


def test_task_a_plan_moves_and_stays():
    task = load_task('a')
    plan = optimal_plan(task)
    assert plan == [(MOVE, task.index('blue_cube'))] * 40
    assert plan_return('a', seeds=range(5)) == pytest.approx(40 * task.r_final)
    assert plan_return('a', 'linear', seeds=range(3)) == pytest.approx(40.0)


def test_optimal_beats_random():
    for name in 'abcd':
        assert plan_return(name, seeds=range(3)) > random_policy_return(name, episodes=5)
    # Linear: (len - 1) step rewards then one success reward.
    assert plan_return('b', 'linear') == pytest.approx(-1 + 1)
    assert plan_return('d', 'linear') == pytest.approx(5 * -20 + 20)


def test_absolute_targets_are_not_plannable():
    import yaml
    raw = yaml.safe_load((tasks_dir() / 'task_b.yaml').read_text())
    raw['target']['members']['yellow_cube'] = {'position': [0.5, 0.0, 0.025]}
    with pytest.raises(ValueError, match='absolute'):
        optimal_plan(task_from_dict(raw))


def test_the_second_argument_is_the_padding_length():
    """The plan depends on the task only (one plan solves 20 seeds above): no scene
    argument, the second one pads a non-terminating task's plan."""
    task = load_task('a')
    assert optimal_plan(task, 5) == [(MOVE, task.index('blue_cube'))] * 5
    assert optimal_plan('b', 5) == optimal_plan('b')  # terminating tasks are not padded
