"""OCM (equations (4)-(9)) and linear rewards: hand-computed values and the open cases."""

import math

import numpy as np
import pytest

from ocm_core.reward import (
    align_quaternions,
    canonical_quaternions,
    linear_reward,
    make_reward_fn,
    ocm_reward,
    pearson,
)
from ocm_core.task import load_task

KW = {'r_final': 10.0, 'pos_tol': 0.015, 'ori_tol': 0.1}
I4 = [1.0, 0.0, 0.0, 0.0]


def pose(p, q=I4):
    return list(p) + list(q)


def test_hand_computed_two_member_value():
    # Target: member 5 cm above the reference. Current: member 10 cm off in x.
    target = np.array([pose((0, 0, 0)), pose((0, 0, 0.05))])
    current = np.array([pose((0, 0, 0)), pose((0.1, 0, 0.05))])
    r = ocm_reward(current, target, **KW)
    # d = |(0,0,.05,0,0,0,0) - (.1,0,.05,0,0,0,0)| = 0.1
    assert r.distances[0, 0] == pytest.approx(0.1)
    # In units of 1/140 the centred vectors are a = (-1,-1,6,-1,-1,-1,-1) and
    # b = (11,-3,4,-3,-3,-3,-3): a.b = 28, |a|^2 = 42, |b|^2 = 182.
    rho = 28 / math.sqrt(42 * 182)
    assert r.correlations[0, 0] == pytest.approx(rho)
    expected = -math.sqrt(0.1) + (math.sqrt((rho + 1) / 2) - 1)
    assert r.reward[0] == pytest.approx(expected)
    assert expected == pytest.approx(-0.50374, abs=1e-5)
    assert not r.matched[0]
    assert r.reward.shape == (1,) and r.distances.shape == (1, 1)


def test_three_members_sum_the_terms():
    target = np.array([pose((0.5, 0, 0.025)), pose((0.5, 0, 0.075)), pose((0.5, 0, 0.125))])
    current = target.copy()
    current[1, :3] = (0.6, 0.1, 0.025)          # member 1 on the table elsewhere
    r = ocm_reward(current, target, **KW)
    d1 = math.sqrt(0.1 ** 2 + 0.1 ** 2 + 0.05 ** 2)
    np.testing.assert_allclose(r.distances[0], [d1, 0.0], atol=1e-12)
    assert r.correlations[0, 1] == pytest.approx(1.0)
    expected = -(math.sqrt(d1) + 0.0) + (math.sqrt((r.correlations[0, 0] + 1) / 2) - 1) + 0.0
    assert r.reward[0] == pytest.approx(expected)


def test_matched_gives_r_final_and_tolerances():
    target = np.array([pose((0.5, 0, 0.025)), pose((0.5, 0, 0.075))])
    for dx, matched in ((0.0, True), (0.01, True), (0.014, True), (0.016, False),
                        (0.05, False)):
        current = target.copy()
        current[1, 0] += dx
        r = ocm_reward(current, target, **KW)
        assert bool(r.matched[0]) is matched
        assert bool(r.reward[0] == 10.0) is matched
        if not matched:
            assert r.reward[0] < 0.0
    # Orientation: member yawed 30 deg, positions exact -> not matched (|dq| = 0.26).
    yaw = math.radians(30)
    current = target.copy()
    current[1, 3:] = (math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))
    r = ocm_reward(current, target, **KW)
    assert r.orientation_errors[0, 0] == pytest.approx(math.hypot(1 - math.cos(yaw / 2),
                                                                  math.sin(yaw / 2)))
    assert not r.matched[0]
    # 3 deg is within the tolerance.
    yaw = math.radians(3)
    current[1, 3:] = (math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))
    assert ocm_reward(current, target, **KW).matched[0]


def test_rigid_translation_of_the_whole_configuration_is_a_match():
    target = np.array([pose((0.5, 0, 0.025)), pose((0.5, 0, 0.075))])
    current = target.copy()
    current[:, :3] += (0.1, -0.2, 0.0)
    r = ocm_reward(current, target, **KW)
    assert r.matched[0] and r.distances[0, 0] == pytest.approx(0.0, abs=1e-12)


def test_zero_variance_cases():
    # Target vector all zeros (task c: cylinder in the hole of the reference).
    target = np.array([pose((0.5, 0, 0.025)), pose((0.5, 0, 0.025))])
    # Current equal -> both constant and equal -> rho = 1 (and matched).
    r = ocm_reward(target.copy(), target, **KW)
    assert r.correlations[0, 0] == 1.0 and r.matched[0]
    # Current off by 10 cm in y: one constant -> rho = 0, term sqrt(1/2) - 1.
    current = target.copy()
    current[1, 1] += 0.1
    r = ocm_reward(current, target, **KW)
    assert r.correlations[0, 0] == 0.0
    assert r.reward[0] == pytest.approx(-math.sqrt(0.1) + math.sqrt(0.5) - 1)
    # Both constant but different: rho = 0.
    assert pearson(np.zeros(7), np.full(7, 0.5)) == 0.0
    assert pearson(np.zeros(7), np.zeros(7)) == 1.0
    assert pearson(np.full(7, 0.2), np.full(7, 0.2)) == 1.0
    # Sub-millimetre noise around a constant counts as constant.
    assert pearson(np.zeros(7), np.full(7, 1e-4) * np.arange(7) / 7) == 1.0
    # Ordinary vectors: matches numpy's corrcoef, +-1 for (anti)parallel.
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=7), rng.normal(size=7)
    assert pearson(a, b) == pytest.approx(np.corrcoef(a, b)[0, 1])
    assert pearson(a, 2 * a + 1) == pytest.approx(1.0)
    assert pearson(a, -a) == pytest.approx(-1.0)
    assert np.all(np.isfinite(ocm_reward(np.zeros((3, 2, 7)), np.zeros((2, 7)), **KW).reward))


