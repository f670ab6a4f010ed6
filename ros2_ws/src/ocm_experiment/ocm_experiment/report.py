"""Collect the runs' metrics and write table.md, table.csv, runs.csv and verdicts.md.

All numbers come from :mod:`ocm_experiment.metrics` (per run) and
:mod:`ocm_experiment.stats` (across seeds). Paper values come from
:data:`ocm_experiment.grid.PAPER_TABLE1`.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
import json
import math
from pathlib import Path

import numpy as np

from . import grid
from .grid import RunSpec
from .metrics import (
    EVAL_EPISODES,
    greedy_episodes_to,
    GREEDY_TARGET,
    paper_learning_time,
    read_evals_csv,
    read_metrics_csv,
    run_metrics,
    SMOOTHING_WINDOW,
    THRESHOLD,
)
from .runner import eval_path_of, reference_path_of, run_dir_of
from .stats import ALPHA, compare_smaller, mean_std, PAPER_RUNS


@dataclass
class RunResult:
    """One finished run: its spec, metrics and reward curve."""

    spec: RunSpec
    """The run."""
    metrics: dict
    """:class:`~ocm_experiment.metrics.RunMetrics` as a dict."""
    rewards: np.ndarray
    """Episode rewards in episode order."""
    references: dict | None = None
    """Random / optimal returns of (task, reward), if computed."""
    evaluation: dict | None = None
    """The final policy's evaluation (success_rate, mean_reward, mean_steps, episodes)."""


@dataclass
class MethodSummary:
    """One table row: a method aggregated over its seeds."""

    method: str
    """Method key."""
    task: str
    """Task."""
    algo: str
    """Algorithm."""
    reward: str
    """Reward."""
    variant: str
    """Improvement name or ''."""
    group: str
    """'paper', 'improvement' or 'peer'."""
    episodes: int
    """Episode budget per run."""
    n: int
    """Finished runs (seeds)."""
    values: dict = field(default_factory=dict)
    """Metric name -> per-seed values (None = not reached / not evaluated)."""
    curves: list = field(default_factory=list)
    """Per-seed episode-reward curves."""

    def stat(self, name: str) -> tuple[float, float]:
        """Mean and std of a metric over the seeds with a value."""
        return mean_std([v for v in self.values.get(name, []) if v is not None])

    def count(self, name: str) -> int:
        """Seeds with a value for ``name``."""
        return sum(v is not None for v in self.values.get(name, []))


def collect(results: Path, specs: list[RunSpec]) -> list[RunResult]:
    """Metrics of every finished run (DONE) of ``specs``; unfinished runs are left out."""
    out = []
    for s in specs:
        rd = run_dir_of(results, s)
        if not (rd / 'DONE').exists() or not (rd / 'metrics.csv').exists():
            continue
        cols = read_metrics_csv(rd / 'metrics.csv')
        if cols['episode_reward'].size == 0:
            continue
        ref_p = reference_path_of(results, s.task, s.reward)
        ref = json.loads(ref_p.read_text()) if ref_p.exists() else None
        ev_p = eval_path_of(results, s)
        ev = json.loads(ev_p.read_text()) if ev_p.exists() else None
        m = run_metrics(
            cols['episode_reward'], cols['success'], cols['wall_time'],
            ref['random_return'] if ref else None, ref['optimal_return'] if ref else None,
            ev['success_rate'] if ev else None)
        md = m.as_dict()
        md['eval_steps'] = float(ev['mean_steps']) if ev and 'mean_steps' in ev else None
        md.update(greedy_progress(rd))
        out.append(RunResult(s, md, cols['episode_reward'], ref, ev))
    return out


def greedy_progress(run_dir: Path) -> dict:
    """From a run's ``evals.csv`` (greedy evaluations during training; ocppo and peers):
    ``greedy_to_target`` = training episodes at the first evaluation with success >=
    ``GREEDY_TARGET`` (None: not reached, or no evaluations) and ``greedy_best`` = the best
    greedy success (None without evaluations)."""
    episodes, success = read_evals_csv(Path(run_dir) / 'evals.csv')
    if episodes.size == 0:
        return {'greedy_to_target': None, 'greedy_best': None}
    return {'greedy_to_target': greedy_episodes_to(episodes, success, GREEDY_TARGET),
            'greedy_best': float(success.max())}


