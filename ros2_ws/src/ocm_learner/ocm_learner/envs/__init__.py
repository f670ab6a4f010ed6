"""Environments: the abstract env, the flat-action wrapper and the factories.

``make_env(task, reward='ocm', flat=False, backend='abstract'|'physics', **kwargs)``
``make_vec_env(task, num_envs, seed, **kwargs)`` (same keywords plus ``seed``).
The physics backend is imported lazily (``ocm_skills.physics_env``) so that this package
stays free of pybullet and ROS.
"""

from .abstract_env import AbstractManipulationEnv, observation_space
from .batched import BatchedAbstractEnv
from .vector import SeededVectorEnv, sync_vec_env
from .wrappers import FlatActionWrapper

BACKENDS = ('abstract', 'physics')


def make_env(task='a', reward='ocm', flat=False, backend='abstract', **kwargs):
    """One environment.

    task: Task or load_task name/path; reward: 'ocm' | 'linear'; flat: wrap in
    FlatActionWrapper (Discrete(4 N)); backend: 'abstract' (this package) or 'physics'
    (``ocm_skills.physics_env.PhysicsManipulationEnv(task, reward=..., **kwargs)``).
    """
    if backend == 'abstract':
        env = AbstractManipulationEnv(task, reward=reward, **kwargs)
    elif backend == 'physics':
        try:
            from ocm_skills.physics_env import PhysicsManipulationEnv
        except ImportError as exc:
            raise ImportError("backend='physics' needs ocm_skills (and pybullet) on the "
                              f'python path: {exc}') from exc
        env = PhysicsManipulationEnv(task, reward=reward, **kwargs)
    else:
        raise ValueError(f'unknown backend {backend!r}; choose from {list(BACKENDS)}')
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


__all__ = ['AbstractManipulationEnv', 'BatchedAbstractEnv', 'FlatActionWrapper',
           'SeededVectorEnv', 'make_env', 'make_vec_env', 'observation_space']
