"""Wrappers: one flat Discrete action over skill x object (PPO and A3C baselines)."""

import gymnasium as gym
from gymnasium import spaces
import numpy as np

from ocm_core.markov import flatten_actions, unflatten_actions


class FlatActionWrapper(gym.Wrapper):
    """Discrete(4 N) action, ``index = skill * N + object``.

    ``info['action_mask']`` is flattened to (4 N,) in the same order, and
    :meth:`action_masks` gives it for sb3-contrib's MaskablePPO. Works over any env with a
    MultiDiscrete([4, N]) action and an ``action_mask()`` method (abstract and physics).
    """

    def __init__(self, env):
        super().__init__(env)
        nvec = env.action_space.nvec
        self.n_skills, self.n_objects = int(nvec[0]), int(nvec[1])
        self.action_space = spaces.Discrete(self.n_skills * self.n_objects)

    def unflatten(self, action) -> np.ndarray:
        """(skill, object) int64 (2,) of a flat index (``markov.unflatten_actions``)."""
        return np.array(unflatten_actions(int(action), self.n_objects), dtype=np.int64)

    def flatten(self, skill: int, obj: int) -> int:
        """The flat index of (skill, object) (``markov.flatten_actions``)."""
        return int(flatten_actions(int(skill), int(obj), self.n_objects))

    def _flat_info(self, info):
        if 'action_mask' in info:
            info = dict(info)
            info['action_mask'] = np.asarray(info['action_mask']).reshape(-1)
        return info

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, self._flat_info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(self.unflatten(action))
        return obs, reward, terminated, truncated, self._flat_info(info)

    def action_masks(self) -> np.ndarray:
        """bool (4 N,) valid flat actions of the current state."""
        return np.asarray(self.env.unwrapped.action_mask()).reshape(-1)

    # Forwarded so that checkpointing and masking work through the wrapper.
    def action_mask(self) -> np.ndarray:
        return self.action_masks()

    def get_state(self) -> dict:
        return self.env.unwrapped.get_state()

    def set_state(self, state: dict) -> None:
        self.env.unwrapped.set_state(state)
