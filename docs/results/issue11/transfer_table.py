"""Zero-shot transfer table (README): per method, the abstract success of the final policy
on the experiment's 100 episodes (evals/), and on the first 50 of them in the abstract env
and in physics (transfer/), as median [min, max] over the seeds."""
import json
from pathlib import Path
import re
import sys

import numpy as np

R = Path('results/issue11')


def rate(path):
    m = re.search(r'success rate: ([0-9.]+)', path.read_text())
    return float(m.group(1)) if m else None


def fmt(values):
    v = 100 * np.array(values)
    return f'{np.median(v):.0f}% [{v.min():.0f}, {v.max():.0f}]'


print('| Task | Algorithm | Reward | Seeds | Abstract, 100 episodes | Abstract, 50 episodes '
      '| Physics, 50 episodes | Successes, physics / abstract (50 episodes x seeds) |')
print('|---|---|---|---|---|---|---|---|')
for method in sys.argv[1:]:
    task, rest = method.split('/')
    name = method.replace('/', '_')
    ab100, ab50, ph50, seeds = [], [], [], []
    for run in sorted((R / 'runs' / method).glob('seed*')):
        a = R / 'transfer' / f'{name}_{run.name}_abstract.txt'
        p = R / 'transfer' / f'{name}_{run.name}_physics.txt'
        if not (a.exists() and p.exists()):
            continue
        ev = json.loads((R / 'evals' / method / f'{run.name}.json').read_text())
        ab100.append(ev['success_rate'])
        ab50.append(rate(a))
        ph50.append(rate(p))
        seeds.append(run.name[4:])
    if not seeds:
        continue
    algo, reward = rest.split('-', 1)
    same = sum(round(50 * x) for x in ph50), sum(round(50 * x) for x in ab50)
    print(f'| {task} | {algo} | {reward} | {",".join(seeds)} | {fmt(ab100)} | {fmt(ab50)} '
          f'| {fmt(ph50)} | {same[0]} / {same[1]} |')
