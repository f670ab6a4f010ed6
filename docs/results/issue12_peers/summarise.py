"""Episodes to 95% greedy success of every run folder under the given results folders,
finished or not (issue 12, peers). Writes episodes_to_95.csv and prints a markdown table.

    python docs/results/issue12_peers/summarise.py OUT_DIR RUN_DIR...

A run folder is any folder with an ``evals.csv`` (ocppo's, or a peer's written by
``ocm_experiment.peers``). ``evaluated_to`` is the last evaluated episode: a run that did
not reach 95% is censored there (its budget if it finished, less if it was stopped).
"""

import csv
from pathlib import Path
import sys

import yaml

from ocm_experiment.metrics import greedy_episodes_to, read_evals_csv


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    out, roots = Path(argv[0]), [Path(a) for a in argv[1:]]
    rows = []
    for root in roots:
        for ev in sorted(root.rglob('evals.csv')):
            rd = ev.parent
            meta = yaml.safe_load((rd / 'config.yaml').read_text()) or {}
            cfg = meta.get('config') or {}
            episodes, success = read_evals_csv(ev)
            rows.append({
                'run': str(rd), 'task': meta.get('task', ''), 'algo': meta.get('algo', ''),
                'seed': meta.get('seed', ''),
                'budget': meta.get('episodes') or meta.get('total_episodes')
                or cfg.get('total_episodes', ''),
                'finished': (rd / 'DONE').exists(),
                'evaluated_to': int(episodes[-1]) if episodes.size else 0,
                'episodes_to_95': greedy_episodes_to(episodes, success),
                'best_greedy_success': float(success.max()) if success.size else '',
                'last_greedy_success': float(success[-1]) if success.size else ''})
    out.mkdir(parents=True, exist_ok=True)
    with open(out / 'episodes_to_95.csv', 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print('| task | algo | seed | budget | finished | evaluated to | episodes to 95% | '
          'best greedy |')
    print('|---|---|---|---|---|---|---|---|')
    for r in sorted(rows, key=lambda r: (r['task'], r['algo'], r['seed'])):
        reached = r['episodes_to_95'] if r['episodes_to_95'] is not None else (
            f"> {r['evaluated_to']}")
        print(f"| {r['task']} | {r['algo']} | {r['seed']} | {r['budget']} | "
              f"{'yes' if r['finished'] else 'no'} | {r['evaluated_to']} | "
              f"{reached} | {r['best_greedy_success']:.2f} |")


if __name__ == '__main__':
    main()
