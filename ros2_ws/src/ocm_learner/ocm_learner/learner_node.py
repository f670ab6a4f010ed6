"""Learner node: trains or deploys a policy over the node graph (skill server + reward node).

The node runs the in-process algorithms unchanged (`ocm_learner.train.run_training`, the
on-policy runner of MAPPO / PPO) on `ManipulationEnv` over an `ocm_ros.ros_backend.RosBackend`.
Each step it reads the scene, chooses {skill, object}, sends the ExecuteSkill goal and waits
for its result (on an abstract skill server a RunSkill call instead, parameter
``skill_call``), takes the scene that result carries (lockstep: the answer to this goal,
checked to be of the episode's world and reset, never "the latest message"), scores it on
the reward node (``ocm/compute_reward``, checked against the core's value) and hands the
transition to the learner.

Modes (parameter ``mode``):
- ``train``: writes the run folder of ``./ocm train`` (config.yaml, metrics.csv,
  updates.csv, checkpoints/, tb/, learning_curve.png, DONE) in ``run_dir``. SIGINT /
  SIGTERM stop at the next update boundary with checkpoints/latest.pt written (the node
  logs the request at once; a second signal stops at once); a restart with the same
  parameters continues the same curve (the episode in progress is rebuilt
  on the skill server by replaying its actions from its reset seed).
- ``deploy``: runs ``checkpoint`` greedily for ``episodes`` episodes, episode k reset with
  seed + k (as `train.evaluate_checkpoint`), and reports each one.

Episode reports: ``ocm/learner/episodes`` (std_msgs/String, one JSON object per finished
episode: mode, episode, seed, reward, success, steps; deploy ends with a summary object),
``ocm/learner/steps`` (one JSON object per step: mode, episode, seed, step, skill,
object_id, outcome, message, duration_s (robot time), reward (the reward node's, with the
penalty), success), and the log.

Episode seeds: the skill server places a scene only from a ResetWorld seed, so every
episode is reset with one: the first with the sub-env's seed, each next one with the
previous + 1 (the skill server's own ``-1`` convention). `episode_seeded_vec_env` builds the
same env for any backend; with ``backend='abstract'`` in-process it gives the transitions
this node gives over an abstract skill server (tests/ros/test_learner_node.py). Plain
``./ocm train`` differs from the second episode on: its env draws later scenes from the
generator of the first seed, which ResetWorld cannot place.

Peers that are missing at start are waited for and reported every ``peer_report_s``.
Bad parameters stop the node at start with exit code 2.

Faults (a peer killed mid-episode, restarted by a supervisor): a step whose goal or
reward is lost (`LOST_STEP_ERRORS`: the server died or left the graph, no answer within
``call_timeout_s``, a result of a restarted skill server's world, a reward the reward
node could not give or gave for another anchor, an INTERNAL_ERROR result) is not a
transition. The env returns it as a truncation with ``info['step_lost']`` and the
observation the step started from; the on-policy runner stores no transition for it and
ends the episode as truncated after its last real step (`ocm_learner.algos.onpolicy`).
The episode is reported (``lost`` in its report, a warning in the log) and, if it had a
real step, gets its metrics row. The next reset, with the next episode seed, waits for
the skill server and the reward node to be back (reported every ``peer_report_s``) and
retries until they answer (a reset the server answers with FAILED, e.g. while its own
peers are down, is retried ``max_lost_in_a_row`` times, waiting 1 s, 2 s, ...). More
than ``max_lost_in_a_row`` lost steps without a real step between them stop the node
with exit code 1 (the graph keeps failing). A stop request while waiting ends the node
with exit code 0; the restart resumes from the last checkpoint. A restart after any
exit (``kill -9`` too) resumes from checkpoints/latest.pt: metrics.csv and updates.csv
are cut back to the rows it counts and the same rows are written again.
"""
from __future__ import annotations

from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
import signal
import sys
import time

import numpy as np
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

from ocm_core.fields import doc_field
from ocm_core.limits import clip_message, clip_text, MAX_SEED, MAX_TIMEOUT_S
from ocm_core.markov import Outcome
from ocm_core.scene import Scene
from ocm_core.task import load_task
from ocm_learner.algos.onpolicy import STEP_LOST_KEY
from ocm_learner.envs import FlatActionWrapper, ManipulationEnv
from ocm_learner.envs.manipulation_env import decode_action, json_state
from ocm_learner.envs.vector import sync_vec_env
from ocm_ros.client import EXECUTORS, NodeSession, RosCallError, SkillClient, SpinThread
from ocm_ros.node_config import declare_config, shutdown_context
from ocm_ros.node_runtime import StopRequest
from ocm_ros.qos import EPISODE_REPORT_QOS
from ocm_ros.ros_backend import SKILL_CALLS, WorldBusyError, WorldResetFailedError

