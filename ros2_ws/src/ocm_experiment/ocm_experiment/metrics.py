"""The experiment's metrics, defined once (docs/metrics.md explains and justifies them).

Every number in the results folder comes from these functions:

- :func:`smooth` - trailing moving average of the episode rewards (``SMOOTHING_WINDOW``).
- :func:`paper_learning_time` - first episode at which the smoothed reward reaches
  ``THRESHOLD`` (95%) of the way from the smoothed curve's own minimum to its own maximum.
- :func:`absolute_learning_time` - first episode at which the smoothed reward is 95% of the
  way from the random policy's return to the optimal plan's return (or ``None``).
- :func:`average_reward` - mean episode reward over all training episodes.
- success rate: the final policy over ``EVAL_EPISODES`` seeded evaluation episodes
  (computed by the runner through ``evaluate_checkpoint``; stored as a fraction).

The module is pure numpy: no torch, no environment.
"""

from __future__ import annotations

import csv
from dataclasses import asdict, dataclass
import math
from pathlib import Path

import numpy as np

SMOOTHING_WINDOW = 20
"""Episodes in the trailing moving average applied before thresholding."""

THRESHOLD = 0.95
"""Fraction of the way from the low reference to the high reference (the paper's 95%)."""

EVAL_EPISODES = 100
"""Seeded evaluation episodes of the final policy for the success rate."""

EVAL_SEED = 1_000_000
"""Seed of the first evaluation episode; the same episodes for every run (paired)."""

GREEDY_EVAL_SEED = 10_000
"""Seed of episode 0 of the greedy evaluations *during* training (``evals.csv``): the
scenes of ocppo's ``greedy_success`` (``OCPPOConfig.eval_seed``), also used for the peers."""

GREEDY_TARGET = 0.95
"""Greedy success that counts as "learned" for the episodes-to-target metric (issue 12)."""

RANDOM_EPISODES = 100
"""Seeded episodes of the uniformly random policy for the absolute learning time."""

METRICS_COLUMNS = (
    'episode', 'global_step', 'episode_reward', 'episode_length', 'success', 'wall_time'
)
"""Columns of a run folder's metrics.csv (docs/architecture.md)."""