METRIC_NAMES = ('learning_time', 'abs_learning_time', 'average_reward', 'success_rate',
                'eval_steps',
                'final_reward', 'wall_time', 'greedy_to_target', 'greedy_best')
"""Metrics aggregated per method."""


def summarise(runs: list[RunResult]) -> dict[str, MethodSummary]:
    """Group runs by method key (grid order kept)."""
    out: dict[str, MethodSummary] = {}
    for r in runs:
        s = r.spec
        ms = out.setdefault(s.method, MethodSummary(
            s.method, s.task, s.algo, s.reward, s.variant, s.group, s.episodes, 0,
            {k: [] for k in METRIC_NAMES}))
        ms.n += 1
        ms.curves.append(r.rewards)
        for k in METRIC_NAMES:
            ms.values[k].append(r.metrics.get(k))
    return out


def _fmt(mean: float, std: float, digits: int = 1) -> str:
    """'mean ± std' or '-'."""
    if mean is None or not np.isfinite(mean):
        return '-'
    return f'{mean:.{digits}f} ± {std:.{digits}f}'


def _paper_cells(ms: MethodSummary) -> tuple[str, str]:
    """Paper's learning time and average reward cells (with Figure 8's std where given)."""
    pv = grid.paper_value(ms.method) if ms.group == 'paper' else None
    if pv is None:
        return '-', '-'
    std = grid.PAPER_FIG8_STD.get((ms.task, ms.algo, ms.reward))
    if std:
        return f'{pv[0]:g} ± {std[0]:g}', f'{pv[1]:g} ± {std[1]:g}'
    return f'{pv[0]:g}', f'{pv[1]:g}'


TABLE_HEADER = (
    '| Task | Algorithm | Reward | Episodes | Runs | Learning time, ours | Learning time, '
    'paper | Average reward, ours | Average reward, paper | Absolute learning time, ours '
    '(reached) | Success rate, final policy | Steps per episode, final policy | '
    'Wall time per run (s) |')


def _row(ms: MethodSummary) -> str:
    """One markdown table row."""
    lt_p, ar_p = _paper_cells(ms)
    algo = ms.algo + (f' + {ms.variant}' if ms.variant else '')
    sr_m, sr_s = ms.stat('success_rate')
    sr = f'{100 * sr_m:.0f}% ± {100 * sr_s:.0f}%' if np.isfinite(sr_m) else '-'
    abs_m, abs_s = ms.stat('abs_learning_time')
    reached = ms.count('abs_learning_time')
    return (f'| {ms.task} | {algo} | {ms.reward} | {ms.episodes} | {ms.n} | '
            f'{_fmt(*ms.stat("learning_time"))} | {lt_p} | '
            f'{_fmt(*ms.stat("average_reward"), digits=2)} | {ar_p} | '
            f'{_fmt(abs_m, abs_s)} ({reached}/{ms.n}) | {sr} | '
            f'{_fmt(*ms.stat("eval_steps"))} | {_fmt(*ms.stat("wall_time"), digits=0)} |')


def table_markdown(summaries: dict[str, MethodSummary], command: str = '',
                   eval_episodes: int = EVAL_EPISODES) -> str:
    """table.md: Table 1 rows, then improvement rows, then peer rows."""
    lines = ['# Table 1, reproduced', '']
    if command:
        lines += [f'Command: `{command}`', '']
    lines += [
        f"Mean ± sample std over the runs (seeds); the paper's cells are means of {PAPER_RUNS} "
        'runs (Figure 8 gives the only stds). Learning time = first episode at which the '
        f'{SMOOTHING_WINDOW}-episode moving average of the episode reward reaches '
        f"{THRESHOLD:.0%} of the way from its own minimum to its own maximum (the paper's "
        'metric); absolute learning time = the same moving average reaching 95% of the way '
        "from the random policy's return to the optimal plan's (mean over the runs that "
        'reached it, count in brackets); average reward = mean episode reward over all '
        f'training episodes; success rate = final (greedy) policy over {eval_episodes} seeded '
        'episodes. '
        'See docs/metrics.md.', '']
    sections = [('paper', '## Paper setting (Table 1)'),
                ('improvement', '## Our improvements (extra rows, not in the paper)'),
                ('learner', '## Improvement rows: the default learner ocppo (issue 12; not in '
                 'the paper, its own budget)'),
                ('peer', '## Peers: stable-baselines3 on the same env (flat action)')]
    sep = '|' + '---|' * TABLE_HEADER.count(' | ') + '---|'
    for section, title in sections:
        rows = [ms for ms in summaries.values() if _section(ms) == section]
        if not rows:
            continue
        lines += [title, '', TABLE_HEADER, sep]
        lines += [_row(ms) for ms in rows]
        lines.append('')
    lines += greedy_markdown(summaries)
    lines += _leaders(summaries)
    lines += _degenerate(summaries)
    return '\n'.join(lines) + '\n'


