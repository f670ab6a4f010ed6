"""ManipulationEnv over the abstract backend: spaces, skill semantics, termination, masks,
state, vectors."""

import pickle

import gymnasium as gym
from gymnasium.utils.env_checker import check_env
import numpy as np
import pytest

from ocm_core import cell
from ocm_core.markov import (
    action_mask,
    ARM_INIT,
    check_preconditions,
    MOVE,
    Outcome,
    PICK,
    PLACE,
    SKILLS,
    transition,
)
from ocm_core.task import load_task
from ocm_learner.envs import FlatActionWrapper, make_env, make_vec_env, ManipulationEnv


def idx(env, oid):
    return env.task.index(oid)


@pytest.mark.parametrize('name', ['a', 'b', 'c', 'd'])
def test_check_env_and_spaces(name):
    env = make_env(name)
    n = env.task.n_objects
    assert env.observation_space.shape == (7 * n + 8,)
    assert list(env.action_space.nvec) == [4, n]
    check_env(env, skip_render_check=True)
    flat = make_env(name, flat=True)
    assert flat.action_space == gym.spaces.Discrete(4 * n)
    check_env(flat.unwrapped, skip_render_check=True)
    obs, info = flat.reset(seed=0)
    assert info['action_mask'].shape == (4 * n,) and flat.action_masks().dtype == bool


def test_outcome_codes_match_the_contract():
    assert SKILLS == ('arm_init', 'move', 'pick', 'place')
    expected = ['SUCCESS', 'UNKNOWN_OBJECT', 'UNKNOWN_SKILL', 'INVALID_REQUEST',
                'PICK_WHILE_HOLDING', 'PLACE_WHILE_EMPTY', 'OBJECT_BLOCKED', 'TARGET_OCCUPIED',
                'UNREACHABLE', 'NOTHING_GRASPED', 'OBJECT_DROPPED', 'TIMEOUT', 'CANCELED',
                'BUSY', 'INTERNAL_ERROR']
    assert [o.name for o in sorted(Outcome)] == expected
    assert [int(o) for o in sorted(Outcome)] == list(range(15))


def test_seeding_and_same_initial_scene_as_the_task_sampler():
    env = make_env('c')
    o1, _ = env.reset(seed=11)
    o2, _ = env.reset(seed=11)
    o3, _ = env.reset(seed=12)
    np.testing.assert_array_equal(o1, o2)
    assert not np.array_equal(o1, o3)
    # The physics env samples with the same call: same seed -> same scene.
    scene = env.task.sample_initial_scene(np.random.default_rng(11))
    np.testing.assert_array_equal(scene.observation(), o1)
    # Observation layout.
    s = env.scene
    n = env.task.n_objects
    np.testing.assert_allclose(o3[:3], s.positions[0], rtol=1e-6)
    np.testing.assert_allclose(o3[3:7], s.quaternions[0])
    np.testing.assert_allclose(o3[7 * n:7 * n + 3], cell.HOME_EE_POSITION, rtol=1e-6)
    np.testing.assert_allclose(o3[7 * n + 3:7 * n + 7], cell.EE_DOWN_QUATERNION)
    assert o3[-1] == 0.0 and o3.dtype == np.float32


def test_task_b_pick_place_semantics_and_success():
    env = make_env('b')
    env.reset(seed=0)
    s0 = env.scene
    red, yellow = idx(env, 'red_cube'), idx(env, 'yellow_cube')
    obs, r, term, trunc, info = env.step((MOVE, red))
    assert info['outcome'] == Outcome.SUCCESS and not term and not trunc
    np.testing.assert_allclose(env.scene.ee_position,
                               s0.positions[red] + [0, 0, 0.025 + cell.HOVER_HEIGHT])
    assert r < 0.0 and info['penalty'] == 0.0
    obs, r, term, trunc, info = env.step((PICK, yellow))
    s = env.scene
    assert s.held == yellow and s.gripper_closed and obs[-1] == 1.0
    np.testing.assert_allclose(s.ee_position, s0.positions[yellow] + [0, 0, 0.125])
    np.testing.assert_allclose(s.positions[yellow], s.ee_position - [0, 0, 0.025])
    # Held object follows the EE: move over red while holding -> clears it by its height.
    env.step((MOVE, red))
    np.testing.assert_allclose(env.scene.ee_position,
                               s0.positions[red] + [0, 0, 0.025 + 0.10 + 0.05])
    np.testing.assert_allclose(env.scene.positions[yellow],
                               env.scene.ee_position - [0, 0, 0.025])
    obs, r, term, trunc, info = env.step((PLACE, red))
    s = env.scene
    np.testing.assert_allclose(s.positions[yellow], s0.positions[red] + [0, 0, 0.05])
    np.testing.assert_allclose(s.ee_position, s0.positions[red] + [0, 0, 0.075 + 0.10])
    assert s.held is None and not s.gripper_closed
    assert s.objects_on_top_of(red) == [yellow]
    assert term and not trunc and info['success'] and r == env.task.r_final


