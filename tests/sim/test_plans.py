"""The key test: the scripted optimal plan of each task succeeds in physics (>= 19/20 seeds)
and the final configuration matches the target under the OCM check."""

import numpy as np
import pytest

from ocm_core.planner import optimal_plan
from ocm_core.reward import make_reward_fn
from ocm_learner.rollouts import run_plan

SEEDS = range(20)


@pytest.mark.slow
@pytest.mark.parametrize('letter', ['a', 'b', 'c', 'd'])
def test_optimal_plan_succeeds_in_physics(letter):
    from ocm_skills.physics_env import PhysicsManipulationEnv

    env = PhysicsManipulationEnv(letter)
    plan = optimal_plan(env.task)
    wins, report = 0, []
    try:
        for seed in SEEDS:
            res = run_plan(env, plan, seed=seed)
            # Independent OCM check on the true physics poses against the episode's OTC.
            fn = make_reward_fn('ocm', env.task, env.target)
            ocm = fn.ocm(env.task.current_configuration(env.true_scene)[None])
            matched = bool(ocm.matched[0])
            assert matched == res['success']
            if matched:
                wins += 1
                if env.task.terminate_on_success:
                    assert res['infos'][-1]['outcome'] == 0
                    assert len(res['infos']) == len(plan)
            else:
                last = res['infos'][-1]
                report.append((seed, last['outcome_name'], last.get('message'),
                               np.round(ocm.position_errors[0], 4).tolist()))
    finally:
        env.close()
    assert wins >= 19, f'task {letter}: {wins}/20; failures: {report}'