def _section(ms: MethodSummary) -> str:
    """Table section of a row: its group, with the new learners' rows apart."""
    return 'learner' if ms.group == 'improvement' and ms.algo in grid.LEARNER_ROWS else ms.group


PEER_RATIO_BAR = 0.5
"""Issue 12's bar: the default learner needs at most this fraction of the peers' episodes
to 95% greedy success."""


def _censored_median(ms: MethodSummary) -> tuple[float, bool]:
    """Median episodes to the greedy target over the seeds, a seed that never reached it
    counting as +inf (censored at its budget); and whether that median is censored."""
    vals = [math.inf if v is None else float(v) for v in ms.values.get('greedy_to_target', [])]
    if not vals:
        return math.nan, False
    med = float(np.median(vals))
    return med, not np.isfinite(med)


def _episodes_cell(ms: MethodSummary) -> str:
    """Median episodes to the target, or '> budget' when most seeds never reached it."""
    med, censored = _censored_median(ms)
    if censored:
        return f'> {ms.episodes}'
    return '-' if not np.isfinite(med) else f'{med:g}'


def greedy_markdown(summaries: dict[str, MethodSummary]) -> list[str]:
    """Greedy episodes to ``GREEDY_TARGET`` of the rows with greedy evaluations during
    training (``evals.csv``: ocppo and the peers), and per task the ratio of the default
    learner's median to each peer's (issue 12's bar: <= ``PEER_RATIO_BAR``)."""
    rows = [ms for ms in summaries.values() if ms.count('greedy_best')]
    if not rows:
        return []
    lines = [f'## Greedy episodes to {GREEDY_TARGET:.0%} success', '',
             'Greedy (argmax, masked where the learner takes masks) evaluation on 100 seeded '
             'episodes (seeds 10000..10099) every few training episodes (`evals.csv`); the '
             'cell is the training episodes at the first evaluation reaching '
             f'{GREEDY_TARGET:.0%}, per seed, and their median ("> budget": a seed that '
             'never reached it counts as infinite).', '',
             '| Task | Row | Episodes | Runs | Episodes to target, per seed | Median | Reached '
             '| Best greedy success |', '|---|---|---|---|---|---|---|---|']
    for ms in rows:
        per_seed = ', '.join('-' if v is None else str(v) for v in ms.values['greedy_to_target'])
        bm, bs = ms.stat('greedy_best')
        lines.append(f'| {ms.task} | `{ms.method}` | {ms.episodes} | {ms.n} | {per_seed} | '
                     f'{_episodes_cell(ms)} | {ms.count("greedy_to_target")}/{ms.n} | '
                     f'{100 * bm:.0f}% ± {100 * bs:.0f}% |')
    lines.append('')
    ratios = peer_ratios(summaries)
    if ratios:
        lines += [f'### The default learner against the peers (bar: ratio <= {PEER_RATIO_BAR})',
                  '', '| Task | Learner | Peer | Learner median | Peer median | Ratio | Bar |',
                  '|---|---|---|---|---|---|---|']
        for r in ratios:
            lines.append(f"| {r['task']} | `{r['learner']}` | `{r['peer']}` | "
                         f"{r['learner_cell']} | {r['peer_cell']} | {r['ratio_cell']} | "
                         f"{r['bar']} |")
        lines.append('')
    return lines


