"""ManipulationEnv over the physics backend = over the abstract one: spaces, outcomes,
success, poses, determinism; the physics env is reached through gymnasium and the
entry point."""

import numpy as np
import pytest

from ocm_core import markov
from ocm_learner.envs import make_env, ManipulationEnv


def _rollout(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    out = [(None, obs, False, None)]
    for a in actions:
        obs, r, term, trunc, info = env.step(np.array(a))
        out.append((info['outcome'], obs, info['success'], r))
        if term or trunc:
            break
    return out


def _compare(abstract, physics, tol=0.006):
    assert len(abstract) == len(physics)
    for (oa, xa, sa, ra), (op, xp, sp, rp) in zip(abstract, physics):
        assert oa == op
        assert sa == sp
        assert xa.shape == xp.shape
        # Positions of objects and EE within tol (quaternions within 0.02).
        n = (len(xa) - 8) // 7
        pa = np.concatenate([xa[7 * i:7 * i + 3] for i in range(n + 1)])
        pp = np.concatenate([xp[7 * i:7 * i + 3] for i in range(n + 1)])
        assert np.max(np.abs(pa - pp)) < tol, np.round(pa - pp, 4)
        qa = np.stack([xa[7 * i + 3:7 * i + 7] for i in range(n + 1)])
        qp = np.stack([xp[7 * i + 3:7 * i + 7] for i in range(n + 1)])
        # q and -q are the same rotation: compare up to sign.
        q_err = np.minimum(np.abs(qa - qp).max(axis=1), np.abs(qa + qp).max(axis=1))
        assert np.max(q_err) < 0.02, np.round(q_err, 4)
        assert xa[-1] == xp[-1]  # gripper state
        if ra is not None:
            assert ra == pytest.approx(rp, abs=0.35)


@pytest.fixture(scope='module')
def physics_d():
    env = ManipulationEnv('d', backend='physics')
    yield env
    env.close()


def test_spaces_match_abstract(physics_d):
    ab = ManipulationEnv('d')
    assert physics_d.observation_space == ab.observation_space
    assert physics_d.action_space == ab.action_space
    o1, i1 = ab.reset(seed=3)
    o2, i2 = physics_d.reset(seed=3)
    assert physics_d.observation_space.contains(o2)
    assert set(i1) <= set(i2)
    assert np.array_equal(i1['action_mask'], i2['action_mask'])
    assert np.allclose(o1, o2, atol=2e-3)
    # Same initial scene sampler, same target.
    assert np.allclose(ab.target.poses, physics_d.target.poses)


SEQUENCE_D = [
    (markov.PLACE, 0),  # place while empty
    (markov.MOVE, 4),  # move over a distractor
    (markov.PICK, 1),  # red
    (markov.PICK, 2),  # pick while holding
    (markov.PLACE, 1),  # onto itself: occupied
    (markov.PLACE, 0),  # red on blue
    (markov.PICK, 0),  # blue is blocked
    (markov.ARM_INIT, 0),
    (markov.PICK, 2), (markov.PLACE, 1),  # yellow on red
    (markov.PICK, 3), (markov.PLACE, 2),  # green on yellow: success
]


@pytest.mark.parametrize('seed', [0, 7])
def test_abstract_and_physics_agree(physics_d, seed):
    ab = ManipulationEnv('d')
    a = _rollout(ab, SEQUENCE_D, seed)
    p = _rollout(physics_d, SEQUENCE_D, seed)
    _compare(a, p)
    assert a[-1][2] and p[-1][2]
    outcomes = [o for o, *_ in p[1:]]
    assert outcomes == [5, 0, 0, 4, 7, 0, 6, 0, 0, 0, 0, 0]


def test_random_valid_actions_agree():
    """Masked random actions in task b: outcome by outcome, the same story."""
    rng = np.random.default_rng(11)
    ab = ManipulationEnv('b')
    ph = ManipulationEnv('b', backend='physics')
    try:
        for seed in (1, 2):
            ab.reset(seed=seed)
            actions = []
            for _ in range(8):  # choose in the abstract env, replay in physics
                mask = ab.action_mask()
                if rng.random() < 0.2:
                    k, o = int(rng.integers(4)), int(rng.integers(ab.n_objects))
                else:
                    k, o = map(int, rng.choice(np.argwhere(mask)))
                actions.append((k, o))
                *_, term, trunc, _ = ab.step(np.array([k, o]))
                if term or trunc:
                    break
            _compare(_rollout(ManipulationEnv('b'), actions, seed),
                     _rollout(ph, actions, seed))
    finally:
        ph.close()


def test_make_env_physics_backend_and_flat_wrapper():
    env = make_env('b', backend='physics', flat=True)
    try:
        obs, info = env.reset(seed=0)
        n = env.unwrapped.n_objects
        assert info['action_mask'].shape == (4 * n,)
        pick_yellow = env.flatten(markov.PICK, 1)
        obs, r, term, trunc, info = env.step(pick_yellow)
        assert info['outcome'] == 0 and obs[-1] == 1.0
        assert env.action_masks().shape == (4 * n,)
        obs, r, term, trunc, info = env.step(env.flatten(markov.PLACE, 0))
        assert info['success'] and term
        assert info['sim_time'] > 0.5 and 'message' in info
    finally:
        env.unwrapped.close()


def test_same_seed_same_poses(physics_d):
    runs = []
    other = ManipulationEnv('d', backend='physics')
    try:
        for env, seed in ((physics_d, 5), (physics_d, 6), (physics_d, 5), (other, 5)):
            runs.append([x for _, x, _, _ in _rollout(env, SEQUENCE_D[2:6], seed)])
    finally:
        other.close()
    assert all(np.array_equal(a, b) for a, b in zip(runs[0], runs[2]))
    assert all(np.array_equal(a, b) for a, b in zip(runs[0], runs[3]))
    assert not np.allclose(runs[0][0], runs[1][0])


def test_pose_noise_own_rng():
    clean = ManipulationEnv('b')
    noisy = ManipulationEnv('b', backend='physics', pose_noise_std=0.003)
    try:
        o0, _ = clean.reset(seed=4)
        o1, _ = noisy.reset(seed=4)
        o2, _ = noisy.reset(seed=4)
        assert np.array_equal(o1, o2)  # noise reproducible per seed
        d = np.abs(o1[:3] - o0[:3])
        assert 0 < d.max() < 0.02  # perturbed, but the same initial scene underneath
        # The noise does not consume np_random: same targets as the noise-free env.
        assert np.allclose(noisy.target.poses, clean.target.poses)
        # A plan still works with 3 mm perception noise.
        _, _, _, _, info = noisy.step(np.array([markov.PICK, 1]))
        assert info['outcome'] == 0
        _, _, term, _, info = noisy.step(np.array([markov.PLACE, 0]))
        assert info['outcome'] == 0 and info['success']
    finally:
        noisy.close()


def test_render_and_scene_option():
    ab = ManipulationEnv('b')
    ab.reset(seed=2)
    env = ManipulationEnv('b', backend='physics', render_mode='rgb_array', camera_scale=0.05)
    try:
        obs, _ = env.reset(seed=0, options={'scene': ab.scene})
        assert np.allclose(obs[:3], ab.scene.positions[0], atol=2e-3)
        img = env.render()
        assert img.shape == (54, 96, 3) and img.dtype == np.uint8
    finally:
        env.close()


def test_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    env = ManipulationEnv('b', backend='physics')
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


TASK_B_SEQUENCE = [
    (markov.PLACE, 0),  # place while empty: penalised
    (markov.PICK, 1),  # yellow
    (markov.PICK, 0),  # pick while holding
    (markov.MOVE, 1),  # over the held object: occupied
    (markov.ARM_INIT, 0),
    (markov.PLACE, 0),  # yellow on red: success
]


def test_physics_env_is_reached_through_gym_make_and_the_entry_point():
    """gym.make builds the one env class; the physics backend comes from the entry point
    ocm.skill_backends, not from an import in the learner."""
    import gymnasium as gym

    from ocm_core.backend import backend_factories

    env = gym.make('ocm/PhysicsManipulation-v0', task='b')
    try:
        inner = env.unwrapped
        assert type(inner) is ManipulationEnv and inner.backend.name == 'physics'
        assert type(inner.backend).__module__ == 'ocm_skills.backends'
        assert backend_factories()['physics'].value == 'ocm_skills.backends:PhysicsBackend'
        obs, info = env.reset(seed=3)
        *_, info = env.step(np.array([markov.PICK, 1]))
        assert info['outcome'] == 0 and info['sim_time'] > 0.1
    finally:
        env.close()


def test_one_step_loop_over_both_backends_gives_the_same_episode():
    """The same env class over the abstract and the physics backend: the same action
    sequence gives the same outcomes, rewards, successes and (to 6 mm) the same scenes."""
    ab = ManipulationEnv('b')
    ph = ManipulationEnv('b', backend='physics')
    try:
        for seed in (0, 5):
            a, p = _rollout(ab, TASK_B_SEQUENCE, seed), _rollout(ph, TASK_B_SEQUENCE, seed)
            _compare(a, p)
            assert [o for o, *_ in p[1:]] == [5, 0, 4, 7, 0, 0]
            assert [r for *_, r in a[1:]] == pytest.approx([r for *_, r in p[1:]], abs=0.35)
            assert a[-1][2] and p[-1][2]
    finally:
        ph.close()
