"""Skill server: the arm_init / move / pick / place skills as a ROS action and service.

Interfaces (names relative to the node's namespace):
- action ``ocm/execute_skill`` (ocm_interfaces/action/ExecuteSkill), with feedback and
  cancel;
- service ``ocm/run_skill`` (ocm_interfaces/srv/RunSkill): the same request, for the
  shell;
- service ``ocm/reset_world`` (ocm_interfaces/srv/ResetWorld): new object placement from a
  seed, arm home;
- topic ``ocm/scene`` (ocm_interfaces/msg/SceneState, transient-local): the scene after
  every reset and skill, latched for late subscribers.

One goal at a time on one arm: a lock guards the backend; a request that finds the arm
busy gets error code BUSY (the action rejects the goal). Bad requests (unknown skill or
object, NaN timeout, impossible skill) get an error result and the node keeps serving.
"""
from __future__ import annotations

from dataclasses import dataclass
import sys
import threading
import traceback

import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ocm_interfaces.action import ExecuteSkill
from ocm_interfaces.msg import SceneState
from ocm_interfaces.srv import ResetWorld, RunSkill
from ocm_learner.markov import Outcome
from ocm_learner.msg_conversions import scene_to_msg
from ocm_learner.node_config import declare_config, doc_field, guarded
from ocm_skills.arm_interface import CancelFlag
from ocm_skills.backends import BACKENDS, make_backend
from ocm_skills.skills import SkillResult

#: Latched state: late subscribers get the last scene.
LATCHED_STATE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass
class SkillServerConfig:
    """Parameters of the skill server."""

    task: str = doc_field('b', 'Task whose objects populate the world (a..d or a file).')
    backend: str = doc_field('physics', "'physics' (PyBullet UR5) or 'abstract' (no motion).")
    seed: int = doc_field(0, 'Seed of the initial object placement.')
    default_timeout_s: float = doc_field(30.0, 'Skill time budget when a goal gives 0.')
    pose_noise_std: float = doc_field(0.0, 'Std (m) of Gaussian noise on perceived poses.')
    frame_id: str = doc_field('base_link', 'Frame of the published poses.')


