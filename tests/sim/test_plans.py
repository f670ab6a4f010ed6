"""The key test: the scripted optimal plan of each task succeeds in physics (>= 19/20 seeds),
and an OCM check of its own, on the raw PyBullet poses, agrees with the env's success.

The check shares nothing with the env's reward: the target relations are written out here
from the task files, the poses come from the world (not from a Scene), and the match is
the paper's rule (OTC = OCC: every configuration vector ``pose_k - pose_ref`` within the
task's tolerances of the target's, eq. (4)) in plain numpy, plus the rest rule (gripper
open, nothing held).
"""

import numpy as np
import pytest

from ocm_core.planner import optimal_plan
from ocm_learner.envs import ManipulationEnv

SEEDS = range(20)
POS_TOL, ORI_TOL = 0.015, 0.1  # success tolerances of every task file
EE_DOWN = (0.0, 1.0, 0.0, 0.0)

#: Per task: the reference member and, for every other member, (id, parent, offset):
#: the target position is the parent's target position + offset (None: anchored at its
#: initial position), the target orientation its initial one (task a's EE: pointing down).
TARGETS = {
    'a': ('blue_cube', [('ee', 'blue_cube', (0.0, 0.0, 0.125))]),
    'b': ('red_cube', [('yellow_cube', 'red_cube', (0.0, 0.0, 0.05))]),
    'c': ('red_holed_cube', [('green_holed_cube', None, None), ('blue_holed_cube', None, None),
                             ('red_cylinder', 'red_holed_cube', (0.0, 0.0, 0.0)),
                             ('green_cylinder', 'green_holed_cube', (0.0, 0.0, 0.0)),
                             ('blue_cylinder', 'blue_holed_cube', (0.0, 0.0, 0.0))]),
    'd': ('blue_cube', [('red_cube', 'blue_cube', (0.0, 0.0, 0.05)),
                        ('yellow_cube', 'red_cube', (0.0, 0.0, 0.05)),
                        ('green_cube', 'yellow_cube', (0.0, 0.0, 0.05))]),
}


def _raw_poses(world):
    """{id: (position (3,), quaternion wxyz (4,))} straight from PyBullet, EE as 'ee'."""
    poses = {oid: (np.array(p, float), np.array(q, float))
             for oid, (p, q) in world.object_poses().items()}
    p, q = world.tcp_pose()
    poses['ee'] = (np.array(p, float), np.array(q, float))
    return poses


def _independent_match(letter, initial, final, gripper_on, held) -> tuple:
    """(matched, max position error) of the final raw poses against the task's target."""
    reference, members = TARGETS[letter]
    target_pos = {reference: initial[reference][0]}
    for mid, parent, offset in members:
        target_pos[mid] = (initial[mid][0] if parent is None
                           else target_pos[parent] + np.asarray(offset))
    target_quat = {m: initial[m][1] for m in target_pos}
    if 'ee' in target_pos:
        target_quat['ee'] = np.array(EE_DOWN)

    def aligned(q, ref):  # q and -q are one rotation: take the sign nearer the target
        return -q if float(np.dot(q, ref)) < 0.0 else q

    worst, ok = 0.0, True
    ref_q = aligned(final[reference][1], target_quat[reference])
    for mid, _parent, _offset in members:
        dp_target = target_pos[mid] - target_pos[reference]
        dp_now = final[mid][0] - final[reference][0]
        pos_err = float(np.sqrt(np.sum((dp_target - dp_now) ** 2)))
        dq_target = target_quat[mid] - target_quat[reference]
        dq_now = aligned(final[mid][1], target_quat[mid]) - ref_q
        ori_err = float(np.sqrt(np.sum((dq_target - dq_now) ** 2)))
        worst = max(worst, pos_err)
        ok &= pos_err < POS_TOL and ori_err < ORI_TOL
    at_rest = not gripper_on and held is None
    return bool(ok and at_rest), worst


@pytest.mark.slow
@pytest.mark.parametrize('letter', ['a', 'b', 'c', 'd'])
def test_optimal_plan_succeeds_in_physics(letter):
    env = ManipulationEnv(letter, backend='physics')
    world = env.backend.world
    plan = optimal_plan(env.task)
    wins, report = 0, []
    try:
        for seed in SEEDS:
            env.reset(seed=seed)
            initial = _raw_poses(world)
            infos = []
            for action in plan:
                *_, terminated, truncated, info = env.step(np.array(action))
                infos.append(info)
                if terminated or truncated:
                    break
            matched, worst = _independent_match(letter, initial, _raw_poses(world),
                                                world.gripper.vacuum, world.held_object_id)
            assert matched == infos[-1]['success'], (seed, worst, infos[-1])
            if matched:
                wins += 1
                if env.task.terminate_on_success:
                    assert infos[-1]['outcome'] == 0
                    assert len(infos) == len(plan)
            else:
                last = infos[-1]
                report.append((seed, last['outcome_name'], last.get('message'),
                               round(worst, 4)))
    finally:
        env.close()
    assert wins >= 19, f'task {letter}: {wins}/20; failures: {report}'


def test_the_independent_check_fails_a_wrong_configuration():
    """The check can fail: yellow 2 cm off red's top, or still held, is no match."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    initial = {'red_cube': (np.zeros(3), q), 'yellow_cube': (np.array([0.2, 0, 0]), q)}
    on_top = {'red_cube': (np.zeros(3), q), 'yellow_cube': (np.array([0.0, 0, 0.05]), q)}
    off = {'red_cube': (np.zeros(3), q), 'yellow_cube': (np.array([0.02, 0, 0.05]), q)}
    assert _independent_match('b', initial, on_top, False, None)[0]
    assert not _independent_match('b', initial, off, False, None)[0]
    assert not _independent_match('b', initial, on_top, True, 'yellow_cube')[0]