def peer_ratios(summaries: dict[str, MethodSummary]) -> list[dict]:
    """Per (task, reward, learner row, peer row): medians of the greedy episodes to target
    and their ratio learner / peer. A peer that never reached it (censored at its budget B)
    gives an upper bound ``< learner / B``; a learner that never reached it gives no
    ratio. ``bar``: 'met', 'not met' or 'unknown'."""
    out = []
    learners = [ms for ms in summaries.values() if _section(ms) == 'learner'
                and ms.count('greedy_best')]
    for lm in learners:
        for pm in summaries.values():
            if (pm.group != 'peer' or pm.task != lm.task or pm.reward != lm.reward
                    or not pm.count('greedy_best')):
                continue
            lmed, lcens = _censored_median(lm)
            pmed, pcens = _censored_median(pm)
            if lcens or not np.isfinite(lmed):
                ratio, cell, bar = math.nan, '-', 'not met' if not pcens else 'unknown'
            elif pcens:
                ratio = lmed / pm.episodes
                cell = f'< {ratio:.2f}'
                bar = 'met' if ratio <= PEER_RATIO_BAR else 'unknown'
            else:
                ratio = lmed / pmed
                cell = f'{ratio:.2f}'
                bar = 'met' if ratio <= PEER_RATIO_BAR else 'not met'
            out.append({'task': lm.task, 'reward': lm.reward, 'learner': lm.method,
                        'peer': pm.method, 'learner_median': lmed, 'peer_median': pmed,
                        'peer_censored': pcens, 'ratio': ratio, 'learner_cell':
                        _episodes_cell(lm), 'peer_cell': _episodes_cell(pm), 'ratio_cell': cell,
                        'bar': bar})
    return out


def _leaders(summaries: dict[str, MethodSummary]) -> list[str]:
    """Per (task, reward): which method has the best success rate and learning time."""
    out = []
    keys = sorted({(ms.task, ms.reward) for ms in summaries.values()})
    for task, reward in keys:
        rows = [ms for ms in summaries.values() if ms.task == task and ms.reward == reward]
        if len(rows) < 2 or len({ms.group for ms in rows}) < 2:
            continue
        best = max(_nz(m.stat('success_rate')[0], -1) for m in rows)
        tied = [m.method for m in rows if _nz(m.stat('success_rate')[0], -1) == best]
        best_abs = min(rows, key=lambda m: (-m.count('abs_learning_time') / max(m.n, 1),
                                            _nz(m.stat('abs_learning_time')[0], math.inf)))
        fastest = (f'**{best_abs.method}**' if best_abs.count('abs_learning_time')
                   else 'none (no row got near-optimal)')
        out.append(f'- task {task}, {reward} reward: best final success rate '
                   f'({100 * max(best, 0):.0f}%): ' + ', '.join(f'**{m}**' for m in tied)
                   + f'; fastest to near-optimal (most runs reaching it, then the lowest '
                   f'absolute learning time): {fastest}.')
    if out:
        out = ['## Who wins (all rows, same env and reward)', ''] + out + ['']
    return out


DEGENERATE_STEPS = 1.5
"""A final policy averaging at most this many steps per episode, with no success, has learnt
to end the episode at once (e.g. a skill failure) instead of solving the task."""


def is_degenerate(ms: MethodSummary) -> bool:
    """True if the final policies end episodes at once (``DEGENERATE_STEPS``), never succeeding."""
    steps, sr = ms.stat('eval_steps')[0], ms.stat('success_rate')[0]
    return bool(np.isfinite(steps) and steps <= DEGENERATE_STEPS and _nz(sr, 1.0) == 0.0)


def _degenerate(summaries: dict[str, MethodSummary]) -> list[str]:
    """Warnings for methods whose final policies end every episode at once without success."""
    bad = []
    for ms in summaries.values():
        steps = ms.stat('eval_steps')[0]
        if is_degenerate(ms):
            bad.append(f'- **{ms.method}**: the final policy ends each episode after '
                       f'{steps:.2f} steps with 0% success: it learnt to end the episode '
                       'at once (e.g. by a failing skill), which this reward and env make '
                       'better than wandering. Its learning times measure how fast it found '
                       'that, not the task.')
    if bad:
        bad = ['## Warning: degenerate policies', ''] + bad + ['']
    return bad


def _nz(x: float, default: float) -> float:
    """``x`` or ``default`` when nan."""
    return x if x is not None and np.isfinite(x) else default


