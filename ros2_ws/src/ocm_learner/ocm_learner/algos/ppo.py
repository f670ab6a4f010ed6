"""Clipped PPO (Schulman et al. 2017) over any masked categorical actor.

One update on a rollout of T = num_envs * num_steps samples (the body of Algorithm 1 of
Liu et al. 2020, section IV):

1. advantages A_t = G_t - V(s_t) (eq. 11; or GAE as a refinement), done by the buffer;
2. pi_old <- pi_theta: the rollout's stored log-probs are Actor_old;
3. M = `update_epochs` actor epochs maximising the clipped surrogate (eq. 13-14),
   r_t = pi_theta(a_t | s_t) / pi_old(a_t | s_t) with the actor's log-prob of the
   stored action;
4. critic steps minimising (G_t - V(s_t))^2 (eq. 10) with their own optimiser.

`PPO` is every on-policy PPO learner of the package; they differ only in their networks
and in two explicit options of the update:

- ``critic_schedule``: 'separate' (Algorithm 1: B = `critic_epochs` critic epochs in a
  loop of their own after the actor's epochs) or 'interleaved' (each actor minibatch step
  is followed by a critic step on the same minibatch, for `update_epochs` epochs);
- ``value_norm``: the critic learns (G - mean) / std of a running mean / std of the
  return targets (its `normaliser`); the values it gives the buffer stay in return units.

The actor decides the action space: the PPO baseline uses `FlatActor` over all S * N
(skill, object) pairs; manipulation-set PPO (`mappo.MAPPO`) is this class with the
two-head `FactoredActor`; object-centric PPO (`ocppo.ObjectCentricPPO`) is this class
with the token networks, the 'interleaved' schedule and value normalisation.
"""

import numpy as np
import torch
from torch import nn

from .networks import Actor, Critic

#: Values of `PPO`'s ``critic_schedule`` (see the module docstring).
CRITIC_SCHEDULES = ('separate', 'interleaved')


def explained_variance(y_pred: torch.Tensor, y_true: torch.Tensor) -> float:
    """1 - Var[y - y_pred] / Var[y] (nan when Var[y] = 0)."""
    var_y = torch.var(y_true)
    if var_y == 0:
        return float('nan')
    return float(1 - torch.var(y_true - y_pred) / var_y)


def _minibatches(n: int, size: int):
    """Index tensors (<= size,) of one epoch: a fresh permutation of range(n) in chunks.

    An odd rollout (ocppo's hindsight makes sizes vary) ends in a 1-sample chunk: one more
    actor step, on an unnormalised advantage. Near-equal chunks instead were measured
    and not kept: ocppo on task b then needed 12 episodes instead of 9 (seeds 100-124;
    docs/learners.md, "2026-12-25, evening").
    """
    perm = torch.randperm(n)
    for start in range(0, n, size):
        yield perm[start:start + size]


def _mean(values: list) -> float:
    """Mean of a list of floats (nan when empty)."""
    return float(np.mean(values)) if values else float('nan')


