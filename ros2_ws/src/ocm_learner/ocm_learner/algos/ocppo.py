"""Object-centric PPO (`ocppo`): the default learner (issue 12).

`ppo.PPO` (clipped surrogate, GAE, advantage normalisation) with
- the object-token observation of `ocm_core.tokens` (env ``observation='tokens'``),
- the permutation-equivariant `object_centric.JointActor` ("this skill on this object",
  arm_init as one action) and `object_centric.TokenCritic`,
- action masks on (the env's ``action_mask``, i.e. ``ocm_core.markov`` rules),
- value normalisation (``value_norm``): the critic learns (G - mean) / std of a running
  mean / std of the return targets; values given to GAE are in return units,
- the 'interleaved' critic schedule: every actor minibatch step is followed by a critic
  step on the same minibatch, for `update_epochs` epochs (no separate critic epochs).

- hindsight relabelling by object identity (``hindsight``, `algos.hindsight`): each update
  also learns from the renamed stretches of the rollout that end in a success, with the
  current policy's log-probabilities as their behaviour policy (a stretch renamed is not
  what the policy sampled; the clipped ratio starts at 1 for it) and GAE over the
  stretch, which ends in a termination.

`BatchedGreedyEvaluator` evaluates the greedy policy on seeded episodes in the batched env:
the training loop calls it every `eval_interval` episodes and keeps the best weights
(checkpoints chosen by greedy success, not by training reward).
"""

import numpy as np
import torch

from . import hindsight
from .buffer import compute_advantages
from .object_centric import JointActor, TokenCritic
from .ppo import PPO


class ObjectCentricPPO(PPO):
    """`PPO` over `JointActor` / `TokenCritic` for N objects (config: OCPPOConfig).

    Observations (E, N T + G) tokens; stored actions (E, 1) joint indices; masks (E, 4, N).
    """

    def __init__(self, n_objects: int, config):
        attention = config.encoder == 'attention'
        actor = JointActor(n_objects, config.hidden_size, attention, config.activation,
                           config.actor_absolute_positions)
        critic = TokenCritic(config.hidden_size, attention, config.activation,
                             config.value_norm)
        super().__init__(actor, config, critic, critic_schedule='interleaved',
                         value_norm=config.value_norm)
        #: The runner records the rollout's raw env states for this learner (hindsight).
        self.wants_env_states = bool(config.hindsight)
        self.task = self.reward_kind = None  # `bind_env`: the env whose states come

    def bind_env(self, task, reward_kind: str) -> None:
        """The task (`ocm_core.task.Task`) and reward ('ocm' / 'linear') of the env whose
        raw states the runner records: what relabelling renames and rewards."""
        self.task, self.reward_kind = task, reward_kind

    def update(self, buffer) -> dict:
        """PPO on the rollout plus, with ``hindsight``, its renamed successful stretches.
        Statistics gain ``hindsight_transitions`` (M, 0 when nothing was relabelled)."""
        data = buffer.flat()
        extra = self._relabelled(buffer)
        if extra is not None:
            data = {k: torch.cat([data[k], extra[k]]) for k in data}
        stats = self.update_data(data)
        stats['hindsight_transitions'] = 0 if extra is None else int(len(extra['obs']))
        return stats

    @torch.no_grad()
    def _relabelled(self, buffer) -> dict | None:
        """The renamed stretches as flat rollout data (`RolloutBuffer.flat`'s keys): the
        current actor's log-probs, the critic's values, GAE advantages per stretch."""
        if (not self.config.hindsight or self.task is None
                or getattr(buffer, 'env_states', None) is None):
            return None
        masks = buffer.masks.numpy() if buffer.masks is not None else None
        found = hindsight.relabel_rollout(
            self.task, self.reward_kind, buffer.env_states, buffer.actions[..., 0].numpy(),
            masks, buffer.rewards, buffer.terminated, buffer.truncated)
        if found is None:
            return None
        obs = torch.as_tensor(found['obs'], dtype=torch.float32)
        actions = torch.as_tensor(found['actions'], dtype=torch.long)[:, None]
        mask = None if found['masks'] is None else torch.as_tensor(found['masks'])
        logp, _ = self.actor.evaluate(obs, actions, mask)
        values = self.critic(obs)
        advantages, returns = [], []
        start = 0
        for length in found['lengths']:
            part = slice(start, start + int(length))
            ends = np.zeros((int(length), 1), bool)
            ends[-1] = True   # each stretch ends in its success: a termination
            adv, ret = compute_advantages(
                found['rewards'][part, None], values[part].numpy()[:, None], ends,
                np.zeros_like(ends), np.zeros((int(length), 1), np.float32), np.zeros(1),
                self.config.gamma, self.config.advantage, self.config.gae_lambda)
            advantages.append(adv[:, 0])
            returns.append(ret[:, 0])
            start += int(length)
        out = {'obs': obs, 'actions': actions, 'logprobs': logp, 'values': values,
               'advantages': torch.as_tensor(np.concatenate(advantages)),
               'returns': torch.as_tensor(np.concatenate(returns))}
        if mask is not None:
            out['masks'] = mask
        return out


