"""Figures 6-8 in the paper's style, plus curves of the improvement and peer rows.

Curves: each seed's episode rewards are smoothed with :func:`metrics.smooth` (the window of
the learning-time metric), cut to the shortest seed, then drawn as the mean over seeds with a
band of +-1 std. OCM and linear rewards live on different scales, so like the paper's
Figure 6/7 the linear curves use a second y axis.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import grid  # noqa: E402
from .metrics import smooth, SMOOTHING_WINDOW  # noqa: E402

COLORS = {'ocm': 'tab:green', 'linear': 'tab:blue'}
"""Curve colour per reward."""


def mean_band(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(episodes, mean, std) of the smoothed curves over seeds, cut to the shortest."""
    sm = [smooth(c) for c in curves if len(c)]
    n = min(len(c) for c in sm)
    arr = np.stack([c[:n] for c in sm])
    return np.arange(1, n + 1), arr.mean(axis=0), arr.std(axis=0)


def _draw(ax, curves, label, color, style='-'):
    """Mean line with a std band; returns the line."""
    x, m, s = mean_band(curves)
    (line,) = ax.plot(x, m, style, color=color, label=f'{label} (n={len(curves)})', lw=1.4)
    ax.fill_between(x, m - s, m + s, color=color, alpha=0.2, lw=0)
    return line


def _curves_by_method(runs) -> dict[str, list[np.ndarray]]:
    """Method key -> list of reward curves."""
    out: dict[str, list[np.ndarray]] = {}
    for r in runs:
        out.setdefault(r.spec.method, []).append(r.rewards)
    return out


def _ocm_linear_panel(ax, curves, task, algo):
    """One panel: OCM on the left axis, linear on a twin right axis."""
    lines = []
    ko, kl = f'{task}/{algo}-ocm', f'{task}/{algo}-linear'
    if ko in curves:
        lines.append(_draw(ax, curves[ko], f'{algo.upper()} OCM', COLORS['ocm']))
        ax.set_ylabel('episode reward, OCM', color=COLORS['ocm'])
    if kl in curves:
        ax2 = ax.twinx() if ko in curves else ax
        lines.append(_draw(ax2, curves[kl], f'{algo.upper()} linear', COLORS['linear'], '--'))
        ax2.set_ylabel('episode reward, linear', color=COLORS['linear'])
    ax.set_xlabel('episode')
    ax.set_title(f'task {task}, {algo.upper()}')
    if lines:
        ax.legend(handles=lines, loc='lower right', fontsize=8)
    ax.grid(alpha=0.3)


def figure_curves(curves, panels, path: Path, title: str) -> Path | None:
    """A row of OCM-vs-linear panels ``[(task, algo), ...]`` with data; None if none."""
    panels = [(t, a) for t, a in panels
              if f'{t}/{a}-ocm' in curves or f'{t}/{a}-linear' in curves]
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 3.8), squeeze=False)
    for ax, (task, algo) in zip(axes[0], panels):
        _ocm_linear_panel(ax, curves, task, algo)
    fig.suptitle(f'{title} (mean ± std over seeds, {SMOOTHING_WINDOW}-episode moving average)',
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_stats(summaries, path: Path, task: str = 'a') -> Path | None:
    """Figure 8: learning time and average reward (mean ± std, seeds as dots) per method."""
    methods = [f'{task}/{a}-{r}' for a in grid.PAPER_ALGOS.get(task, ()) for r in grid.REWARDS]
    methods = [m for m in methods if m in summaries]
    if not methods:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    labels = [m.split('/', 1)[1] for m in methods]
    x = np.arange(len(methods))
    for ax, (name, paper_idx, ylabel) in zip(axes, [
            ('learning_time', 0, 'learning time (episodes)'),
            ('average_reward', 1, 'average reward')]):
        means = [summaries[m].stat(name)[0] for m in methods]
        stds = [summaries[m].stat(name)[1] for m in methods]
        colors = [COLORS[m.rsplit('-', 1)[1]] for m in methods]
        ax.bar(x, means, yerr=stds, color=colors, alpha=0.6, capsize=4, label='ours')
        for i, m in enumerate(methods):
            vals = [v for v in summaries[m].values[name] if v is not None]
            ax.scatter(np.full(len(vals), x[i]) + np.linspace(-0.15, 0.15, len(vals)), vals,
                       s=12, color='k', zorder=3)
            pv = grid.paper_value(m)
            if pv is not None:
                ax.scatter([x[i]], [pv[paper_idx]], marker='D', s=40, facecolors='none',
                           edgecolors='tab:red', zorder=4,
                           label='paper (Table 1)' if i == 0 else None)
        ax.set_xticks(x, labels, rotation=30, ha='right')
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, axis='y')
        ax.legend(fontsize=8)
    fig.suptitle(f'task {task}: mean ± std over seeds (dots = seeds); paper values in red',
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_extra(curves, summaries, path: Path, group: str) -> Path | None:
    """Per task and reward: the paper's MAPPO row next to the improvement or peer rows."""
    extra = [ms for ms in summaries.values() if ms.group == group]
    keys = sorted({(ms.task, ms.reward) for ms in extra})
    if not keys:
        return None
    fig, axes = plt.subplots(1, len(keys), figsize=(5.2 * len(keys), 3.8), squeeze=False)
    for ax, (task, reward) in zip(axes[0], keys):
        base = f'{task}/mappo-{reward}'
        cmap = plt.get_cmap('tab10')
        if base in curves:
            _draw(ax, curves[base], f'mappo-{reward} (paper setting)', 'k')
        for i, ms in enumerate(m for m in extra if (m.task, m.reward) == (task, reward)):
            _draw(ax, curves[ms.method], ms.method.split('/', 1)[1], cmap(i % 10), '--')
        ax.set_title(f'task {task}, {reward} reward')
        ax.set_xlabel('episode')
        ax.set_ylabel('episode reward')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc='lower right')
    fig.suptitle(f'{group} rows (mean ± std over seeds, {SMOOTHING_WINDOW}-episode moving '
                 'average)', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_plots(results: Path, runs, summaries) -> dict[str, Path]:
    """Write every figure that has data; returns file name -> path."""
    results = Path(results)
    curves = _curves_by_method(runs)
    out = {}
    for name, fn in [
        ('fig6_curves_bcd.png', lambda p: figure_curves(
            curves, [('b', 'mappo'), ('c', 'mappo'), ('d', 'mappo')], p,
            'Figure 6: MAPPO, OCM vs linear reward')),
        ('fig7_curves_a.png', lambda p: figure_curves(
            curves, [('a', 'mappo'), ('a', 'ppo'), ('a', 'a3c')], p,
            'Figure 7: task a, MAPPO / PPO / A3C, OCM vs linear')),
        ('fig8_stats_a.png', lambda p: figure_stats(summaries, p, 'a')),
        ('curves_improvements.png', lambda p: figure_extra(curves, summaries, p, 'improvement')),
        ('curves_peers.png', lambda p: figure_extra(curves, summaries, p, 'peer')),
    ]:
        p = fn(results / name)
        if p is not None:
            out[name] = p
    return out