def test_preconditions_are_penalised_and_change_nothing():
    env = make_env('b')
    env.reset(seed=1)
    red, yellow = idx(env, 'red_cube'), idx(env, 'yellow_cube')
    pen = env.task.invalid_action_penalty
    before = env.scene.observation()
    _, r, term, _, info = env.step((PLACE, red))
    assert info['outcome'] == Outcome.PLACE_WHILE_EMPTY and not term
    assert info['penalty'] == pen and r == pytest.approx(info['base_reward'] + pen)
    np.testing.assert_array_equal(env.scene.observation(), before)
    env.step((PICK, yellow))
    held = env.scene.observation()
    for action, outcome in (((PICK, red), Outcome.PICK_WHILE_HOLDING),
                            ((PLACE, yellow), Outcome.TARGET_OCCUPIED),
                            ((MOVE, yellow), Outcome.TARGET_OCCUPIED),
                            ((MOVE, 99), Outcome.UNKNOWN_OBJECT),
                            ((7, 0), Outcome.UNKNOWN_SKILL)):
        _, r, term, trunc, info = env.step(action)
        assert info['outcome'] == outcome and not term and info['penalty'] == pen
        np.testing.assert_array_equal(env.scene.observation(), held)
    # Stack yellow on a distractor, then picking the distractor is blocked.
    green = idx(env, 'green_block')
    env.step((PLACE, green))
    _, _, _, _, info = env.step((PICK, green))
    assert info['outcome'] == Outcome.OBJECT_BLOCKED
    env.step((PICK, red))
    _, _, _, _, info = env.step((PLACE, green))
    assert info['outcome'] == Outcome.TARGET_OCCUPIED


def test_arm_init_keeps_holding():
    env = make_env('b')
    env.reset(seed=2)
    yellow = idx(env, 'yellow_cube')
    env.step((PICK, yellow))
    env.step((ARM_INIT, 0))
    s = env.scene
    np.testing.assert_allclose(s.ee_position, cell.HOME_EE_POSITION)
    np.testing.assert_allclose(s.ee_quaternion, cell.EE_DOWN_QUATERNION)
    assert s.held == yellow
    np.testing.assert_allclose(s.positions[yellow], s.ee_position - [0, 0, 0.025])


def test_cylinder_goes_into_the_hole_but_a_cube_does_not():
    env = make_env('c')
    env.reset(seed=3)
    s0 = env.scene
    hc, cyl, cube = idx(env, 'red_holed_cube'), idx(env, 'red_cylinder'), idx(env, 'yellow_block')
    env.step((PICK, cyl))
    _, r, term, _, info = env.step((PLACE, hc))
    s = env.scene
    np.testing.assert_allclose(s.positions[cyl], [*s0.positions[hc][:2], 0.025])
    assert s.objects_inside(hc) == [cyl] and s.objects_on_top_of(hc) == []
    assert not term and info['ocm_distances'][2] == pytest.approx(0.0)   # red cyl member
    assert info['ocm_correlations'][2] == 1.0
    # Holed cube with a cylinder inside: neither pickable nor a place target.
    assert check_preconditions(s, PICK, hc) == Outcome.OBJECT_BLOCKED
    env.step((PICK, cube))
    assert check_preconditions(env.scene, PLACE, hc) == Outcome.TARGET_OCCUPIED
    # A cube onto an empty holed cube rests on top.
    ghc = idx(env, 'green_holed_cube')
    env.step((PLACE, ghc))
    np.testing.assert_allclose(env.scene.positions[cube], [*s0.positions[ghc][:2], 0.075])


def test_task_a_stays_and_truncates_at_40():
    env = make_env('a')
    env.reset(seed=4)
    blue = idx(env, 'blue_cube')
    total = 0.0
    for t in range(1, 41):
        _, r, term, trunc, info = env.step((MOVE, blue))
        total += r
        assert info['success'] and not term
        assert trunc == (t == 40)
    assert total == pytest.approx(40 * env.task.r_final)
    env.reset(seed=4)
    _, r, _, _, info = env.step((MOVE, idx(env, 'red_block')))
    assert not info['success'] and r < 0
    _, r, _, _, info = env.step((ARM_INIT, 0))
    assert not info['success']