#: Largest difference between the reward node's OCM value and the core's for one scene.
REWARD_TOLERANCE = 1e-6

#: Largest difference (m) between a checkpointed scene and the one its replay rebuilds.
REPLAY_TOLERANCE_M = 1e-3

#: Algorithms that run over one skill server (A3C forks workers that would share the arm).
GRAPH_ALGOS = ('mappo', 'ppo', 'ocppo')


class WorldChangedError(RuntimeError):
    """A result's scene is of another world or reset than the episode's (a restart)."""


class StepLostError(RuntimeError):
    """A step the graph could not carry out or score (not an outcome of the action)."""


class PeerMismatchError(ValueError):
    """The graph does not fit together (a reward node of another reward, a checkpoint of
    another task): found after the start, yet a restart would only repeat it (exit 2)."""


class PeerWaitStopped(KeyboardInterrupt):
    """A stop request arrived while the node waited for a peer to come back."""


#: Errors of a step that make it a lost step (see the module doc), not a transition.
LOST_STEP_ERRORS = (RosCallError, WorldChangedError, StepLostError)

#: Errors of a reset that are retried once the peers are back (a FAILED answer only
#: ``max_lost_in_a_row`` times in a row, a second longer each time).
RESET_RETRY_ERRORS = (RosCallError, WorldBusyError, WorldResetFailedError)


def next_episode_seed(seed: int) -> int:
    """The seed of the episode after one reset with ``seed`` (wraps like the server)."""
    return 0 if seed >= MAX_SEED else seed + 1


class EpisodeSeededEnv(ManipulationEnv):
    """`ManipulationEnv` whose every episode is reset with a seed: a reset without one
    uses the previous episode's seed + 1.

    Its state (`get_state`) is the episode's seed and actions on top of the env's, so a
    backend whose world is elsewhere (a skill server) can be rebuilt by replaying them.

    Args:
        on_episode: optional ``callback(report dict)`` at the end of every episode.
        on_step: optional ``callback(report dict)`` after every step: episode (its
            number once finished), seed, step, skill, object_id, outcome, message,
            reward, success.
        Other arguments as `ManipulationEnv`.
    """

    def __init__(self, task, backend='abstract', reward='ocm', on_episode=None, on_step=None,
                 **kwargs):
        super().__init__(task, backend=backend, reward=reward, **kwargs)
        self.on_episode = on_episode
        self.on_step = on_step
        self.episode_seed: int | None = None
        self.episode_actions: list[list[int]] = []
        self.episode_reward = 0.0
        self.episodes_done = 0

    def reset(self, *, seed=None, options=None):
        if seed is None:
            seed = 0 if self.episode_seed is None else next_episode_seed(self.episode_seed)
        obs, info = super().reset(seed=int(seed), options=options)
        self.episode_seed = int(seed)
        self.episode_actions = []
        self.episode_reward = 0.0
        return obs, info

    def step(self, action):
        k, o, skill, object_id = decode_action(action, self.task.object_ids)
        obs, reward, terminated, truncated, info = super().step(action)
        self.episode_actions.append([k, o])
        reward = self.score(reward, info)
        self.episode_reward += reward
        if self.on_step is not None:
            self.on_step({'episode': self.episodes_done + 1, 'seed': self.episode_seed,
                          'step': int(info['step']), 'skill': skill,
                          'object_id': object_id or '', 'outcome': info['outcome_name'],
                          'message': clip_text(info.get('message', '')),
                          'duration_s': float(info.get('sim_time', 0.0)),
                          'reward': float(reward), 'success': bool(info['success'])})
        if (terminated or truncated) and self.on_episode is not None:
            self.episodes_done += 1
            self.on_episode({'episode': self.episodes_done, 'seed': self.episode_seed,
                             'reward': self.episode_reward, 'success': bool(info['success']),
                             'steps': int(info['step'])})
        return obs, reward, terminated, truncated, info

    def score(self, reward: float, info: dict) -> float:
        """The step's reward (here the core's; the ROS env asks the reward node)."""
        return reward

    # -- exact resume ---------------------------------------------------------------------
    def get_state(self) -> dict:
        extra = {'episode_seed': self.episode_seed,
                 'episode_actions': [list(a) for a in self.episode_actions],
                 'episode_reward': float(self.episode_reward),
                 'episodes_done': int(self.episodes_done)}
        if self.backend.name == 'abstract':
            return {**super().get_state(), **extra}
        return {
            'task': self.task.name, 'reward': self.reward_kind, 'steps': int(self.steps),
            'scene': None if self.scene is None else self.scene.to_dict(),
            'np_random': json_state(self.np_random.bit_generator.state), **extra,
        }

    def set_state(self, state: dict) -> None:
        if state['task'] != self.task.name or state['reward'] != self.reward_kind:
            raise ValueError(f'state of {state["task"]}/{state["reward"]} does not fit this '
                             f'env ({self.task.name}/{self.reward_kind})')
        if self.backend.name == 'abstract':
            super().set_state({k: v for k, v in state.items() if not k.startswith('episode')})
        elif state['episode_seed'] is not None:
            self._replay(state)
        self.episode_seed = state['episode_seed']
        self.episode_actions = [list(a) for a in state['episode_actions']]
        self.episode_reward = float(state['episode_reward'])
        self.episodes_done = int(state['episodes_done'])

    def _replay(self, state: dict) -> None:
        """Rebuild the episode on the backend: reset with its seed, redo its actions."""
        self.reset(seed=state['episode_seed'])
        for k, o in state['episode_actions']:
            _k, _o, skill, object_id = decode_action((k, o), self.task.object_ids)
            self.backend.execute(skill, object_id, time_budget=self.time_budget)
        if state['scene'] is not None:
            saved = Scene.from_dict(state['scene'])
            offset = float(np.max(np.abs(saved.positions - self.scene.positions)))
            if offset > REPLAY_TOLERANCE_M or saved.held != self.scene.held:
                raise RuntimeError(f'replaying episode seed {state["episode_seed"]} gave '
                                   f'another scene (objects up to {offset:.3g} m away)')
        rng_state = state['np_random']
        bitgen = getattr(np.random, rng_state['bit_generator'])()
        bitgen.state = rng_state
        self._np_random = np.random.Generator(bitgen)
        self.steps = int(state['steps'])


