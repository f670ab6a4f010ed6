"""MAPPO: manipulation-set PPO (Liu et al. 2020, section IV, Algorithm 1).

Not multi-agent PPO: the actor outputs a *manipulation set* {skill, object} from one torso
with two softmax heads (`networks.FactoredActor`), and the PPO ratio (eq. 14) uses the
joint log-prob log p(skill) + log p(object | skill). Everything else is `ppo.PPO`.
"""

from .networks import FactoredActor
from .ppo import PPO


class MAPPO(PPO):
    """Manipulation-set PPO: `PPO` with the factored (skill, object) actor.

    Args:
        obs_dim: D = 7 N + 8. n_objects: N. config: MAPPOConfig.
    """

    def __init__(self, obs_dim: int, n_objects: int, config):
        hidden, act = tuple(config.hidden_sizes), config.activation
        super().__init__(FactoredActor(obs_dim, n_objects, hidden, act), config)
