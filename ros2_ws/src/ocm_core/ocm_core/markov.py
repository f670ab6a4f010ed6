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
hole are refused (TARGET_OCCUPIED / OBJECT_BLOCKED). Every rule is one function over a
leading batch axis (:func:`precondition_table`, :func:`action_outcomes`,
:func:`transition_outcomes`, :func:`apply_transitions`, :func:`fits_table`,
:func:`reward_terms`, :func:`step_terms`); the single-scene functions call them on a
batch of one, and the batched env on all its episodes. :func:`check_action` /
:func:`refusal_message` word every refusal, for the abstract backend and the physics
skills alike.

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
from .limits import clip_text
from .scene import (
    blocked_objects,
    member_poses,
    Scene,
    stack_tops,
    support_relations,
    top_faces,
)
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


def flatten_actions(skill, obj, n_objects: int):
    """Flat action index ``skill * N + obj`` of (skill, object) pairs: the one flat
    encoding (the flat actors, ``FlatActionWrapper``, the batched env, ``Policy``).
    skill, obj int or arrays (...) -> the same shape."""
    return np.asarray(skill, dtype=np.int64) * int(n_objects) + np.asarray(obj, dtype=np.int64)


def unflatten_actions(index, n_objects: int) -> tuple:
    """``(skill, obj)`` of flat action indices (the inverse of :func:`flatten_actions`):
    index int or array (...) -> two int64 arrays (...). An index outside [0, 4 N) gives
    a skill outside SKILLS, which the rules answer with UNKNOWN_SKILL."""
    index = np.asarray(index, dtype=np.int64)
    return index // int(n_objects), index % int(n_objects)


# ---------------------------------------------------------------------------------------
# Transitions
# ---------------------------------------------------------------------------------------

def _held_index(scene: Scene) -> int:
    return -1 if scene.held is None else scene.held


def hover_positions(positions, sizes, held, hover_height=cell.HOVER_HEIGHT) -> np.ndarray:
    """EE targets (..., N, 3) of move(o) / pose1 of pick(o) and place(o), every o: xy of o,
    z = top(o) + hover_height + height(held) (0 when nothing is held), so a held object
    clears o's top face by hover_height (the model's is cell.HOVER_HEIGHT).

    positions (..., N, 3), sizes (N, 3), held (...,) int (-1: nothing).
    """
    sizes = np.asarray(sizes, dtype=np.float64)
    held = np.asarray(held)
    held_h = np.where(held >= 0, sizes[np.maximum(held, 0), 2], 0.0)
    hover = np.array(positions, dtype=np.float64)
    hover[..., 2] += 0.5 * sizes[:, 2] + hover_height + held_h[..., None]
    return hover


def hover_position(scene: Scene, obj: int, hover_height=cell.HOVER_HEIGHT) -> np.ndarray:
    """EE target (3,) of move(obj): above the top face, clear of the held object."""
    return hover_positions(scene.positions, scene.sizes, _held_index(scene), hover_height)[obj]


def place_centres(positions, sizes, hole_sides, held, target) -> np.ndarray:
    """Centre (B, 3) of the held object after place(target): xy of target; z: into the
    hole (from the bottom of target) when it fits (:func:`fits_table`), else onto the top
    face. positions (B, N, 3), sizes (N, 3), hole_sides (N,), held, target (B,) int."""
    sizes = np.asarray(sizes, dtype=np.float64)
    heights = sizes[:, 2]
    rows = np.arange(len(target))
    tz = positions[rows, target, 2]
    base = np.where(fits_table(sizes, hole_sides)[held, target], tz - 0.5 * heights[target],
                    tz + 0.5 * heights[target])
    centres = np.empty((len(target), 3))
    centres[:, :2] = positions[rows, target, :2]
    centres[:, 2] = base + 0.5 * heights[held]
    return centres


def place_position(scene: Scene, target: int) -> np.ndarray:
    """Centre (3,) of the held object after place(target) (:func:`place_centres`)."""
    return place_centres(scene.positions[None], scene.sizes, scene.hole_sides,
                         np.array([scene.held]), np.array([target]))[0]