class RosManipulationEnv(EpisodeSeededEnv):
    """`EpisodeSeededEnv` over a `RosBackend`, rewards from the reward node.

    Every reset anchors the reward node's target to the episode's initial scene
    (SetTask); every step scores the scene of the goal's result on ComputeReward, checks
    it against the core's OCM value (`REWARD_TOLERANCE`) and that the scene is of the
    episode's world and reset (`WorldChangedError` otherwise).

    With ``recover`` (``recover(reason)``: returns once the peers are back, raises to
    give up), a step that fails with one of `LOST_STEP_ERRORS` is returned as a lost
    step (truncated, ``info[STEP_LOST_KEY]``, the observation it started from, reward 0)
    and a reset that fails with one of `RESET_RETRY_ERRORS` is retried with the same
    seed after ``recover``. Without it these errors propagate.

    Args:
        max_lost_in_a_row: lost steps without a real step between them before the env
            gives up (RuntimeError).
    """

    def __init__(self, task, backend, skills: SkillClient, reward='ocm', on_episode=None,
                 recover=None, max_lost_in_a_row: int = 5, **kwargs):
        super().__init__(task, backend=backend, reward=reward, on_episode=on_episode,
                         **kwargs)
        self.skills = skills
        self.recover = recover
        self.max_lost_in_a_row = int(max_lost_in_a_row)
        self.lost_in_a_row = 0
        self.episode_steps = 0  # real steps of the episode
        self.last_obs = None  # the observation the next step starts from
        self.lost_reason: str | None = None  # set by a lost step: recover before a reset
        # (scene message, PendingCall) of the reward request sent as the result came in:
        # the reward node scores the scene while this process takes it in (`score`).
        self._early_reward: tuple | None = None
        self.backend.on_result_scene = self._start_scoring

    def reset(self, *, seed=None, options=None):
        self._drop_early_reward()  # a step that raised before its score left one
        if seed is None:  # fixed here: a retry after a fault places the same scene
            seed = 0 if self.episode_seed is None else next_episode_seed(self.episode_seed)
        failed = 0
        while True:
            if self.lost_reason is not None and self.recover is not None:
                reason, self.lost_reason = self.lost_reason, None
                self.recover(reason)
            try:
                obs, info = super().reset(seed=seed, options=options)
                reply = self.skills.set_task(task=str(self.task.source),
                                             initial_scene=self.backend.initial_scene_msg())
                break
            except RESET_RETRY_ERRORS as err:
                if self.recover is None:
                    raise
                if isinstance(err, WorldResetFailedError):  # the server answers: no peer
                    failed += 1  # to wait for, so a lasting failure must end the run
                    if failed > self.max_lost_in_a_row:
                        raise RuntimeError(f'{failed} resets in a row failed, the last: '
                                           f'{clip_message(str(err))}') from err
                    time.sleep(float(failed))
                self.lost_reason = clip_message(f'reset with seed {seed} failed: {err}')
        if not reply.success:
            raise RuntimeError(f'set_task on the reward node failed: {reply.error_msg}')
        self.episode_steps = 0
        self.last_obs = obs
        return obs, info

    def step(self, action):
        if self.recover is None:
            return super().step(action)
        mask_before = self.last_info.get('action_mask')
        try:
            out = super().step(action)
        except LOST_STEP_ERRORS as err:
            return self._lost_step(err, self.last_obs, mask_before)
        self.lost_in_a_row = 0
        self.episode_steps += 1
        self.last_obs = out[0]
        return out

    def set_state(self, state: dict) -> None:
        super().set_state(state)
        self.episode_steps = len(self.episode_actions)
        self.last_obs = None

    def _lost_step(self, err: Exception, obs_before, mask_before):
        """The lost step's return: a truncation that stores no transition (module doc)."""
        self.lost_in_a_row += 1
        if self.lost_in_a_row > self.max_lost_in_a_row:
            raise RuntimeError(f'{self.lost_in_a_row} steps lost in a row (more than '
                               f'max_lost_in_a_row = {self.max_lost_in_a_row}), the last: '
                               f'{clip_message(str(err))}') from err
        steps = self.episode_steps
        del self.episode_actions[steps:]  # the lost action is not part of the episode
        reason = clip_message(f'{type(err).__name__}: {err}')
        self.lost_reason = (f'the step of episode seed {self.episode_seed} was lost '
                            f'({reason})')
        if steps > 0:
            self.episodes_done += 1
        if self.on_episode is not None:
            self.on_episode({'episode': self.episodes_done if steps > 0 else None,
                             'seed': self.episode_seed, 'reward': self.episode_reward,
                             'success': False, 'steps': steps, 'truncated': True,
                             'lost': reason})
        if obs_before is None:  # the first step after a resume from a checkpoint
            observe = getattr(self, 'observe', None)
            obs_before = observe() if observe is not None else self.scene.observation()
        if mask_before is None:
            mask_before = self.action_mask()
        info = {'action_mask': mask_before, 'success': False, 'is_success': False,
                'step': steps, STEP_LOST_KEY: reason}
        self.last_info = info
        return obs_before, 0.0, False, True, info

    def _start_scoring(self, scene) -> None:
        """Send the ComputeReward request of a result's scene at once (`score` waits for
        its answer); only a scene of the episode's world, so a foreign one never reaches
        the reward node, and only to a reward node that is there now: one that is not
        (or any error) leaves the call to `score`, which waits for it and reports."""
        self._drop_early_reward()
        if self.backend.reset_msg is None or not self._of_this_episode(scene):
            return
        try:
            self._early_reward = (scene, self.skills.start_compute_reward(scene, wait_s=0.0))
        except Exception:  # noqa: BLE001 - score's own call reports it
            pass

    def _of_this_episode(self, scene) -> bool:
        """Whether a SceneState is of the episode's world and reset (the last reset's)."""
        first = self.backend.reset_msg
        return (scene.world_id, scene.episode) == (first.world_id, first.episode)

    def _drop_early_reward(self):
        """The early reward request, taken out; one left unused is cancelled."""
        early, self._early_reward = self._early_reward, None
        if early is not None:
            early[1].cancel()

    def score(self, reward: float, info: dict) -> float:
        early, self._early_reward = self._early_reward, None
        if early is not None and early[0] is not self.backend.scene_msg:
            early[1].cancel()  # not the scene this step took: never used
            early = None
        try:
            return self._score(reward, info, early)
        except BaseException:
            if early is not None:
                early[1].cancel()  # idempotent; after finish() it drops nothing
            raise

    def _score(self, reward: float, info: dict, early) -> float:
        if info['outcome'] == Outcome.INTERNAL_ERROR:
            raise StepLostError(f'the skill server could not carry the skill out '
                                f'(INTERNAL_ERROR): {clip_message(str(info["message"]))}')
        scene, first = self.backend.scene_msg, self.backend.reset_msg
        if not self._of_this_episode(scene):
            raise WorldChangedError(
                f'the skill result is of world {clip_text(scene.world_id)} reset '
                f'{scene.episode}, the episode of world {clip_text(first.world_id)} reset '
                f'{first.episode}: the skill server restarted or another client reset it')
        if early is not None:
            scored = early[1].finish()
        else:
            scored = self.skills.compute_reward(scene)
        # Over a restarted reward node (no SetTask yet) both happen once; a lasting
        # disagreement ends the run through max_lost_in_a_row.
        if not scored.success:
            raise StepLostError(f'compute_reward failed: {scored.error_msg}')
        if not abs(scored.reward - info['base_reward']) <= REWARD_TOLERANCE:
            raise StepLostError(f'the reward node says {scored.reward}, the core '
                                f"{info['base_reward']}: their targets or rewards differ")
        info['reward_node'] = float(scored.reward)
        return float(scored.reward) + float(info['penalty'])


