"""The robot Markov model of Liu et al. 2020, section III.A, shared by both environments.

* :data:`SKILLS` and :class:`Outcome` (the ``error_code`` numbers of
  ``ocm_interfaces/action/ExecuteSkill``).
* :func:`check_preconditions`: the precondition outcome of an action on a scene; the
  physics env calls it before moving the arm so both envs refuse the same actions.
* :func:`transition`: the outcome of a skill *without the motion* (abstract env).
* :func:`step_result`: reward, termination and info after every action (both envs).

Transition table (docs/architecture.md, "Skill semantics"), with the cases the contract
leaves open decided here: ``move(held object)``, moving over an object whose stack
reaches the hover pose, and placing onto / picking an object with a cylinder inside its
hole are refused (TARGET_OCCUPIED / OBJECT_BLOCKED). The preconditions of every action are one
vectorised function, :func:`precondition_table`, which the batched env calls too.

==========  ========================================================================
arm_init    EE -> HOME_EE_POSITION, EE_DOWN_QUATERNION; holding unchanged.
move(o)     o held, or the stack on o reaching the hover pose (two 5 cm blocks) ->
            TARGET_OCCUPIED. Unreachable -> UNREACHABLE. EE -> xy(o),
            z = top(o) + HOVER_HEIGHT (+ height(held) when holding).
pick(o)     gripper closed -> PICK_WHILE_HOLDING; something on/in o -> OBJECT_BLOCKED;
            unreachable -> UNREACHABLE. EE -> xy(o), top(o) + HOVER_HEIGHT (pose1),
            o hangs below: centre = ee - (0, 0, height(o)/2); gripper closed.
place(t)    gripper open -> PLACE_WHILE_EMPTY; t held or something on/in t ->
            TARGET_OCCUPIED; unreachable -> UNREACHABLE. Held cylinder that fits a holed
            cube t: centre = (xy(t), bottom(t) + h/2) (into the hole); else
            (xy(t), top(t) + h/2). Orientation kept. EE -> top(placed) + HOVER_HEIGHT,
            gripper open.
==========  ========================================================================

The held object always follows the EE: centre = ee - (0, 0, height/2).
"""

import enum

import numpy as np

from . import cell
from .scene import Scene, stack_tops, support_relations
from .task import HOLE_CLEARANCE

SKILLS = ('arm_init', 'move', 'pick', 'place')
ARM_INIT, MOVE, PICK, PLACE = range(4)

#: Least clearance (m) move(o) needs between the top of the stack standing on o and the
#: hover pose's lowest point (the EE tip, or the bottom of the held object).
MOVE_CLEARANCE = 0.01


class Outcome(enum.IntEnum):
    """Skill outcome codes = ``ExecuteSkill.error_code`` constants."""

    SUCCESS = 0
    UNKNOWN_OBJECT = 1
    UNKNOWN_SKILL = 2
    INVALID_REQUEST = 3
    PICK_WHILE_HOLDING = 4
    PLACE_WHILE_EMPTY = 5
    OBJECT_BLOCKED = 6
    TARGET_OCCUPIED = 7
    UNREACHABLE = 8
    NOTHING_GRASPED = 9
    OBJECT_DROPPED = 10
    TIMEOUT = 11
    CANCELED = 12
    BUSY = 13
    INTERNAL_ERROR = 14


REQUEST_ERRORS = frozenset({Outcome.UNKNOWN_OBJECT, Outcome.UNKNOWN_SKILL,
                            Outcome.INVALID_REQUEST, Outcome.BUSY})
PRECONDITION_FAILURES = frozenset({Outcome.PICK_WHILE_HOLDING, Outcome.PLACE_WHILE_EMPTY,
                                   Outcome.OBJECT_BLOCKED, Outcome.TARGET_OCCUPIED})
EXECUTION_FAILURES = frozenset({Outcome.UNREACHABLE, Outcome.NOTHING_GRASPED,
                                Outcome.OBJECT_DROPPED, Outcome.TIMEOUT,
                                Outcome.INTERNAL_ERROR})


def is_penalised(outcome) -> bool:
    """Refused actions (request errors and precondition failures): penalised, go on."""
    return Outcome(outcome) in REQUEST_ERRORS or Outcome(outcome) in PRECONDITION_FAILURES


def is_execution_failure(outcome) -> bool:
    return Outcome(outcome) in EXECUTION_FAILURES


# ---------------------------------------------------------------------------------------
# Transitions
# ---------------------------------------------------------------------------------------