def retreat_heights(centres_z, heights, hover_height=cell.HOVER_HEIGHT) -> np.ndarray:
    """EE z after place: ``top(placed) + hover_height``, i.e. ``(z + h / 2) + hover``, of
    placed objects with centre z ``centres_z`` and heights ``heights`` (arrays broadcast;
    the physics place skill retreats to the same height)."""
    return (np.asarray(centres_z, dtype=np.float64) + 0.5 * np.asarray(heights)) + hover_height


def hole_side_needed(widths) -> np.ndarray:
    """Least hole side (m) an object of xy extent ``widths`` (m, arrays broadcast) goes
    into: the extent plus HOLE_CLEARANCE on each side (the threshold of :func:`fits_table`,
    which the planner's refusals quote)."""
    return np.asarray(widths, dtype=np.float64) + 2 * HOLE_CLEARANCE


def fits_table(sizes, hole_sides) -> np.ndarray:
    """Which object goes into which hole: the one fits-into rule. bool (N, N) [obj, target]:
    target has a through-hole and obj's xy size plus HOLE_CLEARANCE on each side
    (:func:`hole_side_needed`) is no wider than the hole side (a cylinder in a holed cube).
    sizes (N, 3), hole_sides (N,).
    """
    sizes = np.asarray(sizes, dtype=np.float64)
    hole = np.asarray(hole_sides, dtype=np.float64)
    wide_enough = hole_side_needed(sizes[:, None, :2]) <= hole[None, :, None]
    return (hole[None, :] > 0.0) & np.all(wide_enough, axis=-1)


def fits_into(scene: Scene, obj: int, target: int) -> bool:
    """Whether object obj goes into the hole of target (:func:`fits_table`)."""
    return bool(fits_table(scene.sizes, scene.hole_sides)[obj, target])


def graspable_mask(hole_sides) -> np.ndarray:
    """bool (..., N): the suction cup can seal on the top face of the object: not on a
    holed cube, whose top face is a ring narrower than the cup around the through-hole."""
    return np.asarray(hole_sides) <= 0.0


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
    blocked = blocked_objects(positions, sizes, hole_sides, held, relations)
    far = ~cell.reachable_mask(hover_positions(positions, sizes, held))
    is_held = np.arange(n) == held[..., None]
    occupied = blocked | is_held
    holding = closed & (held >= 0)[..., None]
    stack = (stack_tops(positions, sizes, hole_sides, held, relations)
             - top_faces(positions, sizes))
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
    mask[..., PICK, :] &= graspable_mask(hole_sides)
    return mask


def scene_table(scene: Scene) -> np.ndarray:
    """:func:`precondition_table` of one scene: int64 (4, N)."""
    return precondition_table(scene.positions, scene.sizes, scene.hole_sides,
                              _held_index(scene), scene.gripper_closed)


def action_outcomes(table, skill, obj) -> np.ndarray:
    """Outcome decided before any motion of the actions ``(skill, obj)``: the one rule.

    table (..., 4, N) of :func:`precondition_table`; skill, obj (...) int (any value:
    out of range is a request error) -> int64 (...) :class:`Outcome` codes. An unknown
    skill -> UNKNOWN_SKILL; arm_init -> SUCCESS (it ignores obj); an unknown object ->
    UNKNOWN_OBJECT; otherwise the table's entry.
    """
    table = np.asarray(table)
    lead, n = table.shape[:-2], table.shape[-1]
    skill = np.broadcast_to(np.asarray(skill, dtype=np.int64), lead)
    obj = np.broadcast_to(np.asarray(obj, dtype=np.int64), lead)
    rows = table.reshape(-1, len(SKILLS), n)
    out = rows[np.arange(rows.shape[0]), np.clip(skill, 0, len(SKILLS) - 1).reshape(-1),
               np.clip(obj, 0, n - 1).reshape(-1)].reshape(lead)
    out = np.where((obj < 0) | (obj >= n), Outcome.UNKNOWN_OBJECT, out)
    out = np.where(skill == ARM_INIT, Outcome.SUCCESS, out)
    return np.where((skill < 0) | (skill >= len(SKILLS)), Outcome.UNKNOWN_SKILL,
                    out).astype(np.int64)


