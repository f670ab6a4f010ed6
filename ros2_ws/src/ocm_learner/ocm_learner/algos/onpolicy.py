"""Rollout / update loop shared by MAPPO and PPO, with exact-resume state.

The loop is written against a gymnasium VectorEnv in SAME_STEP autoreset mode: when a
sub-env finishes, the returned observation is already the next episode's first one and
the finished episode's last observation / info are in info['final_obs'] /
info['final_info']. Episode statistics are tracked here (no wrappers), so the whole
loop state is: learner + optimiser states, the RNGs, the sub-env states, the current
observation / mask and the per-env running episode sums.

Lost steps: a sub-env whose step could not be carried out (its skill server or reward
node died mid-step) returns ``truncated=True`` with ``info[STEP_LOST_KEY]`` (the reason)
and the observation it started from. That step is not a transition and is not stored:
the episode ends as truncated after its last real step, which is bootstrapped with
V(observation the lost step started from), and the rollout slot is filled by the next
episode's first step. The episode gets its metrics row when it had at least one real step.
"""

import time
import warnings

import numpy as np
import torch

from .buffer import RolloutBuffer

#: Info key of a step that was not carried out (value: the reason, a str); see module doc.
STEP_LOST_KEY = 'step_lost'


def sub_env_states(vec) -> list:
    """Per-sub-env `get_state()` of a vector env (plain python); the batched env's own
    `get_state()` as a list of one."""
    if not hasattr(vec.unwrapped, 'envs') and hasattr(vec.unwrapped, 'get_state'):
        return [vec.unwrapped.get_state()]
    return [env.unwrapped.get_state() for env in vec.unwrapped.envs]


def set_sub_env_states(vec, states: list) -> None:
    """Inverse of `sub_env_states`."""
    if not hasattr(vec.unwrapped, 'envs') and hasattr(vec.unwrapped, 'set_state'):
        vec.unwrapped.set_state(states[0])
        return
    for env, state in zip(vec.unwrapped.envs, states):
        env.unwrapped.set_state(state)


def final_field(info: dict, key: str, i: int, default=False):
    """Value of `key` in the final info of sub-env i (SAME_STEP autoreset)."""
    final = info.get('final_info')
    if isinstance(final, dict) and key in final:
        return final[key][i]
    if isinstance(final, (list, tuple)) and final[i] is not None:  # older gymnasium
        return final[i].get(key, default)
    value = info.get(key)
    return default if value is None else value[i]


