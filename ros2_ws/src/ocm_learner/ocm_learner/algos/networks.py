"""Actor and critic networks and masked categorical helpers.

Shapes: B = batch, D = observation size (7 N + 8), S = 4 skills, N = objects.
The factored actor (manipulation-set PPO) has one torso and two softmax heads, skill
(B, S) and object (B, N); the joint log-probability log p(skill) + log p(object | skill)
forms the PPO ratio (eq. 14). The flat actor (PPO, A3C) has one head over S * N actions
(index = skill * N + object). Both follow the `Actor` protocol, which is all `ppo.PPO`
needs of an actor.
"""

from typing import Protocol

import numpy as np
import torch
from torch import nn

NUM_SKILLS = 4
# Large finite negative logit for masked actions: keeps softmax/entropy NaN-free
# (exp underflows to exactly 0 and 0 * finite = 0), unlike -inf.
MASKED_LOGIT = -1e8


def mlp(sizes, activation: str) -> nn.Sequential:
    """Linear layers of `sizes` with `activation` after each one."""
    act = {'tanh': nn.Tanh, 'relu': nn.ReLU}[activation]
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [layer_init(nn.Linear(a, b)), act()]
    return nn.Sequential(*layers)


def layer_init(layer: nn.Linear, std: float = 2 ** 0.5) -> nn.Linear:
    """Orthogonal weights, zero bias (the usual PPO initialisation)."""
    nn.init.orthogonal_(layer.weight, std)
    nn.init.zeros_(layer.bias)
    return layer


