"""Skill server: the arm_init / move / pick / place skills as a ROS action and service.

Interfaces (names relative to the node's namespace):
- action ``ocm/execute_skill`` (ocm_interfaces/action/ExecuteSkill), with feedback and
  cancel;
- service ``ocm/run_skill`` (ocm_interfaces/srv/RunSkill): the same request in one round
  trip, for the shell and for the learner on the abstract backend (its skills take no
  robot time: nothing to follow or cancel);
- service ``ocm/reset_world`` (ocm_interfaces/srv/ResetWorld): new object placement from a
  seed, arm home;
- topic ``ocm/scene`` (ocm_interfaces/msg/SceneState, transient-local): the scene after
  every reset and skill, latched for late subscribers. Every scene carries the
  ``world_id`` of this start of the node (a UUID) and the reset counter ``episode``.

The skills run on a `ocm_core.backend.SkillBackend` named by the ``backend`` parameter
(any installed entry point of ``ocm.skill_backends``, `ocm_core.backend.backend_factories`:
abstract, physics, graph); a reset places the objects by
the task's sampler from the ResetWorld seed and hands that scene to the backend.

With ``backend:=graph`` (`ocm_skills.graph_backend`) the node owns no world: the skills
drive the sim node's ``ocm/arm/follow_joint_trajectory`` action and ``ocm/arm/set_suction``
service, a reset is the sim node's ``ocm/sim/reset_world``, and every scene (results,
``ocm/scene``) is the perception node's ``ocm/perception/scene`` message that reflects the
last command, with its world_id, episode, seq and commands_done. The node starts serving
at once and makes its first reset (``seed``) as soon as the sim and perception nodes
answer, retrying every ``GRAPH_RETRY_S`` and saying what it waits for; the first scene on
``ocm/scene`` means it is ready. Until then a skill ends INTERNAL_ERROR ("no scene yet").
A sim node that dies mid-skill gives an INTERNAL_ERROR result within ``sim_timeout_s``
plus a few seconds; a ResetWorld against a new sim node works again.

One goal at a time on one arm: a lock guards the backend. A request that finds the arm
busy is accepted and answered at once with error code BUSY: an action goal ends ABORTED
with a BUSY result (a result says why, a bare rejection would not). Bad requests (unknown
skill or object, names longer than ``limits.MAX_NAME_CHARS``, a time budget that is NaN,
negative or above ``limits.MAX_TIMEOUT_S``, a seed outside [-1, ``limits.MAX_SEED``],
an impossible skill) get an error result, and the node keeps serving. An exception
anywhere in a callback, or a result that cannot be serialised, becomes an INTERNAL_ERROR
result (FAILED for a reset); request values are quoted only through ``limits.clip_text``.

Cancel is per goal: a cancel request marks that goal (CANCELING) and only that goal's
skill sees it, at its next check (between phases and at every physics step). A goal
whose cancel arrived before its skill started ends CANCELED without moving the arm.

Feedback: the physics backend reports each phase of a skill as it starts
(``ocm_skills.skills.PHASES``: lift, approach or transit, lower, descend, grasp or
release, retreat) with a progress in [0, 1] that never decreases; the abstract backend
reports its one phase, ``transition``. Every goal, a BUSY, canceled or failed one too,
ends with the feedback ``('done', 1.0)`` before its result.

A finished goal's result is kept for ``result_timeout_s`` (2 s; rclpy's default is
900 s): every kept goal is sent in each goal-status message and walked on each action
event, so a long retention makes every goal slower than the one before
(``bench/bench_action_retention.py``). A client asks for the result when its goal is
accepted; one that asks later than that gets STATUS_UNKNOWN.

SIGINT and SIGTERM stop the node in order: the spin ends, the running skill is canceled
and its goal answered (CANCELED), the world is closed once no skill can touch it, every
callback returns, and only then does the context go down; the process exits with 0.
"""
from __future__ import annotations

from dataclasses import dataclass
import re
import sys
import threading
import uuid

import numpy as np
from rclpy.action import CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.logging import LoggingSeverity
from rclpy.node import Node