def smooth(rewards, window: int = SMOOTHING_WINDOW) -> np.ndarray:
    """Trailing moving average: ``out[t] = mean(rewards[max(0, t - window + 1) : t + 1])``.

    Causal (episode ``t`` only uses episodes up to ``t``), so "reached at episode t" never
    looks into the future; the first ``window - 1`` entries average what is available.
    """
    r = np.asarray(rewards, dtype=float).ravel()
    if window < 1:
        raise ValueError(f'window must be >= 1, got {window}')
    if r.size == 0:
        return r
    c = np.cumsum(np.insert(r, 0, 0.0))
    idx = np.arange(1, r.size + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def _first_reach(curve: np.ndarray, level: float) -> int | None:
    """1-based index of the first entry ``>= level`` (tiny tolerance), else ``None``."""
    tol = 1e-9 * max(1.0, abs(level))
    hits = np.nonzero(curve >= level - tol)[0]
    return int(hits[0]) + 1 if hits.size else None


def paper_learning_time(rewards, window: int = SMOOTHING_WINDOW,
                        threshold: float = THRESHOLD) -> int:
    """Paper-style learning time in episodes (1-based), always defined for a non-empty curve.

    ``s = smooth(rewards)``; level = ``min(s) + threshold * (max(s) - min(s))``; the answer
    is the first episode with ``s >= level``. For a curve whose minimum is 0 this is exactly
    the paper's "95% of the maximum reward"; unlike a plain ``0.95 * max`` it also works
    when rewards are negative (``0.95 * max`` lies above a negative maximum and would never
    be reached) and it does not change when a constant is added to every reward. A flat
    curve is "learned" at episode 1.
    """
    s = smooth(rewards, window)
    if s.size == 0:
        raise ValueError('empty reward curve')
    lo, hi = float(s.min()), float(s.max())
    t = _first_reach(s, lo + threshold * (hi - lo))
    assert t is not None  # the maximum itself reaches the level
    return t


def absolute_learning_time(rewards, random_return: float, optimal_return: float,
                           window: int = SMOOTHING_WINDOW,
                           threshold: float = THRESHOLD) -> int | None:
    """First episode (1-based) with smoothed reward >= 95% of the way random -> optimal.

    ``random_return`` is the mean return of the uniformly random policy and
    ``optimal_return`` the mean return of the scripted optimal plan, both on the same env
    with the same reward. ``None`` means never reached within the budget (censored).
    """
    if not optimal_return > random_return:
        raise ValueError(
            f'optimal return {optimal_return} must exceed random return {random_return}')
    s = smooth(rewards, window)
    if s.size == 0:
        return None
    return _first_reach(s, random_return + threshold * (optimal_return - random_return))


def average_reward(rewards) -> float:
    """Mean episode reward over all training episodes (as the paper's "average reward")."""
    r = np.asarray(rewards, dtype=float)
    if r.size == 0:
        raise ValueError('empty reward curve')
    return float(r.mean())


def read_metrics_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a run folder's metrics.csv into column arrays, sorted by episode.

    Duplicate episodes (a resumed run that re-logged an episode) keep the last row.
    """
    rows: dict[int, dict[str, str]] = {}
    with open(path, newline='') as f:
        for row in csv.DictReader(f):
            rows[int(float(row['episode']))] = row
    eps = sorted(rows)
    out = {'episode': np.asarray(eps, dtype=int)}
    for col in METRICS_COLUMNS[1:]:
        vals = []
        for e in eps:
            v = rows[e].get(col, '')
            if col == 'success':
                v = {'true': 1.0, 'false': 0.0}.get(str(v).strip().lower(), v)
            vals.append(float(v) if v not in ('', None) else math.nan)
        out[col] = np.asarray(vals, dtype=float)
    return out


@dataclass
class RunMetrics:
    """All metrics of one finished run."""

    episodes: int
    """Training episodes in metrics.csv."""
    learning_time: int
    """Paper-style learning time (episodes), :func:`paper_learning_time`."""
    abs_learning_time: int | None
    """Absolute learning time (episodes), :func:`absolute_learning_time`; None = not reached."""
    average_reward: float
    """Mean episode reward over all training episodes, :func:`average_reward`."""
    final_reward: float
    """Mean reward of the last ``SMOOTHING_WINDOW`` training episodes."""
    train_success: float
    """Fraction of successful episodes among the last ``SMOOTHING_WINDOW`` training ones."""
    success_rate: float | None
    """Final policy over ``EVAL_EPISODES`` seeded evaluation episodes; None = not evaluated."""
    wall_time: float
    """Seconds of training (last wall_time entry of metrics.csv)."""

    def as_dict(self) -> dict:
        """Plain dict (JSON/CSV friendly)."""
        return asdict(self)


def run_metrics(rewards, success=None, wall_time=None, random_return: float | None = None,
                optimal_return: float | None = None,
                success_rate: float | None = None) -> RunMetrics:
    """Compute :class:`RunMetrics` for one training curve."""
    r = np.asarray(rewards, dtype=float)
    tail = r[-SMOOTHING_WINDOW:]
    abs_t = None
    if random_return is not None and optimal_return is not None:
        abs_t = absolute_learning_time(r, random_return, optimal_return)
    succ = 0.0
    if success is not None and len(success):
        succ = float(np.nanmean(np.asarray(success, dtype=float)[-SMOOTHING_WINDOW:]))
    wt = 0.0
    if wall_time is not None and len(wall_time):
        wt = float(np.nanmax(np.asarray(wall_time, dtype=float)))
    return RunMetrics(
        episodes=int(r.size), learning_time=paper_learning_time(r),
        abs_learning_time=abs_t, average_reward=average_reward(r),
        final_reward=float(tail.mean()), train_success=succ,
        success_rate=success_rate, wall_time=wt)


def read_evals_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(episodes, greedy success) of a run's ``evals.csv`` (``episode,global_step,
    greedy_success``); empty arrays if the file does not exist."""
    path = Path(path)
    if not path.exists():
        return np.zeros(0, dtype=int), np.zeros(0)
    with open(path, newline='') as f:
        rows = [r for r in csv.DictReader(f) if r.get('episode')]
    return (np.array([int(r['episode']) for r in rows], dtype=int),
            np.array([float(r['greedy_success']) for r in rows]))


def greedy_episodes_to(episodes, success, target: float = GREEDY_TARGET) -> int | None:
    """Training episodes at the first greedy evaluation with success ``>= target``, else
    ``None`` (not reached within the budget). The resolution is the evaluation interval."""
    e = np.asarray(episodes, dtype=int).ravel()
    s = np.asarray(success, dtype=float).ravel()
    hits = np.nonzero(s >= target - 1e-9)[0]
    return int(e[hits[0]]) if hits.size else None