def masked_log_softmax(logits: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """log softmax over the last axis with invalid entries (mask False) excluded."""
    if mask is not None:
        logits = logits.masked_fill(~mask, MASKED_LOGIT)
    return torch.log_softmax(logits, dim=-1)


def entropy_from_logp(logp: torch.Tensor) -> torch.Tensor:
    """Entropy -sum p log p over the last axis; (..., K) -> (...)."""
    return -(logp.exp() * logp).sum(-1)


def sample(logp: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
    """Draw indices (B,) from log-probabilities (B, K) with torch's global RNG."""
    if deterministic:
        return logp.argmax(-1)
    return torch.multinomial(logp.exp(), 1).squeeze(-1)


class Actor(Protocol):
    """A masked categorical policy over an action space, as `ppo.PPO` uses it.

    A stored action is a row of `action_dim` integers; a mask is a bool array of
    `mask_shape` per observation (True = allowed).
    """

    obs_dim: int
    action_dim: int
    mask_shape: tuple

    def act(self, obs, mask=None, deterministic=False):
        """(B, D) -> actions (B, action_dim), their log-probs (B,)."""

    def evaluate(self, obs, actions, mask=None):
        """(B, D), (B, action_dim) -> log-probs (B,), entropies (B,)."""

    def env_actions(self, actions: torch.Tensor) -> np.ndarray:
        """Stored actions (E, action_dim) -> what the env's step takes."""

    def parameters(self):
        """The trainable parameters (nn.Module)."""


class FactoredActor(nn.Module):
    """pi({skill, obj} | s): shared torso, softmax head over skills and over objects.

    Acts on the env's MultiDiscrete([S, N]) action: stored actions are (B, 2) rows
    (skill, object), masks are (S, N).
    """

    action_dim = 2

    def __init__(self, obs_dim: int, n_objects: int, hidden=(64, 64), activation='tanh'):
        super().__init__()
        self.obs_dim, self.n_objects = obs_dim, n_objects
        self.mask_shape = (NUM_SKILLS, n_objects)
        self.torso = mlp((obs_dim, *hidden), activation)
        self.skill_head = layer_init(nn.Linear(hidden[-1], NUM_SKILLS), std=0.01)
        self.object_head = layer_init(nn.Linear(hidden[-1], n_objects), std=0.01)

    def _heads(self, obs):
        h = self.torso(obs)
        return self.skill_head(h), self.object_head(h)

    def act(self, obs, mask=None, deterministic=False):
        """Sample actions (B, 2) = (skill, object) and their joint log-prob (B,).

        `mask` (B, S, N) bool: the skill head is masked by "any valid object" and the
        object head by the row of the sampled skill.
        """
        skill_logits, obj_logits = self._heads(obs)
        skill_logp = masked_log_softmax(skill_logits, None if mask is None else mask.any(-1))
        skill = sample(skill_logp, deterministic)
        obj_mask = None if mask is None else mask[torch.arange(len(skill)), skill]
        obj_logp = masked_log_softmax(obj_logits, obj_mask)
        obj = sample(obj_logp, deterministic)
        logp = (skill_logp.gather(-1, skill[:, None])[:, 0]
                + obj_logp.gather(-1, obj[:, None])[:, 0])
        return torch.stack([skill, obj], -1), logp

    def evaluate(self, obs, actions, mask=None):
        """Joint log-prob (B,) of `actions` (B, 2) and the policy entropy (B,).

        Entropy is exact: H(skill) + sum_k p(k) H(object | k) (object masks differ per skill).
        """
        skill_logits, obj_logits = self._heads(obs)
        skill_logp = masked_log_softmax(skill_logits, None if mask is None else mask.any(-1))
        skill, obj = actions[:, 0], actions[:, 1]
        if mask is None:
            obj_logp = masked_log_softmax(obj_logits, None)
            chosen = obj_logp.gather(-1, obj[:, None])[:, 0]
            ent = entropy_from_logp(skill_logp) + entropy_from_logp(obj_logp)
        else:
            # (B, S, N): the object distribution under each skill's mask.
            obj_logp_all = masked_log_softmax(obj_logits[:, None, :].expand_as(mask), mask)
            rows = obj_logp_all[torch.arange(len(skill)), skill]
            chosen = rows.gather(-1, obj[:, None])[:, 0]
            ent = entropy_from_logp(skill_logp) + (
                skill_logp.exp() * entropy_from_logp(obj_logp_all)).sum(-1)
        logp = skill_logp.gather(-1, skill[:, None])[:, 0] + chosen
        return logp, ent

    def env_actions(self, actions: torch.Tensor) -> np.ndarray:
        """(E, 2) stored actions -> (E, 2) (skill, object) for the env."""
        return actions.numpy()


class FlatActor(nn.Module):
    """pi(a | s) over the flat Discrete(S * N) action: one softmax head.

    Stored actions are (B, 1) indices a = skill * N + object, masks are (S * N,).
    """

    action_dim = 1

    def __init__(self, obs_dim: int, n_actions: int, hidden=(64, 64), activation='tanh'):
        super().__init__()
        self.obs_dim, self.n_actions = obs_dim, n_actions
        self.mask_shape = (n_actions,)
        self.torso = mlp((obs_dim, *hidden), activation)
        self.head = layer_init(nn.Linear(hidden[-1], n_actions), std=0.01)

    def act(self, obs, mask=None, deterministic=False):
        """Sample actions (B, 1) and their log-prob (B,); `mask` (B, S * N) bool."""
        logp = masked_log_softmax(self.head(self.torso(obs)), mask)
        a = sample(logp, deterministic)
        return a[:, None], logp.gather(-1, a[:, None])[:, 0]

    def evaluate(self, obs, actions, mask=None):
        """Log-prob (B,) of `actions` (B, 1) and entropy (B,)."""
        logp = masked_log_softmax(self.head(self.torso(obs)), mask)
        return logp.gather(-1, actions)[:, 0], entropy_from_logp(logp)

    def env_actions(self, actions: torch.Tensor) -> np.ndarray:
        """(E, 1) stored actions -> (E,) flat indices for the env."""
        return actions.numpy()[:, 0]


def make_actor(factored: bool, obs_dim: int, n_objects: int, hidden=(64, 64),
               activation='tanh') -> FactoredActor | FlatActor:
    """The factored (skill, object) actor, or the flat actor over all S * N pairs."""
    if factored:
        return FactoredActor(obs_dim, n_objects, hidden, activation)
    return FlatActor(obs_dim, NUM_SKILLS * n_objects, hidden, activation)


class Critic(nn.Module):
    """State value V(s; w): (B, D) -> (B,)."""

    def __init__(self, obs_dim: int, hidden=(64, 64), activation='tanh'):
        super().__init__()
        self.body = mlp((obs_dim, *hidden), activation)
        self.out = layer_init(nn.Linear(hidden[-1], 1), std=1.0)

    def forward(self, obs):
        return self.out(self.body(obs))[:, 0]