from ocm_core.backend import (
    backend_factories,
    BackendUnavailableError,
    CancelFlag,
    INSTANT_BACKENDS,
    make_backend,
    SkillResult,
    validate_request,
)
from ocm_core.fields import doc_field
from ocm_core.limits import (
    clip_text,
    EPISODE_MODULUS,
    MAX_ECHO_CHARS,
    MAX_NAME_CHARS,
    MAX_POSE_NOISE_STD_M,
    MAX_SEED,
    MAX_TIMEOUT_S,
    MIN_TIMEOUT_S,
)
from ocm_core.markov import Outcome
from ocm_interfaces.action import ExecuteSkill
from ocm_interfaces.msg import SceneState
from ocm_interfaces.srv import ResetWorld, RunSkill
from ocm_ros.action_server import KeptResultsActionServer
from ocm_ros.msg_conversions import scene_to_msg
from ocm_ros.node_config import (
    declare_config,
    error_response,
    guarded,
    serialisation_error,
)
from ocm_ros.node_runtime import (
    CallbackTracker,
    finish_goal,
    GoalCancel,
    log_at,
    log_failure,
    loggable,
    reset_seed,
    run_node,
    STOP_TIMEOUT_S,
)
from ocm_ros.qos import LATCHED_STATE_QOS
from ocm_skills.ros_arm import HEARTBEAT_TIMEOUT_S

#: Backends of the ``backend`` parameter: the installed entry points of
#: ``ocm.skill_backends`` (abstract, physics).
BACKENDS = tuple(sorted(backend_factories()))
#: Backends over the node graph (``ocm_skills.graph_backend``): no world of their own; the
#: first reset waits for the sim and perception nodes.
GRAPH_SKILL_BACKENDS = ('graph', 'graph_abstract')

#: Seconds a finished goal's result stays available. Clients ask for the result as soon
#: as the goal is accepted (rclpy's ActionClient, SkillClient, ``ocm action``): the
#: request waits on the server for the result, or arrives a few ms after an instant goal
#: (p95 50 ms on the loaded 2-core machine). Every kept goal costs each later goal time
#: (rcl publishes all kept goals in every status message, and clients parse them): with
#: 900 s the median rose from 18 ms to 212 ms within 2,500 goals, with 10 s it stayed at
#: about 25 ms and with 2 s at about 17 ms (bench/bench_action_retention.py).
RESULT_TIMEOUT_S = 2.0

#: Seconds between two attempts of the graph backend's first reset (sim or perception
#: node not up yet).
GRAPH_RETRY_S = 1.0

#: A ROS frame name: words of letters, digits and underscores, joined by '/'.
FRAME_ID_PATTERN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')


@dataclass
class SkillServerConfig:
    """Parameters of the skill server (all but default_timeout_s are read at start)."""

    task: str = doc_field('b', 'Task whose objects populate the world (a..d or a file).',
                          read_only=True)
    backend: str = doc_field('physics', "Skill backend: 'physics' (PyBullet UR5), 'abstract' "
                             '(no motion) or another installed ocm.skill_backends entry point.',
                             choices=BACKENDS, read_only=True)
    seed: int = doc_field(0, 'Seed of the initial object placement.', low=0, high=MAX_SEED,
                          read_only=True)
    default_timeout_s: float = doc_field(
        30.0, f'Skill time budget (s, more than 0, at most {MAX_TIMEOUT_S:g}) when a goal '
        'gives 0.', low=MIN_TIMEOUT_S, high=MAX_TIMEOUT_S)
    pose_noise_std: float = doc_field(
        0.0, 'Std (m) of Gaussian noise on perceived poses (physics backend).', low=0.0,
        high=MAX_POSE_NOISE_STD_M, read_only=True)
    real_time_factor: float = doc_field(
        0.0, 'Pace the physics to the wall clock (physics backend): 1 = real time, '
        '0 = as fast as the CPU allows.', low=0.0, high=100.0, read_only=True)
    frame_id: str = doc_field('base_link', 'Frame of the published poses (a ROS frame name).',
                              read_only=True)
    result_timeout_s: float = doc_field(
        RESULT_TIMEOUT_S, 'Seconds a finished goal keeps its result for a late client.',
        low=1.0, high=900.0, read_only=True)
    sim_timeout_s: float = doc_field(
        HEARTBEAT_TIMEOUT_S, 'Graph backend: seconds without an arm state from the sim node '
        'before it counts as gone.', low=0.5, high=60.0, read_only=True)