def test_truncation_at_max_steps():
    env = make_env('b', max_steps=5)
    env.reset(seed=0)
    for t in range(1, 6):
        _, _, term, trunc, info = env.step((ARM_INIT, 0))
        assert not term and trunc == (t == 5) and info['step'] == t


def test_unreachable_and_workspace_exit_end_the_episode():
    env = make_env('b')
    env.reset(seed=0)
    scene = env.scene.copy()
    green = idx(env, 'green_block')
    scene.positions[green, :2] = (0.85, 0.5)      # on the table, beyond the reach
    env.reset(options={'scene': scene})
    _, r, term, _, info = env.step((MOVE, green))
    assert info['outcome'] == Outcome.UNREACHABLE and term
    # The failure penalty plus the absorbing cost of the 19 steps not taken.
    assert info['penalty'] == pytest.approx(
        env.task.execution_failure_penalty + 19 * info['base_reward'])
    assert not action_mask(env.scene)[MOVE, green]
    scene = env.scene.copy()
    scene.positions[green] = (0.5, 0.0, -0.5)     # fell off the table
    env.reset(options={'scene': scene})
    _, _, term, _, info = env.step((ARM_INIT, 0))
    assert term and info['left_workspace'] and not info['success']


def test_mask_agrees_with_transitions_on_random_walks():
    for name in 'bcd':
        env = make_env(name)
        rng = np.random.default_rng(0)
        for ep in range(10):
            env.reset(seed=ep)
            done = False
            while not done:
                mask = env.action_mask()
                assert mask.shape == (4, env.task.n_objects)
                for sk in range(4):
                    for ob in range(env.task.n_objects):
                        _, out = transition(env.scene, sk, ob)
                        assert mask[sk, ob] == (out == Outcome.SUCCESS), (sk, ob, out)
                valid = np.argwhere(mask)
                action = valid[rng.integers(len(valid))]
                _, _, term, trunc, info = env.step(action)
                np.testing.assert_array_equal(info['action_mask'], env.action_mask())
                done = term or trunc


def test_flat_wrapper_index_mapping():
    flat = make_env('d', flat=True)
    n = flat.unwrapped.task.n_objects
    flat.reset(seed=5)
    yellow = flat.unwrapped.task.index('yellow_cube')
    _, _, _, _, info = flat.step(PICK * n + yellow)
    assert flat.unwrapped.scene.held == yellow
    assert info['action_mask'].shape == (4 * n,)
    mask = flat.action_masks()
    np.testing.assert_array_equal(mask.reshape(4, n), flat.unwrapped.action_mask())
    assert not mask[PICK * n:(PICK + 1) * n].any()       # holding: no pick is valid
    assert flat.flatten(PLACE, 2) == PLACE * n + 2
    np.testing.assert_array_equal(flat.unflatten(PLACE * n + 2), [PLACE, 2])


def _plain(x):
    if isinstance(x, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in x.items())
    if isinstance(x, list):
        return all(_plain(v) for v in x)
    return x is None or type(x) in (int, float, str, bool)


def test_get_set_state_resumes_exactly():
    env = make_env('d')
    env.reset(seed=9)
    rng = np.random.default_rng(1)
    actions = [(int(rng.integers(4)), int(rng.integers(6))) for _ in range(200)]
    for a in actions[:7]:
        env.step(a)
    state = env.get_state()
    assert _plain(state)
    pickle.loads(pickle.dumps(state))

    def rollout(e):
        out = []
        for a in actions[7:]:
            obs, r, term, trunc, _ = e.step(a)
            out.append((obs.tolist(), r))
            if term or trunc:
                obs, _ = e.reset()          # unseeded: continues the env's generator
                out.append((obs.tolist(), None))
        return out

    expected = rollout(env)
    fresh = make_env('d')
    fresh.set_state(state)
    assert rollout(fresh) == expected
    with pytest.raises(ValueError, match='does not fit'):
        make_env('b').set_state(state)


def test_state_survives_torch_weights_only():
    torch = pytest.importorskip('torch')
    import io
    env = make_env('c', flat=True)
    env.reset(seed=3)
    env.step(0)
    buf = io.BytesIO()
    torch.save({'env': env.get_state()}, buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)['env']
    fresh = make_env('c', flat=True)
    fresh.set_state(state)
    a = env.step(5)[0]
    b = fresh.step(5)[0]
    np.testing.assert_array_equal(a, b)


