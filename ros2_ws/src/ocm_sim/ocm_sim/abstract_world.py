"""The abstract model's cell behind the sim node's interfaces (``sim_node backend:=abstract``).

`AbstractWorld` offers the reading side of `ocm_sim.world.World` that the sim node
publishes from (object poses, TCP pose, suction, the held object, sim time, reset from a
seed), over the paper's virtual environment (`ocm_core.backend.AbstractBackend`, the
transitions of `ocm_core.markov`) instead of PyBullet. Its arm is skill-level: it has no
joints and no trajectory controller; `run_skill` applies one transition.

Sim time: the abstract model has none (its skills take 0 s, as in-process), so the clock
of this world stands still. Nothing here imports rclpy or pybullet.
"""
from __future__ import annotations

import numpy as np

from ocm_core.backend import AbstractBackend, SkillResult
from ocm_core.scene import Scene
from ocm_core.task import load_task


class AbstractWorld:
    """The task's objects and the arm as the abstract model has them.

    Args:
        task: a built-in task name (a..d), a task file or a `Task`.
    """

    #: Sim seconds since the last reset: the model's skills take no time.
    sim_time = 0.0
    #: Accepted for the sim node's sake; nothing is paced.
    real_time_factor = 0.0

    def __init__(self, task) -> None:
        self.task = load_task(task)
        self.object_ids = list(self.task.object_ids)
        self._model = AbstractBackend(self.task)

    @property
    def scene(self) -> Scene:
        """The current scene (task order); RuntimeError before the first reset."""
        if self._model.scene is None:
            raise RuntimeError('reset() the world first')
        return self._model.scene

    def reset(self, seed: int, settle_time: float = 0.0) -> Scene:
        """Objects placed by the task's sampler with ``np.random.default_rng(seed)`` (the
        physics world's and the skill server's rule), arm home, nothing held."""
        del settle_time  # nothing to settle
        return self._model.reset(self.task.sample_initial_scene(np.random.default_rng(seed)))

    def object_poses(self) -> dict:
        """``{object id: (position (3,), quaternion wxyz (4,))}`` in the base frame."""
        scene = self.scene
        return {oid: (scene.positions[k].copy(), scene.quaternions[k].copy())
                for k, oid in enumerate(scene.object_ids)}

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), quaternion wxyz (4,)) of the end effector, base frame."""
        scene = self.scene
        return scene.ee_position.copy(), scene.ee_quaternion.copy()

    def joint_positions(self) -> np.ndarray:
        """The model has no joints: an empty array."""
        return np.zeros(0)

    @property
    def suction_on(self) -> bool:
        return bool(self.scene.gripper_closed)

    @property
    def held_object_id(self) -> str | None:
        scene = self.scene
        return None if scene.held is None else scene.object_ids[scene.held]

    def run_skill(self, skill: str, object_id: str | None,
                  time_budget: float | None = None) -> SkillResult:
        """One transition of the model (`AbstractBackend.execute`: the same checks and
        outcomes as in-process)."""
        return self._model.execute(skill, object_id, time_budget)

    def close(self) -> None:
        """Nothing to release (no physics client)."""