def episode_seeded_vec_env(make_backend=None, on_episode=None, env_class=EpisodeSeededEnv,
                           **env_kwargs):
    """A ``make_vec_env`` factory for `train.run_training` over `EpisodeSeededEnv`s.

    ``make_backend(task)`` gives the backend of the one sub-env (default: the name
    run_training passes, e.g. 'abstract'); ``env_kwargs`` go to ``env_class``. One
    sub-env only: a skill server has one world.
    """
    def factory(task, num_envs, seed, reward, flat, backend, vectorization='sync',
                observation='paper'):
        if num_envs != 1:
            raise ValueError(f'training over one skill server needs num_envs = 1, got '
                             f'{num_envs}')
        if vectorization != 'sync':
            raise ValueError(f"training over one skill server needs vectorization 'sync', "
                             f'got {vectorization!r}')

        def make():
            chosen = backend if make_backend is None else make_backend(task)
            env = env_class(task, backend=chosen, reward=reward, on_episode=on_episode,
                            observation=observation, **env_kwargs)
            return FlatActionWrapper(env) if flat else env
        return sync_vec_env([make], seed)
    return factory


@dataclass
class LearnerNodeConfig:
    """Parameters of the learner node (all read at start)."""

    mode: str = doc_field('train', "'train' (run_training over the graph) or 'deploy' (run a "
                          'checkpoint and report each episode).', choices=('train', 'deploy'),
                          read_only=True)
    task: str = doc_field('b', 'Task (a..d or a task file); the skill server must run it.',
                          read_only=True)
    algo: str = doc_field('mappo', 'Learner of train mode (A3C needs one arm per worker).',
                          choices=GRAPH_ALGOS, read_only=True)
    reward: str = doc_field('ocm', "Reward: 'ocm' or 'linear'; the reward node's must match.",
                            choices=('ocm', 'linear'), read_only=True)
    seed: int = doc_field(0, 'Seed of the learner and of the first episode.', low=0,
                          high=MAX_SEED, read_only=True)
    episodes: int = doc_field(0, "Episode budget (train) or episodes to run (deploy); 0: the "
                              "learner's default budget (train; the paper's for mappo and "
                              "ppo), 10 (deploy).", low=0, high=10**7,
                              read_only=True)
    run_dir: str = doc_field('runs/learner_node', 'Run folder of train mode (as ./ocm train); '
                             'an unfinished run in it is resumed.', read_only=True)
    checkpoint: str = doc_field('', 'Checkpoint file or run folder (deploy mode).',
                                read_only=True)
    overrides: str = doc_field('', 'Algorithm config overrides as in ./ocm train --set, '
                               "separated by ';', e.g. 'num_steps=16;ent_coef=0.01' "
                               '(num_envs is 1 over the graph).', read_only=True)
    namespace: str = doc_field('/ocm', 'Namespace of the skill server and reward node '
                               'interfaces.', read_only=True)
    call_timeout_s: float = doc_field(120.0, 'Bound (s) on every skill, reset and reward '
                                      'call.', low=1.0, high=MAX_TIMEOUT_S, read_only=True)
    peer_report_s: float = doc_field(3.0, 'Seconds between reports while waiting for a '
                                     'missing peer.', low=0.5, high=60.0, read_only=True)
    max_lost_in_a_row: int = doc_field(5, 'Lost steps (a peer died, no answer, a reward '
                                       'the reward node could not give) without a real step '
                                       'between them before the node gives up (exit 1).',
                                       low=1, high=1000, read_only=True)
    skill_call: str = doc_field(
        'auto', "How a step runs its skill: 'action' (an ExecuteSkill goal, cancelled when "
        "no answer comes in time), 'service' (a RunSkill call: one round trip, nothing to "
        "cancel) or 'auto' (RunSkill when the skill server's backend is the abstract "
        'model, whose skills take no robot time; goals otherwise; decided again for a '
        'restarted server).', choices=SKILL_CALLS, read_only=True)