def check_frame_id(frame_id: str) -> str | None:
    """None when ``frame_id`` is a usable frame name, else the reason."""
    if len(frame_id) > MAX_NAME_CHARS or not FRAME_ID_PATTERN.fullmatch(frame_id):
        return (f'parameter frame_id must be a frame name (letters, digits, _ and /, at most '
                f'{MAX_NAME_CHARS} characters), got {clip_text(frame_id)}')
    return None


def short(value: str) -> str:
    """A request value as it may appear in a log line: as is when short, else clipped."""
    if isinstance(value, str) and len(value) <= MAX_ECHO_CHARS and value.isprintable():
        return value
    return clip_text(value)


def sendable_result(result_msg, error_code: int = int(Outcome.INTERNAL_ERROR)):
    """``(result_msg, None)`` when it serialises, else ``(error result, reason)``.

    rclpy serialises an action result after the execute callback returned, where a
    failure cannot be answered any more: the client would wait for a result forever.
    """
    reason = serialisation_error(result_msg)
    if reason is None:
        return result_msg, None
    # The reason is built from repr()s, but keep the fallback plain ASCII to be sure.
    text = f'internal error: result not sendable: {reason}'
    fallback = error_response(result_msg, error_code,
                              text.encode('ascii', 'backslashreplace').decode('ascii'))
    if serialisation_error(fallback) is not None:
        fallback = error_response(result_msg, error_code, 'internal error: result not sendable')
    return fallback, reason