class OnPolicyRunner:
    """Collect `num_steps` x `num_envs` steps, update the learner, log, repeat.

    Args:
        learner: MAPPO or PPO. vec: the vector env. logger: RunLogger.
        on_episode: callback(row) after each logged episode (progress bar).
    """

    def __init__(self, learner, vec, config, logger, seed: int, budget_episodes: int,
                 budget_steps: int | None = None, on_episode=None):
        self.learner, self.vec, self.cfg, self.logger = learner, vec, config, logger
        self.seed = seed
        self.budget_episodes, self.budget_steps = budget_episodes, budget_steps
        self.on_episode = on_episode
        n_envs = config.num_envs
        self.buffer = RolloutBuffer(config.num_steps, n_envs, learner.obs_dim, learner.action_dim,
                                    learner.mask_shape if config.mask_actions else None)
        self.global_step = self.episodes = self.updates = 0
        self.elapsed = 0.0
        self.ep_reward = np.zeros(n_envs)
        self.ep_length = np.zeros(n_envs, np.int64)
        self.obs = self.mask = None
        # Raw env states of the rollout, for a learner that relabels them (hindsight):
        # only from an env that gives them (`state_arrays` of `make_vec_env`'s envs, batched
        # or sync over any backend).
        source = getattr(vec, 'state_arrays', None)
        self._state_source = None
        if getattr(learner, 'wants_env_states', False):
            if source is None or not hasattr(vec, 'env_identity'):
                warnings.warn('hindsight relabelling needs the raw states of the env '
                              "(`state_arrays`, as make_vec_env's envs have); this run "
                              'trains without it', RuntimeWarning, stacklevel=2)
            else:
                self._state_source = source
                learner.bind_env(*vec.env_identity)

    # -- state ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """New episodes in every sub-env, the vector env reset with ``seed`` (default: the
        run's seed)."""
        obs, info = self.vec.reset(seed=self.seed if seed is None else seed)
        self.obs = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
        self.mask = self._mask(info)

    def _mask(self, info) -> torch.Tensor:
        n_envs = self.cfg.num_envs
        m = info.get('action_mask')
        if m is None:
            return torch.ones(n_envs, *self.learner.mask_shape, dtype=torch.bool)
        return torch.as_tensor(np.asarray(m, bool).reshape(n_envs, *self.learner.mask_shape))

    def state_dict(self) -> dict:
        return {
            'global_step': self.global_step, 'episodes': self.episodes,
            'updates': self.updates, 'elapsed': self.elapsed + self._since(),
            'ep_reward': self.ep_reward.tolist(), 'ep_length': self.ep_length.tolist(),
            'obs': self.obs.clone(), 'mask': self.mask.clone(),
            'env_states': self._env_states(),
        }

    def _env_states(self):
        """The sub-envs' states, or None when their world cannot be saved (physics: the
        simulator holds more than the scene); a resume then starts new episodes."""
        try:
            return sub_env_states(self.vec)
        except NotImplementedError:
            return None

    def load_state_dict(self, state: dict) -> None:
        self.global_step, self.episodes = state['global_step'], state['episodes']
        self.updates, self.elapsed = state['updates'], state['elapsed']
        self.ep_reward = np.asarray(state['ep_reward'], np.float64)
        self.ep_length = np.asarray(state['ep_length'], np.int64)
        if state['env_states'] is None:
            # The episodes under way could not be saved: start new ones, from scenes the
            # run has not begun with (seed + episodes so far). Their steps so far stay in
            # global_step; no metrics row was written for them.
            warnings.warn('the env state was not saved with the checkpoint (a physics '
                          'backend): training resumes with new episodes', RuntimeWarning,
                          stacklevel=2)
            self.ep_reward[:] = 0.0
            self.ep_length[:] = 0
            self.reset(seed=self.seed + self.episodes)
            return
        self.obs, self.mask = state['obs'].clone(), state['mask'].clone()
        self.vec.reset(seed=self.seed)  # builds the sub-envs' internals, then overwrite
        set_sub_env_states(self.vec, state['env_states'])

    def _since(self) -> float:
        return time.perf_counter() - self._t0 if getattr(self, '_t0', None) else 0.0

    def wall_time(self) -> float:
        return self.elapsed + self._since()

    def finished(self) -> bool:
        if self.episodes >= self.budget_episodes:
            return True
        return self.budget_steps is not None and self.global_step >= self.budget_steps

    # -- loop -------------------------------------------------------------------------------
    def run(self, should_stop=lambda: False, on_update=None) -> str:
        """Train until the budget ('done') or until `should_stop()` at an update boundary
        ('interrupted'). `on_update(runner)` runs after every update (checkpointing)."""
        self._t0 = time.perf_counter()
        try:
            while not self.finished():
                if should_stop():
                    return 'interrupted'
                self._iteration()
                if on_update is not None:
                    on_update(self)
            return 'done'
        finally:
            self.elapsed += self._since()
            self._t0 = None

    def _iteration(self) -> None:
        cfg, learner, buf = self.cfg, self.learner, self.buffer
        t_start = time.perf_counter()
        steps_before = self.global_step
        if cfg.anneal_lr:
            learner.set_lr_fraction(max(0.0, 1.0 - self.episodes / self.budget_episodes))
        t = 0
        states = [] if self._state_source is not None else None
        while t < cfg.num_steps:
            if states is not None:
                states.append(self._state_source())
            mask = self.mask if cfg.mask_actions else None
            actions, logp, values = learner.act(self.obs, mask)
            obs, rew, term, trunc, info = self.vec.step(learner.env_actions(actions))
            term, trunc = np.asarray(term, bool), np.asarray(trunc, bool)
            lost = self._lost_steps(trunc, info)
            if lost.any():  # no transition: the slot t goes to the next real step
                if states is not None:
                    states.pop()
                self._end_lost_episodes(lost, t, info)
                self.obs = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
                self.mask = self._mask(info)
                continue
            rew = np.asarray(rew, np.float64)
            final_values = np.zeros(cfg.num_envs, np.float32)
            boot = trunc & ~term
            if boot.any():  # time limit: bootstrap with V(final obs), not with 0
                final_obs = np.stack([info['final_obs'][i] for i in np.flatnonzero(boot)])
                final_values[boot] = learner.value(
                    torch.as_tensor(final_obs, dtype=torch.float32)).numpy()
            buf.add(t, self.obs, actions, logp, values, rew, term, trunc, final_values, mask)
            self.global_step += cfg.num_envs
            self.ep_reward += rew
            self.ep_length += 1
            for i in np.flatnonzero(term | trunc):
                self._log_episode(i, info)
            self.obs = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
            self.mask = self._mask(info)
            t += 1
        buf.compute(learner.value(self.obs).numpy(), cfg.gamma, cfg.advantage, cfg.gae_lambda)
        if states is not None:
            states.append(self._state_source())
        buf.env_states = states
        stats = learner.update(buf)
        self.updates += 1
        dt = time.perf_counter() - t_start
        stats.update(update=self.updates, global_step=self.global_step, episodes=self.episodes,
                     steps_per_second=(self.global_step - steps_before) / max(dt, 1e-9),
                     wall_time=self.wall_time())
        self.logger.update(stats)

    def _lost_steps(self, trunc: np.ndarray, info: dict) -> np.ndarray:
        """bool (E,): the sub-envs whose step was lost (truncated with STEP_LOST_KEY)."""
        lost = np.zeros(self.cfg.num_envs, bool)
        for i in np.flatnonzero(trunc):
            lost[i] = bool(final_field(info, STEP_LOST_KEY, i, None))
        if lost.any() and not lost.all():
            raise RuntimeError('a lost step in some sub-envs only: the rollout slot would '
                               'hold real and missing transitions (lost steps need '
                               'num_envs = 1)')
        return lost

    def _end_lost_episodes(self, lost: np.ndarray, t: int, info: dict) -> None:
        """End the episodes whose step was lost as truncated after their last real step.

        Step t - 1 of the buffer (when the episode's last real step is in this rollout)
        becomes a truncation bootstrapped with V(the observation the lost step started
        from); a last real step at the end of the previous rollout was already
        bootstrapped with that very value (the rollout's last value).
        """
        buf = self.buffer
        for i in np.flatnonzero(lost):
            if self.ep_length[i] == 0:
                continue  # the episode had no real step: nothing to end, no row
            if t > 0:
                buf.truncated[t - 1, i] = True
                buf.final_values[t - 1, i] = float(self.learner.value(self.obs[i:i + 1])[0])
            self._log_episode(i, info)

    def _log_episode(self, i: int, info: dict) -> None:
        reward, length = float(self.ep_reward[i]), int(self.ep_length[i])
        self.ep_reward[i], self.ep_length[i] = 0.0, 0
        if self.episodes >= self.budget_episodes:
            return  # past the budget inside the last rollout: not part of the curve
        self.episodes += 1
        row = {
            'episode': self.episodes, 'global_step': self.global_step,
            'episode_reward': reward, 'episode_length': length,
            'success': bool(final_field(info, 'success', i)), 'wall_time': self.wall_time(),
        }
        self.logger.episode(row)
        if self.on_episode is not None:
            self.on_episode(row)