def _held_height(scene: Scene) -> float:
    return 0.0 if scene.held is None else scene.height(scene.held)


def _held_index(scene: Scene) -> int:
    return -1 if scene.held is None else scene.held


def hover_positions(positions, sizes, held) -> np.ndarray:
    """EE targets (..., N, 3) of move(o) / pose1 of pick(o) and place(o), every o: xy of o,
    z = top(o) + HOVER_HEIGHT + height(held) (0 when nothing is held), so a held object
    clears o's top face by HOVER_HEIGHT.

    positions (..., N, 3), sizes (N, 3), held (...,) int (-1: nothing).
    """
    sizes = np.asarray(sizes, dtype=np.float64)
    held = np.asarray(held)
    held_h = np.where(held >= 0, sizes[np.maximum(held, 0), 2], 0.0)
    hover = np.array(positions, dtype=np.float64)
    hover[..., 2] += 0.5 * sizes[:, 2] + cell.HOVER_HEIGHT + held_h[..., None]
    return hover


def hover_position(scene: Scene, obj: int) -> np.ndarray:
    """EE target (3,) of move(obj): above the top face, clear of the held object."""
    return hover_positions(scene.positions, scene.sizes, _held_index(scene))[obj]


def place_position(scene: Scene, target: int, fits_into: bool) -> np.ndarray:
    """Centre (3,) of the held object after place(target)."""
    h = scene.height(scene.held)
    z = scene.bottom(target) + 0.5 * h if fits_into else scene.top(target) + 0.5 * h
    return np.array([scene.positions[target, 0], scene.positions[target, 1], z])


def fits_into(scene: Scene, obj: int, target: int) -> bool:
    """Whether object obj (a cylinder) goes into the hole of target (from the geometry:
    its xy size plus clearance below the hole side)."""
    hole = scene.hole_sides[target]
    return bool(hole > 0.0 and np.all(scene.sizes[obj, :2] + 2 * HOLE_CLEARANCE <= hole))


def graspable(scene: Scene, obj: int) -> bool:
    """Whether the suction cup can seal on the top face of obj: not on a holed cube,
    whose top face is a ring narrower than the cup around the through-hole."""
    return bool(scene.hole_sides[obj] <= 0.0)


def precondition_table(positions, sizes, hole_sides, held, gripper_closed) -> np.ndarray:
    """Precondition outcome of every (skill, object): the one definition of the rules.

    positions (..., N, 3), sizes (N, 3), hole_sides (N,), held (...,) int (-1: nothing),
    gripper_closed (...,) bool -> int64 (..., 4, N) :class:`Outcome` codes; SUCCESS where
    the action may be executed. Checked in this order per skill:

    * arm_init: always SUCCESS.
    * move(o): o held, or the stack standing on o rises to within MOVE_CLEARANCE of
      the hover pose (``stack_tops(o) - top(o) > HOVER_HEIGHT - MOVE_CLEARANCE``) ->
      TARGET_OCCUPIED. The lowest point of the EE, or of the held object hanging
      below it, is at top(o) + HOVER_HEIGHT: with two 5 cm blocks on o the held block
      is pressed onto the stack and shoves it off its place in physics (issue 11).
      One block on o leaves 5 cm of clearance, and the move is allowed.
    * pick(o): gripper closed -> PICK_WHILE_HOLDING; top not free -> OBJECT_BLOCKED.
    * place(t): nothing held -> PLACE_WHILE_EMPTY; t held or top not free ->
      TARGET_OCCUPIED.
    * then, for move / pick / place, a hover pose out of reach -> UNREACHABLE.
    """
    closed = np.asarray(gripper_closed, dtype=bool)[..., None]
    held = np.asarray(held)
    n = np.shape(positions)[-2]
    relations = support_relations(positions, sizes, hole_sides, held)
    blocked = (relations[0] | relations[1]).any(axis=-2)
    far = ~cell.reachable_mask(hover_positions(positions, sizes, held))
    is_held = np.arange(n) == held[..., None]
    occupied = blocked | is_held
    holding = closed & (held >= 0)[..., None]
    top = np.asarray(positions, dtype=np.float64)[..., 2] + 0.5 * np.asarray(sizes)[:, 2]
    stack = stack_tops(positions, sizes, hole_sides, held, relations) - top
    in_the_way = is_held | (stack > cell.HOVER_HEIGHT - MOVE_CLEARANCE)
    table = np.zeros(blocked.shape[:-1] + (len(SKILLS), n), dtype=np.int64)  # SUCCESS
    for skill in (MOVE, PICK, PLACE):
        table[..., skill, :][far] = Outcome.UNREACHABLE
    move, pick, place = table[..., MOVE, :], table[..., PICK, :], table[..., PLACE, :]
    move[in_the_way] = Outcome.TARGET_OCCUPIED
    pick[blocked] = Outcome.OBJECT_BLOCKED
    pick[np.broadcast_to(closed, pick.shape)] = Outcome.PICK_WHILE_HOLDING
    place[occupied] = Outcome.TARGET_OCCUPIED
    place[np.broadcast_to(~holding, place.shape)] = Outcome.PLACE_WHILE_EMPTY
    return table


