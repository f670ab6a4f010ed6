"""Object-centric PPO (`ocppo`): the default learner (issue 12).

PPO (clipped surrogate, GAE, advantage normalisation) with
- the object-token observation of `ocm_core.tokens` (env ``observation='tokens'``),
- the permutation-equivariant `object_centric.JointActor` ("this skill on this object",
  arm_init as one action) and `object_centric.TokenCritic`,
- action masks on (the env's ``action_mask``, i.e. ``ocm_core.markov`` rules),
- value normalisation: the critic learns (G - mean) / std of a running mean / std of
  the return targets; values given to GAE are in return units.

`greedy_success` evaluates the greedy policy on seeded episodes in the batched env: the
training loop calls it every `eval_interval` episodes and keeps the best weights
(checkpoints chosen by greedy success, not by training reward).

The learner has the interface `onpolicy.OnPolicyRunner` uses (act, value, update,
env_actions, action_dim, mask_shape, obs_dim, set_lr_fraction, state_dict).
"""

import numpy as np
import torch
from torch import nn

from ocm_core import tokens

from .object_centric import JointActor, TokenCritic
from .ppo import explained_variance


class ObjectCentricPPO:
    """PPO over `JointActor` / `TokenCritic` for N objects (config: OCPPOConfig)."""

    def __init__(self, n_objects: int, config):
        self.config = config
        attention = config.encoder == 'attention'
        self.actor = JointActor(n_objects, config.hidden_size, attention, config.activation)
        self.critic = TokenCritic(config.hidden_size, attention, config.activation,
                                  config.value_norm)
        self.obs_dim = tokens.observation_size(n_objects)
        critic_lr = config.critic_learning_rate or config.learning_rate
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), config.learning_rate, eps=1e-5)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), critic_lr, eps=1e-5)
        self.base_lrs = (config.learning_rate, critic_lr)

    # -- shapes -----------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        return self.actor.action_dim

    @property
    def mask_shape(self) -> tuple:
        return self.actor.mask_shape

    def env_actions(self, actions: torch.Tensor) -> np.ndarray:
        return self.actor.env_actions(actions)

    # -- acting -----------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs, mask=None, deterministic=False):
        """(E, D) -> joint actions (E, 1), log-probs (E,), values (E,) (return units)."""
        actions, logp = self.actor.act(obs, mask, deterministic)
        return actions, logp, self.critic(obs)

    @torch.no_grad()
    def value(self, obs) -> torch.Tensor:
        return self.critic(obs)

    def set_lr_fraction(self, frac: float) -> None:
        for opt, lr in zip((self.actor_opt, self.critic_opt), self.base_lrs):
            for group in opt.param_groups:
                group['lr'] = lr * frac

    # -- learning ---------------------------------------------------------------------------
    def update(self, buffer) -> dict:
        """`update_epochs` epochs of minibatch actor and critic steps on `buffer`."""
        cfg = self.config
        data = buffer.flat()
        n = data['obs'].shape[0]
        mb_size = max(1, n // max(1, cfg.num_minibatches))
        masks = data.get('masks') if cfg.mask_actions else None
        returns = data['returns']
        if cfg.value_norm:
            self.critic.normaliser.update(returns)
            targets = self.critic.normaliser.normalise(returns)
            old_v = self.critic.normaliser.normalise(data['values'])
        else:
            targets, old_v = returns, data['values']
        pg_losses, v_losses, entropies, kls, clipfracs = [], [], [], [], []
        stop_actor = False
        for _ in range(cfg.update_epochs):
            epoch_kls = []
            perm = torch.randperm(n)
            for start in range(0, n, mb_size):
                idx = perm[start:start + mb_size]
                if not stop_actor:
                    logp, ent = self.actor.evaluate(
                        data['obs'][idx], data['actions'][idx],
                        None if masks is None else masks[idx])
                    log_ratio = logp - data['logprobs'][idx]
                    ratio = log_ratio.exp()
                    adv = data['advantages'][idx]
                    if cfg.norm_adv and len(idx) > 1:
                        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                    clipped = ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)
                    pg_loss = torch.max(-adv * ratio, -adv * clipped).mean()
                    loss = pg_loss - cfg.ent_coef * ent.mean()
                    self.actor_opt.zero_grad()
                    loss.backward()
                    if cfg.max_grad_norm > 0:
                        nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.max_grad_norm)
                    self.actor_opt.step()
                    with torch.no_grad():
                        epoch_kls.append(float(((ratio - 1) - log_ratio).mean()))
                        clipfracs.append(float(((ratio - 1).abs() > cfg.clip_coef)
                                               .float().mean()))
                    pg_losses.append(float(pg_loss.detach()))
                    entropies.append(float(ent.detach().mean()))
                v = self.critic.normalised(data['obs'][idx])
                v_loss = (v - targets[idx]) ** 2
                if cfg.clip_vloss:
                    v_clip = old_v[idx] + (v - old_v[idx]).clamp(-cfg.clip_coef, cfg.clip_coef)
                    v_loss = torch.max(v_loss, (v_clip - targets[idx]) ** 2)
                v_loss = 0.5 * v_loss.mean()
                self.critic_opt.zero_grad()
                (cfg.vf_coef * v_loss).backward()
                if cfg.max_grad_norm > 0:
                    nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
                self.critic_opt.step()
                v_losses.append(float(v_loss.detach()))
            kls += epoch_kls
            if (cfg.target_kl is not None and epoch_kls
                    and np.mean(epoch_kls) > cfg.target_kl):
                stop_actor = True  # the critic keeps fitting; the actor stays near pi_old
        with torch.no_grad():
            ev = explained_variance(data['values'], returns)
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


def make_actor(n_objects: int, config_dict: dict) -> JointActor:
    """The `JointActor` of a saved OCPPOConfig dict (for loading checkpoints)."""
    return JointActor(n_objects, int(config_dict['hidden_size']),
                      config_dict['encoder'] == 'attention', config_dict['activation'])


@torch.no_grad()
def greedy_success(actor, task, episodes: int = 100, seed: int = 10_000,
                   reward: str = 'ocm', mask_actions: bool = True) -> float:
    """Success rate of the greedy (argmax) masked policy of `actor` on `episodes` seeded
    episodes (episode k from seed + k, the scenes of `train.evaluate_checkpoint`), all
    stepped at once in the batched abstract env with token observations. Consumes no
    global RNG (argmax; the env has its own generators). `mask_actions`: act with the
    env's masks (as the policy was trained; `policy.Policy` does the same)."""
    from ..envs.batched import BatchedAbstractEnv

    env = BatchedAbstractEnv(task, int(episodes), reward=reward, observation='tokens')
    obs, info = env.reset(seed=int(seed))
    done = np.zeros(env.num_envs, dtype=bool)
    success = np.zeros(env.num_envs, dtype=bool)
    for _ in range(env.task.max_steps):
        o = torch.as_tensor(obs, dtype=torch.float32)
        mask = (torch.as_tensor(np.asarray(info['action_mask'], dtype=bool))
                if mask_actions else None)
        actions, _ = actor.act(o, mask, deterministic=True)
        obs, _, term, trunc, info = env.step(actor.env_actions(actions))
        ended = (np.asarray(term) | np.asarray(trunc)) & ~done
        if ended.any():
            final = info['final_info']['success']
            success[ended] = np.asarray(final, dtype=bool)[ended]
        done |= ended
        if done.all():
            break
    return float(success.mean())
