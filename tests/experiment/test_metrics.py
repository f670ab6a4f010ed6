"""The metric definitions on hand-made curves (docs/metrics.md)."""

import numpy as np
import pytest

from ocm_experiment import metrics


def test_smooth_is_trailing_mean():
    r = [0, 2, 4, 6, 8]
    np.testing.assert_allclose(metrics.smooth(r, 2), [0, 1, 3, 5, 7])
    np.testing.assert_allclose(metrics.smooth(r, 3), [0, 1, 2, 4, 6])
    np.testing.assert_allclose(metrics.smooth(r, 1), r)
    with pytest.raises(ValueError):
        metrics.smooth(r, 0)


def test_paper_learning_time_step_curve():
    # 0 for 50 episodes then 10: smoothed crosses 9.5 when 19 of the last 20 are 10 -> ep 69.
    r = [0.0] * 50 + [10.0] * 50
    assert metrics.paper_learning_time(r) == 69
    assert metrics.paper_learning_time(r, window=1) == 51


def test_paper_learning_time_negative_rewards_and_shift_invariance():
    r = np.array([-100.0] * 30 + [-10.0] * 30)
    # 95% of a negative maximum (-10 * 0.95 = -9.5) is never reached; the range rule is.
    t = metrics.paper_learning_time(r)
    assert t == 30 + 19
    assert metrics.paper_learning_time(r + 1000.0) == t
    assert metrics.paper_learning_time(r * 3.0) == t


def test_paper_learning_time_linear_ramp_and_flat():
    r = np.arange(101, dtype=float)  # smoothed ramp; level at 95% of its range
    s = metrics.smooth(r)
    level = s.min() + 0.95 * (s.max() - s.min())
    t = metrics.paper_learning_time(r)
    assert s[t - 1] >= level - 1e-9 > s[t - 2]
    assert metrics.paper_learning_time([3.0] * 10) == 1
    with pytest.raises(ValueError):
        metrics.paper_learning_time([])


def test_absolute_learning_time():
    r = [-40.0] * 20 + [10.0] * 40
    # level = -40 + 0.95 * 50 = 7.5; needs 19 of 20 at 10 -> episode 39
    assert metrics.absolute_learning_time(r, -40.0, 10.0) == 39
    # a curve that plateaus at half way never gets there (censored) although paper-style does
    half = [-40.0] * 20 + [-15.0] * 40
    assert metrics.absolute_learning_time(half, -40.0, 10.0) is None
    assert metrics.paper_learning_time(half) == 39
    with pytest.raises(ValueError):
        metrics.absolute_learning_time(r, 10.0, 10.0)


def test_absolute_learning_time_all_negative():
    # linear reward: random -40, optimal -2 (two steps then done); level = -3.9
    r = [-40.0] * 10 + [-3.0] * 30
    assert metrics.absolute_learning_time(r, -40.0, -2.0) == 10 + 20


def test_average_reward_and_run_metrics(tmp_path):
    r = [-1.0, -3.0, 2.0, 6.0]
    assert metrics.average_reward(r) == pytest.approx(1.0)
    m = metrics.run_metrics(r, success=[0, 0, 1, 1], wall_time=[1, 2, 3, 4], random_return=-2,
                      optimal_return=6, success_rate=0.5)
    assert m.episodes == 4 and m.average_reward == pytest.approx(1.0)
    assert m.success_rate == 0.5 and m.wall_time == 4.0
    assert m.abs_learning_time is None  # smoothed reaches 1.0, level is 5.6
    assert metrics.run_metrics(r).abs_learning_time is None


def test_read_metrics_csv_sorted_and_dedup(tmp_path):
    p = tmp_path / 'metrics.csv'
    p.write_text('episode,global_step,episode_reward,episode_length,success,wall_time\n'
                 '2,20,-1.5,10,0,0.2\n1,10,-2.0,10,False,0.1\n2,21,-1.0,11,True,0.3\n')
    cols = metrics.read_metrics_csv(p)
    assert cols['episode'].tolist() == [1, 2]
    assert cols['episode_reward'].tolist() == [-2.0, -1.0]
    assert cols['success'].tolist() == [0.0, 1.0]


def test_greedy_episodes_to_target_and_evals_csv(tmp_path):
    from ocm_experiment.metrics import greedy_episodes_to, read_evals_csv
    p = tmp_path / 'evals.csv'
    p.write_text('episode,global_step,greedy_success\n25,80,0.5\n50,150,0.95\n75,200,1.0\n')
    episodes, success = read_evals_csv(p)
    assert episodes.tolist() == [25, 50, 75] and success.tolist() == [0.5, 0.95, 1.0]
    assert greedy_episodes_to(episodes, success) == 50
    assert greedy_episodes_to(episodes, success, target=0.99) == 75
    assert greedy_episodes_to(episodes, [0.1, 0.9, 0.94]) is None
    e, s = read_evals_csv(tmp_path / 'missing.csv')
    assert e.size == 0 and greedy_episodes_to(e, s) is None
