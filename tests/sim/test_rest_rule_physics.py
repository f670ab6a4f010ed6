"""Issue 11 in physics: the abstract model and the simulated UR5 agree on the trace that
used to be an abstract-only success, and a success in physics is a lasting one.

The trace: red on blue, yellow on red, pick green, move(blue). The old abstract model
hung green from the cup exactly at its target pose and called that success (+20); in
physics the same move pressed green onto the tower and shoved it off its place. Now
move(blue) is refused in both (the stack on blue reaches the hover pose), move(red)
(one block on red, 5 cm of clearance) is executed in both, and only placing green
succeeds.
"""

import numpy as np
import pytest

# The agreement helpers of the existing abstract-vs-physics tests (same folder).
from test_physics_env import _compare, _rollout

from ocm_core import markov
from ocm_core.markov import MOVE, Outcome, PICK, PLACE
from ocm_learner.envs import ManipulationEnv

BLUE, RED, YELLOW, GREEN, ORANGE, PURPLE = range(6)
TRACE = [(PICK, RED), (PLACE, BLUE), (PICK, YELLOW), (PLACE, RED), (PICK, GREEN),
         (MOVE, BLUE), (MOVE, RED), (PLACE, YELLOW)]
TRACE_OUTCOMES = [0, 0, 0, 0, 0, Outcome.TARGET_OCCUPIED, 0, 0]


@pytest.fixture(scope='module')
def physics_d():
    env = ManipulationEnv('d', backend='physics')
    yield env
    env.close()


def _still_matched_after(env, seconds):
    """Let the physics run on with the arm holding still; is the OTC still matched?"""
    env.backend.arm.wait(seconds)
    env.backend.observe()
    scene = env.true_scene
    speeds = [env.backend.world.object_speed(o) for o in env.task.object_ids]
    terms = env.reward_fn(env.task.current_configuration(scene),
                          markov.at_rest(scene.held, scene.gripper_closed))
    return bool(terms.matched[0]), max(speeds)


@pytest.mark.parametrize('seed', [0, 7])
def test_issue_trace_agrees_and_ends_in_a_lasting_success(physics_d, seed):
    ab = _rollout(ManipulationEnv('d'), TRACE, seed)
    ph = _rollout(physics_d, TRACE, seed)
    _compare(ab, ph)
    assert [o for o, *_ in ph[1:]] == TRACE_OUTCOMES
    # No success until green is placed, in either env; then success in both.
    assert [s for _, _, s, _ in ph[1:]] == [False] * 7 + [True]
    assert physics_d.scene.held is None and not physics_d.scene.gripper_closed
    matched, speed = _still_matched_after(physics_d, 2.0)
    assert matched and speed < 1e-2, speed


def test_moving_the_held_block_over_a_covered_block_is_refused_in_physics(physics_d):
    """The skill refuses move(blue) before moving the arm (shared preconditions), so the
    tower stays as it is and green stays on the cup."""
    physics_d.reset(seed=3)
    for action in TRACE[:5]:
        physics_d.step(np.array(action))
    before = physics_d.true_scene.positions.copy()
    _, _, term, _, info = physics_d.step(np.array((MOVE, BLUE)))
    assert info['outcome'] == Outcome.TARGET_OCCUPIED and not term
    assert info['sim_time'] == 0.0 and not info['success']
    np.testing.assert_allclose(physics_d.true_scene.positions, before, atol=1e-3)
    assert physics_d.true_scene.held == GREEN


@pytest.mark.slow
def test_random_walks_in_task_d_agree(physics_d):
    """Random actions in task d (90% among the valid ones, 10% any), chosen in the abstract
    env and replayed in physics: the same outcomes, poses and successes, step by step.
    The existing random-walk test covers task b only, where nothing stacks higher than two
    blocks."""
    rng = np.random.default_rng(5)
    for seed in (21, 22, 23):
        ab = ManipulationEnv('d')
        ab.reset(seed=seed)
        actions = []
        for _ in range(15):
            if rng.random() < 0.1:
                k, o = int(rng.integers(4)), int(rng.integers(ab.n_objects))
            else:
                k, o = map(int, rng.choice(np.argwhere(ab.action_mask())))
            actions.append((k, o))
            *_, term, trunc, _ = ab.step(np.array([k, o]))
            if term or trunc:
                break
        _compare(_rollout(ManipulationEnv('d'), actions, seed),
                 _rollout(physics_d, actions, seed))


@pytest.mark.xfail(strict=True, reason='ocm_skills.skills: a transit flies at the height '
                   'of its end poses and sweeps a carried block through a taller stack on '
                   'the way (issue 11 report; the abstract model has no paths)')
def test_carrying_a_block_past_a_tall_tower_leaves_the_tower_standing(physics_d):
    ab = ManipulationEnv('d')
    ab.reset(seed=0)
    scene = ab.scene.copy()
    for k, obj in enumerate((BLUE, RED, YELLOW, ORANGE)):
        scene.positions[obj] = (0.5, 0.0, 0.025 + 0.05 * k)    # a 4-block tower at y = 0
    scene.positions[GREEN] = (0.48, -0.2, 0.025)
    scene.positions[PURPLE] = (0.48, 0.2, 0.025)
    physics_d.reset(seed=0, options={'scene': scene})
    physics_d.step(np.array((PICK, GREEN)))
    _, _, _, _, info = physics_d.step(np.array((MOVE, PURPLE)))   # across the tower
    assert info['outcome'] == Outcome.SUCCESS
    np.testing.assert_allclose(physics_d.true_scene.positions[[BLUE, RED, YELLOW, ORANGE]],
                               scene.positions[[BLUE, RED, YELLOW, ORANGE]], atol=0.01)
