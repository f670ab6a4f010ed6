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
