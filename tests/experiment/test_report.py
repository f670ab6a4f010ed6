"""Claims, censoring and the equal-budget check of the report, on hand-made runs."""

import numpy as np

from ocm_experiment import report
from ocm_experiment.grid import RunSpec


def _run(algo, reward, seed, episodes, lt, abs_lt):
    spec = RunSpec('a', algo, reward, seed, episodes)
    rewards = np.concatenate([np.zeros(lt), np.ones(episodes - lt)])
    m = {'learning_time': lt, 'abs_learning_time': abs_lt, 'average_reward': float(
        rewards.mean()), 'success_rate': 1.0, 'final_reward': 1.0, 'wall_time': 1.0,
        'eval_steps': 3.0}
    return report.RunResult(spec, m, rewards)


def test_claims_censoring_and_equal_budget():
    runs = [_run('mappo', 'ocm', s, 30, 10 + s, None) for s in range(3)]
    runs += [_run('ppo', 'ocm', s, 45, 40 + s, 35 + s) for s in range(3)]
    runs += [_run('mappo', 'linear', s, 30, 20 + s, 25) for s in range(3)]
    summaries = report.summarise(runs)
    assert summaries['a/mappo-ocm'].n == 3 and len(summaries['a/ppo-ocm'].curves) == 3
    res = {c.key: r for c, r in report.evaluate_claims(summaries)}
    assert set(res) == {'ocm_a_mappo', 'mappo_ppo'}
    mp = res['mappo_ppo']
    assert mp['primary'].verdict == 'reproduces'  # 11 vs 41 at different budgets
    n, eq = mp['equal_budget']
    assert n == 30 and eq.mean_b < 41  # PPO's curve cut at 30 episodes
    # MAPPO never got near-optimal in 30; PPO did at 35-37 > 30: both censored at 30
    assert mp['absolute'].mean_a == mp['absolute'].mean_b == 30
    assert report._abs_verdict(mp).startswith('no run got near-optimal within 30')
    assert 'equal_budget' not in res['ocm_a_mappo']
    md = report.verdicts_markdown(list(zip(
        [c for c in report.CLAIMS if c.key in res], [res[k] for k in ('ocm_a_mappo',
                                                                    'mappo_ppo')])))
    assert 'Budgets differ (30 vs 45 episodes' in md and '**Verdict: reproduces.**' in md


def test_table_markdown_sections_and_paper_values():
    runs = [_run('mappo', 'ocm', s, 30, 10, 12) for s in range(2)]
    runs.append(report.RunResult(RunSpec('a', 'sb3_ppo', 'ocm', 0, 30), runs[0].metrics,
                                 runs[0].rewards))
    md = report.table_markdown(report.summarise(runs), 'cmd', eval_episodes=7)
    assert '| a | mappo | ocm | 30 | 2 | 10.0 ± 0.0 | 88 ± 12.14 |' in md
    assert '## Peers' in md and '## Our improvements' not in md
    assert 'over 7 seeded' in md and 'Command: `cmd`' in md
    assert '12.0 ± 0.0 (2/2)' in md


def test_degenerate_policy_warning():
    runs = [_run('mappo', 'ocm', s, 30, 10, 12) for s in range(2)]
    for r in runs:
        r.metrics.update(success_rate=0.0, eval_steps=1.0)
    md = report.table_markdown(report.summarise(runs))
    assert '## Warning: degenerate policies' in md and '**a/mappo-ocm**' in md
    assert '| 1.0 ± 0.0 |' in md
    runs[0].metrics['success_rate'] = 0.5
    assert 'degenerate' not in report.table_markdown(report.summarise(runs))


def _greedy_run(task, algo, seed, episodes, to_target, best=1.0):
    spec = RunSpec(task, algo, 'ocm', seed, episodes)
    m = dict(_run('mappo', 'ocm', 0, episodes, 5, 6).metrics,
             greedy_to_target=to_target, greedy_best=best)
    return report.RunResult(spec, m, np.zeros(episodes))


def test_ocppo_rows_apart_and_peer_ratios():
    runs = [_run('mappo', 'ocm', s, 30, 10, 12) for s in range(2)]
    runs[0].spec = runs[1].spec = RunSpec('b', 'mappo', 'ocm', 0, 30)
    runs[1].spec = RunSpec('b', 'mappo', 'ocm', 1, 30)
    runs += [_greedy_run('b', 'ocppo', s, 1000, v) for s, v in enumerate((50, 75, 100))]
    runs += [_greedy_run('b', 'sb3_maskppo', s, 1000, v, 0.97) for s, v in
             enumerate((200, 300, None))]
    runs += [_greedy_run('b', 'sb3_ppo', s, 1000, None, 0.4) for s in range(3)]
    runs += [_greedy_run('d', 'ocppo', s, 3000, None, 0.9) for s in range(3)]
    runs += [_greedy_run('d', 'sb3_ppo', s, 3000, 400) for s in range(3)]
    summaries = report.summarise(runs)
    assert summaries['b/ocppo-ocm'].group == 'improvement'
    md = report.table_markdown(summaries)
    paper = md.index('## Paper setting')
    learner = md.index('## Improvement rows: the default learner ocppo')
    peer = md.index('## Peers')
    assert paper < learner < peer and '## Our improvements' not in md
    assert md[learner:peer].count('| b | ocppo |') == 1 and '| b | ocppo |' not in md[:learner]
    assert '| b | `b/ocppo-ocm` | 1000 | 3 | 50, 75, 100 | 75 | 3/3 |' in md
    assert '| b | `b/sb3_maskppo-ocm` | 1000 | 3 | 200, 300, - | 300 | 2/3 |' in md
    ratios = {(r['learner'], r['peer']): r for r in report.peer_ratios(summaries)}
    assert set(ratios) == {('b/ocppo-ocm', 'b/sb3_maskppo-ocm'), ('b/ocppo-ocm', 'b/sb3_ppo-ocm'),
                           ('d/ocppo-ocm', 'd/sb3_ppo-ocm')}
    mask = ratios[('b/ocppo-ocm', 'b/sb3_maskppo-ocm')]
    assert mask['ratio'] == 0.25 and mask['bar'] == 'met'
    # a peer that never reached 95%: the ratio is only bounded by the budget
    ppo = ratios[('b/ocppo-ocm', 'b/sb3_ppo-ocm')]
    assert ppo['ratio_cell'] == '< 0.07' and ppo['peer_cell'] == '> 1000' and ppo['bar'] == 'met'
    assert ratios[('d/ocppo-ocm', 'd/sb3_ppo-ocm')]['bar'] == 'not met'
    assert '| b | `b/ocppo-ocm` | `b/sb3_maskppo-ocm` | 75 | 300 | 0.25 | met |' in md


def test_greedy_progress_reads_evals_csv(tmp_path):
    assert report.greedy_progress(tmp_path) == {'greedy_to_target': None, 'greedy_best': None}
    (tmp_path / 'evals.csv').write_text(
        'episode,global_step,greedy_success\n25,90,0.40\n50,170,0.96\n75,230,0.93\n')
    assert report.greedy_progress(tmp_path) == {'greedy_to_target': 50, 'greedy_best': 0.96}