def write_table_csv(summaries: dict[str, MethodSummary], path: Path) -> None:
    """table.csv: one row per method with means, stds, counts and the paper's values."""
    cols = ['method', 'group', 'task', 'algo', 'reward', 'variant', 'episodes', 'runs']
    for k in METRIC_NAMES:
        cols += [f'{k}_mean', f'{k}_std', f'{k}_count']
    cols += ['paper_learning_time', 'paper_average_reward', 'paper_learning_time_std',
             'paper_average_reward_std']
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(cols)
        for ms in summaries.values():
            row = [ms.method, ms.group, ms.task, ms.algo, ms.reward, ms.variant, ms.episodes,
                   ms.n]
            for k in METRIC_NAMES:
                m, s = ms.stat(k)
                row += [_csvnum(m), _csvnum(s), ms.count(k)]
            pv = grid.paper_value(ms.method) if ms.group == 'paper' else None
            ps = grid.PAPER_FIG8_STD.get((ms.task, ms.algo, ms.reward)) if pv else None
            row += [pv[0] if pv else '', pv[1] if pv else '', ps[0] if ps else '',
                    ps[1] if ps else '']
            w.writerow(row)


def _csvnum(x: float) -> str:
    """Number for CSV ('' for nan)."""
    return '' if x is None or not np.isfinite(x) else f'{x:.6g}'


def write_runs_csv(runs: list[RunResult], path: Path) -> None:
    """runs.csv: one row per run with every metric."""
    cols = ['run_id', 'method', 'group', 'task', 'algo', 'reward', 'variant', 'seed',
            'budget'] + list(runs[0].metrics) if runs else ['run_id']
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in runs:
            s = r.spec
            w.writerow([s.run_id, s.method, s.group, s.task, s.algo, s.reward, s.variant, s.seed,
                        s.episodes] + ['' if v is None else v for v in r.metrics.values()])


# ---------------------------------------------------------------------------------------------
# Claims and verdicts


def _rel(a: float, b: float) -> float:
    """(b - a) / b."""
    return (b - a) / b


_T = {k: v[0] for k, v in grid.PAPER_TABLE1.items()}


@dataclass(frozen=True)
class Claim:
    """A claim of the paper: method ``a`` has a smaller learning time than method ``b``."""

    key: str
    """Short id."""
    text: str
    """The claim in words."""
    a: str
    """Method key expected to be faster."""
    b: str
    """Method key expected to be slower."""
    table_rel: float
    """Relative improvement (b - a) / b implied by Table 1."""
    stated_rel: float | None
    """Improvement the paper's text states for this claim (None if it states none)."""
    source: str
    """Where the paper makes the claim, and any inconsistency in it."""


