"""Summarise the issue-12 example-task runs: python summarise.py RUN_DIR... (one line each).

Reads evals.csv (greedy success every 25 episodes on 100 seeded episodes during training),
metrics.csv (wall_time column) and DONE of each run folder.
"""
import csv
from pathlib import Path
import sys

for run in map(Path, sys.argv[1:]):
    evals = list(csv.DictReader(open(run / 'evals.csv')))
    first95 = next((int(r['episode']) for r in evals if float(r['greedy_success']) >= 0.95),
                   None)
    first90 = next((int(r['episode']) for r in evals if float(r['greedy_success']) >= 0.90),
                   None)
    best = max(float(r['greedy_success']) for r in evals)
    last = list(csv.DictReader(open(run / 'metrics.csv')))[-1]
    print(f"{run.name}: episodes {last['episode']}, first eval >= 0.90 at episode {first90}, "
          f">= 0.95 at episode {first95}, best eval {best:.2f}, last eval "
          f"{float(evals[-1]['greedy_success']):.2f}, training wall time "
          f"{float(last['wall_time']):.0f} s")
