"""Scripted optimal plans (tests, physics tests, experiments).

The plan is read off the target configuration: every relative member is picked and
placed onto the member it is relative to, bases first; an ``ee`` member relative to an
object is reached by ``move``. A task that does not terminate on success (task a) keeps
repeating its last action (stay matched) until ``max_steps``. Optimal for the shipped
tasks: each placement needs one pick and one place, nothing has to be unstacked.
"""


from . import markov
from .task import EE_ID, load_task


def _depth(members, mid):
    depth, cur = 0, members[mid]
    while cur.relative_to is not None and cur.relative_to in members:
        depth += 1
        cur = members[cur.relative_to]
    return depth


def optimal_plan(task, max_steps=None) -> list:
    """Actions ``[(skill_index, object_index), ...]`` that reach the OTC from any initial
    scene (objects on the table, nothing held): the plan is read off the target alone,
    so it does not depend on the placement. For a task with ``terminate_on_success:
    false`` the plan is padded to ``max_steps`` (default the task's) by repeating the
    last action. Raises ValueError for targets the skills cannot express (absolute
    positions, relative offsets without a base)."""
    task = load_task(task)
    members = {m.id: m for m in task.members}
    plan = []
    order = sorted((m for m in task.members if m.anchor is None),
                   key=lambda m: _depth(members, m.id))
    for m in order:
        if m.relative_to is None:
            raise ValueError(f'{task.name}: member {m.id!r} has an absolute target; '
                             'no skill places an object at a free position')
        base = task.index(m.relative_to)
        if m.id == EE_ID:
            plan.append((markov.MOVE, base))
        else:
            plan += [(markov.PICK, task.index(m.id)), (markov.PLACE, base)]
    if not task.terminate_on_success:
        n = task.max_steps if max_steps is None else max_steps
        if plan:
            plan += [plan[-1]] * (n - len(plan))
    return plan