CLAIMS = (
    Claim('ocm_b', 'OCM learns faster than linear on task b (MAPPO)', 'b/mappo-ocm',
          'b/mappo-linear', _rel(_T['b', 'mappo', 'ocm'], _T['b', 'mappo', 'linear']), 0.3422,
          'Table 1 and Figure 6. The conclusion states "34.22% (for task a)", but 34.22% is '
          "exactly Table 1's task-b improvement (752.2 -> 494.8)."),
    Claim('ocm_c', 'OCM learns faster than linear on task c (MAPPO)', 'c/mappo-ocm',
          'c/mappo-linear', _rel(_T['c', 'mappo', 'ocm'], _T['c', 'mappo', 'linear']), 0.3014,
          'Table 1, Figure 6 and the conclusion (30.14%).'),
    Claim('ocm_d', 'OCM learns faster than linear on task d (MAPPO)', 'd/mappo-ocm',
          'd/mappo-linear', _rel(_T['d', 'mappo', 'ocm'], _T['d', 'mappo', 'linear']), 0.1920,
          'Table 1, Figure 6 and the conclusion (19.20%).'),
    Claim('ocm_a_mappo', 'OCM learns faster than linear on task a (MAPPO)', 'a/mappo-ocm',
          'a/mappo-linear', _rel(_T['a', 'mappo', 'ocm'], _T['a', 'mappo', 'linear']), 0.3422,
          'The conclusion\'s "34.22% for task a"; Table 1 itself implies 66.5% for task a '
          '(262.6 -> 88), so the stated number belongs to task b.'),
    Claim('ocm_a_ppo', 'OCM learns faster than linear on task a (PPO)', 'a/ppo-ocm',
          'a/ppo-linear', _rel(_T['a', 'ppo', 'ocm'], _T['a', 'ppo', 'linear']), None,
          'Table 1, Figure 8 ("significant improvement for all three algorithms"). Note: '
          "33.27%, which the conclusion gives as MAPPO's gain over PPO, is exactly this "
          'OCM-vs-linear gain of PPO.'),
    Claim('ocm_a_a3c', 'OCM learns faster than linear on task a (A3C)', 'a/a3c-ocm',
          'a/a3c-linear', _rel(_T['a', 'a3c', 'ocm'], _T['a', 'a3c', 'linear']), None,
          "Table 1, Figure 8. Note: 41.07%, which the conclusion gives as MAPPO's gain over "
          'A3C, is exactly this OCM-vs-linear gain of A3C.'),
    Claim('mappo_ppo', 'MAPPO learns faster than PPO on task a (OCM)', 'a/mappo-ocm',
          'a/ppo-ocm', _rel(_T['a', 'mappo', 'ocm'], _T['a', 'ppo', 'ocm']), 0.3327,
          'Conclusion ("improves the learning rate by 33.27%") and Table 1 (88 vs 266.8 = 67.0%).'
          ' The two disagree; see ocm_a_ppo.'),
    Claim('ppo_a3c', 'PPO learns faster than A3C on task a (OCM)', 'a/ppo-ocm', 'a/a3c-ocm',
          _rel(_T['a', 'ppo', 'ocm'], _T['a', 'a3c', 'ocm']), None,
          'Table 1 / Figure 7 ordering (266.8 vs 432.8).'),
    Claim('mappo_a3c', 'MAPPO learns faster than A3C on task a (OCM)', 'a/mappo-ocm',
          'a/a3c-ocm', _rel(_T['a', 'mappo', 'ocm'], _T['a', 'a3c', 'ocm']), 0.4107,
          'Conclusion ("41.07%") and Table 1 (88 vs 432.8 = 79.7%). The two disagree; see '
          'ocm_a_a3c.'),
    Claim('mappo_ppo_linear', 'MAPPO learns faster than PPO on task a (linear)',
          'a/mappo-linear', 'a/ppo-linear',
          _rel(_T['a', 'mappo', 'linear'], _T['a', 'ppo', 'linear']), None,
          'Text: "137.2 episodes less for linear reward" (Table 1: 262.6 vs 399.8).'),
    Claim('ppo_a3c_linear', 'PPO learns faster than A3C on task a (linear)', 'a/ppo-linear',
          'a/a3c-linear', _rel(_T['a', 'ppo', 'linear'], _T['a', 'a3c', 'linear']), None,
          'Table 1 ordering (399.8 vs 734.4).'),
)
"""Every learning-time claim of section V.C and the conclusion, with its provenance."""


def _censored(ms: MethodSummary, name: str, n: int) -> list[float]:
    """Per-seed values censored at ``n`` episodes: 'not reached' or later count as ``n``.

    ``n`` is the smaller budget of the two methods compared, so both are censored alike (a
    run's "not reached within its budget" says nothing about episodes beyond it).
    """
    return [n if v is None or v > n else v for v in ms.values.get(name, [])]


def _fmt_ci(ci: tuple[float, float], pct: bool = False) -> str:
    """'[lo, hi]'."""
    if not all(np.isfinite(ci)):
        return '[-]'
    if pct:
        return f'[{100 * ci[0]:.1f}%, {100 * ci[1]:.1f}%]'
    return f'[{ci[0]:.1f}, {ci[1]:.1f}]'


def evaluate_claims(summaries: dict[str, MethodSummary]) -> list[tuple[Claim, dict]]:
    """Run the tests of every claim whose two methods have results."""
    out = []
    for i, c in enumerate(CLAIMS):
        ma, mb = summaries.get(c.a), summaries.get(c.b)
        if ma is None or mb is None:
            continue
        primary = compare_smaller(ma.values['learning_time'], mb.values['learning_time'],
                                  seed=i)
        n = min(ma.episodes, mb.episodes)
        absolute = compare_smaller(_censored(ma, 'abs_learning_time', n),
                                   _censored(mb, 'abs_learning_time', n), seed=100 + i)
        res = {'primary': primary, 'absolute': absolute, 'a': ma, 'b': mb, 'n': n}
        if ma.episodes != mb.episodes:
            res['equal_budget'] = (n, compare_smaller(
                [paper_learning_time(c[:n]) for c in ma.curves],
                [paper_learning_time(c[:n]) for c in mb.curves], seed=200 + i))
        out.append((c, res))
    return out


