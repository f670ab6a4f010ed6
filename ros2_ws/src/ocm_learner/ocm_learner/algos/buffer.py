"""On-policy rollout storage and the advantage / return computation.

`compute_advantages` is a pure function (numpy in, numpy out) so it can be checked against
a plain python reference loop. Time-major shapes: T = num_steps, E = num_envs.
"""

import numpy as np
import torch


def compute_advantages(rewards, values, terminated, truncated, final_values, last_value,
                       gamma: float, mode: str = 'paper_mc', gae_lambda: float = 0.95):
    """Advantages and return targets of one rollout.

    Args:
        rewards, values: (T, E) r_t and V(s_t).
        terminated, truncated: (T, E) bool, step t ended its episode by termination
            (no bootstrap) or by truncation / time limit (bootstrap with V(final obs)).
        final_values: (T, E) V(final observation of the episode) where `truncated`.
        last_value: (E,) V(s_T) of the observation after the rollout (bootstrap of the
            unfinished episodes).
        mode: 'paper_mc' -> G_t = sum_{t'>=t} gamma^{t'-t} r_t' (+ the bootstraps above),
            A_t = G_t - V(s_t) (eq. 11); 'gae' -> GAE(gamma, lambda), G_t = A_t + V(s_t).

    Returns:
        (advantages, returns), both (T, E) float32.
    """
    rewards = np.asarray(rewards, np.float64)
    values = np.asarray(values, np.float64)
    terminated = np.asarray(terminated, bool)
    truncated = np.asarray(truncated, bool) & ~terminated
    final_values = np.asarray(final_values, np.float64)
    num_steps = rewards.shape[0]
    if mode not in ('paper_mc', 'gae'):
        raise ValueError(f'unknown advantage mode {mode!r}')
    adv = np.zeros_like(rewards)
    returns = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[1:])  # G_{t+1} (paper_mc) or A_{t+1} (gae)
    for t in reversed(range(num_steps)):
        next_value = np.asarray(last_value, np.float64) if t == num_steps - 1 else values[t + 1]
        next_value = np.where(truncated[t], final_values[t], next_value)
        next_value = np.where(terminated[t], 0.0, next_value)
        carry = ~(terminated[t] | truncated[t])  # the episode goes on into step t + 1
        if mode == 'paper_mc':
            # G_t = r_t + gamma * (G_{t+1} inside the episode, else the bootstrap value).
            running = rewards[t] + gamma * np.where(carry & (t < num_steps - 1), running,
                                                    next_value)
            returns[t] = running
            adv[t] = running - values[t]
        else:
            delta = rewards[t] + gamma * next_value - values[t]
            running = delta + gamma * gae_lambda * carry * running
            adv[t] = running
            returns[t] = running + values[t]
    return adv.astype(np.float32), returns.astype(np.float32)


class RolloutBuffer:
    """Fixed-size (T, E) storage of one rollout; flattens to (T * E, ...) for updates."""

    def __init__(self, num_steps: int, num_envs: int, obs_dim: int, action_dim: int,
                 mask_shape: tuple | None = None):
        t, e = num_steps, num_envs
        self.num_steps, self.num_envs = t, e
        self.obs = torch.zeros(t, e, obs_dim)
        self.actions = torch.zeros(t, e, action_dim, dtype=torch.long)
        self.logprobs = torch.zeros(t, e)
        self.values = torch.zeros(t, e)
        self.rewards = np.zeros((t, e), np.float32)
        self.terminated = np.zeros((t, e), bool)
        self.truncated = np.zeros((t, e), bool)
        self.final_values = np.zeros((t, e), np.float32)
        self.masks = None if mask_shape is None else torch.ones(t, e, *mask_shape, dtype=bool)
        self.advantages = self.returns = None
        #: T + 1 raw env states (the runner fills it when the learner relabels; else None).
        self.env_states = None

    def add(self, t, obs, actions, logprobs, values, rewards, terminated, truncated,
            final_values, masks=None):
        """Store step t of all envs (tensors (E, ...), arrays (E,))."""
        self.obs[t] = obs
        self.actions[t] = actions
        self.logprobs[t] = logprobs
        self.values[t] = values
        self.rewards[t] = rewards
        self.terminated[t] = terminated
        self.truncated[t] = truncated
        self.final_values[t] = final_values
        if self.masks is not None and masks is not None:
            self.masks[t] = masks

    def compute(self, last_value, gamma, mode, gae_lambda):
        """Fill `advantages` and `returns` (t, e) tensors via `compute_advantages`."""
        adv, ret = compute_advantages(
            self.rewards, self.values.numpy(), self.terminated, self.truncated,
            self.final_values, np.asarray(last_value), gamma, mode, gae_lambda)
        self.advantages, self.returns = torch.from_numpy(adv), torch.from_numpy(ret)

    def flat(self) -> dict:
        """All fields flattened to (T * E, ...)."""
        n = self.num_steps * self.num_envs
        out = {
            'obs': self.obs.reshape(n, -1),
            'actions': self.actions.reshape(n, -1),
            'logprobs': self.logprobs.reshape(n),
            'values': self.values.reshape(n),
            'advantages': self.advantages.reshape(n),
            'returns': self.returns.reshape(n),
        }
        if self.masks is not None:
            out['masks'] = self.masks.reshape(n, *self.masks.shape[2:])
        return out