def mask_from_table(table, hole_sides) -> np.ndarray:
    """bool (..., 4, N) action mask of a :func:`precondition_table`: SUCCESS, and for
    pick a graspable object (a doomed pick of a holed cube is masked too)."""
    mask = np.asarray(table) == Outcome.SUCCESS
    mask[..., PICK, :] &= np.asarray(hole_sides) <= 0.0  # see graspable()
    return mask


def scene_table(scene: Scene) -> np.ndarray:
    """:func:`precondition_table` of one scene: int64 (4, N)."""
    return precondition_table(scene.positions, scene.sizes, scene.hole_sides,
                              _held_index(scene), scene.gripper_closed)


def check_preconditions(scene: Scene, skill: int, obj: int, table=None) -> Outcome:
    """The outcome decided before any motion: SUCCESS when the action may be executed,
    a request error / precondition failure, or UNREACHABLE (pose out of reach); the
    rules are :func:`precondition_table`'s. ``table``: that table of ``scene``, (4, N),
    when the caller already has it (:func:`scene_table`)."""
    if not isinstance(skill, (int, np.integer)) or not 0 <= skill < len(SKILLS):
        return Outcome.UNKNOWN_SKILL
    if skill == ARM_INIT:
        return Outcome.SUCCESS
    if not isinstance(obj, (int, np.integer)) or not 0 <= obj < scene.n_objects:
        return Outcome.UNKNOWN_OBJECT
    return Outcome(int((scene_table(scene) if table is None else table)[skill, obj]))


def action_mask(scene: Scene, table=None) -> np.ndarray:
    """bool (4, N): True where check_preconditions gives SUCCESS and, for pick, the
    object is graspable (:func:`mask_from_table`). ``table`` as in check_preconditions."""
    return mask_from_table(scene_table(scene) if table is None else table, scene.hole_sides)


def _carry(scene: Scene) -> None:
    if scene.held is not None:
        scene.positions[scene.held] = scene.ee_position - (0.0, 0.0, 0.5 * _held_height(scene))


def transition(scene: Scene, skill: int, obj: int, table=None) -> tuple:
    """Apply an action without motion: ``(scene_after, outcome)``; scene is not modified.

    On anything but SUCCESS the returned scene equals the input (a failed precondition
    changes nothing; an execution failure ends the episode anyway). ``table``: the
    :func:`scene_table` of ``scene`` if the caller has it (saves recomputing it).
    """
    outcome = check_preconditions(scene, skill, obj, table)
    if outcome != Outcome.SUCCESS:
        return scene.copy(), outcome
    if skill == PICK and not graspable(scene, obj):
        # The suction cup has no face to seal on (a holed cube's top is a thin ring
        # around the hole): the physical pick fails the same way.
        return scene.copy(), Outcome.NOTHING_GRASPED
    s = scene.copy()
    if skill == ARM_INIT:
        s.ee_position = np.array(cell.HOME_EE_POSITION, dtype=np.float64)
        s.ee_quaternion = np.array(cell.EE_DOWN_QUATERNION, dtype=np.float64)
        _carry(s)
    elif skill == MOVE:
        s.ee_position = hover_position(s, obj)
        s.ee_quaternion = np.array(cell.EE_DOWN_QUATERNION, dtype=np.float64)
        _carry(s)
    elif skill == PICK:
        s.ee_position = hover_position(s, obj)
        s.ee_quaternion = np.array(cell.EE_DOWN_QUATERNION, dtype=np.float64)
        s.gripper_closed = True
        s.held = int(obj)
        _carry(s)
    else:
        held = s.held
        s.positions[held] = place_position(s, obj, fits_into(s, held, obj))
        s.held = None
        s.gripper_closed = False
        s.ee_position = np.array([s.positions[held, 0], s.positions[held, 1],
                                  s.top(held) + cell.HOVER_HEIGHT])
        s.ee_quaternion = np.array(cell.EE_DOWN_QUATERNION, dtype=np.float64)
    return s, Outcome.SUCCESS


