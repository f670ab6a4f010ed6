"""A `ocm_core.backend.SkillBackend` over ROS: the skills of a running skill server.

`RosBackend` turns the protocol's calls into the graph's interfaces, through an
`ocm_ros.client.SkillClient`: ``reset`` is a ResetWorld call with the episode seed,
``execute`` an ExecuteSkill goal, or a RunSkill call (``skill_call``, below); the scene is
the one the skill server reports in each answer, put into the task's object order. With
it, `ocm_learner.envs.ManipulationEnv` drives the node graph with the same step loop as
the abstract and physics backends.

The skill server places the objects itself, by its task's sampler from the ResetWorld
seed. The env anchors its target configuration to the scene it sampled, so a reset must
make the server place that very scene: ``reset`` refuses an episode without a seed and a
scene the sampler does not draw from the seed (``options={'scene': ...}``), and checks
the server's answer (seed used, objects, and, when its perception is noise-free, the
positions).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ocm_core.backend import (
    CancelFlag,
    FeedbackFn,
    INSTANT_BACKENDS,
    scene_in_task_order,
    SkillResult,
)
from ocm_core.limits import clip_text
from ocm_core.markov import Outcome
from ocm_core.scene import Scene
from ocm_core.task import load_task
from ocm_ros.msg_conversions import unconfirmed_scene

#: Largest difference (m) between the scene the caller sampled and the one a noise-free
#: skill server (or, for ocm_skills.graph_backend, the sim node) reports after placing it
#: from the same seed (same sampler; the physics reads the poses back within 0.1 mm).
SAME_SCENE_TOLERANCE_M = 1e-3

#: The skill server's node, whose ``backend`` and ``pose_noise_std`` parameters say
#: whether its scenes are the ground truth.
SKILL_SERVER_NODE = '/skill_server'

#: How `RosBackend.execute` reaches the skill server: 'action' (an ExecuteSkill goal
#: through the action's services: feedback when asked for, and a goal the client gives up
#: on (no answer in time) is cancelled), 'service' (a RunSkill call: one round trip,
#: nothing to cancel once sent) or 'auto' (RunSkill on a server whose skills take no robot
#: time, `ocm_core.backend.INSTANT_BACKENDS`: nothing to cancel or follow, so the service's
#: single round trip; goals elsewhere, and whenever the caller asks for feedback).
SKILL_CALLS = ('auto', 'action', 'service')


class WorldBusyError(RuntimeError):
    """ResetWorld answered BUSY: a skill still runs on the arm (e.g. a goal whose client
    gave up); a later reset may succeed."""


class WorldResetFailedError(RuntimeError):
    """ResetWorld answered FAILED (e.g. the skill server's own peers are down, or it is
    shutting down); the message says why."""


class RosBackend:
    """Skills executed by the skill server of a node graph.

    Args:
        task: the task the skill server runs (a..d, a path or a Task).
        skills: an `ocm_ros.client.SkillClient` of a live session.
        pose_noise_std: the server's perception noise (m); None asks the server for its
            ``backend`` and ``pose_noise_std`` parameters at the first reset. A server on
            the ``graph`` backend reports the perception node's scene: its noise counts as
            unknown (``nan``).
        server_node: full name of the skill server's node (for those parameters).
        skill_call: one of `SKILL_CALLS`; 'auto' asks the server for its ``backend``
            parameter at the first reset of each server world (a new ``world_id``: the
            server restarted, perhaps with another backend); a server without that
            parameter or its parameter service gets goals.
    """

    name = 'ros'

    def __init__(self, task, skills, pose_noise_std: float | None = None,
                 server_node: str = SKILL_SERVER_NODE, skill_call: str = 'auto') -> None:
        if skill_call not in SKILL_CALLS:
            raise ValueError(f'skill_call must be one of {SKILL_CALLS}, got '
                             f'{clip_text(skill_call)}')
        self.task = load_task(task)
        self.skills = skills
        self.pose_noise_std = pose_noise_std
        self.server_node = server_node
        self.requested_skill_call = skill_call
        # What execute uses: 'auto' becomes 'action' or 'service' at each world's reset.
        self.skill_call = skill_call
        self._given_pose_noise_std = pose_noise_std
        self._server_backend: str | None | bool = False  # False: not asked yet
        self._server_world: str | None = None  # world id the two answers above are of
        self.scene: Scene | None = None
        self.scene_msg = None  # the SceneState of ``scene``, as the skill server sent it
        self.initial_scene: Scene | None = None  # the episode's sampled first scene
        self.reset_msg = None  # the SceneState of the last reset (world id, episode)
        # The last ExecuteSkill result or RunSkill response, as the skill server sent it.
        self.result_msg = None
        # Called with the SceneState of a skill's result just before it becomes the scene
        # (not for resets nor INTERNAL_ERROR results, which make no transition), e.g. to
        # have it scored while this process takes it in.
        self.on_result_scene: Callable[[Any], None] | None = None

    @property
    def true_scene(self) -> Scene | None:
        """The skill server's scene (the graph has no other ground truth)."""
        return self.scene

    def _take(self, scene_msg) -> Scene:
        from ocm_ros.msg_conversions import msg_to_scene

        self.scene_msg = scene_msg
        self.scene = scene_in_task_order(self.task, msg_to_scene(scene_msg))
        return self.scene

    def _parameter(self, node: str, name: str, kind: int, timeout_s: float):
        """Parameter ``name`` of ``node`` if it is declared with type ``kind``, else None
        (GetParameters answers nothing at all when one asked name is undeclared)."""
        from rcl_interfaces.msg import ParameterType
        from rcl_interfaces.srv import GetParameters

        reply = self.skills.session.call_service(
            GetParameters, f'{node.rstrip("/")}/get_parameters',
            GetParameters.Request(names=[name]), timeout_s=timeout_s)
        if len(reply.values) != 1 or reply.values[0].type != kind:
            return None
        value = reply.values[0]
        return {ParameterType.PARAMETER_DOUBLE: value.double_value,
                ParameterType.PARAMETER_STRING: value.string_value}[kind]

    def server_backend(self) -> str | None:
        """The skill server's ``backend`` parameter (asked once per server world, then kept
        until `_new_server_world` sees another); None when it declares none."""
        if self._server_backend is False:
            from rcl_interfaces.msg import ParameterType

            self._server_backend = self._parameter(self.server_node, 'backend',
                                                   ParameterType.PARAMETER_STRING,
                                                   self.skills.timeout_s)
        return self._server_backend

    def resolve_skill_call(self) -> str:
        """``skill_call`` with 'auto' decided (once per server world): 'service' on a
        server whose ``backend`` is one of `INSTANT_BACKENDS`, else 'action' (also
        when the server has no parameter service to ask: goals work on any server)."""
        if self.skill_call == 'auto':
            from ocm_ros.client import RosCallError

            try:
                backend = self.server_backend()
            except RosCallError:
                backend = None
            self.skill_call = 'service' if backend in INSTANT_BACKENDS else 'action'
        return self.skill_call

    def _new_server_world(self, world_id: str) -> None:
        """Forget what the previous server world said about itself (its backend, its
        noise, the skill call chosen from them): a new world id is a restarted server,
        which may run another backend."""
        if world_id != self._server_world:
            self._server_world = world_id
            self._server_backend = False
            self.pose_noise_std = self._given_pose_noise_std
            self.skill_call = self.requested_skill_call

    def server_pose_noise_std(self) -> float:
        """The noise (m) on the positions the skill server reports (asked once per server
        world, then kept): its ``pose_noise_std``; ``nan`` (unknown) on the ``graph``
        backend, whose scenes are the perception node's (a real camera's error is not a
        parameter) and which compares the sim node's true placement with its own sample
        itself."""
        if self.pose_noise_std is None:
            from rcl_interfaces.msg import ParameterType

            if self.server_backend() == 'graph':
                self.pose_noise_std = float('nan')
            else:
                noise = self._parameter(self.server_node, 'pose_noise_std',
                                        ParameterType.PARAMETER_DOUBLE,
                                        self.skills.timeout_s)
                if noise is None:
                    raise RuntimeError(f'{self.server_node} gave no pose_noise_std parameter')
                self.pose_noise_std = float(noise)
        return self.pose_noise_std

    def reset(self, initial_scene: Scene, seed: int | None = None) -> Scene:
        """ResetWorld with ``seed``: the server places the scene its sampler draws from
        the seed, which must be ``initial_scene``.

        Raises ValueError, before calling the server, for ``seed=None`` (the server
        would use its previous seed + 1, a scene the caller never sampled) and for an
        ``initial_scene`` that ``task.sample_initial_scene`` does not draw from ``seed``
        (a given scene: ResetWorld cannot place it). RuntimeError when the reset fails or
        the server's answer is another scene (another seed, objects or, when the server
        has no perception noise, positions more than ``SAME_SCENE_TOLERANCE_M`` away);
        `WorldBusyError` when the server answers BUSY, `WorldResetFailedError` when it
        answers FAILED (both RuntimeErrors).
        With noise (or unknown noise) the reported positions are the noisy ones and are
        not compared; a ``graph`` skill server compared the sim node's (true) placement
        with its own sample itself.
        """
        if seed is None:
            raise ValueError('the ROS backend needs an episode seed (reset(seed=...)): the '
                             'skill server places the objects from its ResetWorld seed, '
                             'and without one it would place a scene nobody sampled')
        seed = int(seed)
        drawn = self.task.sample_initial_scene(np.random.default_rng(seed))
        if not (drawn.positions.shape == initial_scene.positions.shape
                and np.allclose(drawn.positions, initial_scene.positions, rtol=0.0,
                                atol=1e-9)
                and np.allclose(drawn.quaternions, initial_scene.quaternions, rtol=0.0,
                                atol=1e-9)):
            raise ValueError(f'the ROS backend cannot start from a given scene: the skill '
                             f'server places the scene the task sampler draws from the seed '
                             f'({seed}), and this one is another (options={{"scene": ...}} '
                             f'is not supported over ROS)')
        reply = self.skills.reset_world(seed=seed)
        if not reply.success:
            error = WorldBusyError if reply.error_code == reply.BUSY else \
                WorldResetFailedError
            raise error(f'reset_world failed: {reply.error_msg}')
        if int(reply.seed) != seed:
            raise RuntimeError(f'the skill server reset with seed {int(reply.seed)}, not '
                               f'{seed}')
        self._new_server_world(reply.scene.world_id)
        self.resolve_skill_call()
        self.initial_scene = initial_scene.copy()
        self.reset_msg = reply.scene
        scene = self._take(reply.scene)
        if self.server_pose_noise_std() == 0.0:
            offset = float(np.max(np.abs(scene.positions - initial_scene.positions)))
            if offset > SAME_SCENE_TOLERANCE_M:
                raise RuntimeError(f'the skill server placed another scene for seed {seed} '
                                   f'(objects up to {offset:.3g} m away from the sampled '
                                   f'ones: another task or sampler on the server?)')
        return scene

    def execute(self, skill: str, object_id: str | None, time_budget: float | None = None,
                cancel: CancelFlag | None = None,
                feedback: FeedbackFn | None = None) -> SkillResult:
        """One ExecuteSkill goal, or with ``skill_call`` 'service' and no ``feedback`` one
        RunSkill call (the same answer in one round trip); the server checks the request
        and the preconditions."""
        self.result_msg = None
        if cancel is not None and cancel.is_set:
            return SkillResult(skill, object_id, Outcome.CANCELED, 'canceled before it started',
                               0.0)
        if feedback is None and self.skill_call == 'service':
            result = self.skills.run_skill(skill, object_id or '', float(time_budget or 0.0))
        else:
            relay = None
            if feedback is not None:
                def relay(msg):  # an ExecuteSkill.Feedback
                    feedback(msg.phase, msg.progress)
            result = self.skills.execute(skill, object_id or '', float(time_budget or 0.0),
                                         feedback=relay)
        self.result_msg = result
        duration = float(result.duration_s)
        try:
            outcome = Outcome(int(result.error_code))
        except ValueError:
            return SkillResult(skill, object_id, Outcome.INTERNAL_ERROR,
                               f'unknown error code {clip_text(result.error_code)} from the '
                               f'skill server: {result.error_msg}', duration)
        if outcome is not Outcome.SUCCESS and not result.scene.objects:
            # A graph skill server whose sim node died knows no scene until a reset: every
            # answer (INTERNAL_ERROR, BUSY, CANCELED, refused) has an empty one. The old
            # scene stays; a successful skill without a scene is an odd server (raises).
            return SkillResult(skill, object_id, outcome, f'{result.error_msg} (no scene in '
                               'the result)', duration)
        unconfirmed = unconfirmed_scene(result.scene)
        if unconfirmed is not None:
            # Poses the camera does not confirm: no transition (and no reward) is made of
            # them, and the env keeps its previous scene.
            return SkillResult(skill, object_id, Outcome.INTERNAL_ERROR,
                               f'{result.error_msg}; the scene after it is not confirmed '
                               f'by perception ({unconfirmed})', duration)
        if self.on_result_scene is not None and outcome is not Outcome.INTERNAL_ERROR:
            self.on_result_scene(result.scene)
        self._take(result.scene)
        return SkillResult(skill, object_id, outcome, result.error_msg, duration)

    def initial_scene_msg(self):
        """The episode's sampled initial scene as a SceneState of the server's episode
        (its world id and reset counter), e.g. for the reward node's SetTask."""
        from ocm_ros.msg_conversions import scene_to_msg

        return scene_to_msg(self.initial_scene, frame_id=self.reset_msg.header.frame_id,
                            episode=self.reset_msg.episode,
                            world_id=self.reset_msg.world_id)

    def close(self) -> None:
        """The session and the graph belong to the caller."""
