"""Reward node: the OCM reward of a scene against the active task, as ROS services.

Topics: subscribes to ``ocm/scene`` (SceneState, transient-local) and keeps the first
scene of every episode: that is the initial scene the target configuration's
``anchor: initial`` members refer to, so a world reset re-anchors it. An episode is
named by ``(SceneState.world_id, SceneState.episode)``: the skill server draws a new
world id at every start, so a restarted server's episode 0 is not the old episode 0.
When scenes of a new world arrive, the anchors of the old one are dropped. A scene with
an empty ``world_id`` (hand-written, or from a publisher that does not fill it) counts
as one of the world now publishing on ``ocm/scene`` (none: the empty world); among
such scenes a restart shows only when the episode counter goes backwards. One world
publishes at a time: scenes of two worlds interleaved on ``ocm/scene`` drop the anchors
at every switch.

Services (names relative to the node's namespace):
- ``ocm/set_task`` (ocm_interfaces/srv/SetTask): choose a built-in task, a task file or
  YAML text; optionally the initial scene that `anchor: initial` members refer to.
  Task files are read only from the built-in tasks folder and the folders of the
  ``task_dirs`` parameter; any other path is refused unread.
- ``ocm/compute_reward`` (ocm_interfaces/srv/ComputeReward): OCM (or linear) reward,
  task-complete flag (configuration matched and the gripper open holding nothing), and
  the distance and Pearson correlation of every configuration vector.

Bad requests (unknown task, a path outside the allowed folders, invalid or oversized
YAML, unknown object ids, NaN or absurd poses and sizes) get an error response with a
code and a short message; the node keeps serving. Every echo of a request is clipped.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import os
import threading

from rclpy.node import Node

from ocm_core.backend import scene_in_task_order
from ocm_core.fields import doc_field
from ocm_core.limits import (
    check_name,
    clip_message,
    clip_text,
    MAX_TASK_YAML_BYTES,
)
from ocm_core.markov import scene_reward_terms
from ocm_core.reward import make_reward_fn
from ocm_core.task import (
    load_allowed_task,
    load_task,
    parse_task_yaml,
    TaskPathError,
    TaskValidationError,
)
from ocm_interfaces.msg import SceneState
from ocm_interfaces.srv import ComputeReward, SetTask
from ocm_ros.msg_conversions import msg_to_scene, SceneConversionError
from ocm_ros.node_config import declare_config, guarded
from ocm_ros.node_runtime import run_spinning_node
from ocm_ros.qos import LATCHED_STATE_QOS

#: Reward functions the node offers.
REWARDS = ('ocm', 'linear')

#: Initial scenes remembered (the most recent episodes): a long session stays bounded.
MAX_REMEMBERED_EPISODES = 8


class UnknownObjectError(SceneConversionError):
    """The scene's object ids are not the task's."""


@dataclass
class RewardNodeConfig:
    """Parameters of the reward node."""

    task: str = doc_field(
        'b', 'Task at start-up: a built-in name (a..d) or any task file. The operator '
        'chooses it, so it is not limited to task_dirs (SetTask requests are).',
        read_only=True)
    reward: str = doc_field('ocm', "Reward function: 'ocm' (the paper's) or 'linear'.",
                            choices=REWARDS)
    task_dirs: str = doc_field(
        '', "Folders, ':'-separated, whose .yaml task files SetTask may load besides the "
        'built-in tasks (default: none, built-in tasks only).', read_only=True)


def parse_task_dirs(value: str) -> list[str]:
    """The folders of the ``task_dirs`` parameter (absolute); ValueError for a bad one."""
    folders = []
    for entry in filter(None, (e.strip() for e in value.split(':'))):
        if not os.path.isdir(entry):
            raise ValueError(f'parameter task_dirs: {clip_text(entry)} is not a folder')
        folders.append(os.path.abspath(entry))
    return folders


class RewardNode(Node):
    """Serves ComputeReward and SetTask around ocm_core.reward (the one OCM)."""

    def __init__(self) -> None:
        super().__init__('reward_node')
        self.config = declare_config(self, RewardNodeConfig)
        self._task_dirs = parse_task_dirs(self.config.task_dirs)
        self._lock = threading.Lock()
        self._task = load_task(self.config.task)
        # Target configuration and the episode (world_id, episode) it is anchored to.
        self._target = None
        self._target_key = None
        self._initial_scenes = {}  # (world_id, episode) -> first Scene seen of it
        self._world = None         # world id of the latest scene on ocm/scene
        self._last_episode = None  # and its episode
        self.create_subscription(SceneState, 'ocm/scene', self._on_scene, LATCHED_STATE_QOS)
        self.create_service(SetTask, 'ocm/set_task', self._on_set_task)
        self.create_service(ComputeReward, 'ocm/compute_reward', self._on_compute_reward)
        self.get_logger().info(f'reward node ready: task {self._task.name}, '
                               f'{self.config.reward} reward, task files from the built-in '
                               f'tasks and {self._task_dirs or "no other folder"}')

    # -- episodes -------------------------------------------------------------------------
    def _key(self, msg) -> tuple:
        """(world_id, episode) of a scene; an empty world_id means the current world."""
        return (msg.world_id or self._world or '', int(msg.episode))

    def _on_scene(self, msg: SceneState) -> None:
        with self._lock:
            if (msg.world_id, int(msg.episode)) == (self._world, self._last_episode) \
                    and (self._world, self._last_episode) in self._initial_scenes:
                # A later scene of the episode kept last (every skill publishes one): only
                # an episode's first scene is kept, and converting this one would hold up
                # the ComputeReward request that follows it.
                return
        reason = check_name(msg.world_id, 'world_id')
        try:
            if reason is not None:
                raise SceneConversionError(reason)
            scene = msg_to_scene(msg)
        except SceneConversionError as err:
            self.get_logger().warning(f'ignored a scene on ocm/scene: {clip_message(str(err))}',
                                      throttle_duration_sec=5.0)
            return
        with self._lock:
            world, episode = msg.world_id, int(msg.episode)
            restarted = (self._world is not None and world == self._world == ''
                         and episode < self._last_episode)
            if self._world is not None and (world != self._world or restarted):
                # A new world (a restarted skill server): its episodes are not the old ones.
                self._initial_scenes.clear()
                if self._target_key is not None and (self._target_key[0] != world
                                                     or restarted):
                    self._target = self._target_key = None
                self.get_logger().info(f'scenes of a new world {clip_text(world)}: the '
                                       'anchors of the previous one are dropped')
            self._world, self._last_episode = world, episode
            key = (world, episode)
            if key not in self._initial_scenes:
                self._initial_scenes[key] = scene
                while len(self._initial_scenes) > MAX_REMEMBERED_EPISODES:
                    del self._initial_scenes[next(iter(self._initial_scenes))]

    # -- services -------------------------------------------------------------------------
    @guarded(SetTask.Response.INVALID_TASK)
    def _on_set_task(self, request: SetTask.Request, response: SetTask.Response):
        try:
            text = request.task_yaml
            if len(text) > MAX_TASK_YAML_BYTES or text.strip():
                task = parse_task_yaml(text, source='<SetTask.task_yaml>')
            else:
                task = load_allowed_task(request.task, self._task_dirs)
            target, key = None, None
            if request.initial_scene.objects:
                scene = self._checked_scene(request.initial_scene, 'initial_scene')
                with self._lock:
                    key = self._key(request.initial_scene)
                target = task.instantiate_target(self._task_scene(task, scene))
        except TaskPathError as err:
            return self._fail(response, SetTask.Response.UNKNOWN_TASK, str(err))
        except (TaskValidationError, SceneConversionError, ValueError, TypeError) as err:
            return self._fail(response, SetTask.Response.INVALID_TASK, str(err))
        with self._lock:
            self._task, self._target, self._target_key = task, target, key
        response.success = True
        response.task_name = task.name
        response.object_ids = list(task.object_ids)
        self.get_logger().info(f'task set to {clip_text(task.name)}')
        return response

    @guarded(ComputeReward.Response.INVALID_SCENE)
    def _on_compute_reward(self, request: ComputeReward.Request,
                           response: ComputeReward.Response):
        try:
            scene = self._checked_scene(request.scene, 'scene')
            with self._lock:
                task, target, anchored = self._task, self._target, self._target_key
                key = self._key(request.scene)
                initial = self._initial_scenes.get(key)
            scene = self._task_scene(task, scene)
            if target is None or anchored != key:
                # A new episode: anchor to its first scene (from ocm/scene), else to this.
                first = scene if initial is None else self._task_scene(task, initial)
                target = task.instantiate_target(first)
                with self._lock:
                    if self._task is task:
                        self._target, self._target_key = target, key
        except UnknownObjectError as err:
            return self._fail(response, ComputeReward.Response.UNKNOWN_OBJECT, str(err))
        except SceneConversionError as err:
            return self._fail(response, ComputeReward.Response.INVALID_SCENE, str(err))
        terms = scene_reward_terms(task, make_reward_fn(self.config.reward, task, target),
                                   scene)
        reward = float(terms.reward[0])
        if not math.isfinite(reward):
            return self._fail(response, ComputeReward.Response.INVALID_SCENE,
                              f'the reward of this scene is not finite ({reward})')
        response.success = True
        response.reward = reward
        response.task_complete = bool(terms.matched[0])
        response.member_ids = list(task.member_ids[1:])
        response.distances = [float(v) for v in terms.distances[0]]
        response.correlations = [float(v) for v in terms.correlations[0]]
        return response

    @staticmethod
    def _checked_scene(msg, what: str):
        """msg_to_scene, plus the world id (a short name): SceneConversionError if bad."""
        reason = check_name(msg.world_id, f'{what}.world_id')
        if reason is not None:
            raise SceneConversionError(reason)
        return msg_to_scene(msg)

    @staticmethod
    def _task_scene(task, scene):
        """Scene in the task's object order; every task object must be present."""
        try:
            return scene_in_task_order(task, scene)
        except ValueError as err:
            raise UnknownObjectError(str(err)) from None

    def _fail(self, response, code: int, message: str):
        message = clip_message(message)
        response.success = False
        response.error_code = code
        response.error_msg = message
        self.get_logger().warning(message)
        return response


def main(args=None) -> None:
    """Run the node until Ctrl-C (SIGINT) or SIGTERM: exit code 0; 2 for bad parameters
    (`ocm_ros.node_runtime.run_spinning_node`)."""
    run_spinning_node(RewardNode, 'reward_node', args)


if __name__ == '__main__':
    main()