def verdicts_markdown(results: list[tuple[Claim, dict]], command: str = '') -> str:
    """verdicts.md: summary table and one section per claim."""
    lines = ["# Verdicts on the paper's claims", '']
    if command:
        lines += [f'Command: `{command}`', '']
    lines += [
        'Each claim says method A needs fewer episodes than method B. Primary metric: the '
        'paper-style learning time (docs/metrics.md). Effect = mean(B) - mean(A) episodes; '
        "improvement = effect / mean(B), the paper's percentage. Test: Welch's two-sided "
        f't-test and a percentile bootstrap 95% CI of the effect; "reproduces" = direction '
        f'agrees, p < {ALPHA} and the CI excludes 0; otherwise "does not reproduce". '
        'Secondary: the absolute learning time, censored at the smaller budget of the two '
        '(runs that did not get near-optimal by then count as that budget, a lower bound). '
        'Where the two methods had different budgets (task a: MAPPO 300, PPO 450, A3C 650 '
        'episodes, as in the paper) the paper-style learning time is '
        'confounded by the budget; those claims also get an equal-budget test (learning time '
        'of the first min(budgets) episodes, column "Equal budget").', '',
        '| Claim | Paper (Table 1 / text) | Ours: A vs B (episodes) | Improvement [95% CI] | '
        'p (Welch) | Verdict | Absolute learning time | Equal budget |',
        '|---|---|---|---|---|---|---|---|']
    if not results:
        lines.append('| (no claim has results for both of its methods) | | | | | | | |')
    for c, r in results:
        p, a = r['primary'], r['absolute']
        stated = f' / {100 * c.stated_rel:.1f}%' if c.stated_rel is not None else ''
        eq = '-'
        if 'equal_budget' in r:
            n, e = r['equal_budget']
            eq = f'{e.verdict} ({_pct(e.rel)} at {n})'
        lines.append(
            f'| {c.text} | {100 * c.table_rel:.1f}%{stated} | {p.mean_a:.1f} vs {p.mean_b:.1f} '
            f'| {_pct(p.rel)} {_fmt_ci(p.ci_rel, True)} | {p.p:.3g} | **{p.verdict}** | '
            f'{_abs_cell(r)} | {eq} |')
    lines.append('')
    for c, r in results:
        p, a, ma, mb = r['primary'], r['absolute'], r['a'], r['b']
        lines += [f'## {c.text}', '',
                  f'- Paper: {c.source} Table 1 implies {100 * c.table_rel:.1f}% fewer episodes.'
                  + (f' Text states {100 * c.stated_rel:.2f}%.' if c.stated_rel is not None
                     else ''),
                  f'- Ours, learning time: A = `{c.a}` {_fmt(*ma.stat("learning_time"))} '
                  f'(n = {p.n_a}), B = `{c.b}` {_fmt(*mb.stat("learning_time"))} (n = {p.n_b}) '
                  'episodes.',
                  f'- Effect: {p.diff:.1f} episodes = {_pct(p.rel)} fewer; bootstrap 95% CI of '
                  f'the effect {_fmt_ci(p.ci_diff)}, of the improvement {_fmt_ci(p.ci_rel, True)}'
                  f'; Welch t = {p.t:.3g}, p = {p.p:.3g}.',
                  f'- Direction: {_DIRECTION[p.direction]}.',
                  f'- **Verdict: {p.verdict}.** {p.note}',
                  f'- Magnitude: {_magnitude(c, p)}',
                  f'- Absolute learning time (reached near-optimal in '
                  f'{ma.count("abs_learning_time")}/{ma.n} vs {mb.count("abs_learning_time")}/'
                  f'{mb.n} runs): {a.mean_a:.1f} vs {a.mean_b:.1f} episodes, {_pct(a.rel)}, '
                  f'p = {a.p:.3g}: {_abs_verdict(r)}.']
        degenerate = [m.method for m in (ma, mb) if is_degenerate(m)]
        if degenerate:
            lines.append(f'- **Caution:** the final policies of {", ".join(degenerate)} end '
                         'every episode at once without success (see table.md); the learning '
                         'times here measure how fast that was found, not the task.')
        if 'equal_budget' in r:
            n, e = r['equal_budget']
            lines.append(
                f'- Budgets differ ({ma.episodes} vs {mb.episodes} episodes, as in the paper), '
                'and the paper-style learning time is bounded by the budget, so the comparison '
                f'above is confounded. At an equal budget (the first {n} episodes of every '
                f'run): {e.mean_a:.1f} vs {e.mean_b:.1f} episodes, {_pct(e.rel)} fewer, '
                f'p = {e.p:.3g}: **{e.verdict}**.')
        lines.append('')
    return '\n'.join(lines) + '\n'


