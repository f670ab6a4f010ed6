"""Scripted optimal plans, and which targets the skills can produce at all.

The skills of the abstract model (ocm_core.markov) never put an object at a free
position: ``place(t)`` sets the held object on top of ``t``, or into ``t``'s hole when
it fits; ``move(o)`` and the retreat after a place leave the EE hovering over an
object; ``arm_init`` sends it home. Objects keep their initial orientation, a holed
cube cannot be picked, and a base carries one object. So a target the skills can
produce is a forest of stack / insert chains standing on objects that stay where they
start, plus at most an EE hovering over one of them (or at home).

:func:`plan_steps` checks every member of a task's target against those rules, member by
member, and returns the plan that builds the chains bases first; it then replays that
plan in the abstract model on the task's seed-0 scene and checks that the result
matches the target (every skill succeeds, OTC = OCC at rest), so a target it accepts
has a plan that succeeds. A member it refuses raises :class:`UnproducibleTargetError` (a
ValueError) naming the member and the reason; ``task.parse_task_yaml`` / ``load_task``
turn that into a load-time ``TaskValidationError`` at the member's field.

The plan is read off the target alone: every placed member is picked and placed onto
its base, bases first; an ``ee`` member is reached last (``move``, or ``arm_init`` for
home). A task that does not terminate on success (task a) keeps repeating its last
action (stay matched) until ``max_steps``. Optimal: each placement needs one pick and
one place, nothing has to be unstacked.
"""

import math

import numpy as np

from . import cell, markov
from .reward import ocm_reward
from .task import EE_ID, load_task


class UnproducibleTargetError(ValueError):
    """A target member no sequence of skills produces: ``member`` (id) and ``reason``."""

    def __init__(self, task_name: str, member: str, reason: str) -> None:
        self.member, self.reason = member, reason
        super().__init__(f'{task_name}: member {member!r}: {reason}')


def _vec(v) -> str:
    return '[' + ', '.join(f'{float(x):.4g}' for x in v) + ']'


def _depth(members, mid):
    depth, cur = 0, members[mid]
    while cur.relative_to is not None and cur.relative_to in members:
        depth += 1
        cur = members[cur.relative_to]
    return depth