def transition_outcomes(table, hole_sides, skill, obj) -> np.ndarray:
    """Outcome of the actions without the motion: :func:`action_outcomes`, and
    NOTHING_GRASPED for an allowed pick of an ungraspable object (the suction cup has no
    face to seal on; the physical pick fails the same way). Shapes as action_outcomes,
    hole_sides (N,)."""
    out = action_outcomes(table, skill, obj)
    n = np.shape(table)[-1]
    o = np.clip(np.broadcast_to(np.asarray(obj, dtype=np.int64), out.shape), 0, n - 1)
    ungraspable = ~graspable_mask(hole_sides)[o]
    return np.where((out == Outcome.SUCCESS) & (np.asarray(skill) == PICK) & ungraspable,
                    Outcome.NOTHING_GRASPED, out).astype(np.int64)


def apply_transitions(positions, ee_positions, ee_quaternions, gripper_closed, held,
                      skill, obj, ok, sizes, hole_sides) -> None:
    """Apply the actions ``(skill, obj)`` where ``ok`` (their outcome is SUCCESS), in place:
    the one definition of what a skill does to the state (the table in the module
    docstring). Rows that are not ok are left unchanged.

    positions (B, N, 3), ee_positions (B, 3), ee_quaternions (B, 4), gripper_closed (B,)
    bool, held (B,) int (-1: nothing): modified; skill, obj (B,) int; ok (B,) bool;
    sizes (N, 3), hole_sides (N,).
    """
    sizes = np.asarray(sizes, dtype=np.float64)
    heights = sizes[:, 2]
    o = np.clip(obj, 0, positions.shape[1] - 1)
    hover = hover_positions(positions, sizes, held)[np.arange(len(o)), o]
    down = np.array(cell.EE_DOWN_QUATERNION, dtype=np.float64)
    home = np.flatnonzero(ok & (skill == ARM_INIT))
    ee_positions[home] = np.array(cell.HOME_EE_POSITION, dtype=np.float64)
    ee_quaternions[home] = down
    over = np.flatnonzero(ok & ((skill == MOVE) | (skill == PICK)))
    ee_positions[over] = hover[over]
    ee_quaternions[over] = down
    picked = np.flatnonzero(ok & (skill == PICK))
    gripper_closed[picked] = True
    held[picked] = o[picked]
    carried = np.concatenate([home, over])
    carried = carried[held[carried] >= 0]
    h = held[carried]
    # The held object hangs below the EE: centre = ee - (0, 0, height / 2).
    positions[carried, h] = ee_positions[carried] - np.stack(
        [np.zeros(len(carried)), np.zeros(len(carried)), 0.5 * heights[h]], axis=1)
    placed = np.flatnonzero(ok & (skill == PLACE))
    if placed.size:
        h = held[placed]
        positions[placed, h] = place_centres(positions[placed], sizes, hole_sides, h,
                                             o[placed])
        ee_positions[placed, :2] = positions[placed, h, :2]
        ee_positions[placed, 2] = retreat_heights(positions[placed, h, 2], heights[h])
        ee_quaternions[placed] = down
        held[placed] = -1
        gripper_closed[placed] = False


def _as_index(value, size: int) -> int:
    """A python/numpy int in [0, size), else -1 (a request error for action_outcomes)."""
    ok = isinstance(value, (int, np.integer)) and 0 <= value < size
    return int(value) if ok else -1


def check_preconditions(scene: Scene, skill: int, obj: int, table=None) -> Outcome:
    """The outcome decided before any motion (:func:`action_outcomes` of one scene):
    SUCCESS when the action may be executed, a request error / precondition failure,
    or UNREACHABLE (pose out of reach). ``table``: :func:`scene_table` of ``scene``,
    (4, N), when the caller already has it."""
    table = scene_table(scene) if table is None else table
    return Outcome(int(action_outcomes(table, _as_index(skill, len(SKILLS)),
                                       _as_index(obj, scene.n_objects))))


