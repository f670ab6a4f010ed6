"""Scripted optimal plans and reference returns (tests, physics tests, experiments).

The plan is read off the target configuration: every relative member is picked and
placed onto the member it is relative to, bases first; an ``ee`` member relative to an
object is reached by ``move``. A task that does not terminate on success (task a) keeps
repeating its last action (stay matched) until ``max_steps``. Optimal for the shipped
tasks: each placement needs one pick and one place, nothing has to be unstacked.
"""

import numpy as np

from . import markov
from .task import EE_ID, load_task


def _depth(members, mid):
    depth, cur = 0, members[mid]
    while cur.relative_to is not None and cur.relative_to in members:
        depth += 1
        cur = members[cur.relative_to]
    return depth


def optimal_plan(task, scene=None, max_steps=None) -> list:
    """Actions ``[(skill_index, object_index), ...]`` that reach the OTC from an initial
    scene (objects on the table, nothing held). ``scene`` is accepted for API symmetry
    (plans of the shipped tasks do not depend on the placement). For a task with
    ``terminate_on_success: false`` the plan is padded to ``max_steps`` (default the
    task's) by repeating the last action. Raises ValueError for targets the skills
    cannot express (absolute positions, relative offsets without a base)."""
    task = load_task(task)
    members = {m.id: m for m in task.members}
    plan = []
    order = sorted((m for m in task.members if m.anchor is None),
                   key=lambda m: _depth(members, m.id))
    for m in order:
        if m.relative_to is None:
            raise ValueError(f'{task.name}: member {m.id!r} has an absolute target; '
                             'no skill places an object at a free position')
        base = task.index(m.relative_to)
        if m.id == EE_ID:
            plan.append((markov.MOVE, base))
        else:
            plan += [(markov.PICK, task.index(m.id)), (markov.PLACE, base)]
    if not task.terminate_on_success:
        n = task.max_steps if max_steps is None else max_steps
        if plan:
            plan += [plan[-1]] * (n - len(plan))
    return plan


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
    from .envs import AbstractManipulationEnv
    env = AbstractManipulationEnv(task, reward=reward)
    return float(np.mean([run_plan(env, optimal_plan(env.task), seed=s)['return']
                          for s in seeds]))


def random_policy_return(task, reward='ocm', episodes=10, seed=0) -> float:
    """Mean return of the uniform random policy (paper setting: no masks)."""
    from .envs import AbstractManipulationEnv
    env = AbstractManipulationEnv(task, reward=reward)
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
