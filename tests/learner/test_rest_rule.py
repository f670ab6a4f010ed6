"""Issue 11: a task is done only when its objects rest in place, and the abstract model
credits no state the physics cannot reach.

Every test here runs the abstract env and the batched env (the two copies of the model
the learners use); tests/sim/test_rest_rule_physics.py replays the same traces in physics.
"""

import numpy as np
import pytest

from ocm_core import cell
from ocm_core.markov import (
    action_mask,
    ARM_INIT,
    at_rest,
    check_preconditions,
    MOVE,
    Outcome,
    PICK,
    PLACE,
)
from ocm_core.task import load_task
from ocm_learner.envs import BatchedAbstractEnv, make_env

# Task d: 0 blue, 1 red, 2 yellow, 3 green, 4 orange, 5 purple.
BLUE, RED, YELLOW, GREEN, ORANGE, PURPLE = range(6)
#: The trace of issue 11: red on blue, yellow on red, pick green, then move over blue
#: (with the old model that hung green exactly at its target pose: "success", +20).
TRACE = [(PICK, RED), (PLACE, BLUE), (PICK, YELLOW), (PLACE, RED), (PICK, GREEN),
         (MOVE, BLUE)]


def _batched_step(env, action):
    obs, reward, term, trunc, info = env.step(np.array([action]))
    success = info['final_info']['success'][0] if term[0] or trunc[0] else info['success'][0]
    outcome = (info['final_info'] if term[0] or trunc[0] else info)['outcome'][0]
    return float(reward[0]), bool(term[0]), bool(success), int(outcome)


def _batched_from_scene(task, scene, reward='ocm'):
    """A one-episode batched env whose state is ``scene`` (target anchored to it)."""
    env = BatchedAbstractEnv(task, num_envs=1, reward=reward)
    env.reset(seed=0)
    env.pos[0] = scene.positions
    env.quat[0] = scene.quaternions
    env.ee[0] = scene.ee_position
    env.eeq[0] = scene.ee_quaternion
    env.closed[0] = scene.gripper_closed
    env.held[0] = -1 if scene.held is None else scene.held
    env.target[0] = task.instantiate_target(scene).poses
    return env


def _hover_scene(task, seed=0):
    """Task d: red on blue, yellow on red, green held by the cup exactly at its target
    pose (the state the old model reached with TRACE)."""
    s = task.sample_initial_scene(np.random.default_rng(seed))
    base = s.positions[BLUE].copy()
    for k, obj in enumerate((RED, YELLOW, GREEN), start=1):
        s.positions[obj] = base + [0.0, 0.0, 0.05 * k]
    s.held, s.gripper_closed = GREEN, True
    s.ee_position = s.positions[GREEN] + [0.0, 0.0, 0.025]
    return s.validate()


def test_at_rest_means_gripper_open_and_nothing_held():
    assert at_rest(None, False)
    assert not at_rest(2, True)
    assert not at_rest(-1, True)          # suction on an empty cup: not at rest either
    np.testing.assert_array_equal(at_rest(np.array([-1, 0, -1]), np.array([False, True, True])),
                                  [True, False, False])


@pytest.mark.parametrize('reward', ['ocm', 'linear'])
def test_issue_trace_succeeds_only_once_green_is_placed(reward):
    task = load_task('d')
    env = make_env('d', reward=reward)
    batched = BatchedAbstractEnv('d', num_envs=1, reward=reward)
    for seed in (0, 7, 12):
        env.reset(seed=seed)
        batched.reset(seed=seed)
        for action in TRACE:
            _, r, term, _, info = env.step(action)
            br, bterm, bsuccess, bout = _batched_step(batched, action)
            assert not info['success'] and not term, (seed, action)
            assert not bsuccess and not bterm and br == pytest.approx(r)
            assert bout == info['outcome']
        # move(blue) with two blocks on blue is refused: the hover pose is in the stack.
        assert info['outcome'] == Outcome.TARGET_OCCUPIED
        assert env.scene.held == GREEN
        _, r, term, _, info = env.step((PLACE, YELLOW))
        br, bterm, bsuccess, _ = _batched_step(batched, (PLACE, YELLOW))
        assert info['success'] and term and bsuccess and bterm
        final = task.r_final if reward == 'ocm' else task.linear_success_reward
        assert r == pytest.approx(final) and br == pytest.approx(final)