# ---------------------------------------------------------------------------------------
# Reward and termination
# ---------------------------------------------------------------------------------------

def objects_in_workspace(scene: Scene) -> bool:
    """False when some object centre left cell.WORKSPACE_BOUNDS (episode ends)."""
    b = np.asarray(cell.WORKSPACE_BOUNDS, dtype=np.float64)
    p = scene.positions
    return bool(np.all((p >= b[:, 0]) & (p <= b[:, 1])))


def absorbing_failure_cost(base_reward, step_index, max_steps):
    """Cost of the steps a failed episode no longer takes: ``(max_steps - t) * r``.

    A failure (execution failure, object out of the workspace) ends the episode, as in
    the paper. Without this term ending early is a way *out* of per-step costs: with the
    linear reward (-10 a step on task c) a doomed first action returns -15 and beats the
    optimal plan (-40). Treating the failure as an absorbing state that keeps earning the
    failed scene's (unmatched, so non-positive) reward until ``max_steps`` removes that
    incentive. ``base_reward`` and ``step_index`` may be arrays (vectorised envs).
    """
    remaining = np.maximum(np.asarray(max_steps) - np.asarray(step_index), 0)
    return remaining * np.minimum(np.asarray(base_reward, dtype=np.float64), 0.0)


def at_rest(held, gripper_closed) -> np.ndarray:
    """Whether the objects rest where they are: the gripper is open and holds nothing.

    The one rule of "done" besides the configuration match (docs/rewards.md): a task
    is complete only when OTC = OCC *and* this holds, so a block hanging from the cup at
    its target pose (``move`` over the tower while holding the top block) is not a
    placed block. ``held`` is an object index, -1 or None for nothing; both arguments
    may be arrays (B,) (batched env) -> bool (B,), or scalars -> bool array ().
    """
    held = np.asarray(-1 if held is None else held)
    return (held < 0) & ~np.asarray(gripper_closed, dtype=bool)


def step_result(task, reward_fn, scene_after: Scene, outcome, step_index: int) -> tuple:
    """Reward, termination and info after the action number ``step_index`` (1-based).

    Parameters
    ----------
    task : Task
    reward_fn : reward.OCMReward | reward.LinearReward
        Bound to the episode's instantiated target.
    scene_after : Scene
        The scene after the action.
    outcome : Outcome | int
    step_index : int
        Number of actions taken in the episode, this one included.

    Returns
    -------
    (reward: float, terminated: bool, truncated: bool, info: dict)
        reward = reward_fn(scene_after) + invalid_action_penalty (request error or
        precondition failure) + execution_failure_penalty (execution failure)
        + absorbing_failure_cost (execution failure or workspace exit, not matched).
        terminated: success (if task.terminate_on_success), execution failure, an object
        out of the workspace. truncated: step_index >= max_steps (or CANCELED) and not
        terminated. info: outcome, outcome_name, success / is_success (OTC = OCC and
        ``at_rest``),
        left_workspace, base_reward, penalty, ocm_distances (K-1,),
        ocm_correlations (K-1,), step.

    """
    outcome = Outcome(int(outcome))
    terms = reward_fn(task.current_configuration(scene_after),
                      at_rest(scene_after.held, scene_after.gripper_closed))
    base = float(terms.reward[0])
    success = bool(terms.matched[0])
    penalty = 0.0
    if is_penalised(outcome):
        penalty += task.invalid_action_penalty
    failed = is_execution_failure(outcome)
    if failed:
        penalty += task.execution_failure_penalty
    left = not objects_in_workspace(scene_after)
    if (failed or left) and not success:
        penalty += float(absorbing_failure_cost(base, step_index, task.max_steps))
    terminated = bool((success and task.terminate_on_success) or failed or left)
    truncated = bool(not terminated and (step_index >= task.max_steps
                                         or outcome == Outcome.CANCELED))
    info = {
        'outcome': int(outcome),
        'outcome_name': outcome.name,
        'success': success,
        'is_success': success,
        'left_workspace': left,
        'base_reward': base,
        'penalty': penalty,
        'ocm_distances': terms.distances[0].copy(),
        'ocm_correlations': terms.correlations[0].copy(),
        'step': int(step_index),
    }
    return base + penalty, terminated, truncated, info
