"""The ``graph`` skill backend: the skills over the node graph's arm and perception.

`GraphBackend` is `ocm_skills.skills.SkillExecutor` over `ocm_skills.ros_arm.RosArm` (the
sim node's trajectory, suction and reset interfaces) and the local `IKSolver`; the scene
the skills act on and return is the perception node's ``ocm/perception/scene``
(SceneState, latched), not a world of its own. So with ``skill_server`` started with
``backend:=graph``, motion crosses the graph as it would to a real UR5 driver, and the
scene comes from the camera through perception.

Lockstep: after a reset or a skill, the scene taken is the first perception scene of the
arm's world and episode whose ``commands_done`` is at least the count of the last
completed command (and whose TCP is the arm state's of that command), never the latest
message, hopefully.

``reset(initial_scene, seed)`` calls the sim node's ``ocm/sim/reset_world`` with the seed
(the sim places the objects by the task's sampler) and checks that the sim placed
``initial_scene``: same objects, positions within `SAME_SCENE_TOLERANCE_M`. A sim node that
is missing, dies or restarts gives an error (reset: `GraphUnavailableError`; a skill: an
INTERNAL_ERROR result with the reason) within a few seconds, never a hang; the next reset
against a new sim node works again. While the newest perception scene is stale or misses
objects, every skill but ``arm_init`` is refused with INTERNAL_ERROR and the reason
(`GraphBackend.perception_refusal`). It is the entry point ``graph`` of the group
``ocm.skill_backends``.

``AbstractGraphBackend`` (entry point ``graph_abstract``) is the same over a sim node
with the abstract world (``sim_node backend:=abstract``): each skill is one transition of
the model, asked of the sim node (``ocm/sim/run_skill``) instead of motion; the reset, the
lockstep, the perception scene and its refusals are the graph backend's.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from ocm_core.backend import (
    BackendUnavailableError,
    CancelFlag,
    check_request,
    FeedbackFn,
    scene_in_task_order,
    SkillResult,
)
from ocm_core.limits import clip_text
from ocm_core.markov import Outcome
from ocm_core.scene import Scene
from ocm_core.task import load_task
from ocm_interfaces.msg import SceneState
from ocm_ros.msg_conversions import msg_to_scene, pose_to_arrays, unconfirmed_scene
from ocm_ros.qos import LATCHED_STATE_QOS
from ocm_ros.ros_backend import SAME_SCENE_TOLERANCE_M
from ocm_skills.ik import IKSolver
from ocm_skills.ros_arm import (
    ArmCommandError,
    ArmConnectionError,
    HEARTBEAT_TIMEOUT_S,
    RosArm,
)
from ocm_skills.skills import SkillConfig, SkillExecutor

#: The perception scene's TCP must be the arm state's of the same command within this (m).
SAME_TCP_TOLERANCE_M = 1e-4
#: Seconds to wait for the perception scene that reflects the last command.
SCENE_TIMEOUT_S = 5.0
#: Seconds a skill waits for a stale or incomplete perception scene to become whole again
#: before it is refused (a camera frame late under load is no reason to refuse).
PERCEPTION_GRACE_S = 2.0
#: The perception node's scene topic (relative name).
PERCEPTION_SCENE_TOPIC = 'ocm/perception/scene'


class GraphUnavailableError(BackendUnavailableError):
    """The sim or perception node is missing, gone, or placed another scene."""


class GraphBackend:
    """Skills executed through the sim node's arm interfaces, scenes from perception.

    Args:
        task: the task the graph runs (a..d, a path or a Task); the sim and perception
            nodes must run the same one.
        context: rclpy context of the private client node (the skill server's); None
            creates one.
        namespace: namespace of the graph's interfaces (the skill server's namespace).
        skill_config: motion parameters of the skills.
        heartbeat_timeout_s: seconds without an arm state before the sim counts as gone.
        scene_timeout_s: seconds to wait for the perception scene after a command.
    """

    name = 'graph'

    def __init__(self, task='b', context=None, namespace: str = '',
                 skill_config: SkillConfig | None = None,
                 heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S,
                 scene_timeout_s: float = SCENE_TIMEOUT_S) -> None:
        self.task = load_task(task)
        self.scene_timeout_s = float(scene_timeout_s)
        self.arm = RosArm(context, namespace, node_name='skill_server_arm',
                          heartbeat_timeout_s=heartbeat_timeout_s)
        self.ik, self.executor = self._make_skills(skill_config)
        self._scenes = threading.Condition()
        self._newest_scene: SceneState | None = None
        self.arm.node.create_subscription(SceneState, PERCEPTION_SCENE_TOPIC, self._on_scene,
                                          LATCHED_STATE_QOS)
        self.scene: Scene | None = None
        self.scene_msg: SceneState | None = None  # the perception message of ``scene``

    def _make_skills(self, skill_config: SkillConfig | None):
        """(IK solver, skill executor) of the motion skills over the arm."""
        ik = IKSolver()
        return ik, SkillExecutor(self.arm, ik, skill_config)

    @property
    def true_scene(self) -> Scene | None:
        """The perceived scene: the graph has no other ground truth (noise-free perception
        is the truth)."""
        return self.scene

    def _on_scene(self, msg: SceneState) -> None:
        with self._scenes:
            self._newest_scene = msg
            self._scenes.notify_all()

    def _reflects(self, msg: SceneState, state) -> bool:
        """``msg`` shows the world after the arm's last command (arm state ``state``)."""
        world_id, episode, count = self.arm.world_key
        if (msg.world_id, msg.episode) != (world_id, episode) or msg.commands_done < count:
            return False
        ee, _ = pose_to_arrays(msg.ee_pose)
        tcp, _ = pose_to_arrays(state.ee_pose)
        return bool(np.max(np.abs(ee - tcp)) <= SAME_TCP_TOLERANCE_M)

    def _take_scene(self, what: str) -> Scene:
        """Wait for the perception scene of the last command; it becomes ``scene``."""
        state = self.arm.state
        deadline = time.monotonic() + self.scene_timeout_s
        with self._scenes:
            while True:
                msg = self._newest_scene
                if msg is not None and self._reflects(msg, state):
                    break
                remaining = deadline - time.monotonic()
                if self.arm.stopping_reason():
                    raise GraphUnavailableError(f'{what}: {self.arm.stopping_reason()}')
                if remaining <= 0.0:
                    world_id, episode, count = self.arm.world_key
                    seen = ('none' if msg is None else
                            f'world {clip_text(msg.world_id)} episode {msg.episode} '
                            f'commands_done {msg.commands_done}')
                    raise GraphUnavailableError(
                        f'{what}: no perception scene of world {clip_text(world_id)} episode '
                        f'{episode} with commands_done >= {count} on {PERCEPTION_SCENE_TOPIC}'
                        f' within {self.scene_timeout_s:g} s (newest: {seen}); is the '
                        'perception node up, for the same task?')
                self._scenes.wait(min(remaining, 0.05))
        try:
            scene = scene_in_task_order(self.task, msg_to_scene(msg))
        except ValueError as err:
            raise GraphUnavailableError(f'{what}: the perception scene does not fit task '
                                        f'{self.task.name}: {err}') from err
        self.scene, self.scene_msg = scene, msg
        return scene

    def perception_refusal(self) -> str | None:
        """Why no skill may be planned on the scene now, or None.

        The newest perception message of the scene's world and episode says whether the
        data is stale or objects are missing (their poses are the last ones seen). A skill
        that moves among the objects is then refused: planning on a pose the camera no
        longer confirms is what a real cell must not do. ``arm_init`` needs no object pose
        and is never refused for it."""
        deadline = time.monotonic() + PERCEPTION_GRACE_S
        with self._scenes:
            while True:
                reason = self._refusal_of(self._newest_scene)
                remaining = deadline - time.monotonic()
                if reason is None or remaining <= 0.0 or self.arm.stopping_reason():
                    return reason
                self._scenes.wait(min(remaining, 0.05))

    def _refresh_scene(self) -> bool:
        """Take the newest perception scene as ``scene`` when it shows the arm's state now,
        sees every object and is fresh, and is not ``scene`` already: the scene of the last
        command may hold poses the camera had lost then (True when it changed)."""
        with self._scenes:
            msg = self._newest_scene
        if (msg is None or msg is self.scene_msg or unconfirmed_scene(msg) is not None
                or self.arm.state is None or not self._reflects(msg, self.arm.state)):
            return False
        try:
            scene = scene_in_task_order(self.task, msg_to_scene(msg))
        except ValueError:
            return False
        if self.scene is not None and scene.held != self.scene.held:
            return False  # nothing changed the grasp since: keep the command's verdict
        self.scene, self.scene_msg = scene, msg
        return True

    def _refusal_of(self, msg: SceneState | None) -> str | None:
        if msg is None or self.scene_msg is None or (msg.world_id, msg.episode) != (
                self.scene_msg.world_id, self.scene_msg.episode):
            return None
        reason = unconfirmed_scene(msg)
        if reason is None:
            return None
        return (f'the perception scene is not confirmed ({reason}): no skill is planned on '
                'poses the camera does not confirm until it does')

    def reset(self, initial_scene: Scene, seed: int | None = None) -> Scene:
        """The sim node places the objects from ``seed`` (the task's sampler), arm home;
        ``initial_scene`` must be what that gives. Returns the perception scene of the
        new episode. Raises `GraphUnavailableError` (sim or perception missing or gone, or
        another scene placed) and ValueError (no seed)."""
        if seed is None:
            raise ValueError('the graph backend needs a seed: the sim node places the '
                             "objects itself, by the task's sampler from the seed")
        # A reset that was asked for ends the old episode whatever its outcome: the sim
        # node may have placed the new one even when its answer is lost or late, and no
        # skill may plan on the old scene then (a skill asks for a reset instead).
        self.scene = self.scene_msg = None
        try:
            reply = self.arm.reset_world(int(seed))
        except (ArmConnectionError, ArmCommandError) as err:
            raise GraphUnavailableError(f'reset: {err}') from err
        try:
            self._check_world_kind()
            self._check_placed(initial_scene, reply)
            try:
                self._take_scene('reset')
            except ArmConnectionError as err:
                raise GraphUnavailableError(f'reset: {err}') from err
            # An episode starts only on poses the camera confirms (as a skill plans only
            # on them): wait the grace for them, then fail the reset.
            refusal = self.perception_refusal()
            if refusal is not None:
                raise GraphUnavailableError(f'reset: {refusal}')
        except GraphUnavailableError:
            self.scene = self.scene_msg = None  # _take_scene may have taken one meanwhile
            raise
        self._refresh_scene()
        return self.scene

    def _check_world_kind(self) -> None:
        """The sim node must run the world these skills need: a physics one (joints)."""
        if not self.arm.state.joint_names:
            raise GraphUnavailableError(
                'reset: the sim node runs the abstract world (no joints to move); its skills '
                'are transitions: start the skill server with backend:=graph_abstract')

    def _check_placed(self, initial_scene: Scene, reply) -> None:
        try:
            placed = scene_in_task_order(self.task, msg_to_scene(reply.scene))
        except ValueError as err:
            raise GraphUnavailableError(f'reset: the sim node runs another task than '
                                        f'{self.task.name}: {err}') from err
        wanted = scene_in_task_order(self.task, initial_scene)
        error = float(np.max(np.abs(placed.positions - wanted.positions)))
        if error > SAME_SCENE_TOLERANCE_M:
            k = int(np.argmax(np.max(np.abs(placed.positions - wanted.positions), axis=1)))
            raise GraphUnavailableError(
                f'reset: the sim node placed another scene than asked for (seed '
                f'{reply.seed}): {self.task.object_ids[k]} is {error:.4f} m off; the sim '
                "node must run the same task, and the scene must be the task's sample of "
                'the seed')

    def execute(self, skill: str, object_id: str | None, time_budget: float | None = None,
                cancel: CancelFlag | None = None,
                feedback: FeedbackFn | None = None) -> SkillResult:
        if self.scene is None:
            return SkillResult(skill, None, Outcome.INTERNAL_ERROR,
                               'no scene yet: the world has not been reset (is the sim node '
                               'up?)', 0.0)
        outcome, message, _k, _obj = check_request(skill, object_id, self.scene, time_budget)
        oid = None if skill == 'arm_init' else (object_id or None)
        if outcome != Outcome.SUCCESS:
            return SkillResult(skill, oid, outcome, message, 0.0)
        if skill != 'arm_init':
            refusal = self.perception_refusal()
            if refusal is not None:
                return SkillResult(skill, oid, Outcome.INTERNAL_ERROR, f'{skill}: {refusal}',
                                   0.0)
            if self._refresh_scene():  # plan on the poses the camera confirms now
                outcome, message, _k, _obj = check_request(skill, object_id, self.scene,
                                                           time_budget)
                if outcome != Outcome.SUCCESS:
                    return SkillResult(skill, oid, outcome, message, 0.0)
        if cancel is not None and cancel.is_set:
            return SkillResult(skill, oid, Outcome.CANCELED, 'canceled before it started', 0.0)
        wall0 = time.perf_counter()
        try:
            result = self._run_skill(skill, oid, time_budget, cancel, feedback)
        except (ArmConnectionError, ArmCommandError) as err:
            # The world is unknown now: forget the scene and the lockstep count, so that
            # no later skill plans on the old scene or takes an arm state from before
            # its command; only a reset (which re-reads both) serves skills again.
            self.scene = self.scene_msg = None
            self.arm.forget_state()
            return SkillResult(skill, oid, Outcome.INTERNAL_ERROR,
                               f'{skill}: arm interface failed: {err}', 0.0,
                               time.perf_counter() - wall0)
        try:
            self._take_scene(skill)
        except (GraphUnavailableError, ArmConnectionError) as err:
            result.outcome, result.message = Outcome.INTERNAL_ERROR, str(err)
        return result

    def _run_skill(self, skill: str, oid: str | None, time_budget: float | None,
                   cancel: CancelFlag | None, feedback: FeedbackFn | None) -> SkillResult:
        """The skill itself, on the checked scene: motion over the arm interface."""
        return self.executor.execute(skill, oid, self.scene, cancel=cancel,
                                     time_budget=time_budget or None, feedback=feedback)

    def interrupt(self) -> None:
        """End the waits for the sim and perception nodes at once (the owner stops)."""
        self.arm.interrupt()
        with self._scenes:
            self._scenes.notify_all()

    def close(self) -> None:
        """Stop the client node and disconnect the IK's PyBullet client."""
        self.arm.close()
        if self.ik is not None:
            self.ik.close()


