"""Probe, not a feature: training episodes of the batched env start, with probability P,
after 1..K random valid actions drawn with the sub-env's own generator (a prefix that
would match the target is cut before that action). Runs bench/bench_learning_bars.py with
the remaining arguments. Usage (from the repo root, after scripts/env.sh):

    P=0.5 K=3 python docs/results/issue12_2026-12-25e/random_start_probe/probe_random_start.py \\
        --task b --seeds 0 1 2 3 4 --episodes 300 --eval-every 50 \\
        --start-after pick:green_block,place:red_cube
"""
import os
import runpy
import sys

import numpy as np

from ocm_core.markov import (
    apply_transitions,
    mask_from_table,
    Outcome,
    precondition_table,
    reward_terms,
    transition_outcomes,
)
from ocm_learner.envs import batched

P = float(os.environ.get('P', '0.5'))
K = int(os.environ.get('K', '3'))
reset_one = batched.BatchedAbstractEnv._reset_one


def _reset_one(self, i):
    reset_one(self, i)
    if not self.autoreset or P <= 0:
        return  # the evaluators' envs start where they are asked to
    rng = self.rngs[i]
    if rng.random() >= P:
        return
    s = slice(i, i + 1)
    for _ in range(int(rng.integers(1, K + 1))):
        table = precondition_table(self.pos[s], self.sizes, self.holes, self.held[s],
                                   self.closed[s])
        valid = np.argwhere(mask_from_table(table, self.holes)[0])
        if len(valid) == 0:
            break
        skill, obj = valid[rng.integers(len(valid))]
        skill, obj = np.array([skill]), np.array([obj])
        outcome = transition_outcomes(table, self.holes, skill, obj)
        pos, ee, eeq = self.pos[s].copy(), self.ee[s].copy(), self.eeq[s].copy()
        closed, held = self.closed[s].copy(), self.held[s].copy()
        apply_transitions(pos, ee, eeq, closed, held, skill, obj,
                          outcome == Outcome.SUCCESS, self.sizes, self.holes)
        self._reward.target = self.target[s]
        terms = reward_terms(self.task, self._reward, pos, self.quat[s], ee, eeq, held,
                             closed)
        if terms.matched[0]:
            break  # never start in the goal
        self.pos[s], self.ee[s], self.eeq[s] = pos, ee, eeq
        self.closed[s], self.held[s] = closed, held


batched.BatchedAbstractEnv._reset_one = _reset_one
sys.argv = ['bench_learning_bars.py'] + sys.argv[1:]
runpy.run_path('bench/bench_learning_bars.py', run_name='__main__')
