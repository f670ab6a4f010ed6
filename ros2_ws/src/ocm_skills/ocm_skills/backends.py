"""Skill backends behind the skill server: the abstract model or the PyBullet UR5.

Both keep the current scene and execute one named skill on one object id, returning a
`SkillResult` (outcome code, message, duration). The skill server node is a thin wrapper
around a backend; nothing here imports rclpy.

- ``AbstractSkillBackend``: the paper's virtual environment (outcomes without motion,
  `ocm_learner.markov.transition`); instantaneous, for fast tests and dry runs.
- ``PhysicsSkillBackend``: the simulated UR5 cell (`ocm_sim.world.World`) driven by
  `ocm_skills.skills.SkillExecutor` through the robot-agnostic `SimArm`.
"""
from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from ocm_learner import markov
from ocm_learner.markov import Outcome, SKILLS
from ocm_learner.scene import Scene
from ocm_learner.task import load_task
from ocm_skills.arm_interface import CancelFlag
from ocm_skills.skills import SkillResult

BACKENDS = ('abstract', 'physics')


def check_request(skill: str, object_id: str, scene: Scene,
                  time_budget: float | None = None) -> tuple[Outcome, str, int, int]:
    """Validate a skill request against a scene.

    Returns ``(outcome, message, skill_index, object_index)``; outcome is SUCCESS when
    the request is well formed and the skill's preconditions hold.
    """
    if skill not in SKILLS:
        return Outcome.UNKNOWN_SKILL, f'unknown skill {skill!r} (known: {list(SKILLS)})', -1, -1
    if time_budget is not None and not (math.isfinite(time_budget) and time_budget >= 0.0):
        return Outcome.INVALID_REQUEST, f'timeout must be a finite number >= 0, got ' \
                                        f'{time_budget}', -1, -1
    k = SKILLS.index(skill)
    obj = 0
    if skill != 'arm_init':
        if object_id not in scene.object_ids:
            return (Outcome.UNKNOWN_OBJECT, f'unknown object {object_id!r} '
                    f'(known: {list(scene.object_ids)})', k, -1)
        obj = scene.object_ids.index(object_id)
    pre = markov.check_preconditions(scene, k, obj)
    if pre != Outcome.SUCCESS:
        held = None if scene.held is None else scene.object_ids[scene.held]
        messages = {
            Outcome.PICK_WHILE_HOLDING: f'pick({object_id}): the gripper already holds {held}',
            Outcome.PLACE_WHILE_EMPTY: f'place({object_id}): the gripper holds nothing',
            Outcome.OBJECT_BLOCKED: f'pick({object_id}): something lies on top of it',
            Outcome.TARGET_OCCUPIED: f'place({object_id}): the target is occupied or held',
        }
        return pre, messages.get(pre, f'{skill}({object_id}): {pre.name}'), k, obj
    return Outcome.SUCCESS, '', k, obj


class AbstractSkillBackend:
    """Skills as the abstract environment models them (no motion, no time)."""

    name = 'abstract'

    def __init__(self, task) -> None:
        self.task = load_task(task)
        self.scene: Scene | None = None

    def reset(self, seed: int) -> Scene:
        """Place the objects anew from ``seed`` with the task's sampler."""
        self.scene = self.task.sample_initial_scene(np.random.default_rng(seed))
        return self.scene

    def execute(self, skill: str, object_id: str, time_budget: float | None = None,
                cancel: CancelFlag | None = None,
                feedback: Callable[[str, float], None] | None = None) -> SkillResult:
        wall0 = time.perf_counter()
        outcome, message, k, obj = check_request(skill, object_id, self.scene, time_budget)
        if outcome == Outcome.SUCCESS:
            if cancel is not None and cancel.is_set:
                outcome, message = Outcome.CANCELED, 'canceled before it started'
            else:
                if feedback is not None:
                    feedback('transition', 0.0)
                self.scene, outcome = markov.transition(self.scene, k, obj)
        return SkillResult(skill, object_id or None, outcome, message, 0.0,
                           time.perf_counter() - wall0)

    def close(self) -> None:
        pass


class PhysicsSkillBackend:
    """Skills executed on the simulated UR5 in PyBullet (DIRECT mode)."""

    name = 'physics'

    def __init__(self, task, pose_noise_std: float = 0.0) -> None:
        from ocm_perception.scene_builder import SceneBuilder
        from ocm_sim.world import World
        from ocm_skills.ik import IKSolver
        from ocm_skills.sim_arm import SimArm
        from ocm_skills.skills import SkillExecutor

        self.task = load_task(task)
        self.world = World(self.task)
        self.arm = SimArm(self.world)
        self.executor = SkillExecutor(self.arm, IKSolver())
        self.perception = SceneBuilder(self.task, position_noise_std=pose_noise_std)
        self.scene: Scene | None = None

    def _perceive(self) -> Scene:
        w = self.world
        return self.perception.build(w.object_poses(), w.tcp_pose(), w.gripper.vacuum,
                                     w.held_object_id)

    def reset(self, seed: int) -> Scene:
        initial = self.task.sample_initial_scene(np.random.default_rng(seed))
        self.world.reset(scene=initial)
        self.perception.seed(seed)
        self.scene = self._perceive()
        return self.scene

    def execute(self, skill: str, object_id: str, time_budget: float | None = None,
                cancel: CancelFlag | None = None,
                feedback: Callable[[str, float], None] | None = None) -> SkillResult:
        outcome, message, _k, _obj = check_request(skill, object_id, self.scene, time_budget)
        if outcome != Outcome.SUCCESS:
            return SkillResult(skill, object_id or None, outcome, message, 0.0)
        oid = None if skill == 'arm_init' else object_id
        if feedback is not None:
            feedback('executing', 0.0)
        result = self.executor.execute(skill, oid, self.scene, cancel=cancel,
                                       time_budget=time_budget or None)
        self.scene = self._perceive()
        return result

    def close(self) -> None:
        self.world.close()


def make_backend(name: str, task, **kwargs):
    """``'abstract'`` or ``'physics'`` backend for a task."""
    if name == 'abstract':
        return AbstractSkillBackend(task)
    if name == 'physics':
        return PhysicsSkillBackend(task, **kwargs)
    raise ValueError(f'unknown backend {name!r}; choose from {list(BACKENDS)}')