def test_vector_env_same_step_autoreset_and_seed():
    venv = make_vec_env('b', 3, seed=21)
    obs, info = venv.reset()
    single = make_env('b')
    o0, _ = single.reset(seed=21)
    o2, _ = single.reset(seed=23)
    np.testing.assert_array_equal(obs[0], o0)
    np.testing.assert_array_equal(obs[2], o2)
    assert info['action_mask'].shape == (3, 4, 4)
    # Drive env 0 to success: pick yellow, place on red.
    yellow, red = single.task.index('yellow_cube'), single.task.index('red_cube')
    acts = np.array([[PICK, yellow]] * 3)
    venv.step(acts)
    obs, r, term, trunc, info = venv.step(np.array([[PLACE, red]] * 3))
    assert term.all() and np.all(r == single.task.r_final)
    assert 'final_obs' in info and info['final_info']['success'].all()
    assert not np.array_equal(info['final_obs'][0], obs[0])    # obs is the next episode
    assert obs[0][-1] == 0.0
    again = make_vec_env('b', 3, seed=21)
    np.testing.assert_array_equal(again.reset()[0][1], venv.reset(seed=21)[0][1])


def test_flat_vector_env_masks():
    venv = make_vec_env('c', 2, seed=0, flat=True)
    venv.reset()
    masks = venv.action_masks()
    assert masks.shape == (2, 32) and masks.dtype == bool


def test_make_env_errors():
    with pytest.raises(ValueError, match='backend'):
        make_env('a', backend='gazebo')
    with pytest.raises(ValueError, match='reward'):
        make_env('a', reward='sparse')
    with pytest.raises(TypeError, match='SkillBackend'):
        make_env('a', backend=object())
    with pytest.raises(ValueError, match='camera'):
        make_env('a', render_mode='rgb_array')
    env = make_env(load_task('a'))
    assert isinstance(env, ManipulationEnv) and env.backend.name == 'abstract'
    assert isinstance(make_env('a', flat=True), FlatActionWrapper)


def test_backends_are_found_by_name_through_the_entry_point_group():
    """The learner never imports ocm_skills: 'physics' is an entry point of
    ocm.skill_backends, declared by ocm_skills' setup.py."""
    from importlib.metadata import entry_points

    from ocm_core.backend import AbstractBackend, backend_factories, ENTRY_POINT_GROUP

    declared = {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}
    assert declared['physics'] == 'ocm_skills.backends:PhysicsBackend'
    assert declared['abstract'] == 'ocm_core.backend:AbstractBackend'
    assert backend_factories()['abstract'] is AbstractBackend


def test_a_backend_object_runs_the_same_step_loop_as_a_backend_name():
    from ocm_core.backend import AbstractBackend

    by_name, by_object = make_env('b'), make_env('b', backend=AbstractBackend('b'))
    rng = np.random.default_rng(3)
    actions = [(int(rng.integers(4)), int(rng.integers(4))) for _ in range(30)]
    for env in (by_name, by_object):
        env.reset(seed=4)
    for a in actions:
        x, y = by_name.step(a), by_object.step(a)
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:4] == y[1:4] and x[4]['outcome'] == y[4]['outcome']
        if x[2] or x[3]:
            break


def test_gym_make_gives_the_manipulation_env():
    env = gym.make('ocm/Manipulation-v0', task='b')
    assert isinstance(env.unwrapped, ManipulationEnv)
    assert env.unwrapped.backend.name == 'abstract'
    n = env.unwrapped.n_objects
    obs, info = env.reset(seed=0)
    assert obs.shape == (7 * n + 8,) and info['action_mask'].shape == (4, n)
    np.testing.assert_array_equal(obs, make_env('b').reset(seed=0)[0])
    env.close()


def test_out_of_range_actions_are_request_errors_not_crashes():
    env = make_env('b')
    env.reset(seed=0)
    before = env.scene.observation()
    *_, info = env.step((7, 0))
    assert info['outcome'] == Outcome.UNKNOWN_SKILL and info['skill'] is None
    *_, info = env.step((PICK, 5))
    assert info['outcome'] == Outcome.UNKNOWN_OBJECT
    np.testing.assert_array_equal(env.scene.observation(), before)
    with pytest.raises(ValueError, match='skill, object'):
        env.step((1, 2, 3))


def test_render_ansi():
    env = ManipulationEnv('b', render_mode='ansi')
    env.reset(seed=0)
    text = env.render()
    assert 'red_cube' in text and 'gripper open' in text


