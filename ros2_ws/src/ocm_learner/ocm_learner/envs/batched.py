"""A numpy-batched abstract environment: B episodes stepped by array operations.

Same model as ``ManipulationEnv(task, backend='abstract')``: ``markov.transition`` and
``markov.step_result`` are a batch of one of the functions this env calls on all B
episodes at once (``transition_outcomes``, ``apply_transitions``, ``step_terms``), so
the rules are written once. It is a gymnasium ``VectorEnv`` with SAME_STEP
autoreset, and sub-env i owns its own generator seeded with ``seed + i``, so with the same
seed and actions it reproduces ``make_vec_env(..., vectorization='sync')`` exactly
(tests/learner/test_abstract_env.py checks it).
"""

import gymnasium as gym
from gymnasium import spaces
from gymnasium.utils import seeding
import numpy as np

from ocm_core.markov import (
    apply_transitions,
    mask_from_table,
    objects_in_workspace_mask,
    Outcome,
    precondition_table,
    reward_terms,
    SKILLS,
    step_terms,
    transition_outcomes,
    unflatten_actions,
)
from ocm_core.reward import make_reward_fn
from ocm_core.scene import observations
from ocm_core.task import load_task
from ocm_core.tokens import task_token_observations, task_types

from .manipulation_env import make_observation_space, OBSERVATIONS

#: Array attributes that make up the state of the batched env (besides the generators).
_STATE_ARRAYS = ('pos', 'quat', 'ee', 'eeq', 'closed', 'held', 'steps', 'target')


