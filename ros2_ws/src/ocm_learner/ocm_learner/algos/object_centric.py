"""Object-centric actor and critic over `ocm_core.tokens` observations (issue 12).

Shapes: B = batch, N = objects (any N: one network serves 2 or 12 objects), T =
``tokens.TOKEN_DIM``, G = ``tokens.GLOBAL_DIM``, H = ``hidden``; the flat observation is
(B, N T + G) and is split here.

- `TokenEncoder`: a shared MLP phi over [token_i, global] -> h_i (B, N, H), optionally
  one residual self-attention layer over the tokens, and a context c = rho([mean_i h_i,
  max_i h_i, global]) (B, H). Permutation-equivariant in h, invariant in c. The default
  actor's encoder leaves out the cell-frame columns (object positions, EE pose): which
  skill on which object follows from where things are relative to the target, and the
  absolute positions, different in every scene, were noise the actor had to learn to
  ignore (task b, seeds 0-19: a median 39 episodes to 95% greedy success without them,
  122 with them; docs/learners.md).
- `JointActor`: "this skill on this object": one logit per (object-bound skill, object)
  from [h_i, c] (move, pick, place: (B, 3, N)) and one logit for `arm_init` from c,
  one softmax over the 1 + 3 N joint actions. Joint index j: 0 = arm_init,
  1 + (k - 1) N + o = skill k (1..3) on object o. Masks come in the env's (B, 4, N)
  shape; arm_init is allowed when any of its row is.
- `TokenCritic`: V(s) from the context of its own encoder, with a running mean / std of
  the returns (`ValueNormaliser`): the head predicts normalised returns.
"""

import numpy as np
import torch
from torch import nn

from ocm_core import tokens

from .networks import entropy_from_logp, layer_init, masked_log_softmax, mlp, NUM_SKILLS, sample

#: Scale of the length columns (m) at the encoder input: cm-scale differences decide.
LENGTH_SCALE = 10.0

#: Token / global columns in the cell frame: the objects' positions, the EE's pose. An
#: encoder built with ``absolute_positions=False`` (the default actor's) leaves them out.
ABSOLUTE_TOKEN_COLUMNS = np.arange(tokens.TOKEN_COLUMNS['position'].start,
                                   tokens.TOKEN_COLUMNS['position'].stop)
ABSOLUTE_GLOBAL_COLUMNS = np.concatenate([
    np.arange(tokens.GLOBAL_COLUMNS[name].start, tokens.GLOBAL_COLUMNS[name].stop)
    for name in ('ee_position', 'ee_quaternion')])


def joint_mask(mask: torch.Tensor) -> torch.Tensor:
    """Env masks (B, 4, N) -> joint masks (B, 1 + 3 N) (arm_init: any entry of its row)."""
    return torch.cat([mask[:, 0].any(-1, keepdim=True), mask[:, 1:].reshape(len(mask), -1)],
                     dim=-1)


