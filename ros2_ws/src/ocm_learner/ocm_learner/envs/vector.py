"""Vectorised environments: gymnasium SyncVectorEnv (SAME_STEP autoreset) and a seed
wrapper so that ``make_vec_env(..., seed=s)`` is reproducible from the first reset."""

import gymnasium as gym
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorWrapper
import numpy as np


class SeededVectorEnv(VectorWrapper):
    """The first ``reset()`` without a seed uses ``seed`` (sub-env i gets seed + i, the
    gymnasium convention); later resets without a seed continue the generators. With
    ``seed=None`` it only adds :meth:`action_masks` (sb3-contrib style)."""

    def __init__(self, env, seed):
        super().__init__(env)
        self.seed = seed
        self._seeded = False

    def reset(self, *, seed=None, options=None):
        if seed is None and not self._seeded:
            seed = self.seed
        self._seeded = True
        return self.env.reset(seed=seed, options=options)

    def call(self, name, *args, **kwargs):
        return self.env.call(name, *args, **kwargs)

    def state_arrays(self) -> dict:
        """The sub-envs' raw states (``algos.hindsight.STATE_KEYS``, leading axis = sub-env):
        the batched env's own, or those of each `ManipulationEnv` stacked."""
        own = getattr(self.env.unwrapped, 'state_arrays', None)
        if own is not None:
            return own()
        per_env = self.env.call('state_arrays')
        return {k: np.stack([np.asarray(s[k]) for s in per_env]) for k in per_env[0]}

    @property
    def env_identity(self) -> tuple:
        """(task, reward kind) of the sub-envs (all alike): what hindsight renames."""
        own = getattr(self.env.unwrapped, 'env_identity', None)
        if own is not None:
            return own
        return self.env.get_attr('task')[0], self.env.get_attr('reward_kind')[0]

    def action_masks(self):
        """bool (num_envs, 4, N) masks of the sub-envs ((num_envs, 4 N) for flat envs)."""
        if hasattr(self.env, 'action_masks'):
            return self.env.action_masks()
        return np.stack(self.env.call('action_mask'))


def sync_vec_env(env_fns, seed=None) -> gym.vector.VectorEnv:
    """SyncVectorEnv with SAME_STEP autoreset: when a sub-env ends, the returned obs is
    already the next episode's first one and ``info['final_obs'][i]`` /
    ``info['final_info']`` hold the last ones."""
    return SeededVectorEnv(SyncVectorEnv(env_fns, autoreset_mode=AutoresetMode.SAME_STEP),
                           seed)