def test_quaternion_sign_ambiguity():
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    target = np.array([pose((0.5, 0, 0.025)), pose((0.5, 0, 0.075), q)])
    current = target.copy()
    current[1, 0] += 0.03
    base = ocm_reward(current, target, **KW)
    flipped = current.copy()
    flipped[1, 3:] *= -1
    flipped[0, 3:] *= -1
    r = ocm_reward(flipped, target, **KW)
    np.testing.assert_allclose(r.reward, base.reward)
    np.testing.assert_allclose(r.correlations, base.correlations)
    t_flipped = target.copy()
    t_flipped[1, 3:] *= -1
    np.testing.assert_allclose(ocm_reward(current, t_flipped, **KW).reward, base.reward)
    # Task a: the EE pointing down, (0, 1, 0, 0) vs (0, -1, 0, 0).
    target = np.array([pose((0.5, 0, 0.025)), pose((0.5, 0, 0.15), (0, 1, 0, 0))])
    current = target.copy()
    current[1, 3:] = (0, -1, 0, 0)
    assert ocm_reward(current, target, **KW).matched[0]
    np.testing.assert_allclose(canonical_quaternions([[-1, 0, 0, 0], [0, -1, 0, 0],
                                                      [0.0, 0.0, 0.0, -1.0]]),
                               [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
    np.testing.assert_allclose(align_quaternions(np.array([-1.0, 0, 0, 0]),
                                                 np.array([1.0, 0, 0, 0])), [1, 0, 0, 0])


def test_batch_equals_loop():
    rng = np.random.default_rng(1)
    k = 4
    target = rng.normal(size=(k, 7))
    current = rng.normal(size=(64, k, 7)) * 0.1 + target
    current[5] = target                      # one matched row
    current[7, 1:, :] = current[7, :1, :]    # a zero-variance row
    batch = ocm_reward(current, target, **KW)
    assert batch.reward.shape == (64,) and batch.distances.shape == (64, k - 1)
    for i in range(64):
        one = ocm_reward(current[i], target, **KW)
        assert one.reward[0] == batch.reward[i]
        np.testing.assert_array_equal(one.distances[0], batch.distances[i])
        np.testing.assert_array_equal(one.correlations[0], batch.correlations[i])
        assert one.matched[0] == batch.matched[i]
    assert batch.matched[5] and batch.reward[5] == 10.0
    # Pure: inputs untouched.
    current_copy = current.copy()
    ocm_reward(current, target, **KW)
    np.testing.assert_array_equal(current, current_copy)


def test_unmatched_reward_is_bounded_by_the_paper_ranges():
    rng = np.random.default_rng(2)
    target = rng.normal(size=(3, 7))
    r = ocm_reward(rng.normal(size=(500, 3, 7)), target, **KW)
    un = ~r.matched
    # Each correlation term lies in [-1, 0]; each distance term in (-inf, 0].
    assert np.all(r.reward[un] <= 0.0)
    assert np.all(r.reward[un] >= -np.sum(np.sqrt(r.distances[un]), axis=1) - 2.0 - 1e-12)


def test_shape_errors():
    with pytest.raises(ValueError, match='must be'):
        ocm_reward(np.zeros((2, 3, 7)), np.zeros((2, 7)), **KW)
    with pytest.raises(ValueError, match='at least 2'):
        ocm_reward(np.zeros((1, 7)), np.zeros((1, 7)), **KW)


def test_linear_reward_and_paper_penalties():
    np.testing.assert_array_equal(linear_reward([False, True], (-1, 1)), [-1.0, 1.0])
    np.testing.assert_array_equal(linear_reward([False, True], (-20, 20)), [-20.0, 20.0])
    # The paper's extra penalties, as the environments apply them (markov.step_result):
    # place while the gripper is open and pick while it is closed cost the task's
    # invalid_action_penalty on top of the reward of the (unchanged) scene.
    from ocm_core.markov import Outcome, PICK, PLACE
    from ocm_learner.envs import make_env

    for kind in ('ocm', 'linear'):
        env = make_env('b', reward=kind)
        env.reset(seed=0)
        _o, r_open_place, _t, _tr, info = env.step((PLACE, 0))
        assert info['outcome'] == Outcome.PLACE_WHILE_EMPTY
        assert info['penalty'] == env.unwrapped.task.invalid_action_penalty == -1.0
        assert r_open_place == pytest.approx(info['base_reward'] - 1.0)
        env.step((PICK, 1))
        _o, r_closed_pick, _t, _tr, info = env.step((PICK, 0))
        assert info['outcome'] == Outcome.PICK_WHILE_HOLDING
        assert r_closed_pick == pytest.approx(info['base_reward'] - 1.0)


def test_bound_reward_functions_use_the_task():
    task = load_task('d')
    scene = task.sample_initial_scene(np.random.default_rng(0))
    target = task.instantiate_target(scene)
    ocm = make_reward_fn('ocm', task, target)
    lin = make_reward_fn('linear', task, target)
    cur = task.current_configuration(scene)
    assert cur.shape == (4, 7)
    assert lin(cur).reward[0] == -20.0 and ocm(cur).reward[0] < 0.0
    assert lin(target.poses).reward[0] == 20.0 and ocm(target.poses).reward[0] == 20.0
    with pytest.raises(ValueError, match='unknown reward'):
        make_reward_fn('dense', task, target)