def joint_to_env(index, n_objects: int) -> np.ndarray:
    """Joint indices (...) -> env actions (..., 2) (skill, object); arm_init -> (0, 0)."""
    j = np.asarray(index, dtype=np.int64)
    k = np.where(j == 0, 0, (j - 1) // n_objects + 1)
    o = np.where(j == 0, 0, (j - 1) % n_objects)
    return np.stack([k, o], axis=-1)


def env_to_joint(skill, obj, n_objects: int) -> np.ndarray:
    """Env actions (skill, object) -> joint indices (inverse of :func:`joint_to_env`)."""
    skill, obj = np.asarray(skill, dtype=np.int64), np.asarray(obj, dtype=np.int64)
    return np.where(skill == 0, 0, 1 + (skill - 1) * n_objects + obj)


class TokenEncoder(nn.Module):
    """Set encoder of the token observation: (B, N T + G) -> h (B, N, H), c (B, H).

    ``absolute_positions=False`` leaves out the columns that say where things are in the
    cell frame (:data:`ABSOLUTE_TOKEN_COLUMNS`, :data:`ABSOLUTE_GLOBAL_COLUMNS`): the
    encoder then sees what is where *relative to the target* (residuals,
    ``to_held_target``), types and flags, and is invariant to moving the whole scene.
    """

    def __init__(self, hidden: int = 64, attention: bool = True, activation: str = 'relu',
                 absolute_positions: bool = True):
        super().__init__()
        scale = torch.ones(tokens.TOKEN_DIM)
        scale[torch.as_tensor(tokens.TOKEN_LENGTH_COLUMNS)] = LENGTH_SCALE
        gscale = torch.ones(tokens.GLOBAL_DIM)
        gscale[torch.as_tensor(tokens.GLOBAL_LENGTH_COLUMNS)] = LENGTH_SCALE
        self.absolute_positions = bool(absolute_positions)
        keep = _kept_columns(tokens.TOKEN_DIM, () if absolute_positions
                             else ABSOLUTE_TOKEN_COLUMNS)
        gkeep = _kept_columns(tokens.GLOBAL_DIM, () if absolute_positions
                              else ABSOLUTE_GLOBAL_COLUMNS)
        self.register_buffer('token_columns', keep, persistent=False)
        self.register_buffer('global_columns', gkeep, persistent=False)
        self.register_buffer('token_scale', scale[keep], persistent=False)
        self.register_buffer('global_scale', gscale[gkeep], persistent=False)
        self.hidden = int(hidden)
        t, g = len(keep), len(gkeep)
        self.phi = mlp((t + g, hidden, hidden), activation)
        self.attention = None
        if attention:
            self.attention = nn.MultiheadAttention(hidden, num_heads=1, batch_first=True)
            self.attention_norm = nn.LayerNorm(hidden)
        self.rho = mlp((2 * hidden + g, hidden), activation)

    def forward(self, obs: torch.Tensor) -> tuple:
        n = tokens.n_objects_of(obs.shape[-1])
        tok, glob = tokens.split_tokens(obs, n)
        tok = tok[..., self.token_columns] * self.token_scale
        glob = glob[..., self.global_columns] * self.global_scale
        h = self.phi(torch.cat([tok, glob[:, None, :].expand(-1, n, -1)], dim=-1))
        if self.attention is not None:
            a, _ = self.attention(h, h, h, need_weights=False)
            h = self.attention_norm(h + a)
        pooled = torch.cat([h.mean(1), h.max(1).values, glob], dim=-1)
        return h, self.rho(pooled)


def _kept_columns(width: int, dropped) -> torch.Tensor:
    """Indices 0..width-1 without ``dropped`` (int64 tensor)."""
    drop = set(int(i) for i in np.asarray(dropped, dtype=np.int64).reshape(-1))
    return torch.tensor([i for i in range(width) if i not in drop], dtype=torch.long)


class JointActor(nn.Module):
    """pi(j | s) over the 1 + 3 N joint actions (module docstring); stored actions are
    (B, 1) joint indices, masks (B, 4, N) in the env's shape."""

    action_dim = 1

    def __init__(self, n_objects: int, hidden: int = 64, attention: bool = True,
                 activation: str = 'relu', absolute_positions: bool = True):
        super().__init__()
        self.n_objects = int(n_objects)
        self.obs_dim = tokens.observation_size(n_objects)
        self.mask_shape = (NUM_SKILLS, self.n_objects)
        self.encoder = TokenEncoder(hidden, attention, activation, absolute_positions)
        self.object_head = nn.Sequential(
            mlp((2 * hidden, hidden), activation),
            layer_init(nn.Linear(hidden, NUM_SKILLS - 1), std=0.01))
        self.arm_init_head = layer_init(nn.Linear(hidden, 1), std=0.01)

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, N T + G) -> joint logits (B, 1 + 3 N), any N."""
        h, c = self.encoder(obs)
        n = h.shape[1]
        per_object = self.object_head(torch.cat([h, c[:, None].expand(-1, n, -1)], -1))
        skills = per_object.transpose(1, 2).reshape(len(obs), -1)        # (B, 3 N) k-major
        return torch.cat([self.arm_init_head(c), skills], dim=-1)

    def log_probs(self, obs, mask=None) -> torch.Tensor:
        """Masked log-probabilities (B, 1 + 3 N); `mask` (B, 4, N) bool or None."""
        return masked_log_softmax(self.logits(obs), None if mask is None else joint_mask(mask))

    def act(self, obs, mask=None, deterministic=False):
        """Sample joint actions (B, 1) and their log-probs (B,)."""
        logp = self.log_probs(obs, mask)
        a = sample(logp, deterministic)
        return a[:, None], logp.gather(-1, a[:, None])[:, 0]

    def evaluate(self, obs, actions, mask=None):
        """Log-prob (B,) of joint `actions` (B, 1) and the entropy (B,)."""
        logp = self.log_probs(obs, mask)
        return logp.gather(-1, actions)[:, 0], entropy_from_logp(logp)

    def env_actions(self, actions: torch.Tensor) -> np.ndarray:
        """(E, 1) joint indices -> (E, 2) (skill, object) for the env."""
        return joint_to_env(actions.numpy()[:, 0], self.n_objects)


class ValueNormaliser(nn.Module):
    """Running mean / variance of the return targets (parallel Welford, as buffers so
    they are saved with the critic)."""

    def __init__(self, epsilon: float = 1e-4):
        super().__init__()
        self.register_buffer('mean', torch.zeros((), dtype=torch.float64))
        self.register_buffer('var', torch.ones((), dtype=torch.float64))
        self.register_buffer('count', torch.tensor(epsilon, dtype=torch.float64))

    def update(self, x: torch.Tensor) -> None:
        x = x.detach().to(torch.float64).reshape(-1)
        n = x.numel()
        if n == 0:
            return
        b_mean, b_var = x.mean(), x.var(unbiased=False)
        delta = b_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        m2 = self.var * self.count + b_var * n + delta ** 2 * self.count * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    @property
    def std(self) -> torch.Tensor:
        return torch.sqrt(self.var + 1e-8)

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / self.std).to(x.dtype)

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        return (x * self.std + self.mean).to(x.dtype)


class TokenCritic(nn.Module):
    """V(s): (B, N T + G) -> (B,) in return units; `normalised(obs)` is the head's own
    output (normalised returns when `value_norm`)."""

    def __init__(self, hidden: int = 64, attention: bool = True, activation: str = 'relu',
                 value_norm: bool = True):
        super().__init__()
        self.encoder = TokenEncoder(hidden, attention, activation)
        self.out = layer_init(nn.Linear(hidden, 1), std=1.0)
        self.value_norm = bool(value_norm)
        self.normaliser = ValueNormaliser()

    def normalised(self, obs: torch.Tensor) -> torch.Tensor:
        return self.out(self.encoder(obs)[1])[:, 0]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        v = self.normalised(obs)
        return self.normaliser.denormalise(v) if self.value_norm else v