def parse_overrides(text: str, algo: str = 'mappo') -> dict:
    """The ``overrides`` parameter, ``key=value`` pairs separated by ``;`` (the values of
    ``./ocm train --set``), as a dict with num_envs = 1 (and, for the default learner,
    vectorization 'sync': one env over the graph); ValueError when malformed."""
    from ocm_learner.algos.config import coerce_value, parse_assignments

    out = parse_assignments(filter(None, (part.strip() for part in text.split(';'))),
                            'parameter overrides (key=value pairs separated by ";")')
    try:
        envs = coerce_value('num_envs', int, out['num_envs']) if 'num_envs' in out else 1
    except ValueError as err:
        raise ValueError(f'parameter overrides: {err}') from None
    if envs != 1:
        raise ValueError('parameter overrides: num_envs must be 1 over one skill server')
    from ocm_learner.train import TOKEN_ALGOS

    if algo in TOKEN_ALGOS:
        if out.get('vectorization', 'sync') != 'sync':
            raise ValueError("parameter overrides: vectorization must be 'sync' over the "
                             'graph (the batched env has no skill server)')
        out['vectorization'] = 'sync'
    return {**out, 'num_envs': 1}


class LearnerNode(Node):
    """Trains (``mode:=train``) or deploys (``mode:=deploy``) over the graph; see module doc.

    The work runs in the caller's thread (:meth:`run`); the node must be spun meanwhile by
    an executor in another thread (the calls wait on their futures; `main` spins rclpy's
    EventsExecutor in a background thread, `ocm_ros.client.SpinThread`).
    """

    def __init__(self) -> None:
        super().__init__('learner_node')
        self.config = declare_config(self, LearnerNodeConfig)
        self.task = load_task(self.config.task)  # ValueError / FileNotFoundError: exit 2
        self.overrides = parse_overrides(self.config.overrides, self.config.algo)
        if self.config.mode == 'train':
            from ocm_learner.train import resolve_config
            resolve_config(self.config.task, self.config.algo, self.config.reward,
                           self.config.episodes or None, self.overrides)  # ConfigError
            if not self.config.run_dir.strip():
                raise ValueError('parameter run_dir must name a folder in train mode')
        elif not self.config.checkpoint or not Path(self.config.checkpoint).exists():
            raise ValueError(f'deploy mode needs parameter checkpoint: a checkpoint file or '
                             f'run folder; got {clip_text(self.config.checkpoint)}')
        self.stop_requested = StopRequest()  # set by the signal handlers of `main`
        self.session = NodeSession(self)
        # Goals through the action's services: no goal-status stream to convert per goal.
        self.skills = SkillClient(self.session, namespace=self.config.namespace,
                                  timeout_s=self.config.call_timeout_s,
                                  goals_via_services=True)
        self.reports = self.create_publisher(String, 'ocm/learner/episodes',
                                             EPISODE_REPORT_QOS)
        self.step_reports = self.create_publisher(String, 'ocm/learner/steps',
                                                  EPISODE_REPORT_QOS)
        self.get_logger().info(f'learner node: {self.config.mode} {self.config.algo} '
                               f'{self.config.reward} on task {self.task.name}, seed '
                               f'{self.config.seed}')

    # -- peers ----------------------------------------------------------------------------
    def wait_for_peers(self) -> bool:
        """Wait until the skill server and the reward node offer their interfaces,
        reporting the missing ones every ``peer_report_s``; False on a stop request."""
        from rclpy.action import get_action_names_and_types

        ns = self.config.namespace.rstrip('/')
        wanted = {'skill_server': [f'{ns}/execute_skill', f'{ns}/reset_world'],
                  'reward_node': [f'{ns}/compute_reward', f'{ns}/set_task']}
        last_report = time.monotonic()
        while not self.stop_requested.is_set():
            offered = set(dict(self.get_service_names_and_types()))
            offered |= set(dict(get_action_names_and_types(self)))
            missing = {peer: [n for n in names if n not in offered]
                       for peer, names in wanted.items()}
            missing = {peer: names for peer, names in missing.items() if names}
            if not missing:
                self.get_logger().info('skill server and reward node are up')
                return True
            if time.monotonic() - last_report >= self.config.peer_report_s:
                last_report = time.monotonic()
                self.get_logger().warning('waiting for ' + '; '.join(
                    f'{peer} ({", ".join(names)})' for peer, names in missing.items()))
            time.sleep(0.1)
        return False

    def check_reward_kind(self) -> None:
        """`PeerMismatchError` when the reward node computes another reward than ours."""
        from rcl_interfaces.srv import GetParameters

        reply = self.session.call_service(
            GetParameters, '/reward_node/get_parameters', GetParameters.Request(
                names=['reward']), timeout_s=self.config.call_timeout_s)
        if len(reply.values) == 1 and reply.values[0].string_value not in ('',
                                                                            self.config.reward):
            raise PeerMismatchError(f'the reward node computes the '
                             f'{clip_text(reply.values[0].string_value)} reward, this node '
                             f'the {self.config.reward} reward')

    def recover(self, reason: str) -> None:
        """After a fault: report it and wait until both peers offer their interfaces
        again (`wait_for_peers`); `PeerWaitStopped` on a stop request meanwhile."""
        self.get_logger().warning(f'{clip_message(reason)}; waiting for the skill server '
                                  'and the reward node')
        # A restarted peer is new to every client: the first calls settle again.
        self.session.forget_servers()
        # A killed peer stays in the graph until its lease ends: do not spin on its name.
        if self.stop_requested.wait(0.5) or not self.wait_for_peers():
            raise PeerWaitStopped('stop requested while waiting for the peers')

    # -- work -----------------------------------------------------------------------------
    def make_backend(self, task):
        """The `RosBackend` of this node's env: its skill client and ``skill_call``."""
        from ocm_ros.ros_backend import RosBackend

        return RosBackend(task, self.skills, skill_call=self.config.skill_call)

    def make_env(self, task, reward, on_episode,
                 observation: str = 'paper') -> RosManipulationEnv:
        return RosManipulationEnv(task, self.make_backend(task), self.skills,
                                  reward=reward, on_episode=on_episode, recover=self.recover,
                                  max_lost_in_a_row=self.config.max_lost_in_a_row,
                                  on_step=self.report_step, observation=observation)

    def report_step(self, report: dict) -> None:
        """Publish one step as JSON on ocm/learner/steps (the demo prints them)."""
        self.step_reports.publish(String(data=json.dumps({'mode': self.config.mode,
                                                          **report})))

    def report(self, report: dict) -> None:
        """Log one episode and publish it as JSON on ocm/learner/episodes."""
        report = {'mode': self.config.mode, **report}
        self.reports.publish(String(data=json.dumps(report)))
        if report.get('lost'):
            number = '' if report['episode'] is None else f' {report["episode"]}'
            self.get_logger().warning(f'{report["mode"]} episode{number} (seed '
                                      f'{report["seed"]}) truncated after {report["steps"]} '
                                      f'steps, its step lost: {report["lost"]}')
        elif 'success_rate' in report:
            self.get_logger().info(f'deployed {report["episodes"]} episodes: success rate '
                                   f'{report["success_rate"]:.2f}, mean reward '
                                   f'{report["mean_reward"]:.3f}')
        else:
            self.get_logger().info(f'{report["mode"]} episode {report["episode"]} (seed '
                                   f'{report["seed"]}): reward {report["reward"]:+.3f}, '
                                   f'{"success" if report["success"] else "no success"}, '
                                   f'{report["steps"]} steps')

    def run(self) -> int:
        """Train or deploy; the exit code (0 done or stopped on request, 1 failure)."""
        if not self.wait_for_peers():
            return 0
        self.check_reward_kind()
        return self.train() if self.config.mode == 'train' else self.deploy()

    def train(self) -> int:
        from ocm_learner.train import run_training, TrainingInterrupted

        factory = episode_seeded_vec_env(
            make_backend=None, on_episode=self.report, env_class=_GraphEnv,
            node=self)
        try:
            run_dir = run_training(self.config.task, self.config.algo, self.config.reward,
                                   self.config.seed, self.config.run_dir,
                                   self.config.episodes or None, self.overrides or None,
                                   resume=True, progress=False,
                                   should_stop=self.stop_requested.is_set,
                                   make_vec_env=factory, handle_signals=False)
        except TrainingInterrupted as stopped:
            self.get_logger().info(f'stopped after {stopped.episodes} episodes; checkpoint '
                                   f'{stopped.checkpoint}: restart to resume')
            return 0
        except PeerWaitStopped:
            self.get_logger().info('stopped while waiting for the peers: a restart resumes '
                                   'from the last checkpoint')
            return 0
        self.get_logger().info(f'training done: {run_dir}')
        return 0

    def deploy(self) -> int:
        import torch

        from ocm_learner.policy import Policy
        from ocm_learner.train import load_policy

        actor, ckpt = load_policy(self.config.checkpoint)
        if ckpt['task'] != self.task.name and load_task(ckpt['task']).name != self.task.name:
            raise PeerMismatchError(f'the checkpoint is of task {ckpt["task"]}, not '
                                    f'{self.task.name}')
        policy = Policy.from_checkpoint(actor, ckpt)
        # The observation encoding the checkpoint's actor reads (ocppo: object tokens).
        env = self.make_env(self.task, ckpt['reward'], None, observation=policy.observation)
        episodes = self.config.episodes or 10
        torch.manual_seed(self.config.seed)
        rewards, successes = [], []
        k = 0
        reruns = 0  # of episode k: a seed that loses a step every time fails the run
        while k < episodes and not self.stop_requested.is_set():
            seed = self.config.seed + k
            try:
                obs, info = env.reset(seed=seed)
                total, done = 0.0, False
                while not done:
                    obs, reward, terminated, truncated, info = env.step(
                        policy.act(obs, info, True))
                    total += reward
                    done = terminated or truncated
            except PeerWaitStopped:
                break
            if info.get(STEP_LOST_KEY):  # not an outcome of the policy: run it again
                self.report({'episode': None, 'seed': seed, 'reward': total,
                             'success': False, 'steps': int(info['step']),
                             'truncated': True, 'lost': info[STEP_LOST_KEY]})
                reruns += 1
                if reruns > self.config.max_lost_in_a_row:
                    raise RuntimeError(f'episode seed {seed} lost a step {reruns} times in a '
                                       f'row: {info[STEP_LOST_KEY]}')
                continue
            k += 1
            reruns = 0
            rewards.append(total)
            successes.append(bool(info['success']))
            self.report({'episode': k, 'seed': seed, 'reward': total,
                         'success': successes[-1], 'steps': int(info['step'])})
        self.report({'summary': True, 'episodes': len(rewards),
                     'success_rate': float(np.mean(successes)) if successes else math.nan,
                     'mean_reward': float(np.mean(rewards)) if rewards else math.nan})
        return 0