def refusal_message(outcome, skill: str, object_id, scene: Scene) -> str:
    """Why ``skill(object_id)`` was refused before any motion, naming the skill that was
    asked: the one wording of request errors and precondition failures (the abstract
    backend and the physics skills both answer with it). Request values are quoted only
    through ``limits.clip_text``."""
    outcome = Outcome(int(outcome))
    if outcome == Outcome.UNKNOWN_SKILL:
        return f'unknown skill {clip_text(skill)} (known: {list(SKILLS)})'
    if outcome == Outcome.UNKNOWN_OBJECT:
        return (f'{skill}: unknown object {clip_text(object_id)} '
                f'(known: {list(scene.object_ids)})')
    held = None if scene.held is None else scene.object_ids[scene.held]
    what = f'{skill}({object_id})'
    if outcome == Outcome.PICK_WHILE_HOLDING:
        return f'{what}: the gripper already holds {held}'
    if outcome == Outcome.PLACE_WHILE_EMPTY:
        return f'{what}: the gripper holds nothing'
    if outcome == Outcome.OBJECT_BLOCKED:
        return f'{what}: something rests on or in it'
    if outcome == Outcome.TARGET_OCCUPIED:
        if object_id == held:
            return f'{what}: {object_id} is the held object'
        return f'{what}: something rests on or in the target'
    if outcome == Outcome.UNREACHABLE:
        return f'{what}: the hover pose is outside the reach'
    return f'{what}: {outcome.name}'


def check_action(scene: Scene, skill: str, object_id, table=None) -> tuple:
    """A named request against a scene, before any motion: ``(outcome, message,
    skill_index, object_index)``; SUCCESS with message '' when it may be executed.

    The one check both the abstract backend and the physics skills make: an unknown
    skill name, a scene with NaN or inf (INVALID_REQUEST), an unknown object id (arm_init
    ignores it), then :func:`check_preconditions`; messages from :func:`refusal_message`.
    Indices are -1 where not known. ``table``: :func:`scene_table` of ``scene``, if at hand.
    """
    if skill not in SKILLS:
        return Outcome.UNKNOWN_SKILL, refusal_message(Outcome.UNKNOWN_SKILL, skill,
                                                      object_id, scene), -1, -1
    if not (np.all(np.isfinite(scene.positions)) and np.all(np.isfinite(scene.quaternions))
            and np.all(np.isfinite(scene.ee_position))):
        return Outcome.INVALID_REQUEST, 'scene contains NaN or inf', -1, -1
    k = SKILLS.index(skill)
    obj = 0
    if k != ARM_INIT:
        if object_id not in scene.object_ids:
            return Outcome.UNKNOWN_OBJECT, refusal_message(Outcome.UNKNOWN_OBJECT, skill,
                                                           object_id, scene), k, -1
        obj = scene.object_ids.index(object_id)
    outcome = check_preconditions(scene, k, obj, table)
    if outcome != Outcome.SUCCESS:
        return outcome, refusal_message(outcome, skill, object_id, scene), k, obj
    return Outcome.SUCCESS, '', k, obj


def action_mask(scene: Scene, table=None) -> np.ndarray:
    """bool (4, N): True where check_preconditions gives SUCCESS and, for pick, the
    object is graspable (:func:`mask_from_table`). ``table`` as in check_preconditions."""
    return mask_from_table(scene_table(scene) if table is None else table, scene.hole_sides)


def transition(scene: Scene, skill: int, obj: int, table=None) -> tuple:
    """Apply an action without motion: ``(scene_after, outcome)``; scene is not modified.

    :func:`transition_outcomes` and :func:`apply_transitions` on a batch of one. On
    anything but SUCCESS the returned scene equals the input (a failed precondition
    changes nothing; an execution failure ends the episode anyway). ``table``: the
    :func:`scene_table` of ``scene`` if the caller has it (saves recomputing it).
    """
    table = scene_table(scene) if table is None else table
    k = np.array([_as_index(skill, len(SKILLS))])
    o = np.array([_as_index(obj, scene.n_objects)])
    outcome = transition_outcomes(np.asarray(table)[None], scene.hole_sides, k, o)
    s = scene.copy()
    if outcome[0] == Outcome.SUCCESS:
        closed = np.array([s.gripper_closed])
        held = np.array([_held_index(s)])
        apply_transitions(s.positions[None], s.ee_position[None], s.ee_quaternion[None],
                          closed, held, k, o, np.array([True]), s.sizes, s.hole_sides)
        s.gripper_closed = bool(closed[0])
        s.held = None if held[0] < 0 else int(held[0])
    return s, Outcome(int(outcome[0]))