class SkillServerNode(Node):
    """Thin ROS wrapper around a skill backend (`ocm_core.backend.SkillBackend`).

    ``node_kwargs`` go to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ...).
    """

    def __init__(self, **node_kwargs) -> None:
        super().__init__('skill_server', **node_kwargs)
        self.config = declare_config(self, SkillServerConfig)
        reason = check_frame_id(self.config.frame_id)
        if reason is not None:
            raise ValueError(reason)
        kwargs = {}
        if self.config.backend == 'physics':
            kwargs = {'pose_noise_std': self.config.pose_noise_std,
                      'real_time_factor': self.config.real_time_factor}
        elif self.config.backend in GRAPH_SKILL_BACKENDS:
            # The backend's client node lives in this context and namespace, on its own
            # executor thread: a skill waits for the sim inside this node's callbacks.
            kwargs = {'context': self.context, 'namespace': self.get_namespace(),
                      'heartbeat_timeout_s': self.config.sim_timeout_s}
        self.backend = make_backend(self.config.backend, self.config.task, **kwargs)
        task = self.backend.task
        self.world_id = uuid.uuid4().hex  # new at every start: names this world
        self._shapes = {o.id: o.shape for o in task.all_objects}
        self._colors = {o.id: o.color for o in task.all_objects}
        self._arm_lock = threading.Lock()
        self._stopping = threading.Event()  # set once: no new skill starts
        self._closed = False  # the backend is closed (under the arm lock)
        self._callbacks = CallbackTracker()  # callbacks running now (see wait_idle)
        # The callbacks that may run for long (a skill, a reset); every other callback
        # of this node is quick (`quick_callback`). The execute callback runs as a task,
        # in the pool (on the abstract backend: see below).
        group = self.long_callbacks = ReentrantCallbackGroup()
        # The abstract model's skills and resets take microseconds: with that backend
        # RunSkill, resets and the goals' execute callbacks run in the spin thread too
        # (a goal's after the rest of its take: a cancel taken with it comes first).
        self._all_quick = self.config.backend in INSTANT_BACKENDS
        self.scene_pub = self.create_publisher(SceneState, 'ocm/scene', LATCHED_STATE_QOS)
        self.action_server = KeptResultsActionServer(
            self, ExecuteSkill, 'ocm/execute_skill', execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel,
            callback_group=ReentrantCallbackGroup(),
            result_timeout=float(self.config.result_timeout_s),
            execute_inline=lambda: self._all_quick)
        self.create_service(RunSkill, 'ocm/run_skill', self._on_run_skill,
                            callback_group=group)
        self.create_service(ResetWorld, 'ocm/reset_world', self._on_reset_world,
                            callback_group=group)
        self._seed = int(self.config.seed)
        self._episode = 0  # world resets so far; SceneState.episode
        self._graph = self.config.backend in GRAPH_SKILL_BACKENDS
        self._ready = False  # the first reset is done: there is a scene
        self._waiting_reason = None
        self._retry_timer = None
        if self._graph:
            # Never block the start on a peer: reset once the sim and perception answer.
            self.get_logger().info(f'skill server started: task {task.name}, graph backend; '
                                   'waiting for the sim and perception nodes')
            self._retry_timer = self.create_timer(GRAPH_RETRY_S, self._on_retry_reset,
                                                  callback_group=group)
            return
        with self._arm_lock:
            self._reset_backend(self._seed)
            self._ready = True
            self._publish_scene()
        self._log_ready()

    def _log_ready(self) -> None:
        self.get_logger().info(f'skill server ready: task {self.backend.task.name}, '
                               f'{self.config.backend} backend, seed {self._seed}, '
                               f'world {self._scene_msg().world_id or self.world_id}')

    def _on_retry_reset(self) -> None:
        """Graph backend: the first reset, retried until the sim and perception answer."""
        with self._callbacks.tracked():
            if self._ready or self._stopping.is_set():
                if self._retry_timer is not None:
                    self._retry_timer.cancel()
                return
            if not self._arm_lock.acquire(blocking=False):
                return  # a ResetWorld (or a skill) holds the arm: it may do the job
            try:
                if self._ready:
                    return
                self._reset_backend(self._seed)
                self._ready = True
                self._publish_scene()
            except Exception as err:  # noqa: BLE001 - a missing peer: say so, retry
                reason = f'{type(err).__name__}: {clip_text(err, 300)}'
                if reason != self._waiting_reason and self.context.ok():
                    self.get_logger().warning(f'first reset not done yet, retrying: {reason}')
                self._waiting_reason = reason
                return
            finally:
                self._arm_lock.release()
            self._retry_timer.cancel()
            self._log_ready()

    # -- helpers ------------------------------------------------------------------------
    def _reset_backend(self, seed: int) -> None:
        """Objects placed anew by the task's sampler from ``seed``, arm home; the seed
        also seeds the backend's perception noise."""
        task = self.backend.task
        self.backend.reset(task.sample_initial_scene(np.random.default_rng(seed)), seed)

    def _scene_msg(self):
        if self._graph:
            # The perception node's scene, as it came: its world, episode, seq and
            # commands_done say which world state it shows. Empty before the first reset.
            msg = self.backend.scene_msg
            return SceneState() if msg is None else msg
        return scene_to_msg(self.backend.scene, self._shapes, self._colors,
                            self.config.frame_id, self.get_clock().now().to_msg(),
                            episode=self._episode, world_id=self.world_id)

    def _publish_scene(self, scene_msg=None) -> None:
        """Publish ``scene_msg`` (default: the scene now) on ``ocm/scene``."""
        # On Ctrl-C the context goes down while a skill may still be finishing.
        if not self.context.ok() or self.backend.scene is None:
            return
        try:
            self.scene_pub.publish(self._scene_msg() if scene_msg is None else scene_msg)
        except Exception as err:  # noqa: BLE001 - the context may go down meanwhile
            if self.context.ok():
                raise
            del err

    def _stopped_result(self, skill: str) -> SkillResult:
        return SkillResult(skill, None, Outcome.CANCELED, 'the skill server is shutting down',
                           0.0)

    def _run(self, skill: str, object_id: str, timeout_s: float, cancel: CancelFlag,
             feedback=None):
        """Execute one skill; the caller holds the arm lock.

        Returns ``(SkillResult, SceneState after it)``: the scene published on
        ``ocm/scene`` is the one the answer carries (built once). Raises only when the
        scene cannot be built or published.
        """
        outcome, message = validate_request(skill, object_id, timeout_s)
        if outcome != Outcome.SUCCESS:
            result = SkillResult(skill, None, outcome, message, 0.0)
        elif self._stopping.is_set():
            result = self._stopped_result(skill)
        else:
            budget = float(timeout_s) if timeout_s else self.config.default_timeout_s
            try:
                result = self.backend.execute(skill, object_id, time_budget=budget,
                                              cancel=cancel, feedback=feedback)
            except Exception as err:  # noqa: BLE001 - answered as an error, keep serving
                log_failure(self, f'{short(skill)}({short(object_id)})', err)
                result = SkillResult(skill, None, Outcome.INTERNAL_ERROR,
                                     f'internal error: {type(err).__name__}: '
                                     f'{clip_text(err, 200)}', 0.0)
        scene_msg = self._scene_msg()
        self._publish_scene(scene_msg)
        text = (f'{short(skill)}({short(object_id)}): {result.outcome.name} '
                f'{result.message}').rstrip()
        if self.context.ok():
            # log_at: rclpy's own log() costs about 0.4 ms per line (it inspects frames).
            log_at(self.get_logger(), LoggingSeverity.INFO if result.success
                   else LoggingSeverity.WARN, text)
        return result, scene_msg

    def _fill(self, response, result, scene_msg=None) -> None:
        response.success = bool(result.success)
        response.error_code = int(result.outcome)
        response.error_msg = result.message
        response.duration_s = float(result.duration)
        response.scene = self._scene_msg() if scene_msg is None else scene_msg

    def _busy(self, response):
        response.success = False
        response.error_code = int(Outcome.BUSY)  # ResetWorld.Response.BUSY is the same
        response.error_msg = 'the arm is busy with another skill; try again later'
        response.scene = self._scene_msg()
        return response

    # -- action -------------------------------------------------------------------------
    def _on_goal(self, goal_request) -> GoalResponse:
        # Accept every goal, busy arm or not: the execute callback answers a goal that
        # finds the arm taken with a BUSY result (ABORTED, with a code and a message),
        # which a bare rejection could not carry. Deciding here would not spare that
        # path: the arm may be taken between acceptance and execution.
        return GoalResponse.ACCEPT

    def _on_cancel(self, _goal_handle) -> CancelResponse:
        # rclpy then marks that goal CANCELING; its GoalCancel flag reads the mark.
        return CancelResponse.ACCEPT

    def _execute(self, goal_handle):
        """Run one goal. Whatever happens, the goal ends with a result that can be sent."""
        with self._callbacks.tracked():
            return self._execute_tracked(goal_handle)

    def _execute_tracked(self, goal_handle):
        try:
            result_msg = self._execute_goal(goal_handle)
        except Exception as err:  # noqa: BLE001 - answered as an error, keep serving
            log_failure(self, 'execute_skill', err)
            result_msg = error_response(ExecuteSkill.Result(), int(Outcome.INTERNAL_ERROR),
                                        f'internal error: {type(err).__name__}: '
                                        f'{clip_text(err, 200)}')
        result_msg, reason = sendable_result(result_msg)
        if reason is not None and self.context.ok():
            self.get_logger().error(f'execute_skill: result not sendable: {reason}')
        finish_goal(self, goal_handle, result_msg, int(Outcome.CANCELED), 'execute_skill',
                    self._stopping)
        return result_msg

    def _execute_goal(self, goal_handle):
        goal = goal_handle.request
        result_msg = ExecuteSkill.Result()
        last_progress = [0.0]

        def feedback(phase: str, progress: float) -> None:
            # Progress never goes back, and a lost feedback never fails the skill.
            progress = min(1.0, max(last_progress[0], float(progress)))
            last_progress[0] = progress
            if not self.context.ok():
                return
            try:
                goal_handle.publish_feedback(
                    ExecuteSkill.Feedback(phase=str(phase), progress=progress))
            except Exception:  # noqa: BLE001 - the server may be going down
                pass

        try:
            if not self._arm_lock.acquire(blocking=False):
                return self._busy(result_msg)
            try:
                cancel = GoalCancel(self._stopping, goal_handle)
                scene_msg = None
                if self._stopping.is_set():
                    result = self._stopped_result(goal.skill)
                elif cancel.is_set:
                    result = SkillResult(goal.skill, None, Outcome.CANCELED,
                                         'canceled before it started', 0.0)
                else:
                    result, scene_msg = self._run(goal.skill, goal.object_id, goal.timeout_s,
                                                  cancel, feedback)
                self._fill(result_msg, result, scene_msg)
            finally:
                self._arm_lock.release()
            return result_msg
        finally:
            feedback('done', 1.0)  # whatever the path: the docstring's promise

    # -- services -----------------------------------------------------------------------
    def _on_run_skill(self, request, response):
        with self._callbacks.tracked():
            return self._run_skill(request, response)

    @guarded(int(Outcome.INTERNAL_ERROR))
    def _run_skill(self, request, response):
        if not self._arm_lock.acquire(blocking=False):
            return self._busy(response)
        try:
            result, scene_msg = self._run(request.skill, request.object_id,
                                          request.timeout_s, GoalCancel(self._stopping))
            self._fill(response, result, scene_msg)
        finally:
            self._arm_lock.release()
        return response

    def _on_reset_world(self, request, response):
        with self._callbacks.tracked():
            return self._reset_world(request, response)

    @guarded(ResetWorld.Response.FAILED)
    def _reset_world(self, request, response):
        new_seed, reason = reset_seed(int(request.seed), self._seed)
        if new_seed is None:
            return error_response(response, ResetWorld.Response.FAILED, reason)
        if not self._arm_lock.acquire(blocking=False):
            return self._busy(response)
        try:
            # Under the arm lock: -1 means the seed after the last reset, and a reset that
            # finished meanwhile may have changed it since the check above.
            new_seed, _reason = reset_seed(int(request.seed), self._seed)
            if self._stopping.is_set():
                return error_response(response, ResetWorld.Response.FAILED,
                                      'the skill server is shutting down')
            self._reset_backend(new_seed)
            self._seed = new_seed
            self._episode = (self._episode + 1) % EPISODE_MODULUS
            first = not self._ready
            self._ready = True
            # The scene of this reset, taken under the arm lock: once it is released another
            # reset or a skill may change the world before this reply goes out.
            scene_msg = self._scene_msg()
            self._publish_scene(scene_msg)
            if first:
                self._log_ready()
        except Exception as err:  # noqa: BLE001 - report, keep serving
            if isinstance(err, BackendUnavailableError):
                # A peer that is missing or unconfirmed (ocm_skills.graph_backend): a state
                # of the graph, answered with its reason, not a defect to trace.
                self.get_logger().warning(loggable(f'reset_world: {clip_text(err, 300)}'))
            else:
                log_failure(self, 'reset_world', err)
            return error_response(response, ResetWorld.Response.FAILED,
                                  f'reset failed: {type(err).__name__}: {clip_text(err, 200)}')
        finally:
            self._arm_lock.release()
        response.success = True
        response.seed = new_seed
        response.scene = scene_msg
        return response

    # -- shutdown -----------------------------------------------------------------------
    def request_stop(self) -> None:
        """Start no new skill and cancel the running one (at its next check)."""
        self._stopping.set()

    @property
    def idle(self) -> bool:
        """True when none of this node's callbacks runs."""
        return self._callbacks.idle

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> bool:
        """Start no new skill, cancel the running one, then close the backend.

        The backend (PyBullet) is closed under the arm lock, so no skill or reset can
        step it meanwhile; a skill still running after ``timeout_s`` keeps the world
        open (it is closed at exit). Returns True once the backend is closed.
        """
        self._stopping.set()
        interrupt = getattr(self.backend, 'interrupt', None)
        if interrupt is not None:
            interrupt()  # graph backend: end its waits for peers now
        if not self._arm_lock.acquire(timeout=timeout_s):
            print('skill_server: a skill did not stop in time; the world stays open',
                  file=sys.stderr)
            return False
        try:
            if not self._closed:
                self._closed = True
                self.backend.close()
        finally:
            self._arm_lock.release()
        return True

    def wait_idle(self, timeout_s: float = STOP_TIMEOUT_S) -> bool:
        """Wait until no callback of this node runs; True when none does.

        rclpy sends a callback's result after it returned, and rclpy 7.1's
        ``Executor.shutdown(timeout_sec)`` does not wait for running callbacks (it tests
        its shutdown flag right after setting it). Destroying the action server or the
        executor under a goal that is still finishing makes rclpy fail on a destroyed
        handle, so the node waits here first.
        """
        return self._callbacks.wait_idle(timeout_s)

    def quick_callback(self, entity) -> bool:
        """True for an entity whose callbacks never wait for long: all but the skills and
        resets, and on the abstract backend all (``run_node``'s ``inline``: they run in
        the spin thread, no hand-off). Goals' execute callbacks are tasks in the pool, but
        on the abstract backend the action server runs them itself (``execute_inline``)."""
        return self._all_quick or entity.callback_group is not self.long_callbacks

    def destroy_node(self) -> None:
        self.stop()
        self.wait_idle()
        self.action_server.destroy()
        super().destroy_node()


def main(args=None) -> None:
    run_node(SkillServerNode, 'skill_server', args, num_threads=3,
             inline=lambda node: node.quick_callback)


if __name__ == '__main__':
    main()
