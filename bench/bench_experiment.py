"""Reduced experiment grid: every Table 1 row, fewer seeds, a tenth of the paper's budget.

Runs ``ocm-learn experiment`` with ``--seeds 2 --budget-scale 0.1 --eval-episodes 20
--random-episodes 20`` into ``results/bench_experiment`` (override any option by passing it,
e.g. ``--peers --improvements`` or ``--seeds 3``), then prints the table and the verdict
summary with the wall time and the machine. A few minutes on 2 cores; rerunning resumes /
skips finished runs (delete the folder for a fresh measurement).

    PYTHONPATH=ros2_ws/src/ocm_learner .venv/bin/python bench/bench_experiment.py
"""

import os
from pathlib import Path
import platform
import sys
import time

_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(_ROOT / 'ros2_ws' / 'src' / 'ocm_learner'))

from ocm_experiment import experiment_main  # noqa: E402

DEFAULTS = ['--results', 'results/bench_experiment', '--seeds', '2', '--budget-scale', '0.1',
            '--eval-episodes', '20', '--random-episodes', '20']
"""Reduced-grid options (later options on the command line win)."""


def main(argv=None) -> int:
    """Run the reduced grid and print the table, the verdicts and the timing."""
    argv = DEFAULTS + list(sys.argv[1:] if argv is None else argv)
    t0 = time.time()
    rc = experiment_main(argv)
    wall = time.time() - t0
    results = Path(argv[len(argv) - 1 - argv[::-1].index('--results') + 1])
    verdicts = (results / 'verdicts.md')
    if verdicts.exists():
        lines = verdicts.read_text().split('\n')
        start = next(i for i, ln in enumerate(lines) if ln.startswith('| Claim'))
        end = next(i for i in range(start, len(lines)) if not lines[i].startswith('|'))
        print('\n'.join(lines[start:end]))
    print(f'\nbench_experiment: {wall:.0f} s wall, exit code {rc}; machine: '
          f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores, '
          f'python {platform.python_version()}; command: {" ".join(argv)}')
    return rc


if __name__ == '__main__':
    sys.exit(main())
