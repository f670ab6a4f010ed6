"""Learners of the paper and its baselines (torch, CPU, no ROS).

- `mappo.MAPPO`: manipulation-set PPO (factored {skill, object} actor, Algorithm 1).
- `ppo.PPO`: the same learner over the flat Discrete(4 N) action.
- `a3c.A3CRunner`: asynchronous Hogwild A3C workers.
- `config`: one dataclass per algorithm; `buffer`: rollout storage and
  `compute_advantages`; `onpolicy`: the rollout / update loop; `checkpoint`, `logger`.

Training and evaluation entry points are in `ocm_learner.train`; see docs/learners.md.
"""