class BatchedAbstractEnv(gym.vector.VectorEnv):
    """B abstract envs in arrays. ``flat=True`` takes Discrete(4 N) actions.

    observations (B, 7 N + 8) float32 (``observation='tokens'``: (B, N * TOKEN_DIM +
    GLOBAL_DIM), ``ocm_core.tokens``); actions (B, 2) (skill, object) or (B,) flat;
    infos: the ``markov.step_result`` keys as arrays (+ ``_key`` masks), ``action_mask``
    (B, 4, N) (flat: (B, 4 N)), and on autoreset ``final_obs`` / ``final_info``.

    ``autoreset=False`` (evaluation over a fixed set of episodes): an ended sub-env is not
    reset. It stays in its end state, ``final_obs`` / ``final_info`` are reported as with
    autoreset, and what further steps of it give means nothing: the caller ignores them.
    No generator is drawn from after ``reset``.
    """

    metadata = {'autoreset_mode': gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, task='a', num_envs=1, reward='ocm', flat=False, max_steps=None,
                 observation='paper', autoreset=True):
        task = load_task(task)
        if max_steps is not None:
            from dataclasses import replace
            task = replace(task, max_steps=int(max_steps))
        if reward not in ('ocm', 'linear'):
            raise ValueError(f"reward must be 'ocm' or 'linear', got {reward!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f'observation must be one of {OBSERVATIONS}, got {observation!r}')
        self.task = task
        self.observation_kind = observation
        self.types = task_types(task)
        self.reward_kind = reward
        self.flat = bool(flat)
        self.autoreset = bool(autoreset)
        self.num_envs = int(num_envs)
        n = self.n_objects = task.n_objects
        self.single_observation_space = make_observation_space(n, observation)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, self.num_envs)
        if self.flat:
            self.single_action_space = spaces.Discrete(len(SKILLS) * n)
        else:
            self.single_action_space = spaces.MultiDiscrete([len(SKILLS), n])
        self.action_space = gym.vector.utils.batch_space(self.single_action_space,
                                                         self.num_envs)
        self.sizes = task.sizes
        self.holes = task.hole_sides
        self.members = task.member_indices
        self._reward = make_reward_fn(reward, task, np.zeros((len(self.members), 7)))
        b = self.num_envs
        self.pos = np.zeros((b, n, 3))
        self.quat = np.zeros((b, n, 4))
        self.ee = np.zeros((b, 3))
        self.eeq = np.zeros((b, 4))
        self.closed = np.zeros(b, dtype=bool)
        self.held = np.full(b, -1, dtype=np.int64)
        self.steps = np.zeros(b, dtype=np.int64)
        self.target = np.zeros((b, len(self.members), 7))
        self.rngs = [seeding.np_random(None)[0] for _ in range(b)]

    # -- episodes -------------------------------------------------------------------------
    def _reset_one(self, i):
        scene = self.task.sample_initial_scene(self.rngs[i])
        self.pos[i] = scene.positions
        self.quat[i] = scene.quaternions
        self.ee[i] = scene.ee_position
        self.eeq[i] = scene.ee_quaternion
        self.closed[i] = scene.gripper_closed
        self.held[i] = -1 if scene.held is None else scene.held
        self.steps[i] = 0
        self.target[i] = self.task.instantiate_target(scene).poses

    def reset(self, *, seed=None, options=None):
        """Seeds sub-env i with ``seed + i`` (an int) or ``seed[i]`` (a list)."""
        if seed is not None:
            seeds = ([seed + i for i in range(self.num_envs)] if isinstance(seed, int)
                     else list(seed))
            self.rngs = [seeding.np_random(s)[0] for s in seeds]
        for i in range(self.num_envs):
            self._reset_one(i)
        mask = self._mask()
        info = {'action_mask': self._shape_mask(mask), 'success': np.zeros(self.num_envs, bool),
                'is_success': np.zeros(self.num_envs, bool)}
        for k in list(info):
            info[f'_{k}'] = np.ones(self.num_envs, dtype=bool)
        return self._obs(), info

    # -- model ----------------------------------------------------------------------------
    def _obs(self):
        """(B, 7 N + 8) float32: scene.observations, the one encoding; or the tokens of
        ocm_core.tokens (the one object-centric encoding)."""
        if self.observation_kind == 'tokens':
            return task_token_observations(self.task, self.pos, self.quat, self.ee, self.eeq,
                                           self.closed, self.held, self.target)
        return observations(self.pos, self.quat, self.ee, self.eeq, self.closed)

    def _table(self):
        """(B, 4, N) precondition outcomes: markov.precondition_table, the one rule."""
        return precondition_table(self.pos, self.sizes, self.holes, self.held, self.closed)

    def _mask(self, table=None):
        """(B, 4, N) bool, as markov.action_mask."""
        return mask_from_table(self._table() if table is None else table, self.holes)

    def _shape_mask(self, mask):
        return mask.reshape(self.num_envs, -1) if self.flat else mask

    def action_masks(self):
        return self._shape_mask(self._mask())

    def episode_state_key(self, i: int) -> bytes:
        """The bytes of all that decides sub-env i's future (its state arrays but the
        step count): equal keys, equal futures under the same actions. Steps are
        deterministic here; the generators only sample new episodes."""
        return b''.join(np.ascontiguousarray(getattr(self, k)[i]).tobytes()
                        for k in _STATE_ARRAYS if k != 'steps')

    def close(self, **kwargs):
        """Nothing to release (arrays only). Overrides VectorEnv.close, whose ``closed``
        flag this env's gripper array (``self.closed``) shadows."""

    # -- state ----------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Everything needed to resume exactly, as plain python (lists, ints, floats, str,
        dicts): the arrays and each sub-env's generator state."""
        from .manipulation_env import json_state

        arrays = {k: getattr(self, k).tolist() for k in _STATE_ARRAYS}
        return {'task': self.task.name, 'reward': self.reward_kind, **arrays,
                'rngs': [json_state(r.bit_generator.state) for r in self.rngs]}

    @property
    def env_identity(self) -> tuple:
        """(task, reward kind): what hindsight renames and rewards."""
        return self.task, self.reward_kind

    def state_arrays(self) -> dict:
        """Copies of the raw state arrays (``algos.hindsight.STATE_KEYS``: positions,
        quaternions, EE pose, gripper, held, target; leading axis = sub-env)."""
        return {'pos': self.pos.copy(), 'quat': self.quat.copy(), 'ee': self.ee.copy(),
                'eeq': self.eeq.copy(), 'closed': self.closed.copy(),
                'held': self.held.copy(), 'target': self.target.copy()}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state` output (same task, reward and num_envs)."""
        if state['task'] != self.task.name or state['reward'] != self.reward_kind:
            raise ValueError(f'state of {state["task"]}/{state["reward"]} does not fit this '
                             f'env ({self.task.name}/{self.reward_kind})')
        for k in _STATE_ARRAYS:
            value = np.asarray(state[k], dtype=getattr(self, k).dtype)
            if value.shape != getattr(self, k).shape:
                raise ValueError(f'state {k} of shape {value.shape} does not fit '
                                 f'{getattr(self, k).shape}')
            setattr(self, k, value)
        rngs = []
        for rng_state in state['rngs']:
            bitgen = getattr(np.random, rng_state['bit_generator'])()
            bitgen.state = rng_state
            rngs.append(np.random.Generator(bitgen))
        self.rngs = rngs

    # -- stepping -------------------------------------------------------------------------
    def step(self, actions):
        a = np.asarray(actions, dtype=np.int64)
        if self.flat:
            skill, obj = unflatten_actions(a.reshape(self.num_envs), self.n_objects)
        else:
            a = a.reshape(self.num_envs, 2)
            skill, obj = a[:, 0], a[:, 1]
        outcome = transition_outcomes(self._table(), self.holes, skill, obj)
        apply_transitions(self.pos, self.ee, self.eeq, self.closed, self.held, skill, obj,
                          outcome == Outcome.SUCCESS, self.sizes, self.holes)
        self.steps += 1

        b = self.num_envs
        self._reward.target = self.target
        terms = reward_terms(self.task, self._reward, self.pos, self.quat, self.ee, self.eeq,
                             self.held, self.closed)
        success = terms.matched.astype(bool)
        left = ~objects_in_workspace_mask(self.pos)
        penalty, terminated, truncated = step_terms(self.task, terms.reward, success,
                                                    outcome, left, self.steps)
        reward = terms.reward + penalty
        obs = self._obs()
        step_info = {'outcome': outcome, 'success': success, 'is_success': success.copy(),
                     'left_workspace': left, 'base_reward': terms.reward, 'penalty': penalty,
                     'ocm_distances': terms.distances, 'ocm_correlations': terms.correlations,
                     'step': self.steps.copy()}
        done = terminated | truncated
        infos = {}
        if done.any():
            final_obs = np.full(b, None, dtype=object)
            final_info = {}
            for i in np.flatnonzero(done):
                final_obs[i] = obs[i].copy()
            for k, v in step_info.items():
                final_info[k] = np.where(done.reshape(-1, *([1] * (v.ndim - 1))), v,
                                         np.zeros_like(v))
                final_info[f'_{k}'] = done.copy()
            infos['final_obs'] = final_obs
            infos['_final_obs'] = done.copy()
            infos['final_info'] = final_info
            infos['_final_info'] = done.copy()
            mask = self._shape_mask(self._mask())
            final_info['action_mask'] = np.where(
                done.reshape(-1, *([1] * (mask.ndim - 1))), mask, False)
            final_info['_action_mask'] = done.copy()
            if self.autoreset:
                for i in np.flatnonzero(done):
                    self._reset_one(i)
                obs = self._obs()
        keep = ~done
        for k, v in step_info.items():
            infos[k] = np.where(keep.reshape(-1, *([1] * (v.ndim - 1))), v, np.zeros_like(v))
            infos[f'_{k}'] = keep.copy()
        for k in ('success', 'is_success'):
            infos[f'_{k}'] = np.ones(b, dtype=bool)
        infos['action_mask'] = self._shape_mask(self._mask())
        infos['_action_mask'] = np.ones(b, dtype=bool)
        return obs, reward.astype(np.float64), terminated, truncated, infos