class SkillServerNode(Node):
    """Thin ROS wrapper around an ocm_skills backend."""

    def __init__(self) -> None:
        super().__init__('skill_server')
        self.config = declare_config(self, SkillServerConfig)
        if self.config.backend not in BACKENDS:
            raise ValueError(f'parameter backend must be one of {BACKENDS}, '
                             f'not {self.config.backend!r}')
        kwargs = ({'pose_noise_std': self.config.pose_noise_std}
                  if self.config.backend == 'physics' else {})
        self.backend = make_backend(self.config.backend, self.config.task, **kwargs)
        task = self.backend.task
        self._shapes = {o.id: o.shape for o in task.all_objects}
        self._colors = {o.id: o.color for o in task.all_objects}
        self._arm_lock = threading.Lock()
        self._cancel = CancelFlag()
        group = ReentrantCallbackGroup()
        self.scene_pub = self.create_publisher(SceneState, 'ocm/scene', LATCHED_STATE_QOS)
        self.action_server = ActionServer(
            self, ExecuteSkill, 'ocm/execute_skill', execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel,
            callback_group=group)
        self.create_service(RunSkill, 'ocm/run_skill', self._on_run_skill,
                            callback_group=group)
        self.create_service(ResetWorld, 'ocm/reset_world', self._on_reset_world,
                            callback_group=group)
        self._seed = int(self.config.seed)
        self._episode = 0  # world resets so far; SceneState.episode
        with self._arm_lock:
            self.backend.reset(self._seed)
            self._publish_scene()
        self.get_logger().info(f'skill server ready: task {task.name}, '
                               f'{self.config.backend} backend, seed {self._seed}')

    # -- helpers ------------------------------------------------------------------------
    def _scene_msg(self):
        return scene_to_msg(self.backend.scene, self._shapes, self._colors,
                            self.config.frame_id, self.get_clock().now().to_msg(),
                            episode=self._episode)

    def _publish_scene(self) -> None:
        # On Ctrl-C the context goes down while a skill may still be finishing.
        if self.context.ok():
            self.scene_pub.publish(self._scene_msg())

    def _run(self, skill: str, object_id: str, timeout_s: float, feedback=None):
        """Execute one skill with the arm lock held; returns a SkillResult."""
        budget = float(timeout_s) if timeout_s else self.config.default_timeout_s
        self._cancel.clear()
        try:
            result = self.backend.execute(skill, object_id, time_budget=budget,
                                          cancel=self._cancel, feedback=feedback)
        except Exception as err:  # noqa: BLE001 - answered as an error, keep serving
            self.get_logger().error(f'{skill}({object_id}) raised: {err}\n'
                                    + traceback.format_exc())
            result = SkillResult(skill, object_id or None, Outcome.INTERNAL_ERROR,
                                 f'internal error: {type(err).__name__}: {err}', 0.0)
        self._publish_scene()
        text = f'{skill}({object_id}): {result.outcome.name} {result.message}'.rstrip()
        # rclpy fixes a call site's severity at its first call: one site per level.
        if not self.context.ok():
            pass
        elif result.success:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        return result

    def _fill(self, response, result) -> None:
        response.success = bool(result.success)
        response.error_code = int(result.outcome)
        response.error_msg = result.message
        response.duration_s = float(result.duration)
        response.scene = self._scene_msg()

    def _busy(self, response):
        response.success = False
        response.error_code = int(Outcome.BUSY)  # ResetWorld.Response.BUSY is the same
        response.error_msg = 'the arm is busy with another skill; try again later'
        response.scene = self._scene_msg()
        return response

    # -- action -------------------------------------------------------------------------
    def _on_goal(self, goal_request) -> GoalResponse:
        # Accept every goal: a busy arm is answered with a BUSY result (with a code and a
        # message) rather than a bare rejection.
        return GoalResponse.ACCEPT

    def _on_cancel(self, _goal_handle) -> CancelResponse:
        self._cancel.cancel()
        return CancelResponse.ACCEPT

    def _execute(self, goal_handle):
        goal = goal_handle.request
        result_msg = ExecuteSkill.Result()
        if not self._arm_lock.acquire(blocking=False):
            goal_handle.abort()
            return self._busy(result_msg)
        try:
            def feedback(phase: str, progress: float) -> None:
                if self.context.ok():
                    goal_handle.publish_feedback(
                        ExecuteSkill.Feedback(phase=phase, progress=float(progress)))

            result = self._run(goal.skill, goal.object_id, goal.timeout_s, feedback)
            feedback('done', 1.0)
        finally:
            self._arm_lock.release()
        if not self.context.ok():
            return result_msg  # shutting down: nobody is left to tell
        self._fill(result_msg, result)
        if result.outcome == Outcome.CANCELED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif result.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        return result_msg

    # -- services -----------------------------------------------------------------------
    @guarded(int(Outcome.INVALID_REQUEST))
    def _on_run_skill(self, request, response):
        if not self._arm_lock.acquire(blocking=False):
            return self._busy(response)
        try:
            result = self._run(request.skill, request.object_id, request.timeout_s)
        finally:
            self._arm_lock.release()
        self._fill(response, result)
        return response

    @guarded(ResetWorld.Response.FAILED)
    def _on_reset_world(self, request, response):
        if not self._arm_lock.acquire(blocking=False):
            return self._busy(response)
        try:
            self._seed = self._seed + 1 if request.seed < 0 else int(request.seed)
            self.backend.reset(self._seed)
            self._episode += 1
            self._publish_scene()
        except Exception as err:  # noqa: BLE001 - report, keep serving
            response.success = False
            response.error_code = ResetWorld.Response.FAILED
            response.error_msg = f'reset failed: {err}'
            return response
        finally:
            self._arm_lock.release()
        response.success = True
        response.seed = self._seed
        response.scene = self._scene_msg()
        return response

    def stop_skill(self) -> None:
        """Ask a running skill to stop at its next check (cooperative cancel)."""
        self._cancel.cancel()

    def destroy_node(self) -> None:
        # Stop a running skill and wait for it before the world goes away.
        self.stop_skill()
        if self._arm_lock.acquire(timeout=10.0):
            self._arm_lock.release()
        self.backend.close()
        super().destroy_node()


def main(args=None) -> None:
    rclpy.init(args=args)
    node = None
    executor = MultiThreadedExecutor(num_threads=3)
    try:
        node = SkillServerNode()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, FileNotFoundError, ParameterException) as err:
        print(f'skill_server: {err}', file=sys.stderr)
        sys.exit(2)
    finally:
        if node is not None:
            node.stop_skill()
        # Let a skill in flight see the cancel and return before the world is closed.
        executor.shutdown(timeout_sec=10.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
