"""Skill backends behind the skill server: the abstract model or the PyBullet UR5.

Both keep the current scene and execute one named skill on one object id, returning a
`SkillResult` (outcome code, message, duration). The skill server node is a thin wrapper
around a backend; nothing here imports rclpy.

- ``AbstractSkillBackend``: the paper's virtual environment (outcomes without motion,
  `ocm_core.markov.transition`); instantaneous, for fast tests and dry runs.
- ``PhysicsSkillBackend``: the simulated UR5 cell (`ocm_sim.world.World`) driven by
  `ocm_skills.skills.SkillExecutor` through the robot-agnostic `SimArm`.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ocm_core import markov
from ocm_core.limits import check_finite, check_name, clip_text, MAX_TIMEOUT_S
from ocm_core.markov import Outcome, SKILLS
from ocm_core.scene import Scene
from ocm_core.task import load_task
from ocm_skills.arm_interface import CancelFlag
from ocm_skills.skills import precondition_message, SkillResult

BACKENDS = ('abstract', 'physics')


def validate_request(skill: str, object_id: str,
                     time_budget: float | None = None) -> tuple[Outcome, str]:
    """Check a request's fields before anything else looks at them.

    Returns ``(Outcome.SUCCESS, '')`` or ``(INVALID_REQUEST, reason)``: names longer than
    `limits.MAX_NAME_CHARS` (or with NUL characters) and a time budget that is not a
    finite number in [0, `limits.MAX_TIMEOUT_S`] (0 means the server's default) are
    refused, and the reason quotes nothing longer than `limits.MAX_ECHO_CHARS`.
    """
    for value, what in ((skill, 'skill'), (object_id, 'object_id')):
        if not isinstance(value, str):
            return Outcome.INVALID_REQUEST, f'{what} must be a string, got {clip_text(value)}'
        reason = check_name(value, what)
        if reason is not None:
            return Outcome.INVALID_REQUEST, f'{reason}: {clip_text(value)}'
    if time_budget is not None:
        try:
            budget = float(time_budget)
        except (TypeError, ValueError):
            return Outcome.INVALID_REQUEST, f'timeout_s must be a number, got ' \
                                            f'{clip_text(time_budget)}'
        reason = check_finite(budget, 'timeout_s', 0.0, MAX_TIMEOUT_S)
        if reason is not None:
            return Outcome.INVALID_REQUEST, f'{reason} (0 uses the server default)'
    return Outcome.SUCCESS, ''


def check_request(skill: str, object_id: str, scene: Scene,
                  time_budget: float | None = None) -> tuple[Outcome, str, int, int]:
    """Validate a skill request against a scene.

    Returns ``(outcome, message, skill_index, object_index)``; outcome is SUCCESS when
    the request is well formed and the skill's preconditions hold. Messages name the
    skill that was asked and quote request values only through `limits.clip_text`.
    """
    outcome, message = validate_request(skill, object_id, time_budget)
    if outcome != Outcome.SUCCESS:
        return outcome, message, -1, -1
    if skill not in SKILLS:
        return (Outcome.UNKNOWN_SKILL,
                f'unknown skill {clip_text(skill)} (known: {list(SKILLS)})', -1, -1)
    k = SKILLS.index(skill)
    obj = 0
    if skill != 'arm_init':
        if object_id not in scene.object_ids:
            return (Outcome.UNKNOWN_OBJECT, f'{skill}: unknown object {clip_text(object_id)} '
                    f'(known: {list(scene.object_ids)})', k, -1)
        obj = scene.object_ids.index(object_id)
    pre = markov.check_preconditions(scene, k, obj)
    if pre != Outcome.SUCCESS:
        return pre, precondition_message(pre, skill, object_id, scene), k, obj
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
        self.ik = IKSolver()
        self.executor = SkillExecutor(self.arm, self.ik)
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
        if cancel is not None and cancel.is_set:
            return SkillResult(skill, oid, Outcome.CANCELED, 'canceled before it started', 0.0)
        try:
            return self.executor.execute(skill, oid, self.scene, cancel=cancel,
                                         time_budget=time_budget or None, feedback=feedback)
        finally:
            # Whatever happened (even an exception), report the world as it now is.
            self.scene = self._perceive()

    def close(self) -> None:
        """Disconnect both PyBullet clients (world and IK). The caller makes sure that no
        skill or reset runs meanwhile: PyBullet is not thread-safe, and stepping a client
        while it disconnects crashes the process."""
        self.world.close()
        self.ik.close()


def make_backend(name: str, task, **kwargs):
    """``'abstract'`` or ``'physics'`` backend for a task."""
    if name == 'abstract':
        return AbstractSkillBackend(task)
    if name == 'physics':
        return PhysicsSkillBackend(task, **kwargs)
    raise ValueError(f'unknown backend {name!r}; choose from {list(BACKENDS)}')
