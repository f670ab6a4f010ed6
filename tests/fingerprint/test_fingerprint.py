"""Behaviour must not drift across refactors (issue 9): today's code reproduces the
fingerprints recorded in reference.json before the architecture move.

When a change alters a number on purpose, rerecord with
``python tests/fingerprint/fingerprint.py --write`` and say why in the commit.
"""
import json

import pytest

from fingerprint.fingerprint import (
    fingerprint_differences,
    plan_fingerprint,
    PLAN_TASKS,
    REFERENCE,
    training_fingerprint,
    TRAININGS,
)

REF = json.loads(REFERENCE.read_text())


@pytest.mark.parametrize('task,algo,episodes', TRAININGS,
                         ids=[f'{t}-{a}' for t, a, _ in TRAININGS])
def test_training_reproduces_its_fingerprint(task, algo, episodes):
    got = training_fingerprint(task, algo, episodes)
    assert fingerprint_differences(got, REF['trainings'][f'{task}/{algo}']) == []


@pytest.mark.parametrize('backend', ['abstract', 'physics'])
@pytest.mark.parametrize('task', PLAN_TASKS)
def test_scripted_plan_reproduces_its_fingerprint(task, backend):
    assert plan_fingerprint(task, backend) == REF['plans'][backend][task]
