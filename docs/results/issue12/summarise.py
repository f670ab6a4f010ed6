"""Per-seed table and median / min-max of the issue-12 bench outputs (bars_*.txt) here.

    python docs/results/issue12/summarise.py > docs/results/issue12/summary.md
"""

import glob
import os
import re
import statistics

LINE = re.compile(
    r'task (?P<task>\w) seed (?P<seed>\d+) \(num_envs (?P<num_envs>\d+), num_steps '
    r'(?P<num_steps>\d+)\): episodes to 95% (?P<reached>\w+); paper-style learning time '
    r'(?P<learning_time>\w+); greedy success best (?P<best>[\d.]+) last (?P<final>[\d.]+) '
    r'after (?P<episodes>\d+) episodes; wall (?P<wall>[\d.]+) s \(env (?P<env>[\d.]+), '
    r'forward (?P<forward>[\d.]+), update (?P<update>[\d.]+), eval (?P<eval>[\d.]+)')


def _value(key, text):
    if key == 'task':
        return text
    if text == 'None':
        return None
    return float(text) if '.' in text else int(text)

HERE = os.path.dirname(os.path.abspath(__file__))
BARS = {'a': 22, 'b': 124, 'c': 774, 'd': 1844}


def main():
    runs = {}
    for path in sorted(glob.glob(os.path.join(HERE, 'bars_*.txt'))):
        with open(path) as fh:
            for line in fh:
                m = LINE.match(line)
                if m:
                    r = {k: _value(k, v) for k, v in m.groupdict().items()}
                    runs.setdefault(r['task'], {})[r['seed']] = r
    print('| task | seed | num_envs x num_steps | episodes to 95% | paper-style learning time '
          '| best / last greedy | episodes trained | wall s (env / fwd / update / eval) |')
    print('|---|---|---|---|---|---|---|---|')
    for task in sorted(runs):
        for seed in sorted(runs[task]):
            r = runs[task][seed]
            lt = r['learning_time'] if r['episodes'] > (r['reached'] or 0) + 20 else (
                f"({r['learning_time']}, truncated)")
            print(f"| {task} | {seed} | {r['num_envs']} x {r['num_steps']} | {r['reached']} | "
                  f"{lt} | {r['best']:.2f} / {r['final']:.2f} | {r['episodes']} | "
                  f"{r['wall']:.0f} ({r['env']:.0f} / {r['forward']:.0f} / {r['update']:.0f}"
                  f" / {r['eval']:.0f}) |")
    print()
    print('| task | seeds | episodes to 95%: median (min-max) | bar | best greedy median | '
          'wall s median (min-max) |')
    print('|---|---|---|---|---|---|')
    for task in sorted(runs):
        rows = list(runs[task].values())
        reached = [r['reached'] if r['reached'] is not None else float('inf') for r in rows]
        walls = [r['wall'] for r in rows]
        print(f"| {task} | {len(rows)} | {statistics.median(reached):g} ({min(reached):g}-"
              f"{max(reached):g}) | <= {BARS[task]} | "
              f"{statistics.median(r['best'] for r in rows):.2f} | "
              f"{statistics.median(walls):.0f} ({min(walls):.0f}-{max(walls):.0f}) |")


if __name__ == '__main__':
    main()
