"""The physics skill backend: the `ocm_core.backend.SkillBackend` protocol on the PyBullet
UR5 cell.

`PhysicsBackend` drives the simulated cell (`ocm_sim.world.World`) with
`ocm_skills.skills.SkillExecutor` through the robot-agnostic `SimArm`, and reads the
scene back through `ocm_perception.scene_builder` (ground truth, and the perceived scene
with optional Gaussian pose noise standing in for the camera). It is the entry point
``physics`` of the group ``ocm.skill_backends`` (setup.py), so the learner's env and the
skill server find it by name. Nothing here imports rclpy.
"""
from __future__ import annotations

from ocm_core.backend import CancelFlag, check_request, FeedbackFn, SkillResult
from ocm_core.markov import Outcome
from ocm_core.scene import Scene
from ocm_core.task import load_task
from ocm_perception.scene_builder import scene_from_world, SceneBuilder
from ocm_sim.world import World
from ocm_skills.ik import IKSolver
from ocm_skills.sim_arm import SimArm
from ocm_skills.skills import SkillConfig, SkillExecutor

#: Offset between the episode seed and the seed of the pose noise: its own stream.
NOISE_SEED_OFFSET = 7_919


class PhysicsBackend:
    """Skills executed on the simulated UR5 in PyBullet (DIRECT mode).

    Parameters
    ----------
    task : Task | str
    pose_noise_std : float
        Std (m) of Gaussian noise on perceived object positions (0: ground truth).
    yaw_noise_std : float
        Std (rad) of Gaussian noise on perceived object yaw.
    skill_config : SkillConfig | None
    camera_scale : float
        Resolution factor of the Kinect2 colour image of :meth:`render_rgb`.

    """

    name = 'physics'

    def __init__(self, task='a', pose_noise_std: float = 0.0, yaw_noise_std: float = 0.0,
                 skill_config: SkillConfig | None = None, camera_scale: float = 0.25,
                 real_time_factor: float = 0.0) -> None:
        self.task = load_task(task)
        self.world = World(self.task)
        self.world.real_time_factor = float(real_time_factor)
        self.arm = SimArm(self.world)
        self.ik = IKSolver()
        self.executor = SkillExecutor(self.arm, self.ik, skill_config)
        self.camera_scale = float(camera_scale)
        self.perception = SceneBuilder(self.task, position_noise_std=pose_noise_std,
                                       yaw_noise_std=yaw_noise_std)
        self._truth = SceneBuilder(self.task)
        self.scene: Scene | None = None  # perceived: what the skills act on, the observation
        self.true_scene: Scene | None = None  # ground truth: what rewards are computed on

    def observe(self) -> Scene:
        """Read the world again: ``true_scene`` and the (noisy) perceived ``scene``."""
        self.true_scene = scene_from_world(self.world, self.task, self._truth)
        self.scene = scene_from_world(self.world, self.task, self.perception)
        return self.scene

    def reset(self, initial_scene: Scene, seed: int | None = None) -> Scene:
        """Objects placed as in ``initial_scene``, arm home; the episode ``seed``
        re-seeds the pose noise (its own stream: ``seed + NOISE_SEED_OFFSET``)."""
        if seed is not None:
            self.perception.seed(int(seed) + NOISE_SEED_OFFSET)
        self.world.reset(scene=initial_scene)
        return self.observe()

    def execute(self, skill: str, object_id: str | None, time_budget: float | None = None,
                cancel: CancelFlag | None = None,
                feedback: FeedbackFn | None = None) -> SkillResult:
        if self.scene is None:
            raise RuntimeError('reset() the backend before execute()')
        try:
            outcome, message, _k, _obj = check_request(skill, object_id, self.scene,
                                                       time_budget)
            oid = None if skill == 'arm_init' else (object_id or None)
            if outcome != Outcome.SUCCESS:
                return SkillResult(skill, oid, outcome, message, 0.0)
            if cancel is not None and cancel.is_set:
                return SkillResult(skill, oid, Outcome.CANCELED, 'canceled before it started',
                                   0.0)
            return self.executor.execute(skill, oid, self.scene, cancel=cancel,
                                         time_budget=time_budget or None, feedback=feedback)
        finally:
            # Whatever happened (even an exception), the scene is the world as it now is,
            # seen again by the camera.
            self.observe()

    def render_rgb(self):
        """The Kinect2 colour image (H, W, 3) uint8 at ``camera_scale``."""
        from ocm_sim.camera import overhead_kinect

        return overhead_kinect(self.camera_scale).render(self.world.client).rgb

    def close(self) -> None:
        """Disconnect both PyBullet clients (world and IK). The caller makes sure that no
        skill or reset runs meanwhile: PyBullet is not thread-safe, and stepping a client
        while it disconnects crashes the process."""
        self.world.close()
        self.ik.close()