# ---------------------------------------------------------------------------------------
# Reward and termination
# ---------------------------------------------------------------------------------------

def objects_in_workspace_mask(positions) -> np.ndarray:
    """Whether every object centre lies in cell.WORKSPACE_BOUNDS (bounds included): the
    one workspace rule. positions (..., N, 3) -> bool (...)."""
    b = np.asarray(cell.WORKSPACE_BOUNDS, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    return np.all((p >= b[:, 0]) & (p <= b[:, 1]), axis=(-2, -1))


def objects_in_workspace(scene: Scene) -> bool:
    """False when some object centre left cell.WORKSPACE_BOUNDS (episode ends)."""
    return bool(objects_in_workspace_mask(scene.positions))


# Lookup tables over outcome codes: penalised (refused) and execution failures.
_PENALISED = np.zeros(len(Outcome), dtype=bool)
_PENALISED[[int(o) for o in REQUEST_ERRORS | PRECONDITION_FAILURES]] = True
_EXECUTION_FAILED = np.zeros(len(Outcome), dtype=bool)
_EXECUTION_FAILED[[int(o) for o in EXECUTION_FAILURES]] = True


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


def step_terms(task, base_reward, matched, outcome, left_workspace, step_index) -> tuple:
    """Penalty and termination of actions: the one rule (:func:`step_result`, and the
    batched env with a batch axis).

    base_reward (...) float, matched (...) bool (OTC = OCC and at rest), outcome (...)
    int :class:`Outcome`, left_workspace (...) bool, step_index (...) int (1-based)
    -> (penalty float (...), terminated bool (...), truncated bool (...)):
    penalty = invalid_action_penalty (request error or precondition failure)
    + execution_failure_penalty (execution failure) + absorbing_failure_cost (execution
    failure or workspace exit, not matched); terminated: success (if
    task.terminate_on_success), execution failure, an object out of the workspace;
    truncated: step_index >= max_steps (or CANCELED) and not terminated.
    """
    outcome = np.asarray(outcome, dtype=np.int64)
    matched = np.asarray(matched, dtype=bool)
    left = np.asarray(left_workspace, dtype=bool)
    failed = _EXECUTION_FAILED[outcome]
    penalty = (np.where(_PENALISED[outcome], task.invalid_action_penalty, 0.0)
               + np.where(failed, task.execution_failure_penalty, 0.0))
    penalty = penalty + np.where((failed | left) & ~matched, absorbing_failure_cost(
        base_reward, step_index, task.max_steps), 0.0)
    terminated = (matched & task.terminate_on_success) | failed | left
    truncated = ~terminated & ((np.asarray(step_index) >= task.max_steps)
                               | (outcome == Outcome.CANCELED))
    return penalty, terminated, truncated


def reward_terms(task, reward_fn, positions, quaternions, ee_positions, ee_quaternions,
                 held, gripper_closed):
    """The base reward of B scenes: ``reward_fn`` of their OCC (the task's member poses)
    with the :func:`at_rest` rule; the one composition (:func:`step_result`, the batched
    env, the reward node). Arguments as ``scene.member_poses`` plus held (B,) int (-1:
    nothing) and gripper_closed (B,) bool -> ``reward.RewardTerms`` of (B,) / (B, K-1)."""
    poses = member_poses(positions, quaternions, ee_positions, ee_quaternions)
    return reward_fn(poses[:, task.member_indices], at_rest(held, gripper_closed))


def scene_reward_terms(task, reward_fn, scene: Scene):
    """:func:`reward_terms` of one scene (a batch of one): RewardTerms of (1,) / (1, K-1)."""
    return reward_terms(task, reward_fn, scene.positions[None], scene.quaternions[None],
                        scene.ee_position[None], scene.ee_quaternion[None],
                        np.array([_held_index(scene)]), np.array([scene.gripper_closed]))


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
    terms = scene_reward_terms(task, reward_fn, scene_after)
    base = float(terms.reward[0])
    success = bool(terms.matched[0])
    left = not objects_in_workspace(scene_after)
    penalty, terminated, truncated = step_terms(task, base, success, int(outcome), left,
                                                step_index)
    penalty, terminated, truncated = float(penalty), bool(terminated), bool(truncated)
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