@pytest.mark.parametrize('reward', ['ocm', 'linear'])
def test_a_member_held_at_its_target_pose_is_not_placed(reward):
    """The rest rule itself: the configuration matches, but green hangs from the cup."""
    task = load_task('d')
    scene = _hover_scene(task)
    env = make_env('d', reward=reward)
    env.reset(options={'scene': scene})
    assert env.reward_fn.ocm(task.current_configuration(scene)).matched[0]   # OTC = OCC
    batched = _batched_from_scene(task, scene, reward)
    # A refused action leaves the scene as it is: still matched, still not at rest.
    _, r, term, _, info = env.step((PICK, PURPLE))
    br, bterm, bsuccess, _ = _batched_step(batched, (PICK, PURPLE))
    assert info['outcome'] == Outcome.PICK_WHILE_HOLDING
    assert not info['success'] and not term and not bsuccess and not bterm
    pen = task.invalid_action_penalty
    if reward == 'ocm':
        assert info['base_reward'] < task.r_final and r < 0.0    # shaped, not r_final
    else:
        assert info['base_reward'] == task.linear_step_reward
    assert br == pytest.approx(r)
    assert info['penalty'] == pen
    _, r, term, _, info = env.step((PLACE, YELLOW))
    br, bterm, bsuccess, _ = _batched_step(batched, (PLACE, YELLOW))
    assert info['success'] and term and bsuccess and bterm and br == pytest.approx(r)


def test_task_a_needs_an_open_gripper_too():
    """Task a's member is the EE: hovering over blue while holding a block is not done."""
    task = load_task('a')
    s = task.sample_initial_scene(np.random.default_rng(3))
    blue, red = s.index('blue_cube'), s.index('red_block')
    s.ee_position = s.positions[blue] + [0.0, 0.0, 0.125]       # task a's target EE pose
    s.positions[red] = s.ee_position - [0.0, 0.0, 0.025]        # red hangs from the cup
    s.held, s.gripper_closed = red, True
    env = make_env('a')
    env.reset(options={'scene': s.validate()})
    _, r, term, _, info = env.step((PICK, blue))                 # refused: changes nothing
    assert info['outcome'] == Outcome.PICK_WHILE_HOLDING
    assert not info['success'] and r < task.r_final
    batched = _batched_from_scene(task, s)
    assert not _batched_step(batched, (PICK, blue))[2]


@pytest.mark.parametrize('holding', [False, True])
def test_move_into_a_stack_is_refused(holding):
    """move(o) hovers at top(o) + HOVER_HEIGHT: with two 5 cm blocks on o that pose is
    on top of the stack (the held block would be pressed onto it), so the move is
    refused; with one block on o it clears the stack by 5 cm and is allowed."""
    env = make_env('d')
    batched = BatchedAbstractEnv('d', num_envs=1)
    env.reset(seed=4)
    batched.reset(seed=4)
    plan = [(PICK, RED), (PLACE, BLUE), (PICK, YELLOW), (PLACE, RED)]
    plan += [(PICK, GREEN)] if holding else []
    for action in plan:
        env.step(action)
        _batched_step(batched, action)
    before = env.scene.observation()
    for obj, expected in ((BLUE, Outcome.TARGET_OCCUPIED), (RED, Outcome.SUCCESS),
                          (YELLOW, Outcome.SUCCESS)):
        assert check_preconditions(env.scene, MOVE, obj) == expected
        assert action_mask(env.scene)[MOVE, obj] == (expected == Outcome.SUCCESS)
        assert batched.action_masks()[0, MOVE, obj] == (expected == Outcome.SUCCESS)
    _, r, term, _, info = env.step((MOVE, BLUE))
    _, bterm, _, bout = _batched_step(batched, (MOVE, BLUE))
    assert info['outcome'] == bout == Outcome.TARGET_OCCUPIED and not term and not bterm
    assert info['penalty'] == env.task.invalid_action_penalty
    np.testing.assert_array_equal(env.scene.observation(), before)
    _, _, _, _, info = env.step((MOVE, RED))
    assert info['outcome'] == Outcome.SUCCESS and _batched_step(batched, (MOVE, RED))[3] == 0


