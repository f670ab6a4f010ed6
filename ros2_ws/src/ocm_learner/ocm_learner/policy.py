"""A trained actor as a policy of the env: it owns the action encoding.

``Policy(actor, algo, mask_actions).act(obs, info, deterministic)`` takes an observation
(7 N + 8,) and the env's info (or its ``action_mask``) and returns the action of
``ManipulationEnv``, int64 (2,) = (skill index, object index). What lies between (the
mask in the actor's shape, the flat index ``skill * N + object`` of the flat actors of
PPO and A3C, ``markov.unflatten_actions``, the joint index of the object-centric actor of
``ocppo``, ``object_centric.joint_to_env``) is written here once, for evaluation, the A3C
workers and the ROS graph runner alike. An ``ocppo`` policy reads the object-token
observation (``ocm_core.tokens``; env ``observation='tokens'``), see
:attr:`Policy.observation`.
"""

import numpy as np
import torch

from ocm_core.markov import SKILLS, unflatten_actions

#: Algorithms whose actor is factored (skill head, object head); the others are flat.
FACTORED_ALGOS = ('mappo',)
#: Algorithms whose actor is the joint object-centric actor over token observations.
JOINT_ALGOS = ('ocppo',)


class Policy:
    """An actor of `algo` ('mappo': factored; 'ppo', 'a3c': flat) acting on the env.

    Parameters
    ----------
    actor : FactoredActor | FlatActor
        ``act(obs (B, D), mask (B, *mask_shape) | None, deterministic)`` ->
        (actions (B, action_dim), log-probs (B,)).
    algo : str
        The algorithm that trained it; says how its actions are encoded.
    mask_actions : bool
        Whether the actor was trained with action masks (then it acts with the mask of
        the info it is given; else the mask is ignored, as in training).

    """

    def __init__(self, actor, algo: str, mask_actions: bool = False):
        self.actor = actor
        self.algo = str(algo)
        self.joint = self.algo in JOINT_ALGOS
        self.flat = self.algo not in FACTORED_ALGOS and not self.joint
        self.mask_actions = bool(mask_actions)
        #: The env observation encoding the actor reads: 'tokens' or 'paper'.
        self.observation = 'tokens' if self.joint else 'paper'
        expected = 2 if not (self.flat or self.joint) else 1
        kind = 'joint' if self.joint else 'flat' if self.flat else 'factored'
        if getattr(actor, 'action_dim', None) != expected or (
                self.joint != hasattr(actor, 'logits')):
            raise ValueError(f'{self.algo} needs a {kind} actor, got {type(actor).__name__}')
        self.mask_shape = tuple(actor.mask_shape)
        self.n_objects = int(np.prod(self.mask_shape)) // len(SKILLS)

    @classmethod
    def from_checkpoint(cls, actor, checkpoint: dict) -> 'Policy':
        """The policy of a loaded checkpoint dict (``algo``, ``config.mask_actions``)."""
        return cls(actor, checkpoint['algo'],
                   bool(checkpoint['config'].get('mask_actions', False)))

    def mask(self, info_or_mask) -> torch.Tensor | None:
        """bool (1, *mask_shape) of an info dict's ``action_mask`` or of a mask, any shape
        with 4 N entries in (skill, object) order ((4, N) or the flat (4 N,)); None when
        the policy acts unmasked or there is no mask."""
        if not self.mask_actions or info_or_mask is None:
            return None
        if isinstance(info_or_mask, dict):
            info_or_mask = info_or_mask.get('action_mask')
            if info_or_mask is None:
                return None
        m = np.asarray(info_or_mask, dtype=bool)
        if m.size != int(np.prod(self.mask_shape)):
            raise ValueError(f'action mask of shape {m.shape} does not fit the actor: '
                             f'{len(SKILLS)} x {self.n_objects} entries expected')
        return torch.as_tensor(m.reshape(1, *self.mask_shape))

    def sample(self, obs, info_or_mask=None, deterministic: bool = False) -> tuple:
        """The actor's own action of one observation: (actions (1, action_dim), log-prob
        (1,)), what a learner stores; :meth:`env_action` turns it into the env's."""
        o = torch.as_tensor(np.asarray(obs), dtype=torch.float32).reshape(1, -1)
        with torch.no_grad():
            return self.actor.act(o, self.mask(info_or_mask), deterministic)

    def env_action(self, actions) -> np.ndarray:
        """int64 (2,) (skill, object) of one stored action (action_dim,) or (1, action_dim)."""
        a = np.asarray(actions, dtype=np.int64).reshape(-1)
        if self.joint:
            from .algos.object_centric import joint_to_env

            return joint_to_env(a[0], self.n_objects).astype(np.int64)
        if self.flat:
            return np.array(unflatten_actions(a[0], self.n_objects), dtype=np.int64)
        return a[:2].copy()

    def act(self, obs, info_or_mask=None, deterministic: bool = True) -> np.ndarray:
        """The ``ManipulationEnv`` action, int64 (2,) (skill, object), for ``obs``
        (7 N + 8,); greedy (argmax) when `deterministic`, else sampled from torch's
        generator."""
        actions, _ = self.sample(obs, info_or_mask, deterministic)
        return self.env_action(actions[0])