class _GraphEnv(RosManipulationEnv):
    """The env `episode_seeded_vec_env` builds for a `LearnerNode` (backend from it)."""

    def __init__(self, task, backend, reward, on_episode, node: LearnerNode,
                 observation: str = 'paper'):
        super().__init__(task, node.make_backend(task), node.skills, reward=reward,
                         on_episode=on_episode, recover=node.recover,
                         max_lost_in_a_row=node.config.max_lost_in_a_row,
                         on_step=node.report_step, observation=observation)


def main(args=None) -> None:
    """Run until the work is done, or until Ctrl-C (SIGINT) or SIGTERM: exit code 0 (a
    stop writes the checkpoint first); 2 for bad parameters, for a graph that does not
    fit together (`PeerMismatchError`) and for a run folder of another run (ConfigError);
    1 when the graph fails.

    The node's own handlers turn SIGINT / SIGTERM into a stop request, polled at update
    boundaries (training) and between episodes (deploy): rclpy's default handlers would
    shut the context down mid-step, before the checkpoint could be written. A second
    signal stops at once.
    """
    node = None
    spinner = None
    code = 0
    working = False
    stop = None
    raised = []  # a second signal raises once; later ones would hit the clean-up
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node = LearnerNode()
        stop = node.stop_requested
        when = ('at the next update' if node.config.mode == 'train' else
                'after the episode under way')

        def on_signal(signum, _frame):
            if raised:
                return
            if stop.is_set():
                raised.append(signum)
                raise KeyboardInterrupt
            stop.set()
            try:  # said at once: with a long rollout the next update can be minutes away
                node.get_logger().info(f'{signal.Signals(signum).name}: stopping {when} (at '
                                       f'once while waiting for peers); a second signal '
                                       f'stops at once')
            except Exception:  # noqa: BLE001 - the stop request stands without its line
                pass
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
        # Its callbacks only complete the futures the work thread waits on: one thread
        # serves them, the EventsExecutor with about 1 ms less CPU per step than a
        # SingleThreadedExecutor (bench/profile_learner_step.py).
        executor = EXECUTORS['events'](node.context)
        executor.add_node(node)
        spinner = SpinThread(executor, node, 'learner_node_spin')
        spinner.start()  # after the assignment: a signal in between still stops it
        working = True
        code = node.run()
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except Exception as err:  # noqa: BLE001 - sorted below
        from ocm_learner.train import ConfigError

        # Exit code 2 (the supervisor never restarts it) only for what the start refused:
        # an error of the work itself (e.g. an odd scene) is a failure (1).
        if raised:
            # The second signal's KeyboardInterrupt in disguise: it landed in code that
            # wraps what it catches (a lazy import's class body raised "Error calling
            # __set_name__ ..." on CI). Still the stop at once.
            node.get_logger().info(f'stopped at once (the interrupt surfaced as '
                                   f'{type(err).__name__})')
            code = 0
        elif not working and (node is None or isinstance(
                err, (ValueError, FileNotFoundError, ParameterException, ConfigError))):
            print(f'learner_node: {clip_text(err, 2000)}', file=sys.stderr)
            code = 2
        elif isinstance(err, (PeerMismatchError, ConfigError)):  # a restart would repeat it
            node.get_logger().error(f'the graph does not fit together: {clip_text(err, 2000)}')
            code = 2
        elif working:  # RosCallError, WorldChangedError, a reward, an odd scene
            node.get_logger().error(f'the graph failed: {clip_text(err, 2000)}')
            code = 1
        else:
            raise
    finally:
        if stop is not None:  # no KeyboardInterrupt half-way through the clean-up
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda _signum, _frame: stop.set())
        # The spin thread ends and the executor goes before the node and the context: a
        # thread left inside the EventsExecutor aborts the process (`SpinThread`).
        if spinner is not None and not spinner.stop_spinning():
            # A callback still runs in the spin thread: shutting the executor down or
            # destroying the node under it would abort the process. Leave at once, with
            # the exit code (checkpoints and metrics are written and closed by now).
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code if sys.exc_info()[0] is None else 1)
        if spinner is not None:
            spinner.stop()
        if node is not None:
            node.session.close()
            node.destroy_node()
        shutdown_context()
        if stop is not None:
            # Python's finalisation puts back the default handlers of the signals it
            # handles, so a late signal would turn this exit into death by signal (-2):
            # an ignored signal it leaves alone. SIGKILL still ends a stuck exit.
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_IGN)
    sys.exit(code)


if __name__ == '__main__':
    main()