_DIRECTION = {'agrees': 'agrees with the paper', 'opposite': 'opposite to the paper',
              'none': 'no difference'}


def _abs_verdict(r: dict) -> str:
    """Verdict of the absolute learning time ('no run reached it' when none did)."""
    a, n = r['absolute'], r['n']
    if a.mean_a == n and a.mean_b == n:
        return f'no run got near-optimal within {n} episodes'
    return a.verdict


def _abs_cell(r: dict) -> str:
    """Summary-table cell of the absolute learning time."""
    v = _abs_verdict(r)
    return v if v.startswith('no run') else f'{v} ({_pct(r["absolute"].rel)})'


def extra_rows_markdown(summaries: dict[str, MethodSummary]) -> list[str]:
    """Improvement and peer rows against the paper's MAPPO row of the same task and reward."""
    lines = []
    for group, title in (('improvement', 'Our improvements against the paper setting'),
                         ('peer', 'Peers against our MAPPO')):
        rows = [ms for ms in summaries.values() if ms.group == group]
        pairs = [(ms, summaries.get(f'{ms.task}/mappo-{ms.reward}')) for ms in rows]
        pairs = [(ms, base) for ms, base in pairs if base is not None]
        if not pairs:
            continue
        lines += [f'## {title}', '',
                  'Same task, reward and budget. "Faster" = fewer episodes to near-optimal '
                  '(absolute learning time, censored at the budget); the test is the same as '
                  'for the claims.', '',
                  '| Row | vs | Absolute learning time (row vs MAPPO) | p | Row faster? | '
                  'Success rate (row vs MAPPO) |', '|---|---|---|---|---|---|']
        for i, (ms, base) in enumerate(pairs):
            n = min(ms.episodes, base.episodes)
            c = compare_smaller(_censored(ms, 'abs_learning_time', n),
                                _censored(base, 'abs_learning_time', n), seed=300 + i)
            sr, sb = ms.stat('success_rate')[0], base.stat('success_rate')[0]
            faster = ('yes' if c.verdict == 'reproduces' else
                      'no (slower)' if c.direction == 'opposite' and c.p < ALPHA else
                      'no significant difference')
            lines.append(f'| `{ms.method}` | `{base.method}` | {c.mean_a:.1f} vs {c.mean_b:.1f}'
                         f' | {c.p:.3g} | {faster} | {_pct(sr)} vs {_pct(sb)} |')
        lines.append('')
    return lines


def _pct(x: float) -> str:
    """Fraction as a percentage string."""
    return f'{100 * x:.1f}%' if x is not None and np.isfinite(x) else '-'


def _magnitude(c: Claim, p) -> str:
    """Whether the paper's improvement(s) lie inside our bootstrap CI of the improvement."""
    lo, hi = p.ci_rel
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return 'no CI (too few runs).'
    parts = []
    for name, v in (('Table 1', c.table_rel), ('text', c.stated_rel)):
        if v is None:
            continue
        inside = lo <= v <= hi
        parts.append(f'the paper\'s {name} {100 * v:.1f}% is {"inside" if inside else "outside"}'
                     f' our CI {_fmt_ci(p.ci_rel, True)}')
    return '; '.join(parts) + '.'


def write_report(results: Path, specs: list[RunSpec], command: str = '',
                 plots: bool = True) -> dict[str, Path]:
    """Collect, summarise and write every report file; returns name -> path."""
    results = Path(results)
    runs = collect(results, specs)
    summaries = summarise(runs)
    paths = {'table.md': results / 'table.md', 'table.csv': results / 'table.csv',
             'runs.csv': results / 'runs.csv', 'verdicts.md': results / 'verdicts.md'}
    n_eval = sorted({r.evaluation.get('episodes', EVAL_EPISODES) for r in runs if r.evaluation})
    paths['table.md'].write_text(table_markdown(
        summaries, command, n_eval[0] if len(n_eval) == 1 else EVAL_EPISODES))
    write_table_csv(summaries, paths['table.csv'])
    write_runs_csv(runs, paths['runs.csv'])
    paths['verdicts.md'].write_text(
        verdicts_markdown(evaluate_claims(summaries), command)
        + '\n'.join(extra_rows_markdown(summaries)) + '\n')
    if plots:
        from .plots import write_plots
        paths.update(write_plots(results, runs, summaries))
    return paths
