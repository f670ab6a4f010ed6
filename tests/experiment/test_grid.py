"""The grid: which runs, budgets, filters, paper constants."""

import pytest

from ocm_experiment import grid


def test_full_grid_shape():
    specs = grid.build_grid()
    methods = sorted({s.method for s in specs})
    assert len(methods) == 12 and len(specs) == 60
    assert {s.seed for s in specs} == set(range(5))
    eps = {s.method: s.episodes for s in specs}
    assert eps['b/mappo-ocm'] == 900 and eps['c/mappo-linear'] == 5000
    assert eps['d/mappo-ocm'] == 10000
    assert (eps['a/mappo-ocm'], eps['a/ppo-ocm'], eps['a/a3c-linear']) == (300, 450, 650)
    assert all(s.group == 'paper' for s in specs)


def test_filters_scale_and_extra_rows():
    specs = grid.build_grid(tasks=['a'], seeds=2, budget_scale=0.1, only=['*-ocm'])
    assert sorted({s.method for s in specs}) == ['a/a3c-ocm', 'a/mappo-ocm', 'a/ppo-ocm']
    assert {s.method: s.episodes for s in specs}['a/a3c-ocm'] == 65
    specs = grid.build_grid(tasks=['b'], seeds=1, episodes=7, peers=True, improvements=True)
    groups = {s.method: s.group for s in specs}
    assert groups['b/mappo-ocm'] == 'paper'
    assert groups['b/mappo-ocm+gae'] == 'improvement'
    assert groups['b/sb3_maskppo-linear'] == 'peer'
    assert all(s.episodes == 7 for s in specs)
    gae = next(s for s in specs if s.variant == 'gae')
    assert gae.overrides_dict == {'advantage': 'gae'} and gae.run_id == 'b/mappo-ocm+gae/seed0'
    assert grid.build_grid(tasks=['b'], only=['b']) == grid.build_grid(tasks=['b'])


def test_paper_constants():
    assert grid.paper_value('b/mappo-ocm') == (494.8, -6.96)
    assert grid.paper_value('a/a3c-linear') == (734.4, -22.05)
    assert grid.paper_value('a/mappo-ocm+gae') is None
    assert grid.PAPER_FIG8_STD[('a', 'mappo', 'ocm')] == (12.14, 0.75)
    assert len(grid.PAPER_TABLE1) == 12
    # the paper's 34.22 / 30.14 / 19.20 % are Table 1's b/c/d improvements
    for task, pct in (('b', 34.22), ('c', 30.14), ('d', 19.20)):
        o, li = grid.PAPER_TABLE1[(task, 'mappo', 'ocm')][0], grid.PAPER_TABLE1[(task, 'mappo',
                                                                            'linear')][0]
        assert 100 * (li - o) / li == pytest.approx(pct, abs=0.01)


def test_ocppo_improvement_rows_beside_unchanged_paper_rows():
    paper = grid.build_grid()
    specs = grid.build_grid(improvements=True)
    # the paper rows are the same runs, with or without the improvement rows
    assert [s for s in specs if s.group == 'paper'] == paper
    rows = [s for s in specs if s.algo == 'ocppo']
    assert sorted({s.method for s in rows}) == [f'{t}/ocppo-ocm' for t in 'abcd']
    assert all(s.group == 'improvement' and not s.variant and not s.overrides for s in rows)
    assert len(rows) == 4 * grid.PAPER_RUNS
    # the default learner's own budget: 1,000 episodes per target member besides the
    # reference (ocm_core.task.default_episodes, as `ocm train --algo ocppo`)
    from ocm_core.task import default_episodes
    eps = {s.method: s.episodes for s in rows}
    assert eps == {f'{t}/ocppo-ocm': default_episodes(t) for t in 'abcd'}
    assert (eps['b/ocppo-ocm'], eps['c/ocppo-ocm'], eps['d/ocppo-ocm']) == (1000, 5000, 3000)
    assert grid.paper_value('c/ocppo-ocm') is None
    assert not [s for s in grid.build_grid(peers=True) if s.algo == 'ocppo']


def test_peers_get_the_default_learners_budget_and_overrides():
    specs = grid.build_grid(tasks=['b', 'd'], seeds=1, peers=True, improvements=True,
                            only=['*/ocppo-ocm', '*/sb3_*-ocm'], peer_overrides={'n_steps': 256})
    eps = {s.method: s.episodes for s in specs}
    assert eps == {'b/ocppo-ocm': 1000, 'd/ocppo-ocm': 3000, 'b/sb3_ppo-ocm': 1000,
                   'b/sb3_maskppo-ocm': 1000, 'd/sb3_ppo-ocm': 3000,
                   'd/sb3_maskppo-ocm': 3000}
    assert all(s.overrides_dict == {'n_steps': 256} for s in specs if s.group == 'peer')
    assert all(not s.overrides for s in specs if s.group != 'peer')
    half = grid.build_grid(tasks=['d'], seeds=1, budget_scale=0.5, improvements=True,
                           only=['d/ocppo-ocm', 'd/mappo-ocm'])
    assert {s.method: s.episodes for s in half} == {'d/mappo-ocm': 5000, 'd/ocppo-ocm': 1500}


def test_eval_every_sets_the_resolution_of_ocppo_and_of_the_peers_alike():
    """`ocm experiment --eval-every N`: ocppo's and the peers' greedy evaluations at the
    same interval (their episodes to 95% compare at one resolution); --peer-eval-every
    still sets the peers' alone."""
    from ocm_experiment import cli

    def specs(*argv):
        args = cli.build_parser().parse_args(
            ['--tasks', 'b', '--seeds', '1', '--improvements', '--peers',
             '--only', 'b/ocppo-ocm,b/sb3_maskppo-ocm,b/mappo-ocm', *argv])
        return {s.method: s.overrides_dict for s in grid.build_grid(
            tasks=['b'], seeds=1, improvements=True, peers=True,
            only=['b/ocppo-ocm', 'b/sb3_maskppo-ocm', 'b/mappo-ocm'],
            peer_overrides=cli._peer_overrides(args),
            learner_overrides=cli._learner_overrides(args))}

    assert specs() == {'b/mappo-ocm': {}, 'b/ocppo-ocm': {}, 'b/sb3_maskppo-ocm': {}}
    assert specs('--eval-every', '5') == {
        'b/mappo-ocm': {}, 'b/ocppo-ocm': {'eval_interval': 5},
        'b/sb3_maskppo-ocm': {'eval_interval': 5}}
    assert specs('--eval-every', '5', '--peer-eval-every', '0')['b/sb3_maskppo-ocm'] == {
        'eval_interval': 0}


@pytest.mark.parametrize('value', ['-5', '1000000000000', 'nan', 'x' * 100_000])
@pytest.mark.parametrize('option', ['--eval-every', '--peer-eval-every'])
def test_a_bad_evaluation_interval_is_refused_when_the_command_is_parsed(option, value,
                                                                         capsys):
    """It used to be taken, listed by --dry-run, and refused only inside each run."""
    from ocm_experiment import cli

    with pytest.raises(SystemExit) as exit_info:
        cli.build_parser().parse_args([option, value])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert option in err and len(err) < 2000
