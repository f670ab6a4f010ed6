"""Reward node: the OCM reward of a scene against the active task, as ROS services.

Topics: subscribes to ``ocm/scene`` (SceneState, transient-local) and keeps the first
scene of every episode (``SceneState.episode``): that is the initial scene the target
configuration's ``anchor: initial`` members refer to, so a world reset re-anchors it.

Services (names relative to the node's namespace):
- ``ocm/set_task`` (ocm_interfaces/srv/SetTask): choose a built-in task, a task file or
  YAML text; optionally the initial scene that `anchor: initial` members refer to.
- ``ocm/compute_reward`` (ocm_interfaces/srv/ComputeReward): OCM (or linear) reward,
  task-complete flag, and the distance and Pearson correlation of every configuration
  vector.

Bad requests (unknown task, invalid YAML, unknown object id, NaN poses) get an error
response with a code and a message; the node keeps serving.
"""
from __future__ import annotations

from dataclasses import dataclass
import sys
import threading

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
import yaml

from ocm_interfaces.msg import SceneState
from ocm_interfaces.srv import ComputeReward, SetTask
from ocm_learner.markov import at_rest
from ocm_learner.msg_conversions import msg_to_scene, SceneConversionError
from ocm_learner.node_config import declare_config, doc_field, guarded
from ocm_learner.reward import make_reward_fn
from ocm_learner.task import load_task, task_from_dict, TaskValidationError

#: Latched state, as the skill server publishes it.
LATCHED_STATE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)


class UnknownObjectError(SceneConversionError):
    """The scene's object ids are not the task's."""


@dataclass
class RewardNodeConfig:
    """Parameters of the reward node."""

    task: str = doc_field('b', 'Task at start-up: a built-in name (a..d) or a task file.')
    reward: str = doc_field('ocm', "Reward function: 'ocm' (the paper's) or 'linear'.")


class RewardNode(Node):
    """Serves ComputeReward and SetTask around ocm_learner.reward (the one OCM)."""

    def __init__(self) -> None:
        super().__init__('reward_node')
        self.config = declare_config(self, RewardNodeConfig)
        if self.config.reward not in ('ocm', 'linear'):
            raise ValueError(f"parameter reward must be 'ocm' or 'linear', "
                             f'not {self.config.reward!r}')
        self._lock = threading.Lock()
        self._task = load_task(self.config.task)
        # Target configuration and the episode it is anchored to (None: not yet).
        self._target = None
        self._target_episode = None
        self._initial_scenes = {}  # episode -> first SceneState seen of it
        self.create_subscription(SceneState, 'ocm/scene', self._on_scene, LATCHED_STATE_QOS)
        self.create_service(SetTask, 'ocm/set_task', self._on_set_task)
        self.create_service(ComputeReward, 'ocm/compute_reward', self._on_compute_reward)
        self.get_logger().info(f'reward node ready: task {self._task.name}, '
                               f'{self.config.reward} reward')

    def _on_scene(self, msg: SceneState) -> None:
        with self._lock:
            if msg.episode not in self._initial_scenes:
                self._initial_scenes[msg.episode] = msg
                # Keep only recent episodes: a long session must not grow without bound.
                for old in sorted(self._initial_scenes)[:-8]:
                    del self._initial_scenes[old]

    @guarded(SetTask.Response.INVALID_TASK)
    def _on_set_task(self, request: SetTask.Request, response: SetTask.Response):
        try:
            if request.task_yaml.strip():
                data = yaml.safe_load(request.task_yaml)
                task = task_from_dict(data, source='<SetTask.task_yaml>')
            else:
                task = load_task(request.task)
            target, episode = None, None
            if request.initial_scene.objects:
                scene = self._scene_for(task, request.initial_scene)
                target, episode = task.instantiate_target(scene), request.initial_scene.episode
        except FileNotFoundError as err:
            return self._fail(response, SetTask.Response.UNKNOWN_TASK, str(err))
        except (TaskValidationError, SceneConversionError, yaml.YAMLError, ValueError,
                TypeError) as err:
            return self._fail(response, SetTask.Response.INVALID_TASK, str(err))
        with self._lock:
            self._task, self._target, self._target_episode = task, target, episode
        response.success = True
        response.task_name = task.name
        response.object_ids = list(task.object_ids)
        self.get_logger().info(f'task set to {task.name}')
        return response

    @guarded(ComputeReward.Response.INVALID_SCENE)
    def _on_compute_reward(self, request: ComputeReward.Request,
                           response: ComputeReward.Response):
        with self._lock:
            task, target = self._task, self._target
            anchored, initial = self._target_episode, self._initial_scenes.get(
                request.scene.episode)
        try:
            scene = self._scene_for(task, request.scene)
            if target is None or anchored != request.scene.episode:
                # A new episode: anchor to its first scene (from ocm/scene), else to this.
                first = scene if initial is None else self._scene_for(task, initial)
                target = task.instantiate_target(first)
                with self._lock:
                    if self._task is task:
                        self._target, self._target_episode = target, request.scene.episode
        except UnknownObjectError as err:
            return self._fail(response, ComputeReward.Response.UNKNOWN_OBJECT, str(err))
        except SceneConversionError as err:
            return self._fail(response, ComputeReward.Response.INVALID_SCENE, str(err))
        terms = make_reward_fn(self.config.reward, task, target)(
            task.current_configuration(scene), at_rest(scene.held, scene.gripper_closed))
        response.success = True
        response.reward = float(terms.reward[0])
        response.task_complete = bool(terms.matched[0])
        response.member_ids = list(task.member_ids[1:])
        response.distances = [float(v) for v in terms.distances[0]]
        response.correlations = [float(v) for v in terms.correlations[0]]
        return response

    @staticmethod
    def _scene_for(task, scene_msg):
        """Scene in the task's object order; every task object must be present."""
        scene = msg_to_scene(scene_msg)
        missing = [i for i in task.object_ids if i not in scene.object_ids]
        extra = [i for i in scene.object_ids if i not in task.object_ids]
        if missing or extra:
            raise UnknownObjectError(
                f'unknown object ids {extra} / missing objects {missing} for task '
                f'{task.name} (objects {list(task.object_ids)})')
        order = [scene.object_ids.index(i) for i in task.object_ids]
        held = None if scene.held is None else order.index(scene.held)
        return task.make_scene(scene.positions[order], scene.quaternions[order],
                               scene.ee_position, scene.ee_quaternion,
                               scene.gripper_closed, held)

    def _fail(self, response, code: int, message: str):
        response.success = False
        response.error_code = code
        response.error_msg = message
        self.get_logger().warning(message)
        return response


def main(args=None) -> None:
    rclpy.init(args=args)
    node = None
    try:
        node = RewardNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, FileNotFoundError, ParameterException) as err:
        print(f'reward_node: {err}', file=sys.stderr)
        sys.exit(2)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
