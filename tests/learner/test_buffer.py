"""Advantages / returns against a plain python reference loop; rollout buffer shapes."""

import numpy as np
import pytest
import torch

from ocm_learner.algos.buffer import compute_advantages, RolloutBuffer


def reference(rewards, values, term, trunc, final_values, last_value, gamma, lam, mode):
    """Forward double loop, one env and one step at a time (independent of the code)."""
    n_t, n_e = len(rewards), len(rewards[0])
    adv = [[0.0] * n_e for _ in range(n_t)]
    ret = [[0.0] * n_e for _ in range(n_t)]
    for e in range(n_e):
        for t in range(n_t):
            g, discount, a, k = 0.0, 1.0, 0.0, t
            while True:
                if term[k][e]:
                    nxt, end = 0.0, True
                elif trunc[k][e]:
                    nxt, end = final_values[k][e], True
                elif k == n_t - 1:
                    nxt, end = last_value[e], True
                else:
                    nxt, end = values[k + 1][e], False
                g += discount * rewards[k][e]
                delta = rewards[k][e] + gamma * nxt - values[k][e]
                a += (gamma * lam) ** (k - t) * delta
                discount *= gamma
                if end:
                    g += discount * nxt
                    break
                k += 1
            if mode == 'paper_mc':
                ret[t][e] = g
                adv[t][e] = g - values[t][e]
            else:
                adv[t][e] = a
                ret[t][e] = a + values[t][e]
    return np.array(adv), np.array(ret)


@pytest.mark.parametrize('mode,lam', [('paper_mc', 1.0), ('gae', 0.95), ('gae', 0.0)])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_matches_reference_loop(mode, lam, seed):
    rng = np.random.default_rng(seed)
    n_t, n_e = 17, 3
    rewards = rng.normal(size=(n_t, n_e))
    values = rng.normal(size=(n_t, n_e))
    term = rng.random((n_t, n_e)) < 0.15
    trunc = (rng.random((n_t, n_e)) < 0.15) & ~term
    final_values = rng.normal(size=(n_t, n_e))
    last_value = rng.normal(size=n_e)
    adv, ret = compute_advantages(rewards, values, term, trunc, final_values, last_value,
                                  0.9, mode, lam)
    ref_adv, ref_ret = reference(rewards, values, term, trunc, final_values, last_value,
                                 0.9, lam, mode)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-5, atol=1e-5)


def test_truncation_bootstraps_termination_does_not():
    r = np.ones((3, 2))
    v = np.zeros((3, 2))
    term = np.array([[False, False], [False, True], [False, False]])
    trunc = np.array([[False, False], [True, False], [False, False]])
    fv = np.full((3, 2), 10.0)
    _, ret = compute_advantages(r, v, term, trunc, fv, np.array([2.0, 2.0]), 0.5)
    # env 0: truncated at t=1 -> G_1 = 1 + 0.5 * V(final) = 6, G_0 = 1 + 0.5 * 6 = 4.
    # env 1: terminated at t=1 -> G_1 = 1, G_0 = 1.5. Both: G_2 = 1 + 0.5 * V(s_T) = 2.
    np.testing.assert_allclose(ret, [[4.0, 1.5], [6.0, 1.0], [2.0, 2.0]])


def test_gae_lambda_one_equals_paper_mc():
    rng = np.random.default_rng(5)
    args = (rng.normal(size=(9, 2)), rng.normal(size=(9, 2)), rng.random((9, 2)) < 0.2,
            rng.random((9, 2)) < 0.2, rng.normal(size=(9, 2)), rng.normal(size=2))
    a_mc, r_mc = compute_advantages(*args, 0.97, 'paper_mc')
    a_g, r_g = compute_advantages(*args, 0.97, 'gae', 1.0)
    np.testing.assert_allclose(a_mc, a_g, atol=1e-5)
    np.testing.assert_allclose(r_mc, r_g, atol=1e-5)


def test_unknown_mode():
    z = np.zeros((2, 1))
    with pytest.raises(ValueError, match='unknown advantage mode'):
        compute_advantages(z, z, z > 0, z > 0, z, np.zeros(1), 0.9, 'td')


def test_buffer_flat_shapes():
    buf = RolloutBuffer(5, 3, 8, 2, mask_shape=(4, 2))
    for t in range(5):
        buf.add(t, torch.full((3, 8), float(t)), torch.ones(3, 2, dtype=torch.long),
                torch.zeros(3), torch.zeros(3), np.ones(3), np.zeros(3, bool), np.zeros(3, bool),
                np.zeros(3), torch.ones(3, 4, 2, dtype=torch.bool))
    buf.compute(np.zeros(3), 0.9, 'paper_mc', 0.95)
    flat = buf.flat()
    assert flat['obs'].shape == (15, 8)
    assert flat['actions'].shape == (15, 2)
    assert flat['masks'].shape == (15, 4, 2)
    assert flat['returns'].shape == (15,)
    # time-major flattening: row 3 is step 1 of env 0
    assert float(flat['obs'][3, 0]) == 1.0
    # G_0 = sum_{k<5} 0.9^k
    assert float(buf.returns[0, 0]) == pytest.approx(sum(0.9 ** k for k in range(5)))
