"""Learners of the paper and its baselines (torch, CPU, no ROS).

- `ppo.PPO`: clipped PPO over any masked categorical actor (`networks.Actor`); the PPO
  baseline gives it the flat actor over all 4 N (skill, object) pairs.
- `mappo.MAPPO`: manipulation-set PPO (Algorithm 1), PPO with the factored two-head
  {skill, object} actor.
- `a3c.A3CRunner`: asynchronous Hogwild A3C workers.
- `config`: one dataclass per algorithm; `buffer`: rollout storage and
  `compute_advantages`; `onpolicy`: the rollout / update loop; `checkpoint`, `logger`.

Training and evaluation entry points are in `ocm_learner.train`; see docs/learners.md.
"""
