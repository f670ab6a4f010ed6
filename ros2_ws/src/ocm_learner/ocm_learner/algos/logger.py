"""Run-folder logging: metrics.csv (per episode), updates.csv (per update), TensorBoard
events in tb/, and learning_curve.png at the end.

On resume the CSV files are truncated to the rows the checkpoint knows about (rows written
after the last checkpoint are dropped and regenerated identically) and TensorBoard purges
events past the checkpoint's global step, so the curve continues without duplicates.
"""

import csv
import math
import os
from pathlib import Path

METRIC_COLUMNS = ('episode', 'global_step', 'episode_reward', 'episode_length', 'success',
                  'wall_time')
UPDATE_COLUMNS = ('update', 'global_step', 'episodes', 'policy_loss', 'value_loss', 'entropy',
                  'approx_kl', 'clipfrac', 'explained_variance', 'steps_per_second',
                  'learning_rate', 'wall_time', 'hindsight_transitions')
#: Update columns charted in TensorBoard (losses/<name>).
CHARTED_UPDATE_COLUMNS = tuple(c for c in UPDATE_COLUMNS[3:] if c != 'wall_time')


def _truncate_csv(path: Path, columns, keep_rows: int) -> None:
    """Rewrite `path` with its header and first `keep_rows` rows (create if missing)."""
    rows = []
    if path.exists() and keep_rows > 0:
        with open(path, newline='') as fh:
            reader = csv.reader(fh)
            next(reader, None)
            for row in reader:
                if len(rows) >= keep_rows:
                    break
                # Rows of a run begun before a column was added: empty cells for it, so
                # every row has the header's width.
                rows.append(row + [''] * (len(columns) - len(row)))
    # Atomic: an interrupt while rewriting must not lose the curve.
    tmp = path.with_name(path.name + '.tmp')
    with open(tmp, 'w', newline='') as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        writer.writerows(rows)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _fmt(value):
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return '' if math.isnan(value) else repr(round(value, 6))
    return value


class RunLogger:
    """Append-only CSV + TensorBoard writer for one run folder."""

    def __init__(self, run_dir, episodes_done: int = 0, updates_done: int = 0,
                 global_step: int = 0, tensorboard: bool = True):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        _truncate_csv(self.run_dir / 'metrics.csv', METRIC_COLUMNS, episodes_done)
        _truncate_csv(self.run_dir / 'updates.csv', UPDATE_COLUMNS, updates_done)
        self._metrics = open(self.run_dir / 'metrics.csv', 'a', newline='')
        self._updates = open(self.run_dir / 'updates.csv', 'a', newline='')
        self._mw = csv.writer(self._metrics)
        self._uw = csv.writer(self._updates)
        self._tb_enabled, self._purge_step = tensorboard, global_step or None
        self._tb = None

    @property
    def tb(self):
        """The SummaryWriter, created on first use: its writer thread then starts after
        A3C has forked its workers (forking a process with threads is fragile)."""
        if self._tb is None and self._tb_enabled:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.run_dir / 'tb'), purge_step=self._purge_step)
        return self._tb

    def episode(self, row: dict) -> None:
        self._mw.writerow([_fmt(row[c]) for c in METRIC_COLUMNS])
        self._metrics.flush()  # one small write per episode: the file can be followed live
        if self.tb is not None:
            step = row['global_step']
            self.tb.add_scalar('charts/episode_reward', row['episode_reward'], step)
            self.tb.add_scalar('charts/episode_length', row['episode_length'], step)
            self.tb.add_scalar('charts/success', float(row['success']), step)

    def update(self, row: dict) -> None:
        self._uw.writerow([_fmt(row.get(c, float('nan'))) for c in UPDATE_COLUMNS])
        if self.tb is not None:
            for key in CHARTED_UPDATE_COLUMNS:
                value = row.get(key)
                if value is not None and not (isinstance(value, float) and math.isnan(value)):
                    self.tb.add_scalar(f'losses/{key}', value, row['global_step'])

    def flush(self) -> None:
        """Flush CSVs (called before each checkpoint so the files cover it)."""
        self._metrics.flush()
        self._updates.flush()
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        if self._metrics.closed:
            return
        self.flush()
        self._metrics.close()
        self._updates.close()
        if self._tb is not None:
            self._tb.close()


def read_metrics(path) -> dict[str, list]:
    """metrics.csv -> column name -> list of floats."""
    with open(path, newline='') as fh:
        rows = list(csv.DictReader(fh))
    return {c: [float(r[c]) for r in rows] for c in METRIC_COLUMNS}


def plot_learning_curve(run_dir, title: str = '', window: int = 20) -> Path:
    """Write learning_curve.png: episode reward (raw and moving average) and success."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    run_dir = Path(run_dir)
    m = read_metrics(run_dir / 'metrics.csv')
    ep, rew, succ = (np.asarray(m[k]) for k in ('episode', 'episode_reward', 'success'))
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    if len(ep):
        w = max(1, min(window, len(ep)))
        kernel = np.ones(w) / w
        ax1.plot(ep, rew, alpha=0.3, lw=0.8, label='episode reward')
        ax1.plot(ep[w - 1:], np.convolve(rew, kernel, 'valid'), lw=1.8,
                 label=f'moving mean ({w})')
        ax2.plot(ep[w - 1:], np.convolve(succ, kernel, 'valid'), lw=1.8, color='tab:green')
    ax1.set_ylabel('episode reward')
    ax1.legend(loc='lower right')
    ax1.set_title(title)
    ax2.set_ylabel(f'success rate ({window} ep.)')
    ax2.set_xlabel('episode')
    ax2.set_ylim(-0.05, 1.05)
    fig.tight_layout()
    out = run_dir / 'learning_curve.png'
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
