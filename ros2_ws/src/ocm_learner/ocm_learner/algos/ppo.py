"""PPO baseline: the MAPPO learner over the flat Discrete(4 N) action (one softmax head).

Everything else (advantages, clipped objective, M actor / B critic epochs, refinements) is
shared with `mappo.MAPPO`; only the actor differs.
"""

from .mappo import MAPPO


class PPO(MAPPO):
    """Flat-action PPO: pi(a | s) with a = skill * N + object."""

    flat = True