def test_task_b_cannot_be_done_by_hovering_over_a_tower_either():
    """Red on green on blue, then yellow held over blue: the old model hung yellow at its
    target pose on red and called task b done (+10)."""
    red, yellow, green, blue = range(4)
    env = make_env('b')
    env.reset(seed=1)
    for action in ((PICK, green), (PLACE, blue), (PICK, red), (PLACE, green), (PICK, yellow)):
        _, _, term, _, info = env.step(action)
        assert info['outcome'] == Outcome.SUCCESS and not term
    _, r, term, _, info = env.step((MOVE, blue))
    assert info['outcome'] == Outcome.TARGET_OCCUPIED and not info['success'] and not term
    _, r, term, _, info = env.step((PLACE, red))
    assert info['success'] and term and r == env.task.r_final


def test_move_clearance_counts_the_whole_stack_on_or_in_the_object():
    """Task c: a cylinder flush in its hole adds nothing above the holed cube (move over
    it is allowed); a cube on the holed cube leaves 5 cm, a second cube on that none."""
    env = make_env('c')
    env.reset(seed=2)
    ids = env.task.object_ids
    hc, ghc, cyl = ids.index('red_holed_cube'), ids.index('green_holed_cube'), 3
    cube, cube2 = ids.index('yellow_block'), ids.index('orange_block')
    for action in ((PICK, cyl), (PLACE, hc), (PICK, cube), (PLACE, ghc)):
        _, _, _, _, info = env.step(action)
        assert info['outcome'] == Outcome.SUCCESS
    assert check_preconditions(env.scene, MOVE, hc) == Outcome.SUCCESS      # flush cylinder
    assert check_preconditions(env.scene, MOVE, ghc) == Outcome.SUCCESS     # one cube on it
    env.step((PICK, cube2))
    env.step((PLACE, cube))
    assert check_preconditions(env.scene, MOVE, ghc) == Outcome.TARGET_OCCUPIED
    assert not action_mask(env.scene)[MOVE, ghc] and action_mask(env.scene)[MOVE, cube]


def test_reach_falls_with_the_radius():
    """The UR5 cannot reach up at full stretch: (0.75, 0, 0.45) is outside (the IK fails
    there, tests/sim/test_reach.py), though inside the old box r <= 0.75, z <= 0.6."""
    assert not cell.reachable((0.75, 0.0, 0.45))
    assert not cell.reachable((0.65, 0.0, 0.60))
    assert cell.reachable((0.45, 0.0, 0.60)) and cell.reachable((0.75, 0.0, 0.38))
    assert cell.reachable(cell.HOME_EE_POSITION)
    rng = np.random.default_rng(0)
    points = rng.uniform((-0.9, -0.9, -0.1), (0.9, 0.9, 0.8), size=(2000, 3))
    np.testing.assert_array_equal(cell.reachable_mask(points),
                                  [cell.reachable(p) for p in points])
    assert 0 < cell.reachable_mask(points).sum() < len(points)


def test_a_tall_stack_at_full_stretch_is_out_of_reach():
    """Five blocks at r = 0.745 and the sixth held: the hover pose over the stack is at
    z = 0.40 m, which the arm cannot reach that far out (the old model said it could)."""
    task = load_task('d')
    s = task.sample_initial_scene(np.random.default_rng(0))
    for k, obj in enumerate((BLUE, RED, YELLOW, GREEN, ORANGE)):
        s.positions[obj] = (0.745, 0.0, 0.025 + 0.05 * k)
    s.positions[PURPLE] = (0.5, 0.1, 0.025)
    env = make_env('d')
    env.reset(options={'scene': s.validate()})
    env.step((PICK, PURPLE))
    assert check_preconditions(env.scene, MOVE, ORANGE) == Outcome.UNREACHABLE
    assert not action_mask(env.scene)[MOVE, ORANGE]
    batched = _batched_from_scene(task, env.scene)
    assert not batched.action_masks()[0, MOVE, ORANGE]
    assert _batched_step(batched, (MOVE, ORANGE))[3] == Outcome.UNREACHABLE
    _, _, term, _, info = env.step((MOVE, ORANGE))
    assert info['outcome'] == Outcome.UNREACHABLE and term


def test_the_optimal_plans_still_succeed_and_masks_allow_them():
    from ocm_core.planner import optimal_plan
    from ocm_learner.rollouts import run_plan

    for name in 'abcd':
        env = make_env(name)
        plan = optimal_plan(env.task)
        for seed in range(5):
            res = run_plan(env, plan, seed=seed)
            assert res['success'], (name, seed)
            assert all(i['outcome'] == 0 for i in res['infos'])
        env.reset(seed=0)
        assert action_mask(env.scene)[ARM_INIT].all()