@pytest.mark.parametrize('name,flat', [('b', True), ('c', False), ('d', False)])
def test_batched_env_reproduces_the_sync_vector_env(name, flat):
    n_envs = 4
    sync = make_vec_env(name, n_envs, seed=5, flat=flat)
    fast = make_vec_env(name, n_envs, seed=5, flat=flat, vectorization='batched')
    np.testing.assert_array_equal(sync.reset()[0], fast.reset()[0])
    n = fast.unwrapped.n_objects
    rng = np.random.default_rng(0)
    finals = 0
    for t in range(120):
        mask = sync.action_masks()
        np.testing.assert_array_equal(mask, fast.action_masks())
        flat_mask = mask.reshape(n_envs, -1)
        # Half random actions (also invalid ones), half valid ones.
        k = np.array([rng.integers(4 * n) if t % 2 else
                      rng.choice(np.flatnonzero(flat_mask[i])) for i in range(n_envs)])
        act = k if flat else np.stack([k // n, k % n], axis=1)
        a, b = sync.step(act), fast.step(act)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-6)
        np.testing.assert_array_equal(a[2], b[2])
        np.testing.assert_array_equal(a[3], b[3])
        np.testing.assert_array_equal(a[4]['action_mask'], b[4]['action_mask'])
        if 'outcome' in a[4]:
            np.testing.assert_array_equal(a[4]['outcome'], b[4]['outcome'])
        assert ('final_obs' in a[4]) == ('final_obs' in b[4])
        if 'final_obs' in a[4]:
            finals += 1
            done = a[4]['_final_obs']
            np.testing.assert_array_equal(done, b[4]['_final_obs'])
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(a[4]['final_obs'][i], b[4]['final_obs'][i])
            for key in ('success', 'outcome', 'penalty'):
                np.testing.assert_allclose(a[4]['final_info'][key], b[4]['final_info'][key])
    assert finals > 0


def test_batched_env_spaces():
    venv = make_vec_env('c', 3, seed=0, vectorization='batched')
    obs, info = venv.reset()
    assert obs.shape == (3, 64) and venv.observation_space.contains(obs)
    assert venv.single_action_space == gym.spaces.MultiDiscrete([4, 8])
    assert info['action_mask'].shape == (3, 4, 8)
    with pytest.raises(ValueError, match='batched'):
        make_vec_env('c', 2, vectorization='batched', backend='physics')


def test_picking_a_holed_cube_fails_as_in_physics():
    """The cup cannot seal on a holed cube's top ring: NOTHING_GRASPED ends the episode,
    in the abstract env exactly as on the simulated UR5; masks rule that pick out."""
    from ocm_learner.envs import make_env, make_vec_env

    env = make_env('c')
    _obs, info = env.reset(seed=4)
    holed = [i for i, o in enumerate(env.unwrapped.task.all_objects) if o.shape == 'holed_cube']
    assert holed
    assert not info['action_mask'][PICK, holed].any()
    _obs, reward, terminated, _trunc, info = env.step((PICK, holed[0]))
    assert info['outcome'] == Outcome.NOTHING_GRASPED and terminated
    assert not env.unwrapped.scene.gripper_closed

    batched = make_vec_env('c', num_envs=2, seed=4, vectorization='batched')
    batched.reset(seed=4)
    _obs, _r, term, _t, binfo = batched.step(np.array([[PICK, holed[0]], [PICK, holed[0]]]))
    assert term.all()
    assert not batched.action_masks()[:, PICK, holed[0]].any()


def test_a_failure_is_absorbing_so_ending_early_never_pays():
    """A doomed first action must return less than the optimal plan (task c, linear:
    the failure keeps costing the step reward until max_steps)."""
    from ocm_learner.envs import make_env, make_vec_env
    from ocm_learner.rollouts import plan_return

    task = load_task('c')
    holed = [i for i, o in enumerate(task.all_objects) if o.shape == 'holed_cube']
    for kind in ('linear', 'ocm'):
        env = make_env('c', reward=kind)
        env.reset(seed=3)
        _o, reward, terminated, _t, info = env.step((PICK, holed[0]))
        assert terminated and info['outcome'] == Outcome.NOTHING_GRASPED
        assert reward < plan_return('c', kind, seeds=(3,)) - 1.0
        if kind == 'linear':
            expected = (task.linear_step_reward * task.max_steps
                        + task.execution_failure_penalty)
            assert reward == pytest.approx(expected)
        batched = make_vec_env('c', num_envs=1, seed=3, vectorization='batched', reward=kind)
        batched.reset(seed=3)
        _o, b_reward, _term, _t, _i = batched.step(np.array([[PICK, holed[0]]]))
        assert b_reward[0] == pytest.approx(reward)
