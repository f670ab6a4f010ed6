"""What executes the skills: the `SkillBackend` protocol and the abstract backend.

A backend keeps the current scene of one cell and executes one named skill on one object
id, returning a `SkillResult` (outcome code, message, robot seconds). The gymnasium env
(`ocm_learner.envs.ManipulationEnv`), the skill server and the ROS graph runner all drive
a backend through this one protocol:

- ``abstract`` (`AbstractBackend`, here): the paper's virtual environment, outcomes
  without motion (`ocm_core.markov.transition`), instantaneous;
- ``physics`` (``ocm_skills.backends:PhysicsBackend``): the simulated UR5 in PyBullet;
- a ROS-backed one (``ocm_ros.ros_backend``): skills as ExecuteSkill goals.

Backends are found by name through the entry-point group `ENTRY_POINT_GROUP`
(``ocm.skill_backends``); each entry point is a factory ``factory(task, **options)``.

The caller samples the initial scene with its own generator and hands it to
:meth:`SkillBackend.reset`, so the env keeps gymnasium's seeding (``self.np_random``) and
the skill server samples from its ResetWorld seed. Nothing here imports rclpy or pybullet.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import time
from typing import Callable, Protocol, runtime_checkable

from ocm_core import markov
from ocm_core.limits import check_finite, check_name, clip_text, MAX_TIMEOUT_S
from ocm_core.markov import Outcome
from ocm_core.scene import Scene
from ocm_core.task import load_task, Task

#: Entry-point group of the backend factories (setup.py of ocm_core and ocm_skills).
ENTRY_POINT_GROUP = 'ocm.skill_backends'
#: Backends whose skills take no robot time (the abstract model's transitions): nothing
#: to follow or cancel, so a skill server runs them in its spin thread and a learner
#: calls them as RunSkill services (`ocm_ros.ros_backend`).
INSTANT_BACKENDS = ('abstract',)

#: ``feedback(phase, progress)``: a skill's phases as they start, progress in [0, 1].
FeedbackFn = Callable[[str, float], None]


class BackendUnavailableError(ConnectionError):
    """A backend's peers (a sim node, a perception node) are missing, gone or disagree: a
    state of the deployment, answered with its reason, not a defect to trace."""


class CancelFlag:
    """Cooperative cancellation: the owner raises it, the skill checks it between phases.

    Plain attribute, no lock: setting a bool is atomic in CPython, and the skill core only
    reads it.
    """

    def __init__(self):
        self._set = False

    def cancel(self) -> None:
        """Ask the running skill to stop at the next check."""
        self._set = True

    @property
    def is_set(self) -> bool:
        """True once `cancel` was called."""
        return self._set


@dataclass
class SkillResult:
    """What a skill reports (the ExecuteSkill action's result)."""

    skill: str
    object_id: str | None
    outcome: Outcome
    message: str
    duration: float  # robot (simulated) seconds
    wall_time: float = 0.0  # seconds of computer time
    phases: list = field(default_factory=list)

    @property
    def success(self) -> bool:
        """True for Outcome.SUCCESS."""
        return self.outcome == Outcome.SUCCESS


@runtime_checkable
class SkillBackend(Protocol):
    """One cell that executes skills.

    ``scene`` is the scene the skills act on and the observation is made of (perceived,
    possibly noisy); ``true_scene`` is the ground truth that rewards and success are
    computed on (the same scene when the backend has no perception noise). Both are None
    before the first reset.
    """

    name: str
    task: Task
    scene: Scene | None
    true_scene: Scene | None

    def reset(self, initial_scene: Scene, seed: int | None = None) -> Scene:
        """Put the cell into ``initial_scene`` (arm home) and return the scene as now
        perceived.

        ``seed`` is the episode's seed, or None for an unseeded reset. A backend derives
        its own random streams from it (physics: the pose noise), never from the
        caller's generator. A backend whose world places the objects itself (a skill
        server's ResetWorld) places them from this seed, which gives ``initial_scene``
        again when the caller sampled it with ``Task.sample_initial_scene`` from the
        same seed.
        """

    def execute(self, skill: str, object_id: str | None, time_budget: float | None = None,
                cancel: CancelFlag | None = None,
                feedback: FeedbackFn | None = None) -> SkillResult:
        """Run ``skill`` on ``object_id`` (ignored by arm_init); never raises on a bad
        request or a failed skill: the result's outcome says what happened. Afterwards
        ``scene`` and ``true_scene`` are the cell as it now is."""

    def close(self) -> None:
        """Release what the backend holds (simulator clients, connections)."""


def validate_request(skill: str, object_id: str | None,
                     time_budget: float | None = None) -> tuple[Outcome, str]:
    """Check a request's fields before anything else looks at them.

    Returns ``(Outcome.SUCCESS, '')`` or ``(INVALID_REQUEST, reason)``: names longer than
    `limits.MAX_NAME_CHARS` (or with NUL characters) and a time budget that is not a
    finite number in [0, `limits.MAX_TIMEOUT_S`] (0 means the server's default) are
    refused, and the reason quotes nothing longer than `limits.MAX_ECHO_CHARS`.
    ``object_id`` None stands for no object (arm_init).
    """
    for value, what in ((skill, 'skill'), ('' if object_id is None else object_id,
                                          'object_id')):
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


def check_request(skill: str, object_id: str | None, scene: Scene,
                  time_budget: float | None = None,
                  table=None) -> tuple[Outcome, str, int, int]:
    """Validate a skill request against a scene.

    Returns ``(outcome, message, skill_index, object_index)``; outcome is SUCCESS when
    the request is well formed and the skill's preconditions hold. Messages name the
    skill that was asked and quote request values only through `limits.clip_text`.
    ``table``: `markov.scene_table(scene)` when the caller has it.
    """
    outcome, message = validate_request(skill, object_id, time_budget)
    if outcome != Outcome.SUCCESS:
        return outcome, message, -1, -1
    return markov.check_action(scene, skill, object_id, table)


def scene_in_task_order(task: Task, scene: Scene) -> Scene:
    """``scene`` with its objects in the task's order (a scene that crossed a process
    boundary, e.g. a SceneState). ValueError when an object is missing or extra."""
    missing = [i for i in task.object_ids if i not in scene.object_ids]
    extra = [i for i in scene.object_ids if i not in task.object_ids]
    if missing or extra:
        raise ValueError(
            f'unknown object ids {clip_text(extra, 200)} / missing objects '
            f'{clip_text(missing, 200)} for task {clip_text(task.name)} (objects '
            f'{clip_text(list(task.object_ids), 400)})')
    order = [scene.object_ids.index(i) for i in task.object_ids]
    held = None if scene.held is None else order.index(scene.held)
    return task.make_scene(scene.positions[order], scene.quaternions[order],
                           scene.ee_position, scene.ee_quaternion, scene.gripper_closed, held)


class AbstractBackend:
    """Skills as the abstract model has them: `markov.transition`, no motion, no time."""

    name = 'abstract'

    def __init__(self, task='a') -> None:
        self.task = load_task(task)
        self.scene = None

    @property
    def scene(self) -> Scene | None:
        """The current scene (None before the first reset)."""
        return self._scene

    @scene.setter
    def scene(self, scene: Scene | None) -> None:
        # The precondition table of the current scene, computed once per scene: it gives
        # the request check, the transition and the env's action mask.
        self._scene = scene
        self._table = None if scene is None else markov.scene_table(scene)

    @property
    def true_scene(self) -> Scene | None:
        """The model has no perception: the scene is the truth."""
        return self._scene

    def action_mask(self):
        """bool (4, N) of the current scene, from the cached precondition table."""
        return markov.action_mask(self._scene, self._table)

    def reset(self, initial_scene: Scene, seed: int | None = None) -> Scene:
        """Start from ``initial_scene`` (copied); the model has no random streams."""
        del seed
        self.scene = initial_scene.copy()
        return self.scene

    def execute(self, skill: str, object_id: str | None, time_budget: float | None = None,
                cancel: CancelFlag | None = None,
                feedback: FeedbackFn | None = None) -> SkillResult:
        if self._scene is None:
            raise RuntimeError('reset() the backend before execute()')
        wall0 = time.perf_counter()
        outcome, message, k, obj = check_request(skill, object_id, self._scene, time_budget,
                                                 self._table)
        if outcome == Outcome.SUCCESS:
            if cancel is not None and cancel.is_set:
                outcome, message = Outcome.CANCELED, 'canceled before it started'
            else:
                if feedback is not None:
                    feedback('transition', 0.0)
                scene, outcome = markov.transition(self._scene, k, obj, self._table)
                if outcome == Outcome.SUCCESS:
                    self.scene = scene
                else:
                    message = f'{skill}({object_id}): {outcome.name}'
        oid = None if skill == 'arm_init' else (object_id or None)
        return SkillResult(skill, oid, outcome, message, 0.0, time.perf_counter() - wall0)

    def close(self) -> None:
        pass


def backend_factories() -> dict:
    """``{name: factory}`` of the installed backends (entry points of `ENTRY_POINT_GROUP`);
    the abstract backend is always there, even when this package is not installed."""
    from importlib.metadata import entry_points

    factories = {'abstract': AbstractBackend}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        factories.setdefault(ep.name, ep)
    return factories


def make_backend(name: str, task, **options) -> SkillBackend:
    """The backend called ``name`` (an entry point of `ENTRY_POINT_GROUP`) for ``task``.

    ValueError for a name no installed package offers; ImportError (naming the backend)
    when its package is declared but cannot be imported (e.g. pybullet is missing).
    """
    factories = backend_factories()
    if name not in factories:
        raise ValueError(f'unknown backend {clip_text(name)}; choose from '
                         f'{sorted(factories)} (entry points {ENTRY_POINT_GROUP!r})')
    factory = factories[name]
    if hasattr(factory, 'load'):  # an entry point, not yet imported
        try:
            factory = factory.load()
        except ImportError as exc:
            raise ImportError(f'backend {name!r} ({factory.value}) cannot be imported: '
                              f'{exc}') from exc
    return factory(task, **options)
