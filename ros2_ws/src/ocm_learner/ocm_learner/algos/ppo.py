"""Clipped PPO (Schulman et al. 2017) over any masked categorical actor.

One update on a rollout of T = num_envs * num_steps samples (the body of Algorithm 1 of
Liu et al. 2020, section IV):

1. advantages A_t = G_t - V(s_t) (eq. 11; or GAE as a refinement), done by the buffer;
2. pi_old <- pi_theta: the rollout's stored log-probs are Actor_old;
3. M = `update_epochs` actor epochs maximising the clipped surrogate (eq. 13-14),
   r_t = pi_theta(a_t | s_t) / pi_old(a_t | s_t) with the actor's log-prob of the
   stored action;
4. B = `critic_epochs` critic epochs minimising (G_t - V(s_t))^2 (eq. 10) in a separate
   loop with its own optimiser.

The actor decides the action space: the PPO baseline uses `FlatActor` over all S * N
(skill, object) pairs; manipulation-set PPO (`mappo.MAPPO`) is this class with the
two-head `FactoredActor`.
"""

import numpy as np
import torch
from torch import nn

from .networks import Actor, Critic


def explained_variance(y_pred: torch.Tensor, y_true: torch.Tensor) -> float:
    """1 - Var[y - y_pred] / Var[y] (nan when Var[y] = 0)."""
    var_y = torch.var(y_true)
    if var_y == 0:
        return float('nan')
    return float(1 - torch.var(y_true - y_pred) / var_y)


class PPO:
    """Clipped PPO over `actor`; holds Actor, Critic and their optimisers.

    Args:
        actor: any `networks.Actor` (a masked categorical policy over its action space),
            e.g. `FlatActor` over all (skill, object) pairs or the two-head `FactoredActor`.
        config: PPOConfig / MAPPOConfig (the critic and optimisers are built from it).
    """

    def __init__(self, actor: Actor, config):
        self.config = config
        self.actor = actor
        self.obs_dim = actor.obs_dim
        hidden, act = tuple(config.hidden_sizes), config.activation
        self.critic = Critic(self.obs_dim, hidden, act)
        critic_lr = config.critic_learning_rate or config.learning_rate
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), config.learning_rate, eps=1e-5)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), critic_lr, eps=1e-5)
        self.base_lrs = (config.learning_rate, critic_lr)

    # -- shapes -----------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        """Columns of a stored action (the actor's): 2 (skill, object) or 1 (flat index)."""
        return self.actor.action_dim

    @property
    def mask_shape(self) -> tuple:
        """Shape of one action mask (the actor's): (S * N,) flat or (S, N) factored."""
        return self.actor.mask_shape

    def env_actions(self, actions: torch.Tensor) -> np.ndarray:
        """Stored actions (E, action_dim) -> what the env's step takes ((E, 2) or (E,))."""
        return self.actor.env_actions(actions)

    # -- acting -----------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: torch.Tensor, mask: torch.Tensor | None = None, deterministic=False):
        """(E, D) -> actions (E, action_dim), log-probs (E,), values (E,)."""
        actions, logp = self.actor.act(obs, mask, deterministic)
        return actions, logp, self.critic(obs)

    @torch.no_grad()
    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s): (E, D) -> (E,)."""
        return self.critic(obs)

    def set_lr_fraction(self, frac: float) -> None:
        """Scale both step sizes to `frac` of their base (linear annealing)."""
        for opt, lr in zip((self.actor_opt, self.critic_opt), self.base_lrs):
            for group in opt.param_groups:
                group['lr'] = lr * frac

    # -- learning ---------------------------------------------------------------------------
    def update(self, buffer) -> dict:
        """M actor epochs then B critic epochs on `buffer` (advantages already computed).

        Returns the update's statistics (losses, entropy, approx_kl, clipfrac, ...).
        """
        cfg = self.config
        data = buffer.flat()
        n = data['obs'].shape[0]
        mb_size = max(1, n // max(1, cfg.num_minibatches))
        masks = data.get('masks') if cfg.mask_actions else None
        pg_losses, entropies, kls, clipfracs = [], [], [], []
        for _ in range(cfg.update_epochs):
            epoch_start = len(kls)
            perm = torch.randperm(n)
            for start in range(0, n, mb_size):
                idx = perm[start:start + mb_size]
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
                    kls.append(float(((ratio - 1) - log_ratio).mean()))
                    clipfracs.append(float(((ratio - 1).abs() > cfg.clip_coef).float().mean()))
                pg_losses.append(float(pg_loss.detach()))
                entropies.append(float(ent.detach().mean()))

            if cfg.target_kl is not None and np.mean(kls[epoch_start:]) > cfg.target_kl:
                break  # the policy moved too far from Actor_old: skip the remaining epochs
        v_losses = []
        for _ in range(cfg.critic_epochs):
            perm = torch.randperm(n)
            for start in range(0, n, mb_size):
                idx = perm[start:start + mb_size]
                v = self.critic(data['obs'][idx])
                ret = data['returns'][idx]
                v_loss = (v - ret) ** 2
                if cfg.clip_vloss:
                    old = data['values'][idx]
                    v_clip = old + (v - old).clamp(-cfg.clip_coef, cfg.clip_coef)
                    v_loss = torch.max(v_loss, (v_clip - ret) ** 2)
                v_loss = 0.5 * v_loss.mean()
                self.critic_opt.zero_grad()
                (cfg.vf_coef * v_loss).backward()
                if cfg.max_grad_norm > 0:
                    nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
                self.critic_opt.step()
                v_losses.append(float(v_loss.detach()))
        with torch.no_grad():
            ev = explained_variance(data['values'], data['returns'])
        return {
            'policy_loss': float(np.mean(pg_losses)) if pg_losses else float('nan'),
            'value_loss': float(np.mean(v_losses)) if v_losses else float('nan'),
            'entropy': float(np.mean(entropies)) if entropies else float('nan'),
            'approx_kl': float(np.mean(kls)) if kls else float('nan'),
            'clipfrac': float(np.mean(clipfracs)) if clipfracs else float('nan'),
            'explained_variance': ev,
            'learning_rate': float(self.actor_opt.param_groups[0]['lr']),
        }

    # -- persistence ------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Model and optimiser states (tensors and plain types only)."""
        return {
            'actor': self.actor.state_dict(), 'critic': self.critic.state_dict(),
            'actor_opt': self.actor_opt.state_dict(), 'critic_opt': self.critic_opt.state_dict(),
        }

    def load_state_dict(self, state: dict, optimizers: bool = True) -> None:
        self.actor.load_state_dict(state['actor'])
        self.critic.load_state_dict(state['critic'])
        if optimizers:
            self.actor_opt.load_state_dict(state['actor_opt'])
            self.critic_opt.load_state_dict(state['critic_opt'])