def make_actor(n_objects: int, config_dict: dict) -> JointActor:
    """The `JointActor` of a saved OCPPOConfig dict (for loading checkpoints)."""
    # Checkpoints written before the field existed hold an actor that saw everything.
    return JointActor(n_objects, int(config_dict['hidden_size']),
                      config_dict['encoder'] == 'attention', config_dict['activation'],
                      bool(config_dict.get('actor_absolute_positions', True)))


class BatchedGreedyEvaluator:
    """Success rate of a greedy (argmax) masked policy on ``episodes`` seeded episodes
    (episode k from ``seed + k``, the scenes of `train.evaluate_checkpoint`), all stepped
    at once in the batched abstract env with token observations.

    Built once per training run: the env and its seeded first scenes (sampling them is
    most of one evaluation's cost) are made here, and each `success` starts from a copy.
    Ended episodes are not reset (``autoreset=False``). An evaluation consumes no global
    RNG (argmax; the env's generators are not drawn from after the first reset).

    An episode that meets one of its states again is a failure, counted at once: the env
    is deterministic and the greedy actor acts on the observation alone, so it would go
    round that loop to the step limit, never reaching a matched state (that would have
    ended it). Untrained policies loop after 1-3 steps. Only for tasks that end on success
    (``terminate_on_success``); otherwise every episode runs to its end.
    """

    def __init__(self, task, episodes: int = 100, seed: int = 10_000, reward: str = 'ocm',
                 mask_actions: bool = True):
        """`mask_actions`: act with the env's masks (as the policy was trained;
        `policy.Policy` does the same)."""
        from ..envs.batched import BatchedAbstractEnv

        self.env = BatchedAbstractEnv(task, int(episodes), reward=reward,
                                      observation='tokens', autoreset=False)
        self.mask_actions = bool(mask_actions)
        self._first_obs, first_info = self.env.reset(seed=int(seed))
        self._first_mask = np.asarray(first_info['action_mask'], dtype=bool).copy()
        self._first_state = self.env.get_state()
        self._seeded = (self._first_obs.copy(), self._first_mask.copy(), self._first_state)
        self.steps_run = 0  # env steps of the last evaluation

    def start_after(self, actions) -> None:
        """Start every later evaluation where these scripted (skill, object) actions,
        taken in every seeded episode from its first scene, leave it (for example a
        distractor put onto a target object first); a later call replaces, not extends,
        the script, and ``start_after([])`` restores the seeded scenes. The scripted
        steps count toward the episodes' step limit. ValueError if one ends an episode."""
        env = self.env
        obs, mask, state = self._seeded
        env.set_state(state)
        info = {'action_mask': mask}
        for skill, obj in actions:
            batch = np.tile(np.array([[int(skill), int(obj)]]), (env.num_envs, 1))
            obs, _, term, trunc, info = env.step(batch)
            if np.any(term) or np.any(trunc):
                raise ValueError(f'the scripted action ({skill}, {obj}) ends an episode')
        self._first_obs = obs.copy()
        self._first_mask = np.asarray(info['action_mask'], dtype=bool).copy()
        self._first_state = env.get_state()

    @torch.no_grad()
    def success(self, actor) -> float:
        """Fraction of the episodes that the greedy policy of `actor` completes."""
        env = self.env
        env.set_state(self._first_state)
        obs, action_mask = self._first_obs.copy(), self._first_mask.copy()  # kept intact
        done = np.zeros(env.num_envs, dtype=bool)
        success = np.zeros(env.num_envs, dtype=bool)
        cut_loops = bool(env.task.terminate_on_success)
        seen = [{env.episode_state_key(i)} for i in range(env.num_envs)] if cut_loops else []
        self.steps_run = 0
        for _ in range(env.task.max_steps):
            o = torch.as_tensor(obs, dtype=torch.float32)
            mask = torch.as_tensor(action_mask) if self.mask_actions else None
            actions, _ = actor.act(o, mask, deterministic=True)
            obs, _, term, trunc, info = env.step(actor.env_actions(actions))
            self.steps_run += 1
            action_mask = np.asarray(info['action_mask'], dtype=bool)
            ended = (np.asarray(term) | np.asarray(trunc)) & ~done
            if ended.any():
                final = info['final_info']['success']
                success[ended] = np.asarray(final, dtype=bool)[ended]
            done |= ended
            for i in np.flatnonzero(~done) if cut_loops else ():
                key = env.episode_state_key(i)
                if key in seen[i]:
                    done[i] = True  # a loop: a failure (success stays False)
                else:
                    seen[i].add(key)
            if done.all():
                break
        return float(success.mean())


def greedy_success(actor, task, episodes: int = 100, seed: int = 10_000,
                   reward: str = 'ocm', mask_actions: bool = True) -> float:
    """One `BatchedGreedyEvaluator` evaluation of `actor` (build the evaluator once when
    evaluating again and again)."""
    return BatchedGreedyEvaluator(task, episodes, seed, reward, mask_actions).success(actor)