class AbstractGraphBackend(GraphBackend):
    """The graph backend over a sim node with the abstract world: skills as the sim
    node's transitions (``ocm/sim/run_skill``), no motion and no IK (module docstring)."""

    name = 'graph_abstract'

    def _make_skills(self, skill_config: SkillConfig | None):
        return None, None

    def _check_world_kind(self) -> None:
        if self.arm.state.joint_names:
            raise GraphUnavailableError(
                'reset: the sim node runs the physics world (it reports joints), which has '
                'no transitions to ask for: start it with backend:=abstract, or the skill '
                'server with backend:=graph')

    def _run_skill(self, skill: str, oid: str | None, time_budget: float | None,
                   cancel: CancelFlag | None, feedback: FeedbackFn | None) -> SkillResult:
        wall0 = time.perf_counter()
        if feedback is not None:
            feedback('transition', 0.0)  # the in-process abstract backend's one phase
        response = self.arm.run_transition(skill, oid or '', time_budget or 0.0)
        try:
            outcome = Outcome(int(response.error_code))
        except ValueError:
            return SkillResult(skill, oid, Outcome.INTERNAL_ERROR,
                               f'{skill}: the sim node answered with the unknown code '
                               f'{response.error_code}', 0.0, time.perf_counter() - wall0)
        return SkillResult(skill, oid, outcome, response.error_msg,
                           float(response.duration_s), time.perf_counter() - wall0)