def _quaternion_error(q, reference) -> float:
    """Distance of q to reference, either sign (q and -q are one rotation)."""
    q, r = np.asarray(q, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    return float(min(np.linalg.norm(q - r), np.linalg.norm(q + r)))


def _fit_reason(task, obj: str, base: str) -> str:
    """Why obj does not go into base's hole (markov.fits_table's rule, in words)."""
    hole = task.spec(base).hole_side
    if hole <= 0.0:
        return f'{base} has no hole'
    width = task.spec(obj).half_extent_xy * 2.0
    return (f'{obj} is {width:.4g} m wide and needs a hole of at least '
            f'{float(markov.hole_side_needed(width)):.4g} m; the hole of {base} is '
            f'{hole:.4g} m')


def _object_member(task, m, fits, bases) -> str | None:
    """The reason an object member cannot be produced, or None (then it is placed on
    or into ``m.relative_to``, or stays). ``bases``: base id -> the member put on it."""
    if m.anchor is not None:
        return None
    if m.position is not None:
        return ('an absolute target position: no skill puts an object at a free position '
                '(place puts it on top of or into another object); give it a base '
                '(on_top_of, inside, a tower) or, to keep it where it starts, anchor: '
                'initial')
    base = m.relative_to
    if base == EE_ID:
        return ('relative to the end effector: no skill leaves an object at rest there '
                '(a held object is not at rest, and a task completes with the gripper '
                'open)')
    if not markov.graspable_mask(task.spec(m.id).hole_side):
        return ('a holed cube cannot be picked (the suction cup cannot seal on its '
                'ring-shaped top), so it stays where it starts: write anchor: initial')
    if isinstance(m.quaternion, tuple) and not (
            task.placement.yaw_range == 0.0 and _quaternion_error(
                m.quaternion, cell.IDENTITY_QUATERNION) < task.orientation_tolerance):
        return (f'orientation {_vec(m.quaternion)}: the skills never rotate an object, '
                'its target orientation is the one it starts with (leave quaternion out, '
                "or write 'initial')")
    i, b = task.index(m.id), task.index(base)
    h, base_h = task.spec(m.id).height, task.spec(base).height
    on_top = (0.0, 0.0, 0.5 * base_h + 0.5 * h)
    inside = (0.0, 0.0, 0.5 * h - 0.5 * base_h)
    tol = task.position_tolerance
    off = np.asarray(m.offset, dtype=np.float64)
    if fits[i, b]:
        if np.linalg.norm(off - inside) >= tol:
            also = (' (not on top: it fits into the hole)'
                    if np.linalg.norm(off - on_top) < tol else '')
            return (f'offset {_vec(off)} from {base}: place({base}) puts {m.id} into its '
                    f'hole, at offset {_vec(inside)}{also}; write inside: {base}')
    elif np.linalg.norm(off - on_top) >= tol:
        if np.linalg.norm(off - inside) < tol:
            return (f'inside {base}: {m.id} does not fit into the hole '
                    f'({_fit_reason(task, m.id, base)}); place({base}) puts it on top, at '
                    f'offset {_vec(on_top)}')
        return (f'offset {_vec(off)} from {base} is not a pose the skills produce: '
                f'place({base}) puts {m.id} on top of it, at offset {_vec(on_top)} (a '
                'block beside another, or floating, is out of reach of pick and place)')
    if base in bases:
        return (f'{base} already carries {bases[base]}: place puts one object on or into '
                'a base')
    bases[base] = m.id
    return None


def _ee_member(task, m) -> tuple:
    """(reason or None, the step that produces the EE member)."""
    if isinstance(m.quaternion, tuple) and _quaternion_error(
            m.quaternion, cell.EE_DOWN_QUATERNION) >= task.orientation_tolerance:
        return (f'EE orientation {_vec(m.quaternion)}: the skills keep the tool pointing '
                f'down, {_vec(cell.EE_DOWN_QUATERNION)}'), None
    home = (markov.ARM_INIT, 0)
    if m.anchor is not None:
        return None, home
    if m.position is not None:
        if np.linalg.norm(np.subtract(m.position, cell.HOME_EE_POSITION)) < \
                task.position_tolerance:
            return None, home
        return (f'an absolute EE position {_vec(m.position)}: the EE stops only over an '
                f'object (move) or at home {_vec(cell.HOME_EE_POSITION)} (arm_init)'), None
    base = m.relative_to
    over = (0.0, 0.0, 0.5 * task.spec(base).height + cell.HOVER_HEIGHT)
    if np.linalg.norm(np.subtract(m.offset, over)) >= task.position_tolerance:
        return (f'offset {_vec(m.offset)} from {base}: the EE stops over an object only at '
                f'its hover pose, offset {_vec(over)} (move({base}), ee_over: {base})'), None
    return None, (markov.MOVE, task.index(base))


def _check_reach(task, members, steps) -> None:
    """Every place / move hover pose of the plan (markov.hover_positions, over the
    target configuration) is within reach (cell.reachable, the rule markov applies)
    wherever the sampler puts the stack's bottom: checked at the far corner of the
    placement region, where the reach ceiling is lowest (cell.reach_ceiling)."""
    p = task.placement
    corner = max(((x, y) for x in p.x for y in p.y), key=lambda c: math.hypot(*c))
    radius = math.hypot(*corner)
    centre_z = {}

    def centre(mid):        # target centre height above the table, bottoms on the table
        if mid not in centre_z:
            m = members.get(mid)
            centre_z[mid] = (centre(m.relative_to) + m.offset[2]
                             if m is not None and m.anchor is None and mid != EE_ID
                             else 0.5 * task.spec(mid).height)
        return centre_z[mid]

    # Every object at the corner, at its target height: a stack's pose there.
    positions = np.empty((task.n_objects, 3))
    positions[:, :2] = corner
    positions[:, 2] = [cell.TABLE_Z + centre(oid) for oid in task.object_ids]
    for mid, (skill, obj) in steps:
        if skill not in (markov.PLACE, markov.MOVE):
            continue
        held = task.index(mid) if skill == markov.PLACE else -1
        hover = markov.hover_positions(positions, task.sizes, held)[obj]
        if not cell.reachable(hover):
            base = task.object_ids[obj]
            what = f'place({base}) holding {mid}' if skill == markov.PLACE else f'move({base})'
            raise UnproducibleTargetError(
                task.name, mid, f'too tall to build everywhere in the placement region: '
                f'{what} needs the EE at z = {hover[2]:.3f} m, above the reach of the UR5 '
                f'there ({float(cell.reach_ceiling(radius)):.3f} m at {radius:.3f} m from '
                'the base, the far corner)')


def _replay(task, steps) -> None:
    """Run the plan in the abstract model on the seed-0 scene: every skill succeeds and
    the result matches the target (the task's own tolerances), or UnproducibleTargetError."""
    scene = task.sample_initial_scene(np.random.default_rng(0))
    target = task.instantiate_target(scene)
    for mid, (skill, obj) in steps:
        after, outcome = markov.transition(scene, skill, obj)
        if outcome != markov.Outcome.SUCCESS:
            why = markov.refusal_message(outcome, markov.SKILLS[skill],
                                         task.object_ids[obj], scene)
            raise UnproducibleTargetError(task.name, mid, f'the skills cannot build it: {why}')
        scene = after
    result = ocm_reward(task.current_configuration(scene), target.poses, r_final=0.0,
                        pos_tol=task.position_tolerance, ori_tol=task.orientation_tolerance)
    if bool(result.matched[0]) and bool(markov.at_rest(scene.held, scene.gripper_closed)):
        return
    pos, ori = result.position_errors[0], result.orientation_errors[0]
    k = int(np.argmax((pos >= task.position_tolerance) | (ori >= task.orientation_tolerance)))
    raise UnproducibleTargetError(
        task.name, task.member_ids[k + 1],
        f'after the plan its vector from the reference {task.reference} is {pos[k]:.4f} m '
        f'(position) and {ori[k]:.4f} (orientation) off the target (tolerances '
        f'{task.position_tolerance:g}, {task.orientation_tolerance:g}): the offsets add up '
        'to a configuration the skills do not produce')


def plan_steps(task, verify: bool = True) -> list:
    """The plan with the member each action serves: ``[(member_id, (skill, object)),
    ...]``, unpadded. Raises :class:`UnproducibleTargetError` (a ValueError) for the first
    member, in the K order, that the skills cannot produce, with the reason. ``verify``
    also replays the plan in the abstract model (:func:`_replay`)."""
    task = load_task(task)
    members = {m.id: m for m in task.members}
    fits = markov.fits_table(task.sizes, task.hole_sides)
    bases, ee_step = {}, None
    for m in task.members:
        if m.id == EE_ID:
            reason, ee_step = _ee_member(task, m)
        else:
            reason = _object_member(task, m, fits, bases)
        if reason is not None:
            raise UnproducibleTargetError(task.name, m.id, reason)
    placed = sorted((m for m in task.members if m.anchor is None and m.id != EE_ID),
                    key=lambda m: _depth(members, m.id))
    steps = []
    for m in placed:
        steps += [(m.id, (markov.PICK, task.index(m.id))),
                  (m.id, (markov.PLACE, task.index(m.relative_to)))]
    if ee_step is not None and (ee_step[0] != markov.ARM_INIT or steps):
        steps.append((EE_ID, ee_step))     # home: only needed after the arm has moved
    _check_reach(task, members, steps)
    if verify:
        _replay(task, steps)
    return steps


def optimal_plan(task, max_steps=None) -> list:
    """Actions ``[(skill_index, object_index), ...]`` that reach the OTC from any initial
    scene (objects on the table, nothing held): the plan is read off the target alone,
    so it does not depend on the placement. For a task with ``terminate_on_success:
    false`` the plan is padded to ``max_steps`` (default the task's) by repeating the
    last action. Raises ValueError (:class:`UnproducibleTargetError`, naming the member and
    the reason) for a target the skills cannot produce: an absolute object position, an
    offset that is neither on top of nor inside its base, two objects on one base, a
    rotated object, an object relative to the EE, a stack out of reach, ..."""
    task = load_task(task)
    plan = [action for _member, action in plan_steps(task)]
    if not task.terminate_on_success:
        n = task.max_steps if max_steps is None else max_steps
        if plan:
            plan += [plan[-1]] * (n - len(plan))
    return plan
