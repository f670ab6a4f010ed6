"""Environments: the one manipulation env, the batched env, the flat-action wrapper and
the factories.

``make_env(task, reward='ocm', flat=False, backend='abstract'|'physics'|<SkillBackend>,
**kwargs)`` and ``make_vec_env(task, num_envs, seed, **kwargs)`` (same keywords plus
``seed``). Backends named by a string come from the entry-point group
``ocm.skill_backends`` (`ocm_core.backend.make_backend`), so this package imports
neither pybullet nor ROS.

Gymnasium ids (``gym.make``; ``gym.make('ocm_learner.envs:ocm/PhysicsManipulation-v0')``
imports this package first):
- ``ocm/Manipulation-v0``: `ManipulationEnv`, any backend (``backend=`` keyword,
  default abstract);
- ``ocm/PhysicsManipulation-v0``: the same env over the physics backend.
"""

import gymnasium as gym

from .batched import BatchedAbstractEnv
from .manipulation_env import ManipulationEnv, observation_space
from .vector import SeededVectorEnv, sync_vec_env
from .wrappers import FlatActionWrapper

#: The gymnasium ids of the env (registered on import of this package).
ENV_ID = 'ocm/Manipulation-v0'
PHYSICS_ENV_ID = 'ocm/PhysicsManipulation-v0'

_ENTRY_POINT = 'ocm_learner.envs.manipulation_env:ManipulationEnv'
for _env_id, _kwargs in ((ENV_ID, {}), (PHYSICS_ENV_ID, {'backend': 'physics'})):
    if _env_id not in gym.registry:
        gym.register(_env_id, entry_point=_ENTRY_POINT, kwargs=_kwargs)


def make_env(task='a', reward='ocm', flat=False, backend='abstract', **kwargs):
    """One environment.

    task: Task or load_task name/path; reward: 'ocm' | 'linear'; flat: wrap in
    FlatActionWrapper (Discrete(4 N)); backend: a name of the entry-point group
    ``ocm.skill_backends`` ('abstract', 'physics') or a SkillBackend; kwargs go to
    :class:`ManipulationEnv` (and from there the backend options to the backend).
    """
    env = ManipulationEnv(task, backend=backend, reward=reward, **kwargs)
    return FlatActionWrapper(env) if flat else env


def make_vec_env(task='a', num_envs=1, seed=None, vectorization='sync', **kwargs):
    """``num_envs`` envs as a gymnasium VectorEnv with SAME_STEP autoreset (the returned
    obs of a finished sub-env is the next episode's first; ``info['final_obs']`` and
    ``info['final_info']`` hold the last ones).

    The first ``reset()`` without a seed uses ``seed`` (sub-env i: seed + i).
    vectorization: ``'sync'`` (gymnasium SyncVectorEnv over :func:`make_env`, any
    backend; kwargs go to make_env) or ``'batched'`` (:class:`BatchedAbstractEnv`, numpy
    arrays, abstract backend only, same trajectories as 'sync' for the same seed).
    """
    if num_envs < 1:
        raise ValueError(f'num_envs must be >= 1, got {num_envs}')
    if vectorization == 'batched':
        if kwargs.pop('backend', 'abstract') != 'abstract':
            raise ValueError("vectorization='batched' supports only backend='abstract'")
        return SeededVectorEnv(BatchedAbstractEnv(task, num_envs, **kwargs), seed)
    if vectorization != 'sync':
        raise ValueError(f"vectorization must be 'sync' or 'batched', got {vectorization!r}")
    return sync_vec_env([lambda: make_env(task, **kwargs) for _ in range(num_envs)], seed)


__all__ = ['BatchedAbstractEnv', 'ENV_ID', 'FlatActionWrapper', 'make_env', 'make_vec_env',
           'ManipulationEnv', 'observation_space', 'PHYSICS_ENV_ID', 'SeededVectorEnv']