class PPO:
    """Clipped PPO over `actor`; holds Actor, Critic and their optimisers.

    Args:
        actor: any `networks.Actor` (a masked categorical policy over its action space),
            e.g. `FlatActor` over all (skill, object) pairs or the two-head `FactoredActor`.
        config: PPOConfig / MAPPOConfig / OCPPOConfig (the optimisers are built from it;
            the 'separate' schedule also reads `critic_epochs`).
        critic: V(s): (B, D) -> (B,) in return units; None builds the MLP `networks.Critic`
            from `config.hidden_sizes` / `config.activation`.
        critic_schedule: 'separate' or 'interleaved' (module docstring). Either way
            `target_kl` stops only the actor's remaining epochs; the critic does all of its.
        value_norm: fit the critic's own head output, `critic.normalised(obs)`, to returns
            normalised by `critic.normaliser` (updated with each rollout's returns first);
            the critic must normalise likewise (`critic.value_norm`).
    """

    def __init__(self, actor: Actor, config, critic: nn.Module | None = None, *,
                 critic_schedule: str = 'separate', value_norm: bool = False):
        if critic_schedule not in CRITIC_SCHEDULES:
            raise ValueError(f'critic_schedule must be one of {CRITIC_SCHEDULES}, '
                             f'got {critic_schedule!r}')
        self.config = config
        self.actor = actor
        self.obs_dim = actor.obs_dim
        if critic is None:
            critic = Critic(self.obs_dim, tuple(config.hidden_sizes), config.activation)
        if bool(value_norm) != bool(getattr(critic, 'value_norm', False)):
            raise ValueError(f'value_norm={value_norm} but the critic has value_norm='
                             f"{getattr(critic, 'value_norm', False)}")
        self.critic = critic
        self.critic_schedule = critic_schedule
        self.value_norm = bool(value_norm)
        critic_lr = config.critic_learning_rate or config.learning_rate
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), config.learning_rate, eps=1e-5)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), critic_lr, eps=1e-5)
        self.base_lrs = (config.learning_rate, critic_lr)

    # -- shapes -----------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        """Columns of a stored action (the actor's): 2 (skill, object) or 1 (an index)."""
        return self.actor.action_dim

    @property
    def mask_shape(self) -> tuple:
        """Shape of one action mask (the actor's): (S * N,) flat or (S, N)."""
        return self.actor.mask_shape

    def env_actions(self, actions: torch.Tensor) -> np.ndarray:
        """Stored actions (E, action_dim) -> what the env's step takes ((E, 2) or (E,))."""
        return self.actor.env_actions(actions)

    # -- acting -----------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: torch.Tensor, mask: torch.Tensor | None = None, deterministic=False):
        """(E, D) -> actions (E, action_dim), log-probs (E,), values (E,) (return units)."""
        actions, logp = self.actor.act(obs, mask, deterministic)
        return actions, logp, self.critic(obs)

    @torch.no_grad()
    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s): (E, D) -> (E,) (return units)."""
        return self.critic(obs)

    def set_lr_fraction(self, frac: float) -> None:
        """Scale both step sizes to `frac` of their base (linear annealing)."""
        for opt, lr in zip((self.actor_opt, self.critic_opt), self.base_lrs):
            for group in opt.param_groups:
                group['lr'] = lr * frac

    # -- learning ---------------------------------------------------------------------------
    def update(self, buffer) -> dict:
        """Actor epochs and critic steps on `buffer` (advantages already computed), in the
        order of `critic_schedule`.

        Returns the update's statistics (losses, entropy, approx_kl, clipfrac, ...).
        """
        return self.update_data(buffer.flat())

    def update_data(self, data: dict) -> dict:
        """`update` on flat rollout data (`RolloutBuffer.flat`'s keys, (M, ...) each)."""
        cfg = self.config
        n = data['obs'].shape[0]
        mb_size = max(1, n // max(1, cfg.num_minibatches))
        masks = data.get('masks') if cfg.mask_actions else None
        targets, old_values = self._critic_targets(data)
        interleaved = self.critic_schedule == 'interleaved'
        pg_losses, v_losses, entropies, kls, clipfracs = [], [], [], [], []
        actor_on = True
        for _ in range(cfg.update_epochs):
            epoch_kls = []
            for idx in _minibatches(n, mb_size):
                if actor_on:
                    pg_loss, entropy, kl, clipfrac = self._actor_step(data, idx, masks)
                    pg_losses.append(pg_loss)
                    entropies.append(entropy)
                    epoch_kls.append(kl)
                    clipfracs.append(clipfrac)
                if interleaved:
                    v_losses.append(self._critic_step(data['obs'][idx], targets[idx],
                                                      old_values[idx]))
            kls += epoch_kls
            if (cfg.target_kl is not None and epoch_kls
                    and np.mean(epoch_kls) > cfg.target_kl):
                # The policy moved too far from Actor_old: no more actor steps this update.
                actor_on = False
                if not interleaved:
                    break
        if not interleaved:
            for _ in range(cfg.critic_epochs):
                for idx in _minibatches(n, mb_size):
                    v_losses.append(self._critic_step(data['obs'][idx], targets[idx],
                                                      old_values[idx]))
        with torch.no_grad():
            ev = explained_variance(data['values'], data['returns'])
        return {
            'policy_loss': _mean(pg_losses),
            'value_loss': _mean(v_losses),
            'entropy': _mean(entropies),
            'approx_kl': _mean(kls),
            'clipfrac': _mean(clipfracs),
            'explained_variance': ev,
            'learning_rate': float(self.actor_opt.param_groups[0]['lr']),
        }

    def _critic_targets(self, data: dict) -> tuple:
        """(targets (T,), rollout values (T,)) in the units of the critic's head: returns
        and values as they are, or normalised after updating the running statistics."""
        returns, values = data['returns'], data['values']
        if not self.value_norm:
            return returns, values
        normaliser = self.critic.normaliser
        normaliser.update(returns)
        return normaliser.normalise(returns), normaliser.normalise(values)

    def _actor_step(self, data: dict, idx: torch.Tensor, masks) -> tuple:
        """One clipped-surrogate step on minibatch `idx` (B,); masks (T, *mask_shape) or
        None. Returns floats (policy loss, mean entropy, approx_kl, clipfrac)."""
        cfg = self.config
        logp, ent = self.actor.evaluate(
            data['obs'][idx], data['actions'][idx], None if masks is None else masks[idx])
        log_ratio = logp - data['logprobs'][idx]
        ratio = log_ratio.exp()
        adv = data['advantages'][idx]
        if cfg.norm_adv and len(idx) > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        # Clipped surrogate (eq. 13), written as a loss to minimise.
        clipped = ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)
        pg_loss = torch.max(-adv * ratio, -adv * clipped).mean()
        loss = pg_loss - cfg.ent_coef * ent.mean()
        self.actor_opt.zero_grad()
        loss.backward()
        if cfg.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.max_grad_norm)
        self.actor_opt.step()
        with torch.no_grad():
            # k3 estimator of KL(old || new), as in CleanRL.
            approx_kl = float(((ratio - 1) - log_ratio).mean())
            clipfrac = float(((ratio - 1).abs() > cfg.clip_coef).float().mean())
        return float(pg_loss.detach()), float(ent.detach().mean()), approx_kl, clipfrac

    def _critic_step(self, obs: torch.Tensor, target: torch.Tensor,
                     old_value: torch.Tensor) -> float:
        """One critic step: obs (B, D), target and rollout value (B,) in the head's units
        (`_critic_targets`). Returns the value loss 0.5 * mean (V - G)^2 (float)."""
        cfg = self.config
        v = self.critic.normalised(obs) if self.value_norm else self.critic(obs)
        v_loss = (v - target) ** 2
        if cfg.clip_vloss:
            v_clip = old_value + (v - old_value).clamp(-cfg.clip_coef, cfg.clip_coef)
            v_loss = torch.max(v_loss, (v_clip - target) ** 2)
        v_loss = 0.5 * v_loss.mean()
        self.critic_opt.zero_grad()
        (cfg.vf_coef * v_loss).backward()
        if cfg.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
        self.critic_opt.step()
        return float(v_loss.detach())

    # -- persistence ------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Model and optimiser states (tensors and plain types only)."""
        return {
            'actor': self.actor.state_dict(), 'critic': self.critic.state_dict(),
            'actor_opt': self.actor_opt.state_dict(), 'critic_opt': self.critic_opt.state_dict(),
        }

    def load_state_dict(self, state: dict, optimizers: bool = True) -> None:
        """Inverse of `state_dict`; `optimizers=False` loads the networks only."""
        self.actor.load_state_dict(state['actor'])
        self.critic.load_state_dict(state['critic'])
        if optimizers:
            self.actor_opt.load_state_dict(state['actor_opt'])
            self.critic_opt.load_state_dict(state['critic_opt'])
