"""Rollouts of scripted plans and of the random policy in an env: reference returns.

The plans themselves are the model's (``ocm_core.planner``); running them needs an env.
"""
import numpy as np

from ocm_core.planner import optimal_plan


def run_plan(env, plan, seed=None, options=None) -> dict:
    """Run a plan in an (unwrapped MultiDiscrete) env: return, length, success, infos."""
    env.reset(seed=seed, options=options)
    total, infos = 0.0, []
    for action in plan:
        _, reward, terminated, truncated, info = env.step(np.array(action))
        total += reward
        infos.append(info)
        if terminated or truncated:
            break
    return {'return': total, 'length': len(infos),
            'success': bool(infos and infos[-1]['success']), 'infos': infos}


def plan_return(task, reward='ocm', seeds=(0,)) -> float:
    """Mean return of the optimal plan in the abstract env over the given seeds."""
    from ocm_learner.envs import ManipulationEnv
    env = ManipulationEnv(task, reward=reward)
    return float(np.mean([run_plan(env, optimal_plan(env.task), seed=s)['return']
                          for s in seeds]))


def random_policy_return(task, reward='ocm', episodes=10, seed=0) -> float:
    """Mean return of the uniform random policy (paper setting: no masks)."""
    from ocm_learner.envs import ManipulationEnv
    env = ManipulationEnv(task, reward=reward)
    env.action_space.seed(seed)
    returns = []
    for e in range(episodes):
        env.reset(seed=seed + e)
        total, done = 0.0, False
        while not done:
            _, r, terminated, truncated, _ = env.step(env.action_space.sample())
            total += r
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))
