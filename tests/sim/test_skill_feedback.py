"""SkillExecutor feedback: every skill reports its real phases, in order, with rising
progress (what the skill server streams as ExecuteSkill feedback, issue 8 defect 12)."""
from __future__ import annotations

import pytest

from ocm_core.markov import Outcome

#: The contract, written out here rather than read from the code under test.
EXPECTED = {
    'arm_init': ('lift', 'transit', 'lower'),
    'move': ('lift', 'transit', 'lower'),
    'pick': ('lift', 'approach', 'lower', 'descend', 'grasp', 'retreat'),
    'place': ('lift', 'approach', 'lower', 'descend', 'release', 'retreat'),
}


def _run(cell, skill, object_id=None):
    heard = []
    result = cell.run(skill, object_id, feedback=lambda phase, p: heard.append((phase, p)))
    return result, heard


def _check_order(skill, heard):
    phases = [phase for phase, _ in heard]
    progress = [p for _, p in heard]
    order = [EXPECTED[skill].index(phase) for phase in phases]
    assert order == sorted(order) and len(set(order)) == len(order), phases
    assert progress == sorted(progress) and all(0.0 <= p < 1.0 for p in progress), progress


def test_pick_and_place_report_their_phases_in_order(cell_b):
    cell_b.reset(0)
    picked, heard = _run(cell_b, 'pick', 'yellow_cube')
    assert picked.outcome == Outcome.SUCCESS, picked.message
    _check_order('pick', heard)
    assert {'approach', 'descend', 'grasp', 'retreat'} <= {p for p, _ in heard}
    placed, heard = _run(cell_b, 'place', 'red_cube')
    assert placed.outcome == Outcome.SUCCESS, placed.message
    _check_order('place', heard)
    assert {'approach', 'descend', 'release', 'retreat'} <= {p for p, _ in heard}


@pytest.mark.parametrize('skill, object_id', [('move', 'red_cube'), ('arm_init', None)])
def test_transits_report_their_phases_in_order(cell_b, skill, object_id):
    cell_b.reset(1)
    if skill == 'arm_init':
        assert cell_b.run('move', 'red_cube').outcome == Outcome.SUCCESS  # away from home
    result, heard = _run(cell_b, skill, object_id)
    assert result.outcome == Outcome.SUCCESS, result.message
    assert heard, 'no feedback at all'
    _check_order(skill, heard)


def test_a_refused_skill_reports_no_phase(cell_b):
    cell_b.reset(0)
    result, heard = _run(cell_b, 'place', 'red_cube')
    assert result.outcome == Outcome.PLACE_WHILE_EMPTY
    assert result.message.startswith('place(red_cube):')
    assert heard == []
